"""The bivariate Gaussian of one future step: its negative log density and its clamps.

The one home of the density that the training losses (:mod:`hltp.training.losses`, the
distillation) and the evaluation metrics (:mod:`hltp.evaluation.metrics`) both score a
prediction with. A *track* is ``(..., 5)`` = ``mu_x, mu_y, sigma_x, sigma_y, rho``
(m, m, m, m, 1), the contract of :class:`hltp.models.output.Prediction`.

Torch-free at import (the function only calls tensor methods), so the configuration modules
can take the defaults from here without importing torch.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Final

if TYPE_CHECKING:
    import torch

LOG_2PI: Final = math.log(2.0 * math.pi)
"""``log(2 pi)``, the constant of the bivariate Gaussian's log density."""

SIGMA_MIN_M: Final = 0.01
"""Default sigma floor (m) of the training NLL and the distillation KL: keeps the NLL
bounded below (:func:`hltp.training.losses.nll_lower_bound`)."""

RHO_MAX: Final = 0.99
"""Default |rho| ceiling of the training NLL and the distillation KL."""


def clamped_sigma_rho(
    track: torch.Tensor, *, sigma_min: float = 0.0, rho_max: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """The (..., 2) sigmas (m) and (...) rho of a (..., 5) track after the clamps of
    :func:`bivariate_gaussian_nll`: sigmas at least ``sigma_min`` (0: unclamped), rho in
    ``[-rho_max, rho_max]`` (1: unclamped)."""
    sigma = track[..., 2:4]
    rho = track[..., 4]
    if sigma_min > 0.0:
        sigma = sigma.clamp(min=sigma_min)
    if rho_max < 1.0:
        rho = rho.clamp(-rho_max, rho_max)
    return sigma, rho


def bivariate_gaussian_nll(
    track: torch.Tensor,
    target: torch.Tensor,
    *,
    sigma_min: float = 0.0,
    rho_max: float = 1.0,
) -> torch.Tensor:
    """Per-step negative log density (nats, density per m^2) of ``target`` under ``track``.

    ``-log N((x, y) | (mu_x, mu_y), [[sx^2, rho sx sy], [rho sx sy, sy^2]])``, the paper's
    equation (NLL), written out::

        log(2 pi) + log sx + log sy + 0.5 log(1 - rho^2)
        + [dx^2/sx^2 - 2 rho dx dy/(sx sy) + dy^2/sy^2] / (2 (1 - rho^2))

    Args:
        track: (..., 5) mu_x, mu_y, sigma_x, sigma_y, rho (m, m, m, m, 1); sigma > 0 and
            |rho| < 1 unless the clamps make them so.
        target: (..., 2) observed x, y (m), broadcastable to ``track[..., :2]``.
        sigma_min: sigmas are clamped to at least this (m); 0 leaves them as they are.
        rho_max: rho is clamped to ``[-rho_max, rho_max]``; 1 leaves it as it is.

    Returns:
        (...) NLL per Gaussian (nats). With ``sigma_min > 0`` and ``rho_max < 1`` it is
        bounded below by ``log(2 pi sigma_min^2 sqrt(1 - rho_max^2))``.
    """
    mu = track[..., :2]
    sigma, rho = clamped_sigma_rho(track, sigma_min=sigma_min, rho_max=rho_max)
    d = (target - mu) / sigma
    one_minus_rho2 = 1.0 - rho * rho
    quad = (d[..., 0] ** 2 - 2.0 * rho * d[..., 0] * d[..., 1] + d[..., 1] ** 2) / one_minus_rho2
    log_norm = LOG_2PI + sigma.log().sum(dim=-1) + 0.5 * one_minus_rho2.log()
    return log_norm + 0.5 * quad
