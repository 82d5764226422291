"""The constant-velocity baseline: extrapolate the target's last observed velocity.

Velocity is the difference of the target's last two history positions divided by the step
period (at 5 Hz: the last two 5 Hz points, as the reference figure of the anchors used).
Where either of those two steps is unobserved, the velocity falls back to the target's
current speed straight along the road (``(0, speed)`` in the road frame).

``cv-speed`` (``velocity="speed"``) always takes that second estimate: the target's speed now
straight along the road, lateral velocity 0. It does not difference positions, so it does not
carry their noise: on the NGSIM US-101 windows of CommonRoad, whose 5 Hz position steps
differ from the published speed by 1.31 m/s at the 90th percentile, it is the better
extrapolation (docs/results, "Transfer to US-101"). ``cv`` stays the benchmark's baseline.

Each future step
is a Gaussian with a fixed, isotropic ``sigma`` (no correlation): the baseline has no notion
of uncertainty, so its NLL only says how a fixed-width Gaussian around it would score.
"""

from __future__ import annotations

import torch
from torch import nn

from hltp.models.output import Prediction
from hltp.models.prior import along_road, last_velocity
from hltp.samples.batch import SceneBatch

VELOCITY_ESTIMATES: tuple[str, ...] = ("last_two", "speed")


class ConstantVelocity(nn.Module):
    """Single-mode constant-velocity predictor (no parameters).

    Args:
        future_steps: F, number of future steps to emit (25 = 5 s at 5 Hz).
        sigma: fixed standard deviation (m) of both coordinates at every step.
        velocity: ``"last_two"`` (default) the last two history positions (fallback: the
            speed along the road), ``"speed"`` the speed now along the road.

    ``forward(batch) -> Prediction`` with trajectories (B, 1, F, 5), mode_log_probs (B, 1)
    zeros, and no maneuver logits.
    """

    kind = "cv"
    history_steps = 2
    """Only the two most recent history steps are read."""

    def __init__(
        self, future_steps: int = 25, sigma: float = 1.0, velocity: str = "last_two"
    ) -> None:
        super().__init__()
        if future_steps < 1:
            raise ValueError(f"future_steps must be >= 1, got {future_steps}")
        if not sigma > 0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        if velocity not in VELOCITY_ESTIMATES:
            raise ValueError(f"velocity must be one of {VELOCITY_ESTIMATES}, got {velocity!r}")
        self.future_steps = int(future_steps)
        self.sigma = float(sigma)
        self.velocity_estimate = velocity
        if velocity == "speed":
            self.history_steps = 1  # the last step's speed only

    def velocity(self, batch: SceneBatch) -> torch.Tensor:
        """(B, 2) target velocity (m/s): from its last two history steps (fallback: speed),
        or its speed along the road (``velocity="speed"``)."""
        speed = batch.target_speed
        if self.velocity_estimate == "speed":
            return along_road(speed).to(batch.history.dtype)
        return last_velocity(batch.history[:, 0], batch.step_mask[:, 0], speed, batch.dt)

    def forward(self, batch: SceneBatch) -> Prediction:
        history = batch.history[:, 0]  # (B, T, 2)
        now = torch.where(
            batch.step_mask[:, 0, -1:], history[:, -1], torch.zeros_like(history[:, -1])
        )
        times = torch.arange(1, self.future_steps + 1, dtype=history.dtype, device=history.device)
        times = times * batch.dt  # (F,)
        means = now[:, None] + self.velocity(batch)[:, None] * times[None, :, None]  # (B, F, 2)
        b = means.shape[0]
        sigmas = torch.full(
            (b, self.future_steps, 2), self.sigma, dtype=means.dtype, device=means.device
        )
        rho = torch.zeros((b, self.future_steps, 1), dtype=means.dtype, device=means.device)
        trajectories = torch.cat([means, sigmas, rho], dim=-1)[:, None]  # (B, 1, F, 5)
        log_probs = torch.zeros((b, 1), dtype=means.dtype, device=means.device)
        return Prediction(trajectories=trajectories, mode_log_probs=log_probs)
