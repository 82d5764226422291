"""The kinematic prior the decoders' means are relative to.

The paper's decoders emit the future positions themselves (relative to the target now).
A network that must produce a 5 s displacement of 80 m from inputs divided by 10 learns the
speed-to-displacement map only over the speeds it was trained on: trained on congested
I-80 traffic (about 9 m/s), it predicted 46 m for vehicles at 15-20 m/s whose truth was 84 m.
With ``prior="constant_velocity"`` (the default) every mode's mean is the constant-velocity
extrapolation of the target's last observed velocity plus the decoder's output, which then
only has to learn how the motion departs from constant velocity.

What the decoder's mean outputs are (``residual``):

* ``"velocity"`` (the default; the registered students use it): velocity corrections (m/s),
  integrated over the future steps,

      mu(t_f) = v_last * t_f + step_s * sum_{k <= f} output_scale * raw_k,  t_f = (f + 1) step_s

  so the offset from the prior vanishes as t -> 0 and a decoder that emits the same output at
  every step (as an undertrained transformer decoder does, its step tokens nearly alike)
  corrects the speed instead of shifting the whole track: measured on the demo's teacher with
  ``"position"``, the offset was 1.6 m at 0.2 s as at 2 s, and its 1 s RMSE 4x constant
  velocity's.
* ``"mean_velocity"``: each step's output is the mean velocity correction (m/s) over
  ``[0, t_f]``, scaled by the time,

      mu(t_f) = v_last * t_f + t_f * output_scale * raw_f

  As with ``"velocity"`` the offset vanishes as t -> 0 and an output constant over the steps
  corrects the speed; unlike it, step f's output moves step f alone. Integrated, ``raw_0``
  moves all 25 positions and receives the sum of their errors' gradients: 25x the gradient
  of ``raw_24``, so early training puts the correction the 5 s horizon needs into the first
  steps (measured on the demo's teacher: the first step's correction varied 5.6x as much
  across scenes as the truth's).
* ``"mean_acceleration"`` (the registered teacher's; measured against the others on the
  demo's teacher and student, docs/results "The teacher's first second"): each step's
  output is the mean acceleration (m/s^2) over ``[0, t_f]``,

      mu(t_f) = v_last * t_f + t_f^2 / 2 * output_scale * raw_f

  As with ``"mean_velocity"`` step f's output moves step f alone; an output constant over the
  steps is a constant acceleration, its offset at 0.2 s a 625th of the one at 5 s.
* ``"position"``: displacements (m) added as they are, ``mu(t_f) = v_last * t_f + output_scale
  * raw_f`` (this project's first parametrisation; checkpoints saved without ``residual`` read
  as it).

``v_last`` is the constant-velocity baseline's estimate (:func:`last_velocity`, shared with
:mod:`hltp.models.baselines.constant_velocity`): the difference of the target's last two
history positions over the step period, or its speed straight along the road where either
step is unobserved. ``prior="none"`` is the paper's parametrisation. The sigmas and rho are
not affected. The prior is computed from the model's own inputs (no extra input), so it is
part of the exported ONNX graph too.
"""

from __future__ import annotations

from typing import Literal

import torch

TrajectoryPrior = Literal["none", "constant_velocity", "constant_speed"]
TRAJECTORY_PRIORS: tuple[str, ...] = ("none", "constant_velocity", "constant_speed")
Residual = Literal["position", "velocity", "mean_velocity", "mean_acceleration"]
RESIDUALS: tuple[str, ...] = ("position", "velocity", "mean_velocity", "mean_acceleration")


def along_road(speed: torch.Tensor) -> torch.Tensor:
    """(B, 2) the velocity ``(0, v)`` (m/s) of (B,) speeds ``v`` straight along the road (+y)."""
    return torch.stack([torch.zeros_like(speed), speed], dim=-1)


def last_velocity(
    positions: torch.Tensor, observed: torch.Tensor, speed: torch.Tensor, step_s: float
) -> torch.Tensor:
    """(B, 2) velocity (m/s) from the last two of T history positions.

    Args:
        positions: (B, T, 2) target positions (m), oldest first.
        observed: (B, T) bool, observed steps.
        speed: (B,) the target's speed now (m/s), the fallback along the road (+y).
        step_s: the period between history steps (s).
    """
    straight_on = along_road(speed).to(positions.dtype)
    if positions.shape[1] < 2:
        return straight_on
    from_positions = (positions[:, -1] - positions[:, -2]) / step_s
    usable = observed[:, -1] & observed[:, -2]
    return torch.where(usable[:, None], from_positions, straight_on)


def prior_velocity(
    visual: torch.Tensor,
    step_mask: torch.Tensor,
    step_s: float,
    prior: TrajectoryPrior = "constant_velocity",
) -> torch.Tensor:
    """(B, 2) float32 the target's velocity (m/s) a prior extrapolates.

    ``"constant_velocity"`` (and ``"none"``, for the moving input frame): the
    constant-velocity baseline's :func:`last_velocity`. ``"constant_speed"``: the target's
    speed now (S2 of its last step) straight along the road, ``(0, v)``. The second does not
    difference positions: on data whose positions are noisier than their speeds (NGSIM
    US-101 as CommonRoad publishes it: 5 Hz position steps off the speed by 1.31 m/s at the
    90th percentile) it is the steadier estimate; lateral motion is left to the decoder.

    Args:
        visual: (B, S, T, 4) cleaned S (slot 0 the target; channels x, y, speed, accel).
        step_mask: (B, S, T) bool.
        step_s: period of the history steps (s).
        prior: which estimate.
    """
    target = visual[:, 0].float()
    speed = target[:, -1, 2]
    if prior == "constant_speed":
        return along_road(speed)
    return last_velocity(target[..., :2], step_mask[:, 0], speed, step_s)


def constant_velocity_prior(
    visual: torch.Tensor,
    step_mask: torch.Tensor,
    future_steps: int,
    step_s: float,
    prior: TrajectoryPrior = "constant_velocity",
) -> torch.Tensor:
    """(B, F, 2) the target's displacement under the prior (m, relative to now):
    :func:`prior_velocity` times the time of each future step.

    Args:
        visual: (B, S, T, 4) cleaned S (slot 0 the target; channels x, y, speed, accel).
        step_mask: (B, S, T) bool.
        future_steps: F.
        step_s: period of the history and future steps (s).
        prior: ``"constant_velocity"`` or ``"constant_speed"``.
    """
    velocity = prior_velocity(visual, step_mask, step_s, prior)
    times = torch.arange(1, future_steps + 1, device=visual.device, dtype=velocity.dtype)
    return velocity[:, None, :] * (times * step_s)[None, :, None]


def add_prior(
    trajectories: torch.Tensor,
    prior: torch.Tensor | None,
    residual: Residual = "position",
    step_s: float = 0.2,
) -> torch.Tensor:
    """The decoder's (B, M, F, 5) Gaussians with their means made positions relative to now.

    Args:
        trajectories: (B, M, F, 5) decoder outputs; ``[..., :2]`` are displacements (m) for
            ``residual="position"``, velocities (m/s) for ``"velocity"`` (integrated:
            ``step_s * cumsum`` over F), mean velocities (m/s) over ``[0, t_f]`` for
            ``"mean_velocity"`` (times ``t_f = (f + 1) step_s``) and mean accelerations
            (m/s^2) for ``"mean_acceleration"`` (times ``t_f^2 / 2``).
        prior: (B, F, 2) the prior added to every mode's means (m), or None (no prior).
        step_s: period of the future steps (s).

    Returns:
        (B, M, F, 5), sigmas and rho unchanged.
    """
    means = trajectories[..., :2]
    if residual == "velocity":
        means = step_s * torch.cumsum(means, dim=2)
    elif residual in ("mean_velocity", "mean_acceleration"):
        steps = means.shape[2]
        times = torch.arange(1, steps + 1, device=means.device, dtype=means.dtype) * step_s
        factor = times if residual == "mean_velocity" else 0.5 * times**2
        means = means * factor[:, None]
    elif prior is None:
        return trajectories
    if prior is not None:
        means = means + prior[:, None]
    return torch.cat([means, trajectories[..., 2:]], dim=-1)
