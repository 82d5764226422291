"""Training-time noise on the history of a :class:`~hltp.samples.batch.SceneBatch`; not in
the paper.

Why: a model trained on clean tracks (the hand re-extracted I-80 piece: position steps that
agree with the speed to 0.02 m/s at the median) reads the noise of raw tracks (NGSIM US-101:
5 Hz position steps off the speed by 1.31 m/s at the 90th percentile, accelerations of
2.8 m/s^2 at the 90th percentile against 1.1 m/s^2) as driving, and predicts maneuvers that
are not there (docs/results, "Transfer to US-101"). Adding independent Gaussian noise to what
it reads during training teaches it that such wiggles are not maneuvers.

For every vehicle i and observed history step t (seconds before now), with independent draws
``n_i(t) ~ N(0, position_m^2 I_2)``, ``m_i(t) ~ N(0, speed_mps^2)``, ``k_i(t) ~ N(0,
acceleration_mps2^2)``, the vehicle's own position, speed and acceleration get the noise and
the channels of S are re-formed from them (:mod:`hltp.samples.features`)::

    S0, S1 of i   += n_i(t)                       (relative to the target now, which is exact)
    S2 of target  += m_0(t);    S2 of i > 0 += m_i(t) - m_0(t)
    S3 of target  += k_0(t);    S3 of i > 0 += k_i(t) - k_0(t)
    M0            =  the new S2

The target's position **now** is not perturbed: it is the origin of the history and of the
ground-truth future, which stays exact. Headings (M1), masks, labels and the future are
unchanged; masked entries stay exactly zero. Only training batches are perturbed (never
validation, test or the frozen teacher's precomputed outputs).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from hltp.samples.batch import SceneBatch


@dataclass(frozen=True)
class HistoryNoise:
    """Independent Gaussian noise on every vehicle's history (module docstring).

    Attributes:
        position_m: sd of the position noise per axis (m).
        speed_mps: sd of the speed noise (m/s).
        acceleration_mps2: sd of the acceleration noise (m/s^2).
    """

    position_m: float = 0.0
    speed_mps: float = 0.0
    acceleration_mps2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_m", "speed_mps", "acceleration_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite sd >= 0, got {value}")

    @property
    def active(self) -> bool:
        """Whether any noise is added."""
        return self.position_m > 0.0 or self.speed_mps > 0.0 or self.acceleration_mps2 > 0.0

    def __call__(self, batch: SceneBatch, generator: torch.Generator | None = None) -> SceneBatch:
        """A copy of ``batch`` with the noise in its visual vectors S (and M0)."""
        if not self.active:
            return batch
        visual = batch.visual
        shape = visual.shape[:3]  # (B, S, T)

        def draw(sd: float, *trailing: int) -> torch.Tensor:
            if sd == 0.0:
                return torch.zeros(*shape, *trailing, dtype=visual.dtype, device=visual.device)
            noise = torch.randn(
                *shape, *trailing, generator=generator, dtype=visual.dtype, device="cpu"
            )
            return (sd * noise).to(visual.device)

        position = draw(self.position_m, 2)
        position[:, 0, -1] = 0.0  # the target now: the origin stays exact
        speed = draw(self.speed_mps)
        speed[:, 1:] -= speed[:, :1]  # neighbours' S2 are relative to the target's
        acceleration = draw(self.acceleration_mps2)
        acceleration[:, 1:] -= acceleration[:, :1]
        noise = torch.cat([position, speed[..., None], acceleration[..., None]], dim=-1)
        observed = batch.step_mask[..., None].to(visual.dtype)
        noisy = visual + noise * observed
        context = batch.context.clone()
        context[..., 0] = noisy[..., 2] * batch.step_mask.to(visual.dtype)
        return dataclasses.replace(batch, visual=noisy, context=context)
