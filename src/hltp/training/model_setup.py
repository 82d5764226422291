"""The model a run trains: the ablation switches and ``model.overrides`` of a config turned
into the arguments of :func:`hltp.models.build_model`, and the history steps the model reads."""

from __future__ import annotations

import dataclasses
from typing import Any

from torch import nn

from hltp.errors import ConfigError
from hltp.training.config import BASELINE_KINDS, TrainConfig

ABLATION_MODEL_OVERRIDES: dict[str, dict[str, Any]] = {
    "A": {"use_vision_pooling": False},
    "B": {"use_surround": False},
    "C": {"use_transformer": False},
    "D": {"attention": "mha"},
    "E": {"multimodal": False},
}
"""Model-config switches of the paper's ablation methods A-E (F is the loss modulation)."""


def model_config_fields(kind: str) -> set[str]:
    """Names a model of ``kind`` accepts as overrides (the fields of its ModelConfig that
    make sense for it: the student has no surround encoder nor transformer; a baseline's own
    config dataclass)."""
    from hltp.models.config import ModelConfig

    if kind in BASELINE_KINDS:
        return {f.name for f in dataclasses.fields(_baseline_config_class(kind))}
    names = {f.name for f in dataclasses.fields(ModelConfig)} - {"kind"}
    if kind != "teacher":
        names -= {"use_surround", "use_transformer", "decoder"}
    return names


def _baseline_config_class(kind: str) -> type:
    """The config dataclass of a trainable baseline."""
    if kind == "cs-lstm":
        from hltp.models.baselines.cslstm import CsLstmConfig

        return CsLstmConfig
    from hltp.models.baselines.mha_lstm import MhaLstmConfig

    return MhaLstmConfig


def model_kwargs(config: TrainConfig) -> dict[str, Any]:
    """Keyword arguments for ``build_model(config.kind, **kwargs)``: the ablation's switches
    that exist in this kind's model config, then ``model.overrides``."""
    fields = model_config_fields(config.kind)
    kwargs: dict[str, Any] = {}
    if config.ablation in ABLATION_MODEL_OVERRIDES and config.kind not in BASELINE_KINDS:
        kwargs |= {
            k: v for k, v in ABLATION_MODEL_OVERRIDES[config.ablation].items() if k in fields
        }
    # YAML has no tuples: the model config's tuple fields arrive as lists
    kwargs |= {k: tuple(v) if isinstance(v, list) else v for k, v in config.model.overrides.items()}
    unknown = set(kwargs) - set(fields)
    if unknown:
        raise ConfigError(
            f"model.overrides: {config.kind} has no setting(s) {', '.join(sorted(unknown))} "
            f"(it has: {', '.join(sorted(fields))})"
        )
    return kwargs


def ablation_applies_to(kind: str, ablation: str | None) -> bool:
    """Whether an ablation changes the model of ``kind`` itself."""
    if ablation not in ABLATION_MODEL_OVERRIDES:
        return False
    return any(k in model_config_fields(kind) for k in ABLATION_MODEL_OVERRIDES[ablation])


def build_training_model(config: TrainConfig) -> tuple[nn.Module, dict[str, Any]]:
    """The model to train and the keyword arguments that rebuild it."""
    from hltp.models.registry import build_model

    kwargs = model_kwargs(config)
    try:
        return build_model(config.kind, seed=config.seed, **kwargs), kwargs
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"cannot build a {config.kind} model with {kwargs}: {exc}") from None


def model_history_steps(model: nn.Module) -> int:
    """History steps the model reads (its ``history_steps`` attribute or config field)."""
    for owner in (model, getattr(model, "config", None)):
        steps = getattr(owner, "history_steps", None)
        if isinstance(steps, int):
            return steps
    raise ConfigError(f"{type(model).__name__} does not say how many history steps it reads")
