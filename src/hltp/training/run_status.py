"""Where a run directory stands, read from its files without loading a model: what
``hltp runs`` prints.

A run's state is in three files of its directory (:mod:`hltp.training.run_dir`):
``config.yaml`` (kind, seed, the ceiling ``trainer.epochs``, ``trainer.patience``, the step
and time limits), ``checkpoints/last.ckpt`` (the epochs trained, the early stopper's count,
the steps and the training time so far) and ``logs/metrics.csv`` (one ``val/rmse_horizons``
per validation; while a resumed session runs, its earlier rows are in
``logs/.metrics.before-resume.csv`` and are read from there).

A run is *finished* when one of its stopping rules holds in its last checkpoint: the
patience used up, the ceiling reached, ``trainer.max_steps`` steps or
``trainer.max_time_min`` of training. Otherwise it is *unfinished*: still training, or
interrupted (``hltp train KIND --out RUN --resume`` continues it); the age of its last
checkpoint tells which.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from hltp.errors import CheckpointError, ConfigError
from hltp.training.callbacks import MONITOR
from hltp.training.checkpoint import LAST_NAME, read_header
from hltp.training.config import load_config, to_dict
from hltp.training.run_dir import (
    CKPT_DIR,
    CONFIG_NAME,
    CONTINUED_NAME,
    EARLIER_LOG,
    LAST_CKPT,
    METRICS_LOG,
    CheckpointProgress,
    check_resumable,
    checkpoint_progress,
    merged_log,
)

STOP_RULES = ("patience", "ceiling", "max_steps", "max_time")
"""The values of :attr:`RunStatus.stopped_by`, in the order they are checked."""


def effective_patience(trainer: dict[str, Any]) -> float:
    """The validations without improvement that stop a run (inf: early stopping is off,
    ``patience`` 0 or no validation)."""
    if int(trainer["patience"]) <= 0 or trainer.get("limit_val_batches") == 0:
        return math.inf
    return float(trainer["patience"])


def stop_rule(
    trainer: dict[str, Any],
    epochs_trained: int,
    epochs_without_improvement: int,
    global_step: int = 0,
    train_seconds: float = 0.0,
) -> str | None:
    """The first stopping rule of ``trainer`` (a config's ``trainer`` section) that holds for
    a run at this point, or None (the run would go on).

    Args:
        trainer: ``epochs``, ``patience`` and optionally ``max_steps`` (-1: none),
            ``max_time_min`` (None: none), ``limit_val_batches``.
        epochs_trained: epochs completed.
        epochs_without_improvement: the early stopper's count.
        global_step: optimiser steps taken.
        train_seconds: training time so far (s), Lightning's ``Timer``.

    Returns:
        One of :data:`STOP_RULES`, or None.
    """
    if epochs_without_improvement >= effective_patience(trainer):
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
    """The run's ``val/rmse_horizons`` (m) by epoch (0-based index), from its CSV log; rows
    of an earlier session that a running resume has set aside are included. Empty where
    nothing was validated yet."""
    run_dir = Path(run_dir)
    logs = [run_dir / name for name in (EARLIER_LOG, METRICS_LOG) if (run_dir / name).is_file()]
    frames = [pd.read_csv(path) for path in logs]
    if not frames:
        return pd.Series(dtype=float)
    log = merged_log(frames[0], frames[1]) if len(frames) == 2 else frames[0]
    if MONITOR not in log.columns or "epoch" not in log.columns:
        return pd.Series(dtype=float)
    rows = log[log[MONITOR].notna()]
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
        best_epoch: the 1-based epoch of the lowest validation ``val/rmse_horizons``
            (None before the first validation).
        best_val_m: that value (m), the mean of the 1-5 s RMSEs on the validation split.
        last_val_m: the latest validation's value (m).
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
    stopped_by: str | None
    checkpoint_age_s: float | None
    continued_from: str | None

    @property
    def finished(self) -> bool:
        return self.stopped_by is not None

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (``patience`` None for no early stopping)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["run_dir"] = str(self.run_dir)
        out["patience"] = None if math.isinf(self.patience) else int(self.patience)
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
    """
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_NAME).is_file():
        raise ConfigError(f"{run_dir}: not a run directory (no {CONFIG_NAME})")
    config = to_dict(load_config(run_dir / CONFIG_NAME))
    trainer = config["trainer"]
    last = run_dir / CKPT_DIR / LAST_CKPT
    if last.is_file():
        progress = checkpoint_progress(check_resumable(last))
        age = (time.time() if now is None else now) - last.stat().st_mtime
        stopped_by = stop_rule(
            trainer,
            progress.epochs_trained,
            progress.epochs_without_improvement,
            max(progress.global_step, _exported_step(run_dir)),
            progress.train_seconds,
        )
    else:
        progress, age, stopped_by = CheckpointProgress(0, 0, 0, 0.0), None, None
    curve = validation_curve(run_dir)
    best_epoch = None if curve.empty else int(curve.index[int(curve.to_numpy().argmin())]) + 1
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
        best_val_m=None if curve.empty else float(curve.min()),
        last_val_m=None if curve.empty else float(curve.iloc[-1]),
        stopped_by=stopped_by,
        checkpoint_age_s=age,
        continued_from=_continued_from(run_dir),
    )


def _exported_step(run_dir: Path) -> int:
    """The optimiser step of ``last.safetensors`` (0 without it). A run stopped by
    ``trainer.max_steps`` inside an epoch refreshes that file but not ``last.ckpt``
    (:class:`~hltp.training.callbacks.LastCheckpoint`), so only this file shows the last step."""
    path = run_dir / LAST_NAME
    if not path.is_file():
        return 0
    try:
        meta = json.loads(read_header(path).get("meta", "{}"))
        return int(meta.get("training", {}).get("global_step", 0))
    except (CheckpointError, ValueError, TypeError, AttributeError):
        return 0


def _continued_from(run_dir: Path) -> str | None:
    path = run_dir / CONTINUED_NAME
    if not path.is_file():
        return None
    return path.read_text().strip() or None


def find_run_dirs(root: Path) -> list[Path]:
    """``root`` if it is a run directory, else every run directory below it (sorted).

    A run directory holds ``config.yaml`` and ``checkpoints/`` or ``logs/``; folders that
    ``hltp experiment`` is still copying (``*.partial``) are left out.
    """

    def is_run(path: Path) -> bool:
        return (path / CONFIG_NAME).is_file() and (
            (path / CKPT_DIR).is_dir() or (path / "logs").is_dir()
        )

    root = Path(root)
    if is_run(root):
        return [root]
    found = [p.parent for p in root.rglob(CONFIG_NAME) if is_run(p.parent)]
    return sorted(p for p in found if not any(part.endswith(".partial") for part in p.parts))
