"""Vision-aware pooling with the adaptive visual sector (paper, "Vision-aware Pooling
Mechanism", eq. 1: ``S~ = H_vision (.) S``).

The target's driver sees a **central visual field**: a circular sector with its apex at
the target, centred on the driving direction (+y of the road frame), whose central angle
narrows and whose reach grows with the target's speed. The paper fixes the speed thresholds
(0, 30, 60, 90 km/h) but gives no angles or radii; the defaults here
(:data:`~hltp.models.config.SECTOR_ANGLES_DEG`, :data:`~hltp.models.config.SECTOR_RADII_M`)
are:

=============  ==============  ===========  =====
speed band     central angle   half angle   reach
=============  ==============  ===========  =====
0 - 30 km/h    120 deg         60 deg       17 m
30 - 60 km/h   100 deg         50 deg       33 m
60 - 90 km/h   75 deg          37.5 deg     50 m
>= 90 km/h     42 deg          21 deg       67 m
=============  ==============  ===========  =====

The angles follow the figures usually quoted in driver education for the narrowing of the
useful field of view with speed (about 100 deg at 40 km/h, 75 deg at 70 km/h, 42 deg at
100 km/h), the slowest band a little wider; the reach is the two-second-rule distance at
the band's upper speed (120 km/h for the top band). Within the 13 x 3 grid (+-27.4 m) the
reach only limits the slowest band; see docs/models.md.

At every history step t the sector is chosen from the target's speed at t and placed at
the target's position at t; a neighbour whose position at t lies inside it (distance <=
reach and bearing from +y <= half angle) gets the learnable weight ``w_c`` (initial 1),
any other neighbour ``w_n`` (initial 0.2). The target's own row keeps weight 1. The
weights multiply all four channels of S element-wise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import nn

from hltp.units import KMH

if TYPE_CHECKING:
    from hltp.models.config import ModelConfig


def visual_sector_mask(
    visual: torch.Tensor,
    speed_thresholds: torch.Tensor,
    cos_half_angles: torch.Tensor,
    radii: torch.Tensor,
) -> torch.Tensor:
    """Which vehicles lie in the target's central visual field at each step.

    Args:
        visual: (B, S, T, 4) visual vectors S; channels 0, 1 are x (lateral, m) and y
            (longitudinal, m); channel 2 of slot 0 is the target's speed (m/s).
        speed_thresholds: (K,) lower speed limit of each band (m/s), increasing, first 0.
        cos_half_angles: (K,) cosine of each band's half central angle.
        radii: (K,) reach of each band (m).

    Returns:
        (B, S, T) bool, True where vehicle i at step t is inside the sector of the
        target at step t. Slot 0 (the target itself, distance 0) is True.
    """
    target = visual[:, :1, :, :]
    rel = visual[..., :2] - target[..., :2]  # (B, S, T, 2) from the target at step t
    speed = target[:, 0, :, 2]  # (B, T) m/s
    band = (speed[..., None] >= speed_thresholds[1:]).sum(dim=-1)  # (B, T) in 0..K-1
    cos_half = cos_half_angles[band][:, None, :]  # (B, 1, T)
    reach = radii[band][:, None, :]
    dist2 = (rel * rel).sum(dim=-1)
    ahead = rel[..., 1]
    # bearing <= half angle  <=>  cos(bearing) = y / dist >= cos(half angle)
    within_angle = ahead >= torch.sqrt(dist2) * cos_half
    return within_angle & (dist2 <= reach * reach)


class VisionAwarePooling(nn.Module):
    """``S~ = H_vision (.) S`` with the adaptive visual sector (learnable w_c, w_n).

    Args:
        speed_thresholds_kmh: lower speed limits of the bands (km/h), first 0.
        sector_angles_deg: full central angle per band (degrees).
        sector_radii_m: reach per band (m).
        w_central_init: initial w_c.
        w_peripheral_init: initial w_n.
    """

    speed_thresholds: torch.Tensor
    cos_half_angles: torch.Tensor
    radii: torch.Tensor

    def __init__(
        self,
        speed_thresholds_kmh: Sequence[float],
        sector_angles_deg: Sequence[float],
        sector_radii_m: Sequence[float],
        w_central_init: float = 1.0,
        w_peripheral_init: float = 0.2,
    ) -> None:
        super().__init__()
        self.w_central = nn.Parameter(torch.tensor(float(w_central_init)))
        self.w_peripheral = nn.Parameter(torch.tensor(float(w_peripheral_init)))
        thresholds = torch.tensor([float(v) * KMH for v in speed_thresholds_kmh])
        # cosines in Python: torch.cos on the meta device (the checkpoint's shape check) would
        # load torch's compiler stack, seconds of start-up
        cos_half = torch.tensor([math.cos(math.radians(float(a)) / 2.0) for a in sector_angles_deg])
        self.register_buffer("speed_thresholds", thresholds, persistent=False)
        self.register_buffer("cos_half_angles", cos_half, persistent=False)
        self.register_buffer(
            "radii", torch.tensor([float(r) for r in sector_radii_m]), persistent=False
        )

    def weights(self, visual: torch.Tensor) -> torch.Tensor:
        """(B, S, T) the visual weight matrix H_vision (one weight per vehicle and step).

        Args:
            visual: (B, S, T, 4) visual vectors S.
        """
        inside = visual_sector_mask(visual, self.speed_thresholds, self.cos_half_angles, self.radii)
        h = torch.where(inside, self.w_central, self.w_peripheral)
        is_target = torch.arange(visual.shape[1], device=visual.device)[None, :, None] == 0
        return torch.where(is_target, torch.ones_like(h), h)

    def forward(self, visual: torch.Tensor, values: torch.Tensor | None = None) -> torch.Tensor:
        """(B, S, T, 4) the vision-aware vectors S~ = H_vision (.) S.

        Args:
            visual: (B, S, T, 4) S in the road frame: the sector reads it.
            values: (B, S, T, 4) what the weights multiply (default ``visual``): S in
                another input frame (:mod:`hltp.models.input_frame`).
        """
        values = visual if values is None else values
        return values * self.weights(visual)[..., None].to(values.dtype)


def vision_pooling_from_config(config: ModelConfig) -> VisionAwarePooling | None:
    """The pooling a model config asks for, or None where ablation A switches it off."""
    if not config.use_vision_pooling:
        return None
    return VisionAwarePooling(
        config.speed_thresholds_kmh,
        config.sector_angles_deg,
        config.sector_radii_m,
        config.w_central_init,
        config.w_peripheral_init,
    )
