"""The learning-rate schedule: cosine cycles with warm restarts, optionally warmed up.

``optim.restart_warmup_epochs = 0`` (the default) is PyTorch's own
``CosineAnnealingWarmRestarts``: every cycle starts at the full rate ``optim.lr``.
A positive value ramps the rate linearly from ``optim.lr_min`` up to ``optim.lr`` over that
many epochs at the start of every cycle (the first one included), then anneals it along a
cosine over the rest of the cycle. Cycle ``i`` (from 0) lasts ``T_0 * T_mult**i`` steps, the
warm-up keeps its length in every cycle.

Why: at a restart the rate jumps from ``lr_min`` to ``lr`` in one step (100x with the defaults)
while Adam's second-moment estimates still describe the small gradients at the end of the
cycle; the I-80 training logs show the training MSE several times (teacher: up to 80 times) its
median on the first logged step after a restart (docs/training.md, "The schedule").
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch


def cycle_position(step: int, first_cycle_steps: int, cycle_mult: int) -> tuple[int, int]:
    """Where optimiser step ``step`` (from 0) falls in the cosine cycles.

    Args:
        step: optimiser steps taken so far, >= 0.
        first_cycle_steps: ``T_0``, the first cycle's length in steps, >= 1.
        cycle_mult: ``T_mult``, each cycle this many times longer than the one before, >= 1.

    Returns:
        ``(t, length)``: steps into the current cycle (``0 <= t < length``) and its length.
    """
    if step < 0 or first_cycle_steps < 1 or cycle_mult < 1:
        raise ValueError(
            f"cycle_position: expected step >= 0, first_cycle_steps >= 1 and cycle_mult >= 1, "
            f"got {step}, {first_cycle_steps}, {cycle_mult}"
        )
    if cycle_mult == 1:
        return step % first_cycle_steps, first_cycle_steps
    # Cycles 0..n-1 end at T_0 (m^n - 1) / (m - 1); integer search avoids log rounding.
    start, length = 0, first_cycle_steps
    while step >= start + length:
        start += length
        length *= cycle_mult
    return step - start, length


def warm_restart_rate(
    step: int,
    *,
    lr: float,
    lr_min: float,
    first_cycle_steps: int,
    cycle_mult: int = 1,
    warmup_steps: int = 0,
) -> float:
    """The learning rate at optimiser step ``step`` (from 0).

    In a cycle of ``L`` steps, ``t`` steps in, with ``W = warmup_steps``:

        t <  W:  lr_min + (lr - lr_min) * t / W
        t >= W:  lr_min + (lr - lr_min) * (1 + cos(pi * (t - W) / (L - W))) / 2

    With ``W = 0`` this is ``CosineAnnealingWarmRestarts``' closed form.

    Args:
        step: optimiser steps taken so far, >= 0.
        lr: the cycle's peak rate.
        lr_min: the floor (``eta_min``), ``0 <= lr_min <= lr``.
        first_cycle_steps: ``T_0`` in steps.
        cycle_mult: ``T_mult``.
        warmup_steps: ``W``, the linear ramp at the start of every cycle, ``0 <= W < T_0``.

    Returns:
        The learning rate (same unit as ``lr``).
    """
    if not 0 <= warmup_steps < first_cycle_steps:
        raise ValueError(
            f"warm_restart_rate: warmup_steps must be in [0, {first_cycle_steps}) "
            f"(the first cycle), got {warmup_steps}"
        )
    t, length = cycle_position(step, first_cycle_steps, cycle_mult)
    if t < warmup_steps:
        return lr_min + (lr - lr_min) * t / warmup_steps
    progress = (t - warmup_steps) / (length - warmup_steps)
    return lr_min + (lr - lr_min) * (1.0 + math.cos(math.pi * progress)) / 2.0


def build_scheduler(
    optimizer: torch.optim.Optimizer,
    *,
    lr_min: float,
    first_cycle_steps: int,
    cycle_mult: int,
    warmup_steps: int,
) -> torch.optim.lr_scheduler.LRScheduler:
    """The per-step scheduler for ``optimizer`` (each parameter group from its own ``lr``).

    ``warmup_steps == 0`` returns ``CosineAnnealingWarmRestarts`` itself, so runs and
    checkpoints made without a warm-up keep their scheduler state; otherwise a ``LambdaLR``
    whose factor for a group of peak rate ``lr_g`` is ``warm_restart_rate(...) / lr_g``.
    """
    if warmup_steps == 0:
        return torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(
            optimizer, T_0=first_cycle_steps, T_mult=cycle_mult, eta_min=lr_min
        )

    def factor_for(peak: float) -> Callable[[int], float]:  # one per group: its own peak
        def factor(step: int) -> float:
            rate = warm_restart_rate(
                step,
                lr=peak,
                lr_min=lr_min,
                first_cycle_steps=first_cycle_steps,
                cycle_mult=cycle_mult,
                warmup_steps=warmup_steps,
            )
            return rate / peak

        return factor

    peaks = [float(group["lr"]) for group in optimizer.param_groups]
    return torch.optim.lr_scheduler.LambdaLR(optimizer, [factor_for(p) for p in peaks])
