"""Load what is evaluated: a checkpoint (in its own history view) or a baseline,
as a :class:`ModelUnderTest`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from hltp.errors import ConfigError
from hltp.samples.cache import SampleCache
from hltp.samples.protocol import ProtocolConfig
from hltp.samples.views import HistoryView


@dataclass
class ModelUnderTest:
    """A model ready to be evaluated, with the view of the data it must see.

    Attributes:
        model: ``forward(SceneBatch) -> Prediction`` in eval mode.
        name: ``teacher``, ``student``, ``student-s`` or the baseline's name (``cv``).
        checkpoint: the checkpoint file, None for a baseline.
        view: the history view it reads (its own history steps).
    """

    model: nn.Module
    name: str
    checkpoint: str | None
    view: HistoryView


def load_model_under_test(
    *,
    checkpoint: str | Path | None = None,
    baseline: str | None = None,
    cache: SampleCache | None = None,
    history_steps: int | None = None,
    device: str | torch.device = "cpu",
) -> ModelUnderTest:
    """A checkpoint (teacher / student view from its own history steps) or a baseline.

    Args:
        checkpoint: a ``.safetensors`` checkpoint or run directory; or
        baseline: a name of :data:`hltp.models.baselines.BASELINES` (``cv``, ``cv-speed``, ``cv-kalman``).
        cache: the data to evaluate on; a baseline takes its rate and future length from it.
        history_steps: the baseline's history view (default: the protocol's full window, the
            teacher's view); refused for checkpoints, which carry their own.
        device: where the model runs.

    Raises:
        ConfigError: neither or both given, an unknown baseline, history_steps with a checkpoint.
        CheckpointError: a checkpoint that cannot be loaded safely.
    """
    from hltp.inference.predictor import view_for_model
    from hltp.models.baselines import build_baseline
    from hltp.training.checkpoint import load_model

    if (checkpoint is None) == (baseline is None):
        raise ConfigError("evaluate either a checkpoint or a baseline (exactly one of them)")
    if checkpoint is not None:
        if history_steps is not None:
            raise ConfigError(
                "a checkpoint reads its own history length; --history-steps is for baselines"
            )
        loaded = load_model(checkpoint, device=device)
        return ModelUnderTest(
            loaded.model,
            loaded.kind,
            str(loaded.path or checkpoint),
            view_for_model(loaded.history_steps, loaded.meta),
        )
    protocol = cache.protocol if cache is not None else ProtocolConfig()
    rate = protocol.sample_rate_hz
    future = round(protocol.future_s * rate)
    full = round(protocol.history_s * rate) + 1
    steps = full if history_steps is None else int(history_steps)
    view = HistoryView(steps=steps, rate_hz=rate, future_steps=future)
    if baseline is None:
        raise ConfigError("give a checkpoint or a baseline to evaluate")
    model = build_baseline(baseline, history_steps=steps, future_steps=future)
    return ModelUnderTest(model.to(device).eval(), baseline, None, view)
