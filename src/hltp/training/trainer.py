"""Train a new run and resume an interrupted one: ``hltp train`` calls :func:`train` and
:func:`resume`.

The run directory and its files are described in :mod:`hltp.training.run_dir`, the Lightning
Trainer (DDP on several devices) is built by :mod:`hltp.training.lightning_trainer`, with the
callbacks of :mod:`hltp.training.callbacks`.
Determinism: ``seed_everything(seed)``, deterministic algorithms (``trainer.deterministic``),
the data order a function of (seed, epoch), dropout reseeded per (seed, global step, rank);
a resumed run continues with the numbers of an uninterrupted one, mid-epoch included.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import threading
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch

from hltp import __version__
from hltp.errors import CheckpointError, ConfigError
from hltp.training.callbacks import (
    AtomicCheckpointIO,
    BestCheckpoint,
    LastCheckpoint,
    export_model,
    plain_metric,
)
from hltp.training.checkpoint import BEST_NAME, LAST_NAME
from hltp.training.config import (
    MONITOR,
    ScheduleWarning,
    TrainConfig,
    load_config,
    save_config,
    schedule_warnings,
    validate,
)
from hltp.training.curves import plot_loss_curves
from hltp.training.datamodule import SceneDataModule
from hltp.training.lightning_trainer import build_trainer
from hltp.training.run_dir import (
    CKPT_DIR,
    CONFIG_NAME,
    CURVES_NAME,
    EARLIER_LOG,
    LAST_CKPT,
    METRICS_LOG,
    check_new_run_dir,
    check_resumable,
    merge_resumed_log,
    remove_run,
)
from hltp.training.sessions import append_session, session_record

__all__ = [
    "CKPT_DIR",
    "CONFIG_NAME",
    "CURVES_NAME",
    "LAST_CKPT",
    "MONITOR",
    "AtomicCheckpointIO",
    "BestCheckpoint",
    "LastCheckpoint",
    "TrainResult",
    "TrainingInterrupted",
    "build_trainer",
    "check_hardware",
    "check_new_run_dir",
    "check_resumable",
    "export_model",
    "merge_resumed_log",
    "resume",
    "train",
    "with_absolute_paths",
]


@dataclass
class TrainResult:
    """What a finished run produced.

    Attributes:
        run_dir: the run directory.
        best: the best model checkpoint (``best.safetensors``).
        last: the last model checkpoint.
        curves: the loss-curve PNG, or None if nothing was logged.
        metrics: the ``val/*`` metrics of the last validation (plain floats).
        best_val_rmse: the monitored ``val/rmse_horizons`` of ``best.safetensors`` (None without
            validation).
        config: the resolved config.
        is_global_zero: False in the other processes of a DDP run.
    """

    run_dir: Path
    best: Path
    last: Path
    curves: Path | None
    metrics: dict[str, float] = field(default_factory=dict)
    best_val_rmse: float | None = None
    config: TrainConfig | None = None
    is_global_zero: bool = True


def _is_launched_child() -> bool:
    """True in the processes Lightning's DDP launcher starts (they re-run the command)."""
    return int(os.environ.get("LOCAL_RANK", "0")) > 0 or int(os.environ.get("NODE_RANK", "0")) > 0


def train(config: TrainConfig, run_dir: str | Path, *, teacher: Any = None) -> TrainResult:
    """Train the model of ``config`` on ``config.data.cache`` into a new run directory.

    Args:
        config: the resolved config (``data.cache`` set).
        run_dir: the run directory; it must not hold a run already (see :func:`resume`).
        teacher: an already loaded teacher (tests); default: ``config.distill.teacher``.

    Raises:
        ConfigError, CacheError, CheckpointError: bad settings, data or checkpoints.
    """
    run_dir = Path(run_dir)
    if not config.data.cache:
        raise ConfigError("data.cache: no sample cache given (--data DIR)")
    saved = run_dir / CONFIG_NAME
    if _is_launched_child() and saved.is_file():
        # a DDP process re-running the command: the first process created the run
        return _fit(load_config(saved), run_dir, ckpt_path=None, teacher=teacher)
    config = with_absolute_paths(config)
    check_hardware(config)
    check_new_run_dir(run_dir)
    existed = run_dir.is_dir()
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        save_config(config, saved)
        return _fit(config, run_dir, ckpt_path=None, teacher=teacher)
    except BaseException:
        if not (run_dir / CKPT_DIR / LAST_CKPT).is_file():  # nothing to resume: leave no trace
            remove_run(run_dir, keep_folder=existed)
        raise


def with_absolute_paths(config: TrainConfig) -> TrainConfig:
    """``config`` with the cache and the teacher as absolute paths, so that the saved run
    resumes from any working directory."""
    data = replace(config.data, cache=str(Path(config.data.cache or ".").resolve()))
    teacher = config.distill.teacher
    distill = replace(config.distill, teacher=str(Path(teacher).resolve()) if teacher else teacher)
    return replace(config, data=data, distill=distill)


def check_hardware(config: TrainConfig) -> None:
    """The accelerator and device count asked for exist on this machine.

    Raises:
        ConfigError: a GPU asked for without CUDA, or more GPUs than there are.
    """
    t = config.trainer
    if t.accelerator in ("gpu", "cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(
                f"trainer.accelerator: {t.accelerator} asked for, but this machine has no CUDA "
                "GPU that PyTorch can use: pass --accelerator cpu (or auto)"
            )
        if t.devices > torch.cuda.device_count():
            raise ConfigError(
                f"trainer.devices: {t.devices} GPUs asked for, this machine has "
                f"{torch.cuda.device_count()}"
            )
    if t.accelerator == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("trainer.accelerator: mps asked for, but MPS is not available here")


def resume(
    run_dir: str | Path,
    *,
    trainer_overrides: dict[str, Any] | None = None,
    teacher: Any = None,
) -> TrainResult:
    """Continue the run in ``run_dir`` from ``checkpoints/last.ckpt`` with its saved config.

    Args:
        run_dir: a run directory written by :func:`train`.
        trainer_overrides: ``trainer`` fields to change (e.g. ``{"epochs": 20}``, devices).
        teacher: an already loaded teacher (tests).

    Raises:
        CheckpointError: nothing to resume in ``run_dir``.
        ConfigError: an unknown trainer field.
    """
    run_dir = Path(run_dir)
    saved, last = run_dir / CONFIG_NAME, run_dir / CKPT_DIR / LAST_CKPT
    if not saved.is_file() or not last.is_file():
        raise CheckpointError(
            f"{run_dir}: nothing to resume (needs {CONFIG_NAME} and {CKPT_DIR}/{LAST_CKPT})"
        )
    check_resumable(last)
    config = load_config(saved)
    overrides = {k: v for k, v in (trainer_overrides or {}).items() if v is not None}
    if overrides:
        known = {f.name for f in dataclasses.fields(config.trainer)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(f"unknown trainer setting(s) {', '.join(unknown)}")
        config = replace(config, trainer=replace(config.trainer, **overrides))
        validate(config)
    check_hardware(config)
    if overrides and not _is_launched_child():
        save_config(config, saved)
    return _fit(config, run_dir, ckpt_path=last, teacher=teacher)


def _fit(
    config: TrainConfig, run_dir: Path, *, ckpt_path: Path | None, teacher: Any
) -> TrainResult:
    from hltp.training.module import module_for

    if not config.data.cache:
        raise ConfigError("data.cache: no sample cache given (--data DIR)")
    if not _is_launched_child():
        for message in schedule_warnings(config):
            warnings.warn(message, ScheduleWarning, stacklevel=3)
    pl.seed_everything(config.seed, workers=True, verbose=False)
    data = _data_module(config, config.data.cache)
    summary = _data_summary(data.summary)
    module = module_for(config, teacher=teacher)
    metrics_csv, earlier_log = run_dir / METRICS_LOG, run_dir / EARLIER_LOG
    if ckpt_path is not None and metrics_csv.is_file() and not _is_launched_child():
        if earlier_log.is_file():  # left by a resumed run that stopped before its merge
            merge_resumed_log(earlier_log, metrics_csv)
        os.replace(metrics_csv, earlier_log)  # Lightning's CSVLogger would delete it
    trainer = build_trainer(config, run_dir, summary)
    if not _is_launched_child():
        append_session(
            run_dir,
            session_record(
                resumed=ckpt_path is not None,
                accelerator=config.trainer.accelerator,
                devices=config.trainer.devices,
            ),
        )
    try:
        _run_fit(trainer, module, data, config, run_dir, ckpt_path)
    finally:
        # finished, interrupted or crashed: put the earlier rows back, so that metrics.csv
        # holds the whole run and a further resume starts from it
        if trainer.is_global_zero and earlier_log.is_file():
            merge_resumed_log(earlier_log, metrics_csv)
    curves = None
    if trainer.is_global_zero and metrics_csv.is_file():
        curves = plot_loss_curves(
            metrics_csv, run_dir / CURVES_NAME, title=f"hltp train {config.kind}: {run_dir.name}"
        )
    return _result(trainer, config, run_dir, curves)


def _data_module(config: TrainConfig, cache: str) -> SceneDataModule:
    """The data module of ``config`` on the sample cache ``cache``."""
    return SceneDataModule(
        cache,
        batch_size=config.data.batch_size,
        eval_batch_size=config.data.eval_batch_size,
        history_steps=config.data.history_steps,
        future_steps=config.data.future_steps,
        rate_hz=config.data.rate_hz,
        window=config.data.window,
        seed=config.seed,
        num_workers=config.data.num_workers,
        train_split=config.data.train_split,
        val_split=config.data.val_split,
    )


def _run_fit(
    trainer: pl.Trainer,
    module: pl.LightningModule,
    data: SceneDataModule,
    config: TrainConfig,
    run_dir: Path,
    ckpt_path: Path | None,
) -> None:
    """``trainer.fit``, resumed from ``ckpt_path`` if given; Ctrl-C raises
    :class:`TrainingInterrupted`."""
    with warnings.catch_warnings(), _restored_sigint():
        if ckpt_path is not None:  # expected on resume: the logs are kept (see merge_resumed_log)
            warnings.filterwarnings("ignore", message=r".*exists and is not empty.*")
        try:
            trainer.fit(
                module,
                datamodule=data,
                ckpt_path=str(ckpt_path) if ckpt_path is not None else None,
                **_weights_only_kwargs(),
            )
        except SystemExit:
            if trainer.interrupted:  # Lightning turns Ctrl-C into sys.exit(1)
                raise TrainingInterrupted(run_dir, config.kind) from None
            raise


def _result(
    trainer: pl.Trainer, config: TrainConfig, run_dir: Path, curves: Path | None
) -> TrainResult:
    """The :class:`TrainResult` of a finished fit."""
    metrics = {
        k: float(plain_metric(v))
        for k, v in trainer.callback_metrics.items()
        if k.startswith("val/")
    }
    callbacks = getattr(trainer, "callbacks", [])  # set by the Trainer's callback connector
    best = next((c for c in callbacks if isinstance(c, BestCheckpoint)), None)
    best_score = (
        None if best is None or best.best_model_score is None else float(best.best_model_score)
    )
    return TrainResult(
        run_dir=run_dir,
        best=run_dir / BEST_NAME,
        last=run_dir / LAST_NAME,
        curves=curves,
        metrics=metrics,
        best_val_rmse=best_score,
        config=config,
        is_global_zero=trainer.is_global_zero,
    )


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by SIGINT (Ctrl-C); says where the last checkpoint is.

    Attributes:
        run_dir: the run directory.
        last: ``checkpoints/last.ckpt`` if there is one, else None (nothing to resume).
    """

    def __init__(self, run_dir: Path, kind: str) -> None:
        last = run_dir / CKPT_DIR / LAST_CKPT
        self.run_dir = run_dir
        self.last = last if last.is_file() else None
        if self.last is not None:
            message = (
                f"the last checkpoint is {self.last}; continue with: "
                f"hltp train {kind} --out {run_dir} --resume"
            )
        else:
            message = "stopped before the first checkpoint: nothing to resume, run it again"
        super().__init__(message)


@contextlib.contextmanager
def _restored_sigint() -> Iterator[None]:
    """Put back the SIGINT handler that Lightning replaces when it catches Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _weights_only_kwargs() -> dict[str, bool]:
    """``weights_only=True`` for Lightning versions whose ``fit`` accepts it (2.5+): resuming
    then unpickles plain data only."""
    import inspect

    return (
        {"weights_only": True}
        if "weights_only" in inspect.signature(pl.Trainer.fit).parameters
        else {}
    )


def _data_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """The part of the cache summary a checkpoint keeps (small, plain data)."""
    keep = ("samples", "vehicles", "sources", "protocol", "hltp_version", "splits")
    out = {k: summary[k] for k in keep if k in summary}
    out["hltp_version_training"] = __version__
    return out
