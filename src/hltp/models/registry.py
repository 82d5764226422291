"""The model registry: name -> factory (and config) for ``teacher``, ``student``,
``student-s``; baselines register themselves with :func:`register_model`.

``build_model("student", attention="mha")`` builds a registered model with config
overrides (any :class:`~hltp.models.config.ModelConfig` field; for models without a
config the overrides go to the factory as keyword arguments). Parameter initialisation is
seeded (``seed``, default 0) without touching the global random state, so the same name,
overrides and seed always give the same weights.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from hltp.errors import ConfigError
from hltp.models.base import HLTPModel
from hltp.models.config import ModelConfig
from hltp.models.student import HLTPStudent
from hltp.models.teacher import HLTPTeacher

TEACHER_CONFIG = ModelConfig(
    kind="teacher",
    history_steps=16,
    use_surround=True,
    use_transformer=True,
    embed_size=128,
    rnn_hidden=64,
    num_heads=4,
    head_dim=48,
    swa_window=(32, 24),
    swa_stride=(8, 6),
    dropout=0.1,
    residual="mean_acceleration",
)
"""The teacher: 3 s of history; SWA map 64 x 48 (16 steps x 4 heads, 48 columns), the
paper's best windows 32 x 24 with strides 8 / 6 (z = 5). Its means are mean accelerations on
the constant-velocity prior (``residual="mean_acceleration"``; the students keep integrated
velocities): measured on the demo's teacher, 1 s RMSE 0.28 m against 0.51 m, level from 2 s
on, where for the teacher-free student it was 0.03 m worse (docs/results)."""

STUDENT_CONFIG = ModelConfig(
    kind="student",
    history_steps=8,
    embed_size=128,
    rnn_hidden=64,
    num_heads=4,
    head_dim=48,
    swa_window=(16, 24),
    swa_stride=(4, 6),
    decoder_input=32,
    decoder_chunk=5,
    dropout=0.0,
)
"""HLTP (the paper's evaluated model, 149.50 K parameters): 1.5 s of history; SWA map
32 x 48 (8 steps x 4 heads); windows of 4 steps x 4 heads by 24 columns, strides one step /
6 columns (z = 5), the teacher's windows scaled to the shorter history. The GRU decoder
takes one recurrent step per second, each emitting five 0.2 s positions
(``decoder_chunk=5``; ``1`` gives one GRU step per output step, about 1.7x slower)."""

STUDENT_S_CONFIG = STUDENT_CONFIG.replace(
    rnn_hidden=32, num_heads=2, swa_window=(8, 24), swa_stride=(2, 6)
)
"""HLTP (s) (85.97 K): the student with the GRU hidden size halved (64 -> 32) and half the
attention heads (4 -> 2); SWA map 16 x 48, windows 4 steps x 2 heads by 24, z = 5."""


@dataclass(frozen=True)
class ModelSpec:
    """One registry entry.

    Attributes:
        name: registry name (``hltp info --model NAME``).
        description: one line for listings.
        factory: ``factory(**overrides) -> nn.Module``.
        config: the default :class:`ModelConfig`, or None for models without one.
    """

    name: str
    description: str
    factory: Callable[..., nn.Module]
    config: ModelConfig | None = None


MODELS: dict[str, ModelSpec] = {}
"""Registry name -> :class:`ModelSpec`."""

REGISTRY_PLUGINS: list[str] = ["hltp.models.baselines"]
"""Modules imported (once, on first listing or lookup miss) so that they can register their
models; a plugin that is not installed is skipped."""

_plugins_loaded = False


def load_plugins() -> None:
    """Import every module of :data:`REGISTRY_PLUGINS` (they call :func:`register_model`)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for module in REGISTRY_PLUGINS:
        try:
            imported = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is not None and module.startswith(exc.name):
                continue
            raise
        register_all = getattr(imported, "register_baselines", None)
        if callable(register_all):
            register_all()


def model_from_config(config: ModelConfig) -> HLTPModel:
    """The teacher or student network a config describes (not seeded: global RNG)."""
    return HLTPTeacher(config) if config.kind == "teacher" else HLTPStudent(config)


def register_model(
    name: str,
    factory: Callable[..., nn.Module],
    description: str,
    config: ModelConfig | None = None,
    *,
    replace: bool = False,
) -> ModelSpec:
    """Add a model to :data:`MODELS` (``replace=True`` to overwrite an entry).

    Raises:
        ConfigError: ``name`` is taken and ``replace`` is False.
    """
    if name in MODELS and not replace:
        raise ConfigError(f"model name '{name}' is already registered")
    spec = ModelSpec(name, description, factory, config)
    MODELS[name] = spec
    return spec


def _config_factory(config: ModelConfig) -> Callable[..., nn.Module]:
    def factory(**overrides: Any) -> nn.Module:
        return model_from_config(config.replace(**overrides))

    return factory


def model_names() -> list[str]:
    """Registered model names (plugins loaded), in registration order."""
    load_plugins()
    return list(MODELS)


def get_spec(name: str) -> ModelSpec:
    """The registry entry ``name``.

    Raises:
        ConfigError: unknown name.
    """
    if name not in MODELS:
        load_plugins()
    if name not in MODELS:
        raise ConfigError(f"unknown model '{name}'; known: {', '.join(MODELS)}")
    return MODELS[name]


def model_config(name: str, **overrides: Any) -> ModelConfig:
    """The config of a registered HLTP model with overrides applied (validated).

    Raises:
        ConfigError: unknown name, a model without a config, or a bad override.
    """
    spec = get_spec(name)
    if spec.config is None:
        raise ConfigError(f"model '{name}' has no ModelConfig")
    return spec.config.replace(**overrides)


def build_model(name: str, *, seed: int | None = 0, **overrides: Any) -> nn.Module:
    """Build the registered model ``name`` with ``overrides``.

    Args:
        name: a key of :data:`MODELS` (``teacher``, ``student``, ``student-s``, ...).
        seed: seeds parameter initialisation (global random state untouched); None uses
            the global generator.
        **overrides: :class:`ModelConfig` fields (e.g. ``attention="mha"``,
            ``use_vision_pooling=False``), or factory keywords for config-less models.

    Raises:
        ConfigError: unknown name or invalid overrides.
    """
    spec = get_spec(name)
    if seed is None:
        return spec.factory(**overrides)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return spec.factory(**overrides)


def count_parameters(model: nn.Module) -> int:
    """Number of parameters (shared tensors counted once)."""
    return sum(p.numel() for p in model.parameters())


def parameter_table(model: nn.Module, depth: int = 1) -> list[tuple[str, int]]:
    """Parameter count per sub-module, grouped by the first ``depth`` name components.

    Modules without parameters do not appear; the counts add up to
    :func:`count_parameters`. Order: first appearance in ``model.named_parameters()``.

    Returns:
        ``[(module_name, count), ...]``, e.g. ``[("vision_pooling", 2), ("embedding",
        ...), ...]``.
    """
    if depth < 1:
        raise ConfigError(f"depth must be >= 1, got {depth}")
    counts: dict[str, int] = {}
    for name, param in model.named_parameters():
        key = ".".join(name.split(".")[:-1][:depth]) or name
        counts[key] = counts.get(key, 0) + param.numel()
    return list(counts.items())


register_model(
    "teacher",
    _config_factory(TEACHER_CONFIG),
    "HLTP teacher: 3 s history, SWA + surround-aware GAT + transformer, transformer decoder",
    TEACHER_CONFIG,
)
register_model(
    "student",
    _config_factory(STUDENT_CONFIG),
    "HLTP student (paper 'HLTP', 149.50 K): 1.5 s history, lightweight encoder, GRU decoder",
    STUDENT_CONFIG,
)
register_model(
    "student-s",
    _config_factory(STUDENT_S_CONFIG),
    "HLTP (s) (paper 85.97 K): the student with the GRU hidden halved and fewer heads",
    STUDENT_S_CONFIG,
)
