"""Small pieces every HLTP network shares: input preparation, masked softmax, maneuvers.

Shapes: B scenes, S = N+1 vehicle slots (slot 0 = the target), T history steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from hltp.errors import ConfigError
from hltp.samples.batch import GRID_CELLS, LATERAL_MANEUVERS, LONGITUDINAL_MANEUVERS, SceneBatch

NUM_LAT = len(LATERAL_MANEUVERS)
NUM_LON = len(LONGITUDINAL_MANEUVERS)
NUM_MANEUVER_MODES = NUM_LAT * NUM_LON


@dataclass
class SceneTensors:
    """The parts of a :class:`~hltp.samples.batch.SceneBatch` a model reads, cleaned.

    Every entry where a mask is False is exactly zero (or -1 for ``grid_cell``), whatever
    the batch held there, so absent vehicles and steps cannot leak into any output.

    Attributes:
        visual: (B, S, T, 4) S (m, m, m/s, m/s^2).
        context: (B, S, T, 2) M (m/s, rad).
        step_mask: (B, S, T) bool, observed steps of present vehicles.
        vehicle_mask: (B, S) bool, present vehicles; slot 0 is always True.
        grid_cell: (B, S) int64 cell 0..38 of present vehicles, -1 elsewhere.
    """

    visual: torch.Tensor
    context: torch.Tensor
    step_mask: torch.Tensor
    vehicle_mask: torch.Tensor
    grid_cell: torch.Tensor


def clean_inputs(
    visual: torch.Tensor,
    step_mask: torch.Tensor,
    vehicle_mask: torch.Tensor,
    history_steps: int,
    context: torch.Tensor | None = None,
    grid_cell: torch.Tensor | None = None,
) -> SceneTensors:
    """Keep the last ``history_steps`` steps and zero everything the masks exclude.

    Args:
        visual: (B, S, T', 4) with T' >= history_steps.
        step_mask: (B, S, T') bool.
        vehicle_mask: (B, S) bool.
        history_steps: T, steps the model reads (the most recent ones).
        context: (B, S, T', 2) or None (then zeros).
        grid_cell: (B, S) int64 or None (then -1).

    Raises:
        ConfigError: the batch has fewer than ``history_steps`` steps.
    """
    steps = visual.shape[2]
    if steps < history_steps:
        raise ConfigError(
            f"the model reads {history_steps} history steps but the batch has {steps}; "
            "prepare samples with a longer history"
        )
    visual = visual[:, :, steps - history_steps :]
    step_mask = step_mask[:, :, steps - history_steps :]
    slot = torch.arange(vehicle_mask.shape[1], device=vehicle_mask.device)
    vehicle = vehicle_mask | (slot == 0)[None, :]
    steps_ok = step_mask & vehicle[:, :, None]
    visual = torch.where(steps_ok[..., None], visual, torch.zeros_like(visual))
    if context is None:
        context = visual.new_zeros((*visual.shape[:3], 2))
    else:
        context = context[:, :, steps - history_steps :]
        context = torch.where(steps_ok[..., None], context, torch.zeros_like(context))
    if grid_cell is None:
        grid_cell = torch.full(vehicle.shape, -1, dtype=torch.long, device=visual.device)
    else:
        valid_cell = vehicle & (grid_cell >= 0) & (grid_cell < GRID_CELLS)
        grid_cell = torch.where(valid_cell, grid_cell, torch.full_like(grid_cell, -1))
    return SceneTensors(visual, context, steps_ok, vehicle, grid_cell)


def clean_batch(batch: SceneBatch, history_steps: int) -> SceneTensors:
    """:func:`clean_inputs` on a :class:`~hltp.samples.batch.SceneBatch`."""
    return clean_inputs(
        batch.visual,
        batch.step_mask,
        batch.vehicle_mask,
        history_steps,
        context=batch.context,
        grid_cell=batch.grid_cell,
    )


def masked_softmax(logits: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Softmax over ``dim`` where ``mask`` is True; exactly 0 elsewhere.

    A row with no True entry gives all zeros (never NaN, also in the gradient).

    Args:
        logits: any shape.
        mask: bool, broadcastable to ``logits``.
    """
    lowest = torch.finfo(logits.dtype).min
    weights = torch.softmax(logits.masked_fill(~mask, lowest), dim=dim)
    return weights * mask.to(weights.dtype)


def maneuver_onehots(device: torch.device | None = None) -> torch.Tensor:
    """(9, 6) float32: row ``lat * 3 + lon`` = [one-hot(lat), one-hot(lon)]."""
    eye_lat = torch.eye(NUM_LAT, device=device)
    eye_lon = torch.eye(NUM_LON, device=device)
    lat = eye_lat.repeat_interleave(NUM_LON, dim=0)
    lon = eye_lon.repeat(NUM_LAT, 1)
    return torch.cat([lat, lon], dim=1)


def mode_log_probs(lat_logits: torch.Tensor, lon_logits: torch.Tensor) -> torch.Tensor:
    """(B, 9) log P(lat) + log P(lon) in mode order ``lat * 3 + lon`` (independent heads).

    Args:
        lat_logits: (B, 3); lon_logits: (B, 3).
    """
    lat = torch.log_softmax(lat_logits.float(), dim=-1)
    lon = torch.log_softmax(lon_logits.float(), dim=-1)
    return (lat[:, :, None] + lon[:, None, :]).reshape(lat.shape[0], NUM_MANEUVER_MODES)


def tanh_(x: torch.Tensor) -> torch.Tensor:
    """In-place ``tanh(x)`` (x: any shape; overwritten, pass a tensor nothing else reads).

    Without autograd it is computed as ``2 sigmoid(2 x) - 1``, the same function up to float
    rounding (absolute error below 1e-6): for the large tanh of the SWA values (eq. 3: every
    slot, step, head and channel, 7.7 M values for 128 full scenes) torch's float32
    ``sigmoid`` takes about a third of the time of its ``tanh`` on this project's AVX2 CPU
    (the student's inference on full scenes: 1.1-1.2x). With autograd it is ``tanh_``: the
    backward pass of the sigmoid form is slower than tanh's (training steps 0.7-0.9x).
    """
    if x.requires_grad:
        return x.tanh_()
    return x.mul_(2.0).sigmoid_().sub_(0.5).mul_(2.0)
