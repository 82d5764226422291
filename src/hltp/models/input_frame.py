"""The frame the networks read the history in (``ModelConfig.input_frame``); not in the paper.

The paper's S gives every vehicle's positions relative to the target **now** and the target's
own speed as it is (:mod:`hltp.samples.features`): a vehicle that drives straight on at
20 m/s has a history 60 m long and a speed input of 20 m/s, one at 5 m/s a history of 15 m.
A network trained on congested traffic never sees the first kind, and what it does with
such inputs is arbitrary. With the constant-velocity prior (:mod:`hltp.models.prior`) the
*outputs* follow the observed speed; this module does the same for the *inputs*.

``"road"`` (the default; the paper's): S as it is.

``"moving"``: S in the frame that moves with the target's constant-velocity motion, the
frame of the prior. With ``v`` the prior's velocity (:func:`~hltp.models.prior.prior_velocity`,
m/s, both axes) and ``t_k = (k - T + 1) step_s <= 0`` the time of history step k::

    S0, S1 of every vehicle   ->  (x, y) - v t_k         (m; now unchanged)
    S2 of the target          ->  v_0(t_k) - v_0(now)    (m/s; neighbours' S2 are relative already)
    M0 of the target          ->  the same (teacher's context matrices)

Every other channel (accelerations, relative speeds, headings) is unchanged. Adding the same
velocity to every vehicle of a scene (positions, speeds) leaves these inputs unchanged, and
the prior moves every mode's means by that velocity times the time: the model's prediction
relative to constant velocity is the same (exactly, where the visual sector's speed band is
the same; :mod:`hltp.models.vision_pooling` keeps reading the road-frame S, so the sector
still widens and narrows with the real speed). Entries the masks exclude stay exactly zero.
"""

from __future__ import annotations

from typing import Literal

import torch

from hltp.models.prior import TrajectoryPrior, prior_velocity

InputFrame = Literal["road", "moving"]
INPUT_FRAMES: tuple[str, ...] = ("road", "moving")


def target_motion(
    visual: torch.Tensor,
    step_mask: torch.Tensor,
    step_s: float,
    prior: TrajectoryPrior = "constant_velocity",
) -> tuple[torch.Tensor, torch.Tensor]:
    """The target's constant-velocity motion over the history.

    Args:
        visual: (B, S, T, 4) cleaned S (slot 0 the target).
        step_mask: (B, S, T) bool.
        step_s: period of the history steps (s).
        prior: the model's prior, whose velocity the frame moves with
            (:func:`~hltp.models.prior.prior_velocity`; ``"none"``: the constant velocity's).

    Returns:
        (B, T, 2) the displacement ``v t_k`` of each history step from now (m, <= 0 along
        the motion), and (B,) the target's speed now (m/s, S2 of its last step).
    """
    velocity = prior_velocity(visual, step_mask, step_s, prior)
    steps = visual.shape[2]
    times = torch.arange(1 - steps, 1, device=visual.device, dtype=velocity.dtype) * step_s
    return velocity[:, None, :] * times[None, :, None], visual[:, 0, -1, 2]


def to_moving_frame(
    visual: torch.Tensor,
    step_mask: torch.Tensor,
    step_s: float,
    context: torch.Tensor | None = None,
    prior: TrajectoryPrior = "constant_velocity",
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """S (and M) in the target's moving frame (module docstring).

    Args:
        visual: (B, S, T, 4) cleaned S: zero wherever ``step_mask`` is False.
        step_mask: (B, S, T) bool.
        step_s: period of the history steps (s).
        context: (B, S, T, 2) cleaned M, or None.
        prior: whose velocity the frame moves with (:func:`target_motion`).

    Returns:
        The (B, S, T, 4) S and (B, S, T, 2) M (or None) of the moving frame, zero where
        ``step_mask`` is False.
    """
    displacement, speed_now = target_motion(visual, step_mask, step_s, prior)
    observed = step_mask.to(visual.dtype)  # (B, S, T)
    positions = visual[..., :2] - displacement[:, None].to(visual.dtype) * observed[..., None]
    target_speed = (visual[:, :1, :, 2] - speed_now[:, None, None]) * observed[:, :1]
    speeds = torch.cat([target_speed, visual[:, 1:, :, 2]], dim=1)
    moved = torch.cat([positions, speeds[..., None], visual[..., 3:]], dim=-1)
    if context is None:
        return moved, None
    target_context = (context[:, :1, :, 0] - speed_now[:, None, None]) * observed[:, :1]
    context_speed = torch.cat([target_context, context[:, 1:, :, 0]], dim=1)
    return moved, torch.cat([context_speed[..., None], context[..., 1:]], dim=-1)
