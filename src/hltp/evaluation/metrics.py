"""Trajectory-prediction metrics: pure functions and accumulating torchmetrics classes.

Shapes: ``B`` samples, ``M`` modes, ``F`` future steps; positions in metres relative to the
target's position now (any common origin works: only differences enter).

* ``future``: (B, F, 2) ground-truth positions; ``mask``: (B, F) bool, True where known.
* A *track*: (B, F, 5) ``mu_x, mu_y, sigma_x, sigma_y, rho`` of one bivariate Gaussian per
  step (the contract of :class:`hltp.models.output.Prediction`).
* ``trajectories``: (B, M, F, 5) one track per mode; ``mode_log_probs``: (B, M).

Definitions (docs/evaluation.md has them as formulas):

* RMSE at step f: ``sqrt(sum_b m_bf |p_bf - g_bf|^2 / sum_b m_bf)``, the root of the mean
  squared Euclidean error over all samples whose step f is known (the benchmark's metric:
  squared errors are pooled over the whole split before the root).
* NLL at step f: mean over samples of the negative log density (nats; density per m^2) of
  the ground truth, under either the selected mode's Gaussian or the mixture of all modes.
* minADE: per sample the smallest, over modes, mean displacement over the known steps;
  averaged over samples with at least one known step.
* minFDE: per sample the smallest, over modes, displacement at the last future step;
  averaged over samples whose last step is known. Miss rate: share of those samples whose
  minFDE exceeds a threshold (2 m).
* Maneuver accuracy: share of samples whose arg-max lateral (longitudinal) class is the true
  one; joint: both right.

The classes accumulate sums in float64 and reduce with ``sum`` across processes, so
accumulating batch by batch gives the same result as one call on the concatenation.
"""

from __future__ import annotations

from typing import Any

import torch
from torchmetrics import Metric

from hltp.gaussian import bivariate_gaussian_nll

DEFAULT_MISS_THRESHOLD_M = 2.0
"""Final displacement (m) above which a prediction counts as a miss."""


# --------------------------------------------------------------------------- functions


def squared_errors(pred_xy: torch.Tensor, future: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean errors.

    Args:
        pred_xy: (..., F, 2) predicted positions (m).
        future: (..., F, 2) true positions (m), broadcastable against ``pred_xy``.

    Returns:
        (..., F) squared distances (m^2).
    """
    return ((pred_xy - future) ** 2).sum(dim=-1)


def displacements(pred_xy: torch.Tensor, future: torch.Tensor) -> torch.Tensor:
    """Euclidean distances (m), shape (..., F), of ``pred_xy`` (..., F, 2) to ``future``."""
    return squared_errors(pred_xy, future).sqrt()


def rmse_per_step(pred_xy: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """RMSE per future step over the batch.

    Args:
        pred_xy: (B, F, 2) predicted positions (m).
        future: (B, F, 2) true positions (m).
        mask: (B, F) bool, True where the true position is known.

    Returns:
        (F,) float64 RMSE (m); NaN at steps no sample knows.
    """
    sq = squared_errors(pred_xy.double(), future.double())
    count = mask.to(sq.dtype).sum(dim=0)
    total = torch.where(mask, sq, 0.0).sum(dim=0)
    return torch.where(count > 0, total / count.clamp(min=1), torch.nan).sqrt()


def marginal_mixture_nll(
    trajectories: torch.Tensor, mode_log_probs: torch.Tensor, future: torch.Tensor
) -> torch.Tensor:
    """Per-step NLL of the truth under the Gaussian mixture of all modes.

    ``-log sum_m pi_m N(g_f; mu_mf, Sigma_mf)`` at each step f separately (the marginal
    mixture at that step, as CS-LSTM's test NLL computes it).

    Args:
        trajectories: (B, M, F, 5) one Gaussian track per mode.
        mode_log_probs: (B, M) log-probabilities of the modes.
        future: (B, F, 2) true positions (m).

    Returns:
        (B, F) NLL in nats (density per m^2).
    """
    per_mode = bivariate_gaussian_nll(trajectories, future[:, None])  # (B, M, F)
    return -torch.logsumexp(mode_log_probs[:, :, None] - per_mode, dim=1)


def mode_ade(means: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Average displacement error of every mode over the known steps.

    Args:
        means: (B, M, F, 2) mean positions per mode (m).
        future: (B, F, 2) true positions (m).
        mask: (B, F) bool, True where known.

    Returns:
        (B, M) mean displacement (m); NaN for samples without a known step.
    """
    d = displacements(means, future[:, None])  # (B, M, F)
    known = mask[:, None].expand_as(d)
    count = known.to(d.dtype).sum(dim=-1)
    total = torch.where(known, d, 0.0).sum(dim=-1)
    return torch.where(count > 0, total / count.clamp(min=1), torch.nan)


def min_ade(means: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B,) the smallest :func:`mode_ade` over the modes (m); NaN where no step is known."""
    return mode_ade(means, future, mask).amin(dim=1)


def min_fde(means: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Smallest final displacement over the modes.

    Args:
        means: (B, M, F, 2) mean positions per mode (m).
        future: (B, F, 2) true positions (m).
        mask: (B, F) bool; only samples whose **last** step (F-1) is known count.

    Returns:
        (B,) min over modes of the displacement at step F-1 (m); NaN where it is unknown.
    """
    d = displacements(means[:, :, -1:], future[:, None, -1:])[..., 0]  # (B, M)
    best = d.amin(dim=1)
    return torch.where(mask[:, -1], best, torch.nan)


def maneuver_hits(
    lat_logits: torch.Tensor,
    lon_logits: torch.Tensor,
    lat_onehot: torch.Tensor,
    lon_onehot: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Whether the arg-max maneuver class is the true one.

    Args:
        lat_logits, lon_logits: (B, 3) predicted logits (or probabilities).
        lat_onehot, lon_onehot: (B, 3) one-hot truths.

    Returns:
        ``{"lateral", "longitudinal", "joint"}`` -> (B,) bool.
    """
    lat = lat_logits.argmax(dim=1) == lat_onehot.argmax(dim=1)
    lon = lon_logits.argmax(dim=1) == lon_onehot.argmax(dim=1)
    return {"lateral": lat, "longitudinal": lon, "joint": lat & lon}


# --------------------------------------------------------------------------- classes


class _StepMean(Metric):
    """Masked mean per future step, accumulated as float64 sums (base of RMSE and NLL).

    Args:
        num_steps: F.
        pool_steps: False (default): ``compute()`` is per step, (F,); True: one scalar over
            every known (sample, step) entry, the steps pooled (what training validates on).
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = False
    total: torch.Tensor
    count: torch.Tensor

    def __init__(self, num_steps: int, *, pool_steps: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.num_steps = int(num_steps)
        self.pool_steps = bool(pool_steps)
        self.add_state(
            "total", torch.zeros(self.num_steps, dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state(
            "count", torch.zeros(self.num_steps, dtype=torch.float64), dist_reduce_fx="sum"
        )

    def _add(self, values: torch.Tensor, mask: torch.Tensor) -> None:
        """Accumulate (B, F) ``values`` where (B, F) ``mask`` is True."""
        if values.shape[-1] != self.num_steps:
            raise ValueError(f"expected {self.num_steps} future steps, got {values.shape[-1]}")
        self.total += torch.where(mask, values.double(), 0.0).sum(dim=0)
        self.count += mask.to(torch.float64).sum(dim=0)

    def _mean(self) -> torch.Tensor:
        """(F,) the mean per step (NaN where no step is known), or with ``pool_steps`` the
        () mean over all steps pooled."""
        total, count = self.total, self.count
        if self.pool_steps:
            total, count = total.sum(), count.sum()
        return torch.where(count > 0, total / count.clamp(min=1), torch.nan)


class HorizonRMSE(_StepMean):
    """RMSE (m) per future step over everything seen: ``compute() -> (F,)`` float64.

    ``update(pred_xy (B, F, 2), future (B, F, 2), mask (B, F))``.

    Args:
        num_steps: F.
        axis: None for the Euclidean error (the benchmark's RMSE), 0 for the lateral (x) and 1
            for the longitudinal (y) component alone; the squares of the two components add
            up to the Euclidean one's.
        pool_steps: ``compute() -> ()``, the root of the mean squared error over every known
            (sample, step) entry.
    """

    def __init__(
        self, num_steps: int, axis: int | None = None, *, pool_steps: bool = False, **kwargs: Any
    ) -> None:
        super().__init__(num_steps, pool_steps=pool_steps, **kwargs)
        if axis not in (None, 0, 1):
            raise ValueError(f"axis must be None, 0 (lateral) or 1 (longitudinal), got {axis!r}")
        self.axis = axis

    def update(self, pred_xy: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> None:
        if self.axis is None:
            self._add(squared_errors(pred_xy.double(), future.double()), mask)
        else:
            self._add(
                (pred_xy[..., self.axis].double() - future[..., self.axis].double()) ** 2, mask
            )

    def compute(self) -> torch.Tensor:
        return self._mean().sqrt()


class ModeSpread(_StepMean):
    """How far apart the modes' means lie along one axis: per sample and future step the
    standard deviation over the M modes (population, ddof 0) of the means' ``axis``
    coordinate, averaged over the samples where the step is known. ``compute() -> (F,)``
    float64, metres; 0 for a single-mode model.

    ``update(means (B, M, F, 2), mask (B, F))``.

    A multimodal model whose lateral spread (``axis=0``) stays near 0 predicts the same lateral
    motion for every lateral maneuver: its lane-change modes are not told apart from lane
    keeping (docs/evaluation.md).

    Args:
        num_steps: F.
        axis: 0 for the lateral (x), 1 for the longitudinal (y) coordinate.
    """

    def __init__(self, num_steps: int, axis: int = 0, **kwargs: Any) -> None:
        super().__init__(num_steps, **kwargs)
        if axis not in (0, 1):
            raise ValueError(f"axis must be 0 (lateral) or 1 (longitudinal), got {axis!r}")
        self.axis = axis

    def update(self, means: torch.Tensor, mask: torch.Tensor) -> None:
        coordinate = means[..., self.axis].double()  # (B, M, F)
        self._add(coordinate.std(dim=1, correction=0), mask)

    def compute(self) -> torch.Tensor:
        return self._mean()


class GaussianNLL(_StepMean):
    """Mean NLL (nats, density per m^2) per step of the truth under one Gaussian track.

    ``update(track (B, F, 5), future (B, F, 2), mask (B, F))``; ``compute() -> (F,)``.
    Used with the track of the evaluation mode's selected mode.

    Args:
        num_steps: F.
        sigma_min, rho_max: the clamps of :func:`~hltp.gaussian.bivariate_gaussian_nll`
            (default: none, the model's own Gaussians; training validates with its loss's).
        pool_steps: ``compute() -> ()``, the mean over every known (sample, step) entry.
    """

    def __init__(
        self,
        num_steps: int,
        *,
        sigma_min: float = 0.0,
        rho_max: float = 1.0,
        pool_steps: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_steps, pool_steps=pool_steps, **kwargs)
        self.sigma_min = float(sigma_min)
        self.rho_max = float(rho_max)

    def update(self, track: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> None:
        nll = bivariate_gaussian_nll(
            track.double(), future.double(), sigma_min=self.sigma_min, rho_max=self.rho_max
        )
        self._add(nll, mask)

    def compute(self) -> torch.Tensor:
        return self._mean()


class MixtureNLL(_StepMean):
    """Mean NLL per step of the truth under the mixture of all modes (CS-LSTM's test NLL).

    ``update(trajectories (B, M, F, 5), mode_log_probs (B, M), future (B, F, 2), mask (B, F))``;
    ``compute() -> (F,)``.
    """

    def update(
        self,
        trajectories: torch.Tensor,
        mode_log_probs: torch.Tensor,
        future: torch.Tensor,
        mask: torch.Tensor,
    ) -> None:
        nll = marginal_mixture_nll(trajectories.double(), mode_log_probs.double(), future.double())
        self._add(nll, mask)

    def compute(self) -> torch.Tensor:
        return self._mean()


class _SampleMean(Metric):
    """Mean over samples of a per-sample value, skipping NaN (samples it does not apply to)."""

    full_state_update = False
    is_differentiable = False
    higher_is_better = False
    total: torch.Tensor
    count: torch.Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("total", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def _add(self, values: torch.Tensor) -> None:
        values = values.double()
        valid = ~values.isnan()
        self.total += torch.where(valid, values, 0.0).sum()
        self.count += valid.sum()

    def compute(self) -> torch.Tensor:
        return torch.where(self.count > 0, self.total / self.count.clamp(min=1), torch.nan)


class MinADE(_SampleMean):
    """minADE over the modes (m). ``update(means (B, M, F, 2), future (B, F, 2), mask (B, F))``."""

    def update(self, means: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> None:
        self._add(min_ade(means.double(), future.double(), mask))


class MinFDE(_SampleMean):
    """minFDE over the modes (m), samples with a known last step. Same ``update`` as MinADE."""

    def update(self, means: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> None:
        self._add(min_fde(means.double(), future.double(), mask))


class MissRate(_SampleMean):
    """Share of samples (with a known last step) whose minFDE exceeds ``threshold`` metres.

    Same ``update`` as :class:`MinADE`; ``compute()`` in [0, 1].
    """

    def __init__(self, threshold: float = DEFAULT_MISS_THRESHOLD_M, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.threshold = float(threshold)

    def update(self, means: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> None:
        fde = min_fde(means.double(), future.double(), mask)
        self._add(torch.where(fde.isnan(), torch.nan, (fde > self.threshold).double()))


class ManeuverAccuracy(Metric):
    """Maneuver classification accuracy: ``compute() -> (3,)`` lateral, longitudinal, joint.

    ``update(lat_logits (B, 3), lon_logits (B, 3), lat_onehot (B, 3), lon_onehot (B, 3))``.
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = True
    NAMES: tuple[str, ...] = ("lateral", "longitudinal", "joint")
    hits: torch.Tensor
    count: torch.Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("hits", torch.zeros(3, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def update(
        self,
        lat_logits: torch.Tensor,
        lon_logits: torch.Tensor,
        lat_onehot: torch.Tensor,
        lon_onehot: torch.Tensor,
    ) -> None:
        hits = maneuver_hits(lat_logits, lon_logits, lat_onehot, lon_onehot)
        self.hits += torch.stack([hits[n].double().sum() for n in self.NAMES])
        self.count += lat_logits.shape[0]

    def compute(self) -> torch.Tensor:
        return torch.where(self.count > 0, self.hits / self.count.clamp(min=1), torch.nan)

    def as_dict(self) -> dict[str, float]:
        """``compute()`` as ``{"lateral", "longitudinal", "joint"}`` floats."""
        return dict(zip(self.NAMES, self.compute().tolist(), strict=True))
