"""Training configuration: a dataclass tree, YAML files, and ``key=value`` overrides.

Resolution order (later wins): the packaged defaults ``hltp/configs/train.yaml`` (the paper's
values, identical to the dataclass defaults below), a user YAML (``--config``), dotted
overrides (``--set optim.lr=5e-4``), then the dedicated command-line flags (``--epochs``,
``--devices``, ...). The resolved tree is saved with the run as ``config.yaml``.

Every value is plain data (str, int, float, bool, None, lists, dicts), so a saved config loads
with ``yaml.safe_load`` and no code runs.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import yaml

from hltp.config_files import read_yaml_mapping
from hltp.errors import ConfigError, HltpWarning
from hltp.gaussian import RHO_MAX, SIGMA_MIN_M
from hltp.io import write_text
from hltp.typed_values import convert_value

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

MODEL_KINDS: tuple[str, ...] = ("teacher", "student", "student-s", "cs-lstm", "mha-lstm")
"""Model kinds ``hltp train`` accepts (names of :func:`hltp.models.build_model`)."""

BASELINE_KINDS: tuple[str, ...] = ("cs-lstm", "mha-lstm")
"""The trainable baselines: trained from the data alone, like the teacher (no distillation,
no ablations)."""

UNTRAINABLE_KINDS: tuple[str, ...] = ("cv", "cv-speed", "cv-kalman")
"""Models without parameters: evaluated as built (``hltp evaluate --baseline NAME``)."""

STUDENT_KINDS: tuple[str, ...] = ("student", "student-s")

ABLATIONS: tuple[str, ...] = ("A", "B", "C", "D", "E", "F")
"""The paper's ablation methods (Table ablation (a)); G is the full model (no ablation)."""


@dataclass
class ModelSection:
    """Attributes:
    overrides: keyword overrides of the model's config (``build_model(kind, **overrides)``).
    """

    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass
class DataSection:
    """Attributes:
    cache: the prepared-sample cache directory (``hltp prepare --out``); set by ``--data``.
    batch_size: scenes per training batch (per device).
    eval_batch_size: scenes per validation batch.
    history_steps: history steps of the batches (teacher view: 16 = 3 s at 5 Hz; the
        student takes the most recent steps it needs from the same batch). With
        ``window: initial`` it must equal the steps the model reads.
    window: ``recent`` (the steps ending now, default) or ``initial`` (the oldest steps of
        the 3 s window, the paper's observation ablation; students only, with precomputed
        teacher outputs, since the teacher still reads its recent 16 steps).
    future_steps: future steps (25 = 5 s at 5 Hz).
    rate_hz: sampling rate of the steps (Hz).
    num_workers: DataLoader worker processes.
    noise_position_m, noise_speed_mps, noise_acceleration_mps2: sds of the independent
        Gaussian noise added to every vehicle's history positions (m, per axis), speeds
        (m/s) and accelerations (m/s^2) of the training batches only
        (:class:`hltp.samples.augment.HistoryNoise`; not in the paper); 0 = none.
    train_split, val_split: split names of the cache.
    """

    cache: str | None = None
    batch_size: int = 128
    eval_batch_size: int = 256
    history_steps: int = 16
    future_steps: int = 25
    rate_hz: float = 5.0
    window: Literal["recent", "initial"] = "recent"
    num_workers: int = 0
    noise_position_m: float = 0.0
    noise_speed_mps: float = 0.0
    noise_acceleration_mps2: float = 0.0
    train_split: str = "train"
    val_split: str = "val"


@dataclass
class OptimSection:
    """Adam with CosineAnnealingWarmRestarts from ``lr`` down to ``lr_min``.

    Attributes:
        lr: initial (and restart) learning rate.
        lr_min: the schedule's floor (``eta_min``).
        betas: Adam's betas.
        weight_decay: Adam's L2 weight decay.
        restart_epochs: length of the first cosine cycle in epochs (``T_0``, stepped per batch).
        restart_mult: cycle length multiplier (``T_mult``, an integer >= 1).
        restart_warmup_epochs: linear warm-up from ``lr_min`` to ``lr`` at the start of every
            cycle, in epochs (``0 <= value < restart_epochs``); 0 restarts at ``lr`` directly
            (:mod:`hltp.training.schedule`).
        grad_clip: gradient norm clipping value (0 disables).
    """

    lr: float = 1e-3
    lr_min: float = 1e-5
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    weight_decay: float = 0.0
    restart_epochs: int = 4
    restart_mult: int = 1
    restart_warmup_epochs: float = 0.0
    grad_clip: float = 10.0


@dataclass
class LossSection:
    """See :class:`hltp.training.losses.TrackLossConfig`.

    Attributes:
        pretrain_epochs: MSE-only epochs before the NLL + MSE multitask phase.
    """

    pretrain_epochs: int = 4
    mse_weight: float = 1.0
    maneuver_weight: float = 1.0
    sigma_min: float = SIGMA_MIN_M
    rho_max: float = RHO_MAX
    nll: Literal["gt-mode", "mixture"] = "gt-mode"
    nll_beta: float = 0.0


@dataclass
class DistillSection:
    """Student only. See :mod:`hltp.training.distillation` and :mod:`hltp.training.kdm`.

    Attributes:
        teacher: the teacher checkpoint (``best.safetensors`` of a teacher run, or the run dir).
        temperature: T. alpha: the ratio alpha (scale 2 alpha T^2).
        modulation: ``"kdm"`` (learnable uncertainties), ``"fixed"`` (ablation F), or
            ``"none"``: no teacher and no distillation terms at all (the student trained on
            the trajectory losses alone, as the teacher is: the control of the distillation
            experiment).
        init_log_sigma: initial log sigma of KDM's four uncertainties.
        teacher_outputs: ``precomputed`` (default): the frozen teacher's predictions on the
            training split are computed once before the first epoch and kept beside the
            teacher checkpoint for later students (:mod:`hltp.training.teacher_outputs`);
            the same numbers as ``online`` (the teacher run on every batch), as the teacher
            is frozen, in eval mode and the batches are not augmented, at a fraction of the cost.
    """

    teacher: str | None = None
    temperature: float = 3.0
    alpha: float = 0.5
    modulation: Literal["kdm", "fixed", "none"] = "kdm"
    init_log_sigma: float = 0.0
    teacher_outputs: Literal["precomputed", "online"] = "precomputed"


Precision = Literal[
    "64-true", "32-true", "16-true", "16-mixed", "bf16-true", "bf16-mixed", "64", "32", "16", "bf16"
]
"""Lightning's precision settings."""


MONITOR = "val/rmse_horizons"
"""The validation metric that picks ``best.safetensors`` and that early stopping watches (m)."""


@dataclass
class TrainerSection:
    """Lightning Trainer settings.

    Attributes:
        epochs: training epochs (``max_epochs``).
        max_steps: stop after this many optimiser steps (-1: no limit).
        accelerator: ``"cpu"``, ``"gpu"`` or ``"auto"``.
        devices: devices per node (``> 1`` uses DDP).
        num_nodes: nodes (``> 1`` uses DDP).
        precision: Lightning precision (``"32-true"``, ``"bf16-mixed"``, ...).
        deterministic: ``True``, ``False`` or ``"warn"`` (deterministic algorithms where they
            exist).
        limit_train_batches, limit_val_batches: fraction (float) or count (int) of batches.
        log_every_n_steps: how often training metrics are written.
        checkpoint_every_n_steps: also write ``last.ckpt`` every this many optimiser steps
            (0: only at the end of each epoch); ``--resume`` continues from there.
        progress_bar: show Lightning's progress bar.
        patience: stop once the monitored validation metric (``val/rmse_horizons``, the mean
            of the RMSEs at 1-5 s) has not improved for this many validations (0: never stop
            early); ``epochs`` is then the ceiling, not the budget.
        max_time_min: wall-clock budget of the run in minutes (None: none); training stops
            at the end of the step that exceeds it, and the best checkpoint is kept.
    """

    epochs: int = 16
    max_steps: int = -1
    accelerator: str = "auto"
    devices: int = 1
    num_nodes: int = 1
    precision: Precision = "32-true"
    deterministic: bool | Literal["warn"] = "warn"
    limit_train_batches: int | float = 1.0
    limit_val_batches: int | float = 1.0
    log_every_n_steps: int = 50
    checkpoint_every_n_steps: int = 1000
    progress_bar: bool = True
    patience: int = 4
    max_time_min: float | None = None

    @property
    def early_stopping(self) -> bool:
        """Whether validation can end the run: a patience, and batches to validate on."""
        return self.patience > 0 and self.limit_val_batches != 0


@dataclass
class TrainConfig:
    """The whole training configuration of one run.

    Attributes:
        kind: ``"teacher"``, ``"student"``, ``"student-s"``, ``"cs-lstm"`` or ``"mha-lstm"``.
        seed: the seed of everything random (initialisation, shuffling, dropout).
        ablation: one of ``A``..``F`` or None (the full model, the paper's G).
    """

    kind: str = "teacher"
    seed: int = 0
    ablation: str | None = None
    model: ModelSection = field(default_factory=ModelSection)
    data: DataSection = field(default_factory=DataSection)
    optim: OptimSection = field(default_factory=OptimSection)
    loss: LossSection = field(default_factory=LossSection)
    distill: DistillSection = field(default_factory=DistillSection)
    trainer: TrainerSection = field(default_factory=TrainerSection)

    @property
    def is_student(self) -> bool:
        return self.kind in STUDENT_KINDS


DEFAULT_CONFIG_RESOURCE = "train.yaml"


def default_config_text() -> str:
    """The packaged default YAML (``hltp/configs/train.yaml``)."""
    return resources.files("hltp").joinpath("configs", DEFAULT_CONFIG_RESOURCE).read_text()


def to_dict(config: TrainConfig) -> dict[str, Any]:
    """The config as a plain nested dict."""
    return dataclasses.asdict(config)


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from ``path`` (empty file -> {}).

    Raises:
        ConfigError: missing file, invalid YAML, or not a mapping.
    """
    return read_yaml_mapping(path, "config")


def merge(
    base: Mapping[str, Any], update: Mapping[str, Any], *, source: str = "config"
) -> dict[str, Any]:
    """``base`` with ``update`` merged in recursively (sections merge, values replace).

    ``model.overrides`` is free-form; every other key must exist in ``base``.

    Raises:
        ConfigError: an unknown key (naming its dotted path and ``source``).
    """
    out = dict(base)
    for key, value in update.items():
        if key not in base:
            raise ConfigError(f"{source}: unknown config key {key!r} (known: {', '.join(base)})")
        if isinstance(base[key], dict) and key != "overrides":
            if not isinstance(value, dict):
                raise ConfigError(
                    f"{source}: {key!r} is a section, expected a mapping, got {value!r}"
                )
            out[key] = merge(base[key], value, source=f"{source}: {key}")
        elif isinstance(base[key], dict):  # model.overrides: merged, free-form keys
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: {key!r} expects a mapping, got {value!r}")
            out[key] = {**base[key], **value}
        else:
            out[key] = value
    return out


def parse_override(text: str) -> dict[str, Any]:
    """``"optim.lr=5e-4"`` -> ``{"optim": {"lr": 0.0005}}`` (the value parsed as YAML).

    Raises:
        ConfigError: no ``=`` or an empty key.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(
            f"--set {text!r}: expected KEY=VALUE with a dotted key, e.g. optim.lr=5e-4"
        )
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    for part in reversed(key.split(".")):
        value = {part: value}
    return value  # type: ignore[return-value]


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """``data`` with each ``key=value`` override merged in, in order."""
    out = dict(data)
    for text in overrides:
        out = merge(out, parse_override(text), source=f"--set {text}")
    return out


_Section = TypeVar("_Section", bound="DataclassInstance")


def _build(cls: type[_Section], data: Mapping[str, Any], where: str) -> _Section:
    """Dataclass ``cls`` from ``data``: nested sections built in turn, values converted to the
    annotated types (ConfigError naming the dotted key otherwise)."""
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        path = f"{where}.{f.name}" if where else f.name
        if f.name not in data:
            continue
        hint = hints[f.name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            if not isinstance(data[f.name], Mapping):
                raise ConfigError(f"{path}: expected a mapping")
            kwargs[f.name] = _build(hint, data[f.name], path)
        else:
            kwargs[f.name] = convert_value(data[f.name], hint, path)
    unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ConfigError(f"{where or 'config'}: unknown key(s) {', '.join(sorted(unknown))}")
    return cls(**kwargs)


def from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """A validated :class:`TrainConfig` from plain data.

    Raises:
        ConfigError: unknown keys, wrongly typed values, or inconsistent settings (see
            :func:`validate`).
    """
    config = _build(TrainConfig, data, "")
    validate(config)
    return config


PRECISIONS = (
    "32-true",
    "32",
    "16-mixed",
    "16",
    "bf16-mixed",
    "bf16",
    "16-true",
    "bf16-true",
    "64-true",
    "64",
)
"""The Lightning precisions ``trainer.precision`` accepts."""


class ScheduleWarning(HltpWarning):
    """A valid training schedule that is likely to end a run too early (see
    :func:`schedule_warnings`)."""


def schedule_warnings(config: TrainConfig) -> list[str]:
    """Settings that are valid but work against each other, one sentence each (empty: none).

    Today one rule: early stopping with a patience shorter than the first cosine cycle
    (``0 < trainer.patience < optim.restart_epochs``) in a run long enough to restart. A warm
    restart sends the learning rate back to ``optim.lr``, validation usually gets worse for an
    epoch or two, and a short patience then ends the run on that rise, before the new cycle has
    improved on the old one (measured: the SUMO distillation runs with patience 2 and 3-epoch
    cycles, docs/results).
    """
    t, o = config.trainer, config.optim
    restarts_within_run = t.epochs > config.loss.pretrain_epochs and t.epochs > o.restart_epochs
    if t.early_stopping and restarts_within_run and t.patience < o.restart_epochs:
        return [
            f"trainer.patience={t.patience} is shorter than optim.restart_epochs="
            f"{o.restart_epochs}, the cosine cycle: validation usually gets worse for an epoch "
            "or two after each warm restart, so early stopping may end the run there, before "
            "the new cycle has improved on the old; set trainer.patience to at least "
            f"{o.restart_epochs} (docs/training.md, section 4)"
        ]
    return []


def validate(config: TrainConfig) -> None:
    """Check the cross-field rules; raise ConfigError naming the key."""
    if config.kind in UNTRAINABLE_KINDS:
        raise ConfigError(
            f"kind: {config.kind} has no parameters to train; evaluate it as built with "
            f"hltp evaluate --baseline {config.kind}"
        )
    if config.kind not in MODEL_KINDS:
        raise ConfigError(f"kind: expected one of {', '.join(MODEL_KINDS)}, got {config.kind!r}")
    if config.ablation is not None and config.ablation not in ABLATIONS:
        raise ConfigError(
            f"ablation: expected one of {', '.join(ABLATIONS)} or null, got {config.ablation!r}"
        )
    if config.ablation is not None and config.kind in BASELINE_KINDS:
        raise ConfigError(
            f"ablation: the paper's ablations {', '.join(ABLATIONS)} are HLTP's; {config.kind} "
            f"has none (got {config.ablation!r})"
        )
    positive = {
        "data.batch_size": config.data.batch_size,
        "data.eval_batch_size": config.data.eval_batch_size,
        "data.history_steps": config.data.history_steps,
        "data.future_steps": config.data.future_steps,
        "data.rate_hz": config.data.rate_hz,
        "optim.lr": config.optim.lr,
        "optim.restart_epochs": config.optim.restart_epochs,
        "optim.restart_mult": config.optim.restart_mult,
        "loss.sigma_min": config.loss.sigma_min,
        "distill.temperature": config.distill.temperature,
        "distill.alpha": config.distill.alpha,
        "trainer.epochs": config.trainer.epochs,
        "trainer.devices": config.trainer.devices,
        "trainer.num_nodes": config.trainer.num_nodes,
    }
    for key, value in positive.items():
        if not 0 < value < math.inf:  # NaN fails too
            raise ConfigError(f"{key}: must be > 0 and finite, got {value}")
    if not 0.0 <= config.optim.lr_min <= config.optim.lr:  # NaN fails too
        raise ConfigError(
            f"optim.lr_min: must be in [0, optim.lr={config.optim.lr}], got {config.optim.lr_min}"
        )
    warmup = config.optim.restart_warmup_epochs
    if not 0.0 <= warmup < config.optim.restart_epochs:  # NaN fails too
        raise ConfigError(
            f"optim.restart_warmup_epochs: must be in [0, optim.restart_epochs="
            f"{config.optim.restart_epochs}), got {warmup}"
        )
    if not 0.0 < config.loss.rho_max < 1.0:
        raise ConfigError(f"loss.rho_max: must be in (0, 1), got {config.loss.rho_max}")
    if not 0.0 <= config.loss.nll_beta <= 1.0:  # NaN fails too
        raise ConfigError(f"loss.nll_beta: must be in [0, 1], got {config.loss.nll_beta}")
    if config.loss.nll_beta > 0.0 and config.loss.nll == "mixture":
        raise ConfigError(
            "loss.nll_beta: the beta-NLL weights the ground-truth mode's Gaussian per step; "
            "it does not apply to loss.nll: mixture"
        )
    non_negative = {
        "loss.pretrain_epochs": config.loss.pretrain_epochs,
        "optim.grad_clip": config.optim.grad_clip,
        "data.num_workers": config.data.num_workers,
        "data.noise_position_m": config.data.noise_position_m,
        "data.noise_speed_mps": config.data.noise_speed_mps,
        "data.noise_acceleration_mps2": config.data.noise_acceleration_mps2,
        "trainer.checkpoint_every_n_steps": config.trainer.checkpoint_every_n_steps,
        "trainer.patience": config.trainer.patience,
    }
    for key, value in non_negative.items():
        if not 0 <= value < math.inf:  # NaN fails too
            raise ConfigError(f"{key}: must be >= 0 and finite, got {value}")
    budget = config.trainer.max_time_min
    if budget is not None and not budget > 0:  # also NaN
        raise ConfigError(f"trainer.max_time_min: must be > 0 minutes or null, got {budget}")
    if len(config.optim.betas) != 2 or not all(0.0 <= b < 1.0 for b in config.optim.betas):
        raise ConfigError(f"optim.betas: expected two numbers in [0, 1), got {config.optim.betas}")
    if config.trainer.accelerator not in ("cpu", "gpu", "cuda", "mps", "auto"):
        raise ConfigError(
            f"trainer.accelerator: expected cpu, gpu or auto, got {config.trainer.accelerator!r}"
        )
    if str(config.trainer.precision) not in PRECISIONS:
        raise ConfigError(
            f"trainer.precision: expected one of {', '.join(PRECISIONS)}, "
            f"got {config.trainer.precision!r}"
        )
    if isinstance(config.trainer.deterministic, str) and config.trainer.deterministic != "warn":
        raise ConfigError(
            f"trainer.deterministic: expected true, false or 'warn', got {config.trainer.deterministic!r}"
        )
    if config.data.window == "initial" and not config.is_student:
        raise ConfigError(
            "data.window: initial is an ablation of the student (the observation experiment); "
            f"a {config.kind} trains on the recent window"
        )
    if config.data.window == "initial" and config.distill.teacher_outputs != "precomputed":
        raise ConfigError(
            "data.window: initial needs distill.teacher_outputs: precomputed (the teacher reads "
            "the recent window, the student the initial one)"
        )
    if config.is_student and config.distill.modulation == "none" and config.distill.teacher:
        raise ConfigError(
            "distill.modulation: none trains the student without a teacher; drop --teacher "
            "(distill.teacher) or choose kdm or fixed"
        )
    if config.ablation == "F" and config.distill.modulation != "fixed":
        raise ConfigError("ablation F means distill.modulation: fixed")


def resolve_config(
    *,
    kind: str,
    user_files: Iterable[str | Path] = (),
    overrides: Iterable[str] = (),
    flags: Mapping[str, Any] | None = None,
) -> TrainConfig:
    """The resolved config: packaged defaults <- YAML files <- ``--set`` overrides <- flags.

    Args:
        kind: the model kind (positional argument of ``hltp train``).
        user_files: YAML files merged in order.
        overrides: ``key=value`` strings.
        flags: dotted keys -> values from dedicated command-line flags (None values skipped).
    """
    data = merge(
        to_dict(TrainConfig()), yaml.safe_load(default_config_text()) or {}, source="train.yaml"
    )
    data["kind"] = kind
    for path in user_files:
        data = merge(data, read_yaml(path), source=str(path))
    data = apply_overrides(data, overrides)
    for key, value in (flags or {}).items():
        if value is None:
            continue
        update: Any = value
        for part in reversed(key.split(".")):
            update = {part: update}
        data = merge(data, update, source=f"--{key.split('.')[-1].replace('_', '-')}")
    if data.get("ablation") == "F":
        data["distill"] = {**data["distill"], "modulation": "fixed"}
    return from_dict(data)


def save_config(config: TrainConfig, path: str | Path) -> None:
    """Write the resolved config as YAML, atomically."""
    write_text(path, yaml.safe_dump(to_dict(config), sort_keys=False))


def load_config(path: str | Path) -> TrainConfig:
    """A saved run config (``RUN_DIR/config.yaml``), validated."""
    data = read_yaml(path)
    base = to_dict(TrainConfig())
    try:
        return from_dict(merge(base, data, source=str(path)))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
