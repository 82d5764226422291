"""Training losses on :class:`~hltp.models.output.Prediction` tracks (paper, Training section).

Shapes: ``B`` scenes, ``M`` modes, ``F`` future steps. A *track* is ``(..., F, 5)`` =
``mu_x, mu_y, sigma_x, sigma_y, rho`` per step (metres, metres, metres, metres, 1); the ground
truth is ``(B, F, 2)`` positions relative to the target now (m) with a ``(B, F)`` mask of the
known steps. Every reduction over steps is a mean over the *known* steps of the whole batch
(sum of the per-step values where the mask is True divided by the number of True entries), as
CS-LSTM's ``maskedNLL`` / ``maskedMSE`` do.

The track term of a multimodal model is computed on the mode of the **ground-truth maneuver**
(``lat * 3 + lon``) during training, as CS-LSTM and the released HLTP code train their
maneuver-conditioned decoders; a single-mode model uses its only mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F

from hltp.gaussian import (
    LOG_2PI,
    RHO_MAX,
    SIGMA_MIN_M,
    bivariate_gaussian_nll,
    clamped_sigma_rho,
)
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch

Phase = Literal["mse", "nll"]
"""Training phase: ``"mse"`` = MSE-only pre-training epochs, ``"nll"`` = NLL + MSE multitask."""


def nll_lower_bound(sigma_min: float, rho_max: float) -> float:
    """The infimum of :func:`~hltp.gaussian.bivariate_gaussian_nll` under the clamps: ``log(2 pi sigma_min^2
    sqrt(1 - rho_max^2))`` (nats); the quadratic term is never negative."""
    if sigma_min <= 0.0 or rho_max >= 1.0:
        raise ValueError("the NLL is bounded below only with sigma_min > 0 and rho_max < 1")
    return LOG_2PI + 2.0 * math.log(sigma_min) + 0.5 * math.log(1.0 - rho_max * rho_max)


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` (B, F) over the entries where ``mask`` (B, F) is True; 0 if none."""
    weights = mask.to(values.dtype)
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


def masked_nll(
    track: torch.Tensor,
    future: torch.Tensor,
    future_mask: torch.Tensor,
    *,
    sigma_min: float = 0.0,
    rho_max: float = 1.0,
    beta: float = 0.0,
) -> torch.Tensor:
    """Mean NLL (nats per known step) of one track per scene; with ``beta > 0`` the beta-NLL.

    beta-NLL (Seitzer et al., "On the Pitfalls of Heteroscedastic Uncertainty Estimation with
    Probabilistic Neural Networks", ICLR 2022) multiplies each step's NLL by the stopped
    gradient of its variance to the power beta; for the bivariate Gaussian here that is
    ``w = sg(sx sy sqrt(1 - rho^2))^beta`` (the square root of det Sigma, after the clamps).
    The NLL's gradient on a mean is its error over sigma^2: steps predicted with a small sigma
    (lane keeping, laterally exact on lane-centre data) outweigh the uncertain ones (lane
    changes) by orders of magnitude. ``beta = 1`` makes the mean gradients error times
    ``sy / sx`` (MSE-like where the sigmas are alike); ``beta = 0`` is the plain NLL.

    Args:
        track: (B, F, 5) Gaussian track.
        future: (B, F, 2) ground-truth positions (m).
        future_mask: (B, F) True where the future step is known.
        sigma_min, rho_max: the clamps of
            :func:`~hltp.gaussian.bivariate_gaussian_nll`.
        beta: the beta-NLL exponent, in [0, 1].
    """
    nll = bivariate_gaussian_nll(track, future, sigma_min=sigma_min, rho_max=rho_max)
    if beta > 0.0:
        nll = nll * beta_nll_weight(track, sigma_min, rho_max, beta)
    return masked_mean(nll, future_mask)


def beta_nll_weight(
    track: torch.Tensor, sigma_min: float, rho_max: float, beta: float
) -> torch.Tensor:
    """(...) the beta-NLL's per-step weight ``sg(sx sy sqrt(1 - rho^2))^beta`` of a (..., 5)
    track (:func:`masked_nll`); no gradient flows through it."""
    return gaussian_scale(track, sigma_min, rho_max).detach() ** beta


def gaussian_scale(track: torch.Tensor, sigma_min: float, rho_max: float) -> torch.Tensor:
    """(...) ``sx sy sqrt(1 - rho^2)`` (m^2, the square root of det Sigma) of a (..., 5) track,
    with the sigma and rho clamps of :func:`~hltp.gaussian.bivariate_gaussian_nll`."""
    sigma, rho = clamped_sigma_rho(track, sigma_min=sigma_min, rho_max=rho_max)
    return sigma.prod(dim=-1) * (1.0 - rho * rho).sqrt()


def beta_nll_lower_bound(beta: float) -> float:
    """A lower bound of the beta-NLL per step for ``0 < beta``: ``w nll >= s^beta log(2 pi s)``
    with ``s = sx sy sqrt(1 - rho^2)`` (the quadratic term is never negative), whose minimum
    over ``s > 0`` is ``-1 / (e beta (2 pi)^beta)``."""
    if beta <= 0.0:
        raise ValueError(f"beta must be > 0, got {beta}")
    return -1.0 / (math.e * beta * math.pow(2.0 * math.pi, beta))


def masked_mse(
    means: torch.Tensor, future: torch.Tensor, future_mask: torch.Tensor
) -> torch.Tensor:
    """Mean squared Euclidean error (m^2 per known step): ``mean((x - mu_x)^2 + (y - mu_y)^2)``.

    Args:
        means: (B, F, 2) predicted positions (m).
        future: (B, F, 2) ground-truth positions (m).
        future_mask: (B, F) True where the future step is known.
    """
    squared = ((means - future) ** 2).sum(dim=-1)
    return masked_mean(squared, future_mask)


def ground_truth_mode(lat_onehot: torch.Tensor, lon_onehot: torch.Tensor) -> torch.Tensor:
    """(B,) int64 index ``lat * 3 + lon`` of the ground-truth maneuver's mode.

    Args:
        lat_onehot: (B, 3) lateral one-hot; lon_onehot: (B, 3) longitudinal one-hot.
    """
    return lat_onehot.argmax(dim=1) * lon_onehot.shape[1] + lon_onehot.argmax(dim=1)


def training_mode(prediction: Prediction, batch: SceneBatch) -> torch.Tensor:
    """(B,) the mode whose track the training losses use: the ground-truth maneuver's mode
    for a 9-mode model, mode 0 for a single-mode model."""
    if prediction.num_modes == 1:
        return torch.zeros(batch.batch_size, dtype=torch.long, device=batch.future.device)
    return ground_truth_mode(batch.lat_onehot, batch.lon_onehot)


def maneuver_cross_entropy(prediction: Prediction, batch: SceneBatch) -> torch.Tensor:
    """Maneuver cross-entropy (nats per scene): lateral CE + longitudinal CE.

    ``-sum_k lat_onehot[k] log softmax(lat_logits)[k] - sum_k lon_onehot[k] log
    softmax(lon_logits)[k]``, averaged over the batch. A model without maneuver heads but
    with 9 modes is scored on its mode distribution instead (``-log p(gt mode)``); a
    single-mode model has no maneuver term (0).
    """
    if prediction.lat_logits is not None and prediction.lon_logits is not None:
        lat = -(batch.lat_onehot * F.log_softmax(prediction.lat_logits, dim=1)).sum(dim=1)
        lon = -(batch.lon_onehot * F.log_softmax(prediction.lon_logits, dim=1)).sum(dim=1)
        return (lat + lon).mean()
    if prediction.num_modes > 1:
        mode = ground_truth_mode(batch.lat_onehot, batch.lon_onehot)
        return -prediction.mode_log_probs.gather(1, mode[:, None]).mean()
    return prediction.trajectories.new_zeros(())


def trajectory_mixture_nll(
    prediction: Prediction,
    future: torch.Tensor,
    future_mask: torch.Tensor,
    *,
    sigma_min: float = 0.0,
    rho_max: float = 1.0,
) -> torch.Tensor:
    """NLL of the whole trajectory under the Gaussian mixture (paper eq. 6), nats per known step.

    ``-log sum_m p_m prod_t N(y_t | mode m, step t)`` per scene (the product over the known
    steps), summed over scenes and divided by the number of known steps in the batch, so it
    is on the scale of :func:`masked_nll`.

    Args:
        prediction: trajectories (B, M, F, 5), mode_log_probs (B, M).
        future: (B, F, 2); future_mask: (B, F).
    """
    nll = bivariate_gaussian_nll(
        prediction.trajectories, future[:, None], sigma_min=sigma_min, rho_max=rho_max
    )  # (B, M, F)
    weights = future_mask[:, None].to(nll.dtype)
    log_lik = prediction.mode_log_probs - (nll * weights).sum(dim=-1)  # (B, M)
    per_scene = -torch.logsumexp(log_lik, dim=1)
    return per_scene.sum() / future_mask.to(nll.dtype).sum().clamp(min=1.0)


@dataclass(frozen=True)
class TrackLossConfig:
    """How the track loss (teacher loss; the student's track loss) is formed.

    Attributes:
        mse_weight: weight of the MSE term in the NLL phase (paper L^tea: MSE + NLL, so 1).
        maneuver_weight: weight of the maneuver cross-entropy in the teacher's total.
        sigma_min: sigma floor of the NLL (m); keeps the NLL bounded below.
        rho_max: |rho| ceiling of the NLL.
        nll: ``"gt-mode"`` (the ground-truth maneuver's Gaussian, default) or ``"mixture"``.
        nll_beta: the beta-NLL exponent of the gt-mode NLL (:func:`masked_nll`; 0: the plain
            NLL, the paper's). The logged ``nll`` stays the plain NLL.
    """

    mse_weight: float = 1.0
    maneuver_weight: float = 1.0
    sigma_min: float = SIGMA_MIN_M
    rho_max: float = RHO_MAX
    nll: Literal["gt-mode", "mixture"] = "gt-mode"
    nll_beta: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.nll_beta <= 1.0:
            raise ValueError(f"nll_beta must be in [0, 1], got {self.nll_beta}")
        if self.nll_beta > 0.0 and self.nll == "mixture":
            raise ValueError("nll_beta weights the gt-mode NLL; it does not apply to nll='mixture'")


@dataclass
class TrackLoss:
    """The terms of a track loss for one batch (all scalars).

    Attributes:
        coordinate: the trajectory term the phase optimises: MSE (phase ``"mse"``) or
            NLL + mse_weight * MSE (phase ``"nll"``).
        maneuver: maneuver cross-entropy (0 for a single-mode model).
        mse: the MSE (m^2 per step) of the training mode.
        nll: the NLL (nats per step) of the training mode (or of the mixture).
        coordinate_floor: a constant lower bound of ``coordinate``.
        maneuver_weight: the teacher's weight of the maneuver term.
    """

    coordinate: torch.Tensor
    maneuver: torch.Tensor
    mse: torch.Tensor
    nll: torch.Tensor
    coordinate_floor: float
    maneuver_weight: float

    @property
    def total(self) -> torch.Tensor:
        """The teacher's loss: ``coordinate + maneuver_weight * maneuver``."""
        return self.coordinate + self.maneuver_weight * self.maneuver

    @property
    def coordinate_nonnegative(self) -> torch.Tensor:
        """``coordinate - coordinate_floor`` >= 0: what the uncertainty weighting receives (the
        constant does not change any gradient of the model)."""
        return self.coordinate - self.coordinate_floor


def track_loss(
    prediction: Prediction,
    batch: SceneBatch,
    *,
    phase: Phase,
    config: TrackLossConfig = TrackLossConfig(),
) -> TrackLoss:
    """The teacher loss / the student's track loss for one batch.

    Phase ``"mse"``: ``L = MSE(gt mode) + maneuver_weight * CE``. Phase ``"nll"``:
    ``L = NLL(gt mode) + mse_weight * MSE(gt mode) + maneuver_weight * CE`` (the paper's
    ``L^tea = sum_t [L^M + L^N]``). See the module docstring for the reductions.
    """
    mode = training_mode(prediction, batch)
    track = prediction.select(mode)  # (B, F, 5)
    mse = masked_mse(track[..., :2], batch.future, batch.future_mask)
    if config.nll == "mixture":
        nll = trajectory_mixture_nll(
            prediction,
            batch.future,
            batch.future_mask,
            sigma_min=config.sigma_min,
            rho_max=config.rho_max,
        )
    else:
        per_step_nll = bivariate_gaussian_nll(
            track, batch.future, sigma_min=config.sigma_min, rho_max=config.rho_max
        )  # (B, F): computed once, for the logged NLL and for the beta-NLL
        nll = masked_mean(per_step_nll, batch.future_mask)
    maneuver = maneuver_cross_entropy(prediction, batch)
    if phase == "mse":
        coordinate, floor = mse, 0.0
        nll = nll.detach()
    elif phase == "nll" and config.nll_beta > 0.0:
        weight = beta_nll_weight(track, config.sigma_min, config.rho_max, config.nll_beta)
        weighted = masked_mean(per_step_nll * weight, batch.future_mask)
        coordinate = weighted + config.mse_weight * mse
        floor = beta_nll_lower_bound(config.nll_beta)
        nll = nll.detach()
    elif phase == "nll":
        coordinate = nll + config.mse_weight * mse
        floor = nll_lower_bound(config.sigma_min, config.rho_max)
    else:
        raise ValueError(f"unknown training phase {phase!r} (expected 'mse' or 'nll')")
    return TrackLoss(
        coordinate=coordinate,
        maneuver=maneuver,
        mse=mse,
        nll=nll,
        coordinate_floor=floor,
        maneuver_weight=config.maneuver_weight,
    )
