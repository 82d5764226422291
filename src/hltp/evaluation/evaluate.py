"""Run a model (or a baseline) over a split and collect honest figures: :class:`EvaluationResult`.

One pass over the split scores every requested evaluation mode (:mod:`hltp.evaluation.modes`)
at once. Horizons are given in seconds and turned into future steps from the batch's step
period (1 s at 0.2 s per step = step 5, 1-based; 5 s = step 25): nothing assumes 5 Hz.

Per mode: RMSE at each horizon, their average (the paper's AVG: the mean of the horizon
RMSEs), the RMSE at every future step, and the NLL of the selected mode's Gaussian. Once for
the model (they do not depend on the mode): the NLL of the mixture of all modes (CS-LSTM's
test NLL), minADE / minFDE over the modes, the miss rate at 2 m and the maneuver accuracy;
and the calibration figures of :mod:`hltp.evaluation.calibration`: the coverage of the
1-sigma and 2-sigma regions of the most likely mode and of the mixture at each horizon, and
the expected calibration error of the maneuver probabilities.

What is evaluated on what (model name, checkpoint, split, history steps, data summary) is
recorded, not computed: :class:`Provenance`; how the pass runs (batch size, horizons, miss
threshold, device, progress bar): :class:`EvaluationOptions`. The result document lives in
:mod:`.result`, the metric accumulators in :mod:`.accumulators`, loading a checkpoint or a
baseline in :mod:`.model_under_test`; their public names are importable from here too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn
from tqdm.auto import tqdm

from hltp.errors import ConfigError, ModelOutputError
from hltp.evaluation.accumulators import Accumulators, calibration_figures, mode_figures
from hltp.evaluation.metrics import DEFAULT_MISS_THRESHOLD_M
from hltp.evaluation.model_under_test import ModelUnderTest, load_model_under_test
from hltp.evaluation.modes import EVALUATION_MODES, MOST_LIKELY
from hltp.evaluation.result import (
    COVERAGE_OF,
    FORMAT,
    FORMAT_VERSION,
    CalibrationFigures,
    EvaluationResult,
    ModeFigures,
)
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch
from hltp.samples.cache import SampleCache
from hltp.samples.dataset import SampleDataset

__all__ = [
    "COVERAGE_OF",
    "DEFAULT_HORIZONS_S",
    "FORMAT",
    "FORMAT_VERSION",
    "CalibrationFigures",
    "EvaluationDataset",
    "EvaluationOptions",
    "EvaluationResult",
    "ModeFigures",
    "ModelUnderTest",
    "Provenance",
    "evaluate",
    "evaluate_on_cache",
    "horizon_steps",
    "load_model_under_test",
]

DEFAULT_HORIZONS_S: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0)
"""Prediction horizons reported, in seconds (the paper's table columns)."""


@dataclass(frozen=True)
class Provenance:
    """What was evaluated on what: recorded in the result, never used to compute it.

    Attributes:
        model_name: ``teacher``, ``student``, ``cv``, ... (how the result names the model).
        checkpoint: the checkpoint file, None for a baseline.
        split: the split evaluated (``test``, ``val``, ``train``).
        history_steps: history steps the model saw.
        data_summary: the sample cache's summary.
    """

    model_name: str = "model"
    checkpoint: str | Path | None = None
    split: str = "test"
    history_steps: int | None = None
    data_summary: dict[str, Any] | None = None


@dataclass(frozen=True)
class EvaluationOptions:
    """How one evaluation pass runs.

    Attributes:
        batch_size: samples per forward pass.
        horizons_s: horizons to report (s).
        miss_threshold_m: the miss-rate threshold (m).
        device: where the model runs.
        progress: show a progress bar on stderr.
    """

    batch_size: int = 256
    horizons_s: Sequence[float] = DEFAULT_HORIZONS_S
    miss_threshold_m: float = DEFAULT_MISS_THRESHOLD_M
    device: str | torch.device = "cpu"
    progress: bool = False


class EvaluationDataset(Protocol):
    """What evaluation needs of a split: its length and batches by index."""

    def __len__(self) -> int: ...

    def batch(self, indices: Sequence[int]) -> SceneBatch: ...


def horizon_steps(
    dt: float, future_steps: int, horizons_s: Sequence[float] = DEFAULT_HORIZONS_S
) -> list[int]:
    """1-based future step of each horizon: ``round(h / dt)``.

    Args:
        dt: seconds per future step (0.2 at 5 Hz).
        future_steps: F, the number of future steps available.
        horizons_s: horizons in seconds.

    Raises:
        ConfigError: a horizon that is not a whole number of steps or lies beyond F steps.
    """
    steps = []
    for h in horizons_s:
        k = round(h / dt)
        if k < 1 or abs(k * dt - h) > 1e-6 * max(1.0, h):
            raise ConfigError(f"horizon {h} s is not a whole number of {dt} s steps")
        if k > future_steps:
            raise ConfigError(
                f"horizon {h} s needs {k} future steps, "
                f"the data has {future_steps} ({future_steps * dt:g} s)"
            )
        steps.append(int(k))
    return steps


def _check_shapes(pred: Prediction, batch: SceneBatch) -> None:
    """Raise :class:`ModelOutputError` where the model's output does not fit the batch."""
    b, f = batch.future.shape[:2]
    if (
        pred.trajectories.ndim != 4
        or pred.trajectories.shape[0] != b
        or pred.trajectories.shape[-1] != 5
    ):
        raise ModelOutputError(
            f"model output of shape {tuple(pred.trajectories.shape)}, expected ({b}, M, {f}, 5)"
        )
    if pred.trajectories.shape[2] != f:
        raise ModelOutputError(
            f"the model predicts {pred.trajectories.shape[2]} future steps but the data has {f}: "
            "prepare the data with the model's future length"
        )


def _check_options(modes: Sequence[str], batch_size: int, samples: int, split: str) -> None:
    """Raise :class:`ConfigError` for an unknown mode, a bad batch size or an empty split."""
    unknown = [m for m in modes if m not in EVALUATION_MODES]
    if unknown or not modes:
        raise ConfigError(
            f"unknown evaluation mode(s) {unknown}; choose from {', '.join(EVALUATION_MODES)}"
        )
    if batch_size < 1:
        raise ConfigError(f"batch size must be >= 1, got {batch_size}")
    if samples == 0:
        raise ConfigError(f"split '{split}' has no samples to evaluate")


@dataclass(frozen=True)
class _Pass:
    """What one pass over a split accumulated, and the batch facts it needs to report."""

    acc: Accumulators
    dt: float
    num_modes: int
    steps: list[int]


def _run_pass(
    model: nn.Module,
    dataset: EvaluationDataset,
    modes: Sequence[str],
    options: EvaluationOptions,
    label: str,
) -> _Pass:
    """Run ``model`` over every sample of ``dataset`` batch by batch and accumulate."""
    n = len(dataset)
    acc: Accumulators | None = None
    dt, num_modes, steps = math.nan, 0, []
    starts = range(0, n, options.batch_size)
    for start in tqdm(starts, desc=label, unit="batch", disable=not options.progress):
        indices = list(range(start, min(start + options.batch_size, n)))
        batch = dataset.batch(indices).to(options.device)
        pred = model(batch)
        _check_shapes(pred, batch)
        if acc is None:
            dt, num_modes = float(batch.dt), pred.num_modes
            steps = horizon_steps(dt, batch.future.shape[1], options.horizons_s)
            acc = Accumulators(
                batch.future.shape[1],
                [k - 1 for k in steps],
                modes,
                options.miss_threshold_m,
                pred.lat_logits is not None,
            )
            acc.to(options.device)
        acc.update(pred, batch)
    assert acc is not None
    return _Pass(acc, dt, num_modes, steps)


@torch.no_grad()
def evaluate(
    model: nn.Module,
    dataset: EvaluationDataset,
    *,
    modes: Sequence[str] = (MOST_LIKELY,),
    provenance: Provenance | None = None,
    options: EvaluationOptions | None = None,
) -> EvaluationResult:
    """Score ``model`` on every sample of ``dataset`` in the requested evaluation modes.

    Args:
        model: ``forward(SceneBatch) -> Prediction``; put in eval mode here.
        dataset: the split, already in the model's view (its history length).
        modes: evaluation modes to score (all in one pass).
        provenance: what is evaluated on what (recorded in the result, not used to compute).
        options: batch size, horizons, miss threshold, device, progress bar.

    Raises:
        ConfigError: an empty split, an unknown mode, a bad option.
        ModelOutputError: a model whose output does not fit the data (future length, shape).
    """
    provenance = provenance or Provenance()
    options = options or EvaluationOptions()
    n = len(dataset)
    _check_options(modes, options.batch_size, n, provenance.split)
    model.eval()
    model.to(options.device)
    label = f"evaluate {provenance.model_name} on {provenance.split}"
    done = _run_pass(model, dataset, modes, options, label)
    acc, at = done.acc, [k - 1 for k in done.steps]
    return EvaluationResult(
        model=provenance.model_name,
        checkpoint=None if provenance.checkpoint is None else str(provenance.checkpoint),
        split=provenance.split,
        samples=n,
        history_steps=provenance.history_steps,
        num_modes=done.num_modes,
        dt_s=done.dt,
        horizons_s=[float(h) for h in options.horizons_s],
        horizon_steps=done.steps,
        samples_at_horizon=acc.known[at].tolist(),
        modes={mode: mode_figures(acc, mode, at) for mode in modes},
        nll_mixture=acc.mixture.compute().cpu()[at].tolist(),
        min_ade_m=float(acc.min_ade.compute()),
        min_fde_m=float(acc.min_fde.compute()),
        miss_rate=float(acc.miss.compute()),
        miss_threshold_m=float(options.miss_threshold_m),
        maneuver_accuracy=None if acc.maneuvers is None else acc.maneuvers.as_dict(),
        lane_change_samples=acc.lane_change_samples,
        mode_spread_lateral_m=acc.spread_lateral.compute().cpu()[at].tolist(),
        calibration=calibration_figures(acc),
        data=dict(provenance.data_summary or {}),
    )


def evaluate_on_cache(
    cache: SampleCache | str | Path,
    *,
    checkpoint: str | Path | None = None,
    baseline: str | None = None,
    split: str = "test",
    modes: Sequence[str] = (MOST_LIKELY,),
    history_steps: int | None = None,
    batch_size: int = 256,
    device: str | torch.device = "cpu",
    progress: bool = False,
) -> EvaluationResult:
    """Evaluate a checkpoint (on its own view) or a baseline on one split of a sample cache.

    The one call behind ``hltp evaluate`` (and the demo): :func:`load_model_under_test`, the
    split in the model's view, then :func:`evaluate` with the cache's summary recorded.

    Raises:
        CacheError: a missing or incompatible cache.
        CheckpointError: a checkpoint that cannot be loaded safely.
        ConfigError: see :func:`load_model_under_test` and :func:`evaluate`.
    """
    if not isinstance(cache, SampleCache):
        cache = SampleCache.open(cache)
    under_test = load_model_under_test(
        checkpoint=checkpoint,
        baseline=baseline,
        cache=cache,
        history_steps=history_steps,
        device=device,
    )
    return evaluate(
        under_test.model,
        SampleDataset.from_cache(cache, split, under_test.view),
        modes=modes,
        provenance=Provenance(
            model_name=under_test.name,
            checkpoint=under_test.checkpoint,
            split=split,
            history_steps=under_test.view.steps,
            data_summary=cache.summary,
        ),
        options=EvaluationOptions(batch_size=batch_size, device=device, progress=progress),
    )
