"""Where a run directory stands, read from its files without building a model: what
``hltp runs`` prints.

A run's state is in its directory (:mod:`hltp.training.run_dir`): ``config.yaml`` (kind,
seed, the ceiling ``trainer.epochs``, ``trainer.patience``, the step and time limits),
``checkpoints/last.ckpt`` (unpickled as plain data, memory-mapped: the epochs trained, the
early stopper's count and reason, the steps and the training time so far) and
``logs/metrics.csv`` (one ``val/rmse_horizons`` per
validation; while a resumed session runs, the earlier sessions' rows are in
``logs/.metrics.before-resume.csv`` and are read from there).

A run is *finished* when one of its stopping rules holds at its last checkpoint: the
patience used up, the monitored metric not finite, the ceiling reached, ``trainer.max_steps``
steps or ``trainer.max_time_min`` of training. Otherwise it is *unfinished*: still training,
or interrupted (``hltp train KIND --out RUN --resume`` continues it); the age of its last
checkpoint tells which.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pandas as pd

from hltp.errors import ConfigError
from hltp.training.config import MONITOR, TrainerSection, load_config, to_dict
from hltp.training.run_dir import (
    CKPT_DIR,
    CONFIG_NAME,
    CONTINUED_NAME,
    EARLIER_LOG,
    LAST_CKPT,
    METRICS_LOG,
    PARTIAL_SUFFIX,
    CheckpointProgress,
    check_resumable,
    checkpoint_progress,
    merged_log,
)

StopRule = Literal["patience", "non_finite", "ceiling", "max_steps", "max_time"]
STOP_RULES: tuple[StopRule, ...] = ("patience", "non_finite", "ceiling", "max_steps", "max_time")
"""The values of :attr:`RunStatus.stopped_by`, in the order they are checked."""


def effective_patience(trainer: Mapping[str, Any]) -> float:
    """The validations without improvement that stop a run with the ``trainer`` settings (a
    config's ``trainer`` section; inf where early stopping is off:
    :attr:`~hltp.training.config.TrainerSection.early_stopping`)."""
    section = TrainerSection(**trainer)
    return float(section.patience) if section.early_stopping else math.inf


def stop_rule(
    trainer: Mapping[str, Any],
    epochs_trained: int,
    epochs_without_improvement: int,
    global_step: int = 0,
    train_seconds: float = 0.0,
    early_stop: str | None = None,
) -> StopRule | None:
    """The first stopping rule of ``trainer`` (a config's ``trainer`` section) that holds for
    a run at this point, or None (the run would go on).

    Args:
        trainer: ``epochs``, ``patience`` and optionally ``max_steps`` (-1: none),
            ``max_time_min`` (None: none), ``limit_val_batches``.
        epochs_trained: epochs completed.
        epochs_without_improvement: the early stopper's count.
        global_step: optimiser steps taken.
        train_seconds: training time so far (s), Lightning's ``Timer``.
        early_stop: the early stopper's own reason for stopping in the last epoch, where it
            recorded one (:attr:`~hltp.training.run_dir.CheckpointProgress.early_stop`).

    Returns:
        One of :data:`STOP_RULES`, or None.
    """
    if early_stop == "non_finite":
        return "non_finite"
    if early_stop == "patience" or epochs_without_improvement >= effective_patience(trainer):
        return "patience"
    if epochs_trained >= int(trainer["epochs"]):
        return "ceiling"
    max_steps = int(trainer.get("max_steps", -1) or -1)
    if max_steps > 0 and global_step >= max_steps:
        return "max_steps"
    budget = trainer.get("max_time_min")
    if budget is not None and train_seconds >= 60.0 * float(budget):
        return "max_time"
    return None


def validation_curve(run_dir: Path) -> pd.Series:
    """The run's ``val/rmse_horizons`` (m) by epoch (0-based index; NaN where a validation
    was not finite), from its CSV log, with the rows of earlier sessions that a running resume
    has set aside. Empty where nothing was validated yet.

    Raises:
        OSError, ValueError: a log that cannot be read (pandas' parser errors are
            ValueErrors), e.g. one caught while the logger rewrites it.
    """
    run_dir = Path(run_dir)
    logs = [run_dir / name for name in (EARLIER_LOG, METRICS_LOG) if (run_dir / name).is_file()]
    frames = [pd.read_csv(path) for path in logs]
    if not frames:
        return pd.Series(dtype=float)
    log = merged_log(frames[0], frames[1]) if len(frames) == 2 else frames[0]
    if MONITOR not in log.columns or "epoch" not in log.columns:
        return pd.Series(dtype=float)
    # a validation row has the monitor's column; Lightning writes a non-finite value as inf
    # or nan, so the rows are picked by the validation-only column set, not by notna
    validation_columns = [c for c in log.columns if c.startswith("val/")]
    rows = log[log[validation_columns].notna().any(axis=1) & log["epoch"].notna()]
    return pd.Series(rows[MONITOR].to_numpy(float), index=rows["epoch"].to_numpy(int))


@dataclass(frozen=True)
class RunStatus:
    """The state of one run directory.

    Attributes:
        run_dir: the directory.
        kind: ``config.kind`` (teacher, student, a baseline).
        variant: for a student its ``distill.modulation`` (kdm, fixed, none), else "".
        seed: ``config.seed``.
        epochs_trained: epochs completed (0 before the first checkpoint).
        epochs_ceiling: ``trainer.epochs``.
        epochs_without_improvement: the early stopper's count.
        patience: ``trainer.patience`` as it acts (inf: no early stopping).
        best_epoch: the 1-based epoch of the lowest finite validation ``val/rmse_horizons``
            (None before the first).
        best_val_m: that value (m), the mean of the 1-5 s RMSEs on the validation split.
        last_val_m: the latest validation's value (m; NaN where it was not finite).
        stopped_by: the stopping rule that ended the run (:data:`STOP_RULES`), None while it
            is unfinished.
        checkpoint_age_s: seconds since ``last.ckpt`` was written (None without one).
        continued_from: the run it was continued from (``hltp experiment``), if any.
    """

    run_dir: Path
    kind: str
    variant: str
    seed: int
    epochs_trained: int
    epochs_ceiling: int
    epochs_without_improvement: int
    patience: float
    best_epoch: int | None
    best_val_m: float | None
    last_val_m: float | None
    stopped_by: StopRule | None
    checkpoint_age_s: float | None
    continued_from: str | None

    @property
    def finished(self) -> bool:
        return self.stopped_by is not None

    def as_dict(self) -> dict[str, Any]:
        """Strict-JSON values: ``run_dir`` absolute, a non-finite float (``patience`` without
        early stopping, a NaN validation) None, and ``finished``."""
        out: dict[str, Any] = {}
        for item in dataclasses.fields(self):
            value = getattr(self, item.name)
            if isinstance(value, float) and not math.isfinite(value):
                value = None
            out[item.name] = value
        out["run_dir"] = str(self.run_dir.resolve())
        out["finished"] = self.finished
        return out


def read_run_status(run_dir: Path, *, now: float | None = None) -> RunStatus:
    """The :class:`RunStatus` of ``run_dir``.

    Args:
        run_dir: a run directory of ``hltp train`` (it holds ``config.yaml``).
        now: the time to measure the checkpoint's age from (``time.time()``; tests).

    Raises:
        ConfigError: ``config.yaml`` is missing or not a training config.
        CheckpointError: ``checkpoints/last.ckpt`` exists but cannot be read.
        OSError, ValueError: a file of the run that cannot be read (see
            :func:`validation_curve`).
    """
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_NAME).is_file():
        raise ConfigError(f"{run_dir}: not a run directory (no {CONFIG_NAME})")
    config = to_dict(load_config(run_dir / CONFIG_NAME))
    trainer = config["trainer"]
    last = run_dir / CKPT_DIR / LAST_CKPT
    progress, age, stopped_by = CheckpointProgress(0, 0, 0, 0.0), None, None
    if last.is_file():
        progress = checkpoint_progress(check_resumable(last))
        age = (time.time() if now is None else now) - last.stat().st_mtime
        stopped_by = stop_rule(
            trainer,
            progress.epochs_trained,
            progress.epochs_without_improvement,
            progress.global_step,
            progress.train_seconds,
            progress.early_stop,
        )
    curve = validation_curve(run_dir)
    finite = curve[curve.map(math.isfinite)]
    best_epoch = None if finite.empty else int(finite.index[int(finite.to_numpy().argmin())]) + 1
    return RunStatus(
        run_dir=run_dir,
        kind=str(config["kind"]),
        variant=str(config["distill"]["modulation"]) if config["kind"] == "student" else "",
        seed=int(config["seed"]),
        epochs_trained=progress.epochs_trained,
        epochs_ceiling=int(trainer["epochs"]),
        epochs_without_improvement=progress.epochs_without_improvement,
        patience=effective_patience(trainer),
        best_epoch=best_epoch,
        best_val_m=None if finite.empty else float(finite.min()),
        last_val_m=None if curve.empty else float(curve.iloc[-1]),
        stopped_by=stopped_by,
        checkpoint_age_s=age,
        continued_from=_continued_from(run_dir),
    )


def _continued_from(run_dir: Path) -> str | None:
    path = run_dir / CONTINUED_NAME
    if not path.is_file():
        return None
    return path.read_text().strip() or None


def is_run_dir(path: Path) -> bool:
    """``path`` holds ``config.yaml`` and ``checkpoints/`` or ``logs/``."""
    return (path / CONFIG_NAME).is_file() and (
        (path / CKPT_DIR).is_dir() or (path / METRICS_LOG.parent).is_dir()
    )


def find_run_dirs(root: Path) -> list[Path]:
    """``root`` if it is a run directory (:func:`is_run_dir`), else every run directory below
    it, sorted. Folders that ``hltp experiment`` is still copying (``.NAME.partial``) are left
    out."""
    root = Path(root)
    if is_run_dir(root):
        return [root]
    found = [p.parent for p in root.rglob(CONFIG_NAME) if is_run_dir(p.parent)]
    return sorted(
        p
        for p in found
        if not any(part.endswith(PARTIAL_SUFFIX) for part in p.relative_to(root).parts)
    )
