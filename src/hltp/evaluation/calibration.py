"""Calibration: do the predicted Gaussians and maneuver probabilities mean what they say?

A planner uses the sigmas, not only the means, so an evaluation also checks them.

* **Ellipse coverage** of one Gaussian per future step: the share of ground truths inside
  its k-sigma ellipse, ``d^2 = (g - mu)^T Sigma^-1 (g - mu) <= k^2`` (the squared Mahalanobis
  distance). For a bivariate Gaussian the ideal shares are ``1 - exp(-k^2 / 2)``: 39.3 % for
  k = 1 and 86.5 % for k = 2 (:data:`IDEAL_COVERAGE`).
* **Mixture coverage**: the same levels for the Gaussian mixture of all modes, whose
  "k-sigma region" is its highest-density region (HDR) holding the same probability mass as a
  Gaussian's k-sigma ellipse. A truth lies inside the region of mass ``q`` exactly when the
  mixture's mass where the density exceeds the density at the truth is at most ``q``; that
  mass is estimated with a fixed set of points standing for the standard normal (stratified
  in the radius, :func:`standard_normal_points`) pushed through every mode's Gaussian
  (deterministic: the same numbers every run). For a single Gaussian the HDR
  is the ellipse, so a one-mode model gets the exact ellipse figures.
* **Expected calibration error** (ECE) of the maneuver probabilities: the predicted class's
  probability (its *confidence*) against how often that class is right, in
  :data:`ECE_BINS` equal-width confidence bins, ``ECE = sum_b n_b / N |acc_b - conf_b|``; for
  the lateral and longitudinal heads and their joint (9-class) prediction, whose confidence is
  ``max p_lat * max p_lon`` and which is right when both are.

Shapes: ``B`` samples, ``M`` modes, ``H`` future steps scored (the horizons); positions in
metres relative to the target's position now.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torchmetrics import Metric

SIGMA_LEVELS: tuple[int, ...] = (1, 2)
"""The k of the k-sigma ellipses scored."""

IDEAL_COVERAGE: dict[int, float] = {k: 1.0 - math.exp(-0.5 * k * k) for k in SIGMA_LEVELS}
"""Share of a bivariate Gaussian's mass inside its k-sigma ellipse: 0.3935 and 0.8647."""

ECE_BINS = 10
"""Equal-width confidence bins of the maneuver ECE and the reliability diagram."""

MANEUVER_KINDS: tuple[str, ...] = ("lateral", "longitudinal", "joint")

HDR_POINTS = 64
"""Normal points per mode of the mixture's highest-density-region estimate (the mass has a
resolution of about 1/64 per mode; 128 points moved it by 0.006 on average on random
mixtures and doubled the time)."""


def mahalanobis_sq(track: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Squared Mahalanobis distance of ``target`` to per-step bivariate Gaussians.

    Args:
        track: (..., 5) ``mu_x, mu_y, sigma_x, sigma_y, rho`` (m, m, m, m, -).
        target: (..., 2) positions (m), broadcastable against ``track[..., :2]``.

    Returns:
        (...) ``d^2`` (dimensionless); chi-squared with 2 degrees of freedom when calibrated.
    """
    mu_x, mu_y, sx, sy, rho = track.unbind(dim=-1)
    dx = (target[..., 0] - mu_x) / sx
    dy = (target[..., 1] - mu_y) / sy
    return (dx**2 + dy**2 - 2.0 * rho * dx * dy) / (1.0 - rho**2)


def standard_normal_points(count: int = HDR_POINTS) -> torch.Tensor:
    """(count, 2) float64 points that stand for the standard bivariate normal, deterministically.

    Stratified in the radius and spread in the angle: point i lies at the radius whose
    chi-squared(2) quantile is ``(i + 1/2) / count`` (``r = sqrt(-2 log(1 - u))``) and at the
    golden angle times i, so the share of points inside any circle is exact to ``1 / count``
    (a spiral, as the Fibonacci lattice).
    """
    i = torch.arange(count, dtype=torch.float64)
    u = (i + 0.5) / count
    radius = torch.sqrt(-2.0 * torch.log1p(-u))
    angle = i * math.pi * (3.0 - math.sqrt(5.0))
    return torch.stack([radius * torch.cos(angle), radius * torch.sin(angle)], dim=1)


def gaussian_points(track: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """Push standard normal points through per-step Gaussians: ``mu + L n`` (L Cholesky of Sigma).

    Args:
        track: (..., 5) Gaussians; normals: (S, 2) standard normal points.

    Returns:
        (..., S, 2) points (m).
    """
    mu_x, mu_y, sx, sy, rho = (v[..., None] for v in track.unbind(dim=-1))
    n0, n1 = normals[:, 0], normals[:, 1]
    x = mu_x + sx * n0
    y = mu_y + sy * (rho * n0 + torch.sqrt(1.0 - rho**2) * n1)
    return torch.stack([x, y], dim=-1)


def mixture_log_density(
    trajectories: torch.Tensor, mode_log_probs: torch.Tensor, points: torch.Tensor
) -> torch.Tensor:
    """Log density of a per-step Gaussian mixture at many points.

    Args:
        trajectories: (B, M, H, 5) one Gaussian per mode and step.
        mode_log_probs: (B, M) log mode probabilities.
        points: (B, H, P, 2) points (m).

    Returns:
        (B, H, P) log density (per m^2).
    """
    mu_x, mu_y, sx, sy, rho = (v.transpose(1, 2)[:, :, None, :] for v in trajectories.unbind(-1))
    one_minus_r2 = 1.0 - rho**2  # every factor (B, H, 1, M)
    log_norm = (
        mode_log_probs[:, None, None, :]
        - math.log(2.0 * math.pi)
        - torch.log(sx * sy)
        - 0.5 * torch.log(one_minus_r2)
    )
    dx = (points[..., 0:1] - mu_x) / sx  # (B, H, P, M)
    dy = (points[..., 1:2] - mu_y) / sy
    quad = (dx * dx + dy * dy - 2.0 * rho * dx * dy) / one_minus_r2
    return torch.logsumexp(log_norm - 0.5 * quad, dim=-1)


def _quadratic_coefficients(
    trajectories: torch.Tensor, mode_log_probs: torch.Tensor, centre: torch.Tensor
) -> torch.Tensor:
    """Each mode's log-weighted density ``log pi_m + log N_m(p)`` as a quadratic in the point.

    With ``u = p - centre``: ``log pi_m N_m(centre + u) = k . (u_x^2, u_y^2, u_x u_y, u_x, u_y,
    1)``, so the density terms of P points and M modes are one (P, 6) @ (6, M) product.

    Args:
        trajectories: (B, M, H, 5); mode_log_probs: (B, M); centre: (B, H, 2) (m), a point near
            the mixture's mass (keeps the expansion's float32 cancellation small).

    Returns:
        (B, H, 6, M) coefficients ``k``, their constant term lowered by the largest mode's
        ``log pi_m N_m`` peak of each (b, h), so that every ``exp`` of a term is at most 1 (a
        common factor: the comparisons of densities do not change).
    """
    mu_x, mu_y, sx, sy, rho = (v.transpose(1, 2) for v in trajectories.unbind(-1))  # (B, H, M)
    one_minus_r2 = 1.0 - rho**2
    log_norm = (
        mode_log_probs[:, None, :]
        - math.log(2.0 * math.pi)
        - torch.log(sx * sy)
        - 0.5 * torch.log(one_minus_r2)
    )
    a = 1.0 / (sx * sx * one_minus_r2)  # quad = a dx^2 + b dy^2 + c dx dy
    b = 1.0 / (sy * sy * one_minus_r2)
    c = -2.0 * rho / (sx * sy * one_minus_r2)
    ex = mu_x - centre[..., 0:1]  # mode mean relative to the centre; dx = u_x - ex
    ey = mu_y - centre[..., 1:2]
    shift = log_norm.amax(dim=-1)  # (B, H)
    return torch.stack(
        [
            -0.5 * a,
            -0.5 * b,
            -0.5 * c,
            a * ex + 0.5 * c * ey,
            b * ey + 0.5 * c * ex,
            log_norm - shift[..., None] - 0.5 * (a * ex * ex + b * ey * ey + c * ex * ey),
        ],
        dim=-2,
    )


def _quadratic_features(points: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """(B, H, P, 6) ``(u_x^2, u_y^2, u_x u_y, u_x, u_y, 1)`` of points (B, H, P, 2) with
    ``u = point - centre`` (centre (B, H, 2))."""
    u = points - centre[:, :, None, :]
    ux, uy = u[..., 0], u[..., 1]
    return torch.stack([ux * ux, uy * uy, ux * uy, ux, uy, torch.ones_like(ux)], dim=-1)


def mixture_hdr_mass(
    trajectories: torch.Tensor,
    mode_log_probs: torch.Tensor,
    target: torch.Tensor,
    normals: torch.Tensor,
) -> torch.Tensor:
    """Mass of the mixture where its density exceeds the density at the truth.

    ``sum_m pi_m * mean_s [p(z_ms) > p(g)]`` with ``z_ms`` the normal points pushed through mode
    m's Gaussian: an estimate of ``P_{z ~ mixture}(p(z) > p(g))``. The truth lies in the
    highest-density region of mass q exactly when this is at most q.

    The densities are compared, not their logarithms: each mode's term is a quadratic in the
    point (:func:`_quadratic_coefficients`), evaluated for all points and modes by one batched
    matrix product, and the shifted terms are summed after ``exp`` (equal to
    :func:`mixture_log_density` up to float rounding, several times faster).

    Args:
        trajectories: (B, M, H, 5); mode_log_probs: (B, M); target: (B, H, 2) truths (m);
        normals: (S, 2) standard normal points.

    Returns:
        (B, H) mass in [0, 1].
    """
    b, m, h, _ = trajectories.shape
    s = normals.shape[0]
    points = gaussian_points(trajectories, normals)  # (B, M, H, S, 2)
    points = points.permute(0, 2, 1, 3, 4).reshape(b, h, m * s, 2)
    best = mode_log_probs.argmax(dim=1)
    centre = trajectories[torch.arange(b, device=best.device), best, :, :2]  # (B, H, 2)
    coefficients = _quadratic_coefficients(trajectories, mode_log_probs, centre)
    flat = coefficients.reshape(b * h, 6, m)
    density = torch.bmm(_quadratic_features(points, centre).reshape(b * h, m * s, 6), flat)
    density = density.exp_().sum(dim=-1).reshape(b, h, m, s)  # shifted mixture density
    truth = torch.bmm(_quadratic_features(target[:, :, None], centre).reshape(b * h, 1, 6), flat)
    truth = truth.exp_().sum(dim=-1).reshape(b, h)
    above = (density > truth[..., None, None]).to(trajectories.dtype).mean(dim=-1)  # (B, H, M)
    return (above * mode_log_probs.exp()[:, None, :]).sum(dim=-1)


class _Coverage(Metric):
    """Share of truths inside the k-sigma regions per scored step, for k in SIGMA_LEVELS.

    ``compute() -> (len(SIGMA_LEVELS), H)`` float64 shares (NaN where no sample is known).
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = None
    inside: torch.Tensor
    count: torch.Tensor

    def __init__(self, num_steps: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        shape = (len(SIGMA_LEVELS), int(num_steps))
        self.add_state("inside", torch.zeros(shape, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state(
            "count", torch.zeros(int(num_steps), dtype=torch.float64), dist_reduce_fx="sum"
        )

    def _add(self, hits: list[torch.Tensor], mask: torch.Tensor) -> None:
        """Count (B, H) bool ``hits`` (one per level) where (B, H) ``mask`` is True."""
        for k, hit in enumerate(hits):
            self.inside[k] += (hit & mask).to(torch.float64).sum(dim=0)
        self.count += mask.to(torch.float64).sum(dim=0)

    def compute(self) -> torch.Tensor:
        return torch.where(self.count > 0, self.inside / self.count.clamp(min=1), torch.nan)


class EllipseCoverage(_Coverage):
    """Coverage of one Gaussian track's k-sigma ellipses (``d^2 <= k^2``).

    ``update(track (B, H, 5), future (B, H, 2), mask (B, H))``.
    """

    def update(self, track: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> None:
        d2 = mahalanobis_sq(track.double(), future.double())
        self._add([d2 <= k * k for k in SIGMA_LEVELS], mask)


class MixtureCoverage(_Coverage):
    """Coverage of the mixture's highest-density regions of the k-sigma masses.

    ``update(trajectories (B, M, H, 5), mode_log_probs (B, M), future (B, H, 2), mask (B, H))``;
    a one-mode mixture is scored exactly by its ellipses.
    """

    def __init__(self, num_steps: int, points: int = HDR_POINTS, **kwargs: Any) -> None:
        super().__init__(num_steps, **kwargs)
        self.normals = standard_normal_points(points)

    def update(
        self,
        trajectories: torch.Tensor,
        mode_log_probs: torch.Tensor,
        future: torch.Tensor,
        mask: torch.Tensor,
    ) -> None:
        if trajectories.shape[1] == 1:
            d2 = mahalanobis_sq(trajectories[:, 0].double(), future.double())
            self._add([d2 <= k * k for k in SIGMA_LEVELS], mask)
            return
        mass = mixture_hdr_mass(  # float32: comparisons of densities, 2x faster than float64
            trajectories.float(),
            mode_log_probs.float(),
            future.float(),
            self.normals.to(device=trajectories.device, dtype=torch.float32),
        )
        self._add([mass <= IDEAL_COVERAGE[k] for k in SIGMA_LEVELS], mask)


def maneuver_confidence(
    lat_logits: torch.Tensor,
    lon_logits: torch.Tensor,
    lat_onehot: torch.Tensor,
    lon_onehot: torch.Tensor,
) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """Confidence of the predicted class and whether it is right, per maneuver kind.

    Args:
        lat_logits, lon_logits: (B, 3) logits; lat_onehot, lon_onehot: (B, 3) truths.

    Returns:
        ``{"lateral", "longitudinal", "joint"}`` -> ((B,) float64 confidence, (B,) bool hit).
    """
    p_lat = torch.softmax(lat_logits.double(), dim=1)
    p_lon = torch.softmax(lon_logits.double(), dim=1)
    c_lat, k_lat = p_lat.max(dim=1)
    c_lon, k_lon = p_lon.max(dim=1)
    hit_lat = k_lat == lat_onehot.argmax(dim=1)
    hit_lon = k_lon == lon_onehot.argmax(dim=1)
    return {
        "lateral": (c_lat, hit_lat),
        "longitudinal": (c_lon, hit_lon),
        "joint": (c_lat * c_lon, hit_lat & hit_lon),
    }


class ManeuverCalibration(Metric):
    """Reliability bins and the ECE of the maneuver probabilities (lateral, longitudinal, joint).

    ``update(lat_logits (B, 3), lon_logits (B, 3), lat_onehot (B, 3), lon_onehot (B, 3))``;
    ``compute() -> (3,)`` ECE per kind; :meth:`reliability` the bins behind it.

    Args:
        bins: equal-width confidence bins on [0, 1].
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = False
    count: torch.Tensor
    confidence: torch.Tensor
    hits: torch.Tensor

    def __init__(self, bins: int = ECE_BINS, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.bins = int(bins)
        shape = (len(MANEUVER_KINDS), self.bins)
        for name in ("count", "confidence", "hits"):
            self.add_state(name, torch.zeros(shape, dtype=torch.float64), dist_reduce_fx="sum")

    def update(
        self,
        lat_logits: torch.Tensor,
        lon_logits: torch.Tensor,
        lat_onehot: torch.Tensor,
        lon_onehot: torch.Tensor,
    ) -> None:
        scored = maneuver_confidence(lat_logits, lon_logits, lat_onehot, lon_onehot)
        for k, kind in enumerate(MANEUVER_KINDS):
            conf, hit = scored[kind]
            index = (conf * self.bins).long().clamp(0, self.bins - 1)
            self.count[k].index_add_(0, index, torch.ones_like(conf))
            self.confidence[k].index_add_(0, index, conf)
            self.hits[k].index_add_(0, index, hit.double())

    def compute(self) -> torch.Tensor:
        total = self.count.sum(dim=1, keepdim=True)
        gap = (self.hits - self.confidence).abs()  # n_b |acc_b - conf_b|
        return torch.where(total[:, 0] > 0, gap.sum(dim=1) / total[:, 0].clamp(min=1), torch.nan)

    def as_dict(self) -> dict[str, float]:
        """``compute()`` as ``{"lateral", "longitudinal", "joint"}`` floats."""
        return dict(zip(MANEUVER_KINDS, self.compute().tolist(), strict=True))

    def reliability(self) -> dict[str, dict[str, list[float]]]:
        """Per kind: ``count``, mean ``confidence`` and ``accuracy`` of each bin (NaN if empty)."""
        out = {}
        for k, kind in enumerate(MANEUVER_KINDS):
            n = self.count[k]
            safe = n.clamp(min=1)
            out[kind] = {
                "count": n.tolist(),
                "confidence": torch.where(n > 0, self.confidence[k] / safe, torch.nan).tolist(),
                "accuracy": torch.where(n > 0, self.hits[k] / safe, torch.nan).tolist(),
            }
        return out
