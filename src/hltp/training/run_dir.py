"""The run directory of ``hltp train``: its layout, the checks before a run writes into it or
resumes from it, and the clean-up and log merging around a run.

A run directory holds::

    RUN_DIR/
      config.yaml            the resolved config (plain YAML)
      best.safetensors       the model at the best val/rmse_horizons (what evaluate / predict load)
      last.safetensors       the model when training stopped
      checkpoints/last.ckpt  Lightning's training state, for --resume (refreshed every epoch
                             and every trainer.checkpoint_every_n_steps; best.ckpt beside it)
      logs/metrics.csv       every logged metric (CSVLogger); TensorBoard files too if installed
      loss_curves.png        the curves of metrics.csv, drawn at the end of the run
      sessions.jsonl         one line per hltp train / --resume: threads, versions, start time
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from hltp.errors import CheckpointError, ConfigError
from hltp.io import atomic_path

if TYPE_CHECKING:
    import pandas as pd

CONFIG_NAME = "config.yaml"
CKPT_DIR = "checkpoints"
LAST_CKPT = "last.ckpt"
METRICS_LOG = Path("logs") / "metrics.csv"
EARLIER_LOG = Path("logs") / ".metrics.before-resume.csv"
"""Where a resumed session sets the earlier sessions' rows aside while it runs."""
PARTIAL_SUFFIX = ".partial"
"""The suffix of a run folder being copied into place (``hltp experiment``: ``.NAME.partial``,
renamed to ``NAME`` once whole)."""
CONTINUED_NAME = "continued-from.txt"
"""In a run that ``hltp experiment`` continued from another (:mod:`hltp.experiments.extension`):
that run's folder name."""
CURVES_NAME = "loss_curves.png"


def check_new_run_dir(run_dir: Path) -> None:
    """A new run goes into a new or empty folder only.

    Raises:
        ConfigError: ``run_dir`` is a file, holds a run, or holds anything else.
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--out {run_dir} is a file; expected a new or empty folder for the run")
    if (run_dir / CONFIG_NAME).exists() or (run_dir / CKPT_DIR).exists():
        raise ConfigError(
            f"{run_dir} already holds a run: pass --resume to continue it or choose another --out"
        )
    if run_dir.is_dir():
        entries = sorted(p.name for p in run_dir.iterdir())
        if entries:
            shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
            raise ConfigError(
                f"--out {run_dir} holds other files ({shown}); a run goes into a new or empty "
                "folder: choose another --out"
            )


def remove_run(run_dir: Path, *, keep_folder: bool) -> None:
    """Remove what a failed new run wrote (the folder itself unless it existed before)."""
    import shutil

    if not keep_folder:
        shutil.rmtree(run_dir, ignore_errors=True)
        return
    for entry in run_dir.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)


def check_resumable(last: Path) -> dict[str, Any]:
    """``last`` is a readable Lightning training checkpoint (loaded as plain data only,
    memory-mapped); returns its state.

    Raises:
        CheckpointError: the file is corrupt, truncated or not a training checkpoint.
    """
    try:
        state = torch.load(last, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:  # torch raises many kinds for a damaged file
        raise CheckpointError(
            f"{last}: not a readable training checkpoint ({type(exc).__name__}); the run cannot "
            "be resumed from it (start a new run, or copy back a good last.ckpt)"
        ) from None
    needed = {"state_dict", "epoch", "global_step", "optimizer_states"}
    if not isinstance(state, dict) or not needed <= set(state):
        raise CheckpointError(
            f"{last}: not a Lightning training checkpoint (expected the keys "
            f"{', '.join(sorted(needed))})"
        )
    return state


@dataclass(frozen=True)
class CheckpointProgress:
    """What a training checkpoint says of its run.

    Attributes:
        epochs_trained: epochs completed.
        epochs_without_improvement: the early stopper's count
            (:class:`~hltp.training.callbacks.FinalPhaseEarlyStopping`; 0 where the run had none).
        global_step: optimiser steps taken.
        train_seconds: training time (s) by Lightning's ``Timer`` (0 where the run had none).
        early_stop: why the early stopper ended the run in its last epoch: ``"patience"``
            or ``"non_finite"`` (the monitored metric was NaN or infinite), else None.
    """

    epochs_trained: int
    epochs_without_improvement: int
    global_step: int
    train_seconds: float
    early_stop: str | None = None


EARLY_STOP_REASONS: dict[int, str] = {3: "patience", 4: "non_finite"}
"""Lightning's ``EarlyStoppingReason`` values (PATIENCE_EXHAUSTED, NON_FINITE_METRIC) that an
hltp run can stop by, as :attr:`CheckpointProgress.early_stop` names them."""


def checkpoint_progress(state: dict[str, Any]) -> CheckpointProgress:
    """The progress saved in a loaded Lightning training checkpoint ``state``."""
    try:
        epochs = int(state["loops"]["fit_loop"]["epoch_progress"]["current"]["processed"])
    except (KeyError, TypeError):
        epochs = int(state["epoch"]) + 1
    wait, seconds, early_stop = 0, 0.0, None
    for key, value in (state.get("callbacks") or {}).items():
        if not isinstance(value, dict):
            continue
        if str(key).startswith("FinalPhaseEarlyStopping"):
            wait = int(value.get("wait_count", 0))
            # the reason counts only for this checkpoint's last epoch: a run resumed after
            # it stopped keeps the old reason in its state while it trains on
            if int(value.get("stopped_epoch", -1)) == epochs - 1:
                early_stop = EARLY_STOP_REASONS.get(int(value.get("stopping_reason", 0)))
        elif str(key).startswith("Timer"):
            seconds = float((value.get("time_elapsed") or {}).get("train", 0.0))
    return CheckpointProgress(epochs, wait, int(state.get("global_step", 0)), seconds, early_stop)


def training_progress(last: Path) -> tuple[int, int]:
    """``(epochs trained, validations without improvement)`` saved in a training checkpoint.

    Raises:
        CheckpointError: the file is not a readable training checkpoint.
    """
    progress = checkpoint_progress(check_resumable(last))
    return progress.epochs_trained, progress.epochs_without_improvement


def merged_log(earlier: pd.DataFrame, current: pd.DataFrame) -> pd.DataFrame:
    """The rows of an interrupted session's log (``earlier``) before the resumed session's
    (``current``), then ``current``.

    Rows of ``earlier`` from the resumed epoch onwards at or past the first resumed step are
    dropped (the resumed session logged them again).
    """
    import pandas as pd

    old = earlier
    if len(current) and {"step", "epoch"} <= set(old.columns) & set(current.columns):
        first_step, first_epoch = current["step"].min(), current["epoch"].min()
        old = old[(old["step"] < first_step) | (old["epoch"] < first_epoch)]
    return pd.concat([old, current], ignore_index=True)


def merge_resumed_log(earlier: Path, current: Path) -> None:
    """Prepend the rows an interrupted run logged before its last checkpoint to ``current``
    (:func:`merged_log`); ``earlier`` is removed afterwards."""
    import pandas as pd

    old = pd.read_csv(earlier)
    new = pd.read_csv(current) if current.is_file() else old.iloc[:0]
    merged = merged_log(old, new)
    with atomic_path(current, suffix=".csv") as tmp:
        merged.to_csv(tmp, index=False)
    earlier.unlink()
