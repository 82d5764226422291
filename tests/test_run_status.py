"""Where a run stands (``hltp runs``): the stopping rules by hand, the checkpoint's counters,
the log of a resumed session, and real runs read back, finished and interrupted."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pandas as pd
import pytest

from _training_cache import make_cache
from hltp.cli.main import main
from hltp.training.config import resolve_config
from hltp.training.run_dir import EARLIER_LOG, METRICS_LOG, checkpoint_progress, merged_log
from hltp.training.run_status import (
    effective_patience,
    find_run_dirs,
    read_run_status,
    stop_rule,
    validation_curve,
)
from hltp.training.trainer import train

QUICK = [
    "data.batch_size=16",
    "data.eval_batch_size=64",
    "trainer.limit_train_batches=3",
    "trainer.limit_val_batches=1",
    "trainer.log_every_n_steps=1",
    "trainer.progress_bar=false",
    "trainer.accelerator=cpu",
    "loss.pretrain_epochs=1",
    "optim.restart_epochs=1",
    "distill.modulation=none",
]
"""A teacher-free student of three batches of 16 scenes an epoch."""


def trainer(epochs: int = 10, patience: int = 4, **extra: object) -> dict:
    return {"epochs": epochs, "patience": patience, "max_steps": -1, "max_time_min": None, **extra}


@pytest.mark.parametrize(
    ("settings", "epochs", "wait", "step", "seconds", "expected"),
    [
        (trainer(), 5, 2, 50, 10.0, None),  # still going
        (trainer(), 5, 4, 50, 10.0, "patience"),
        (trainer(), 10, 1, 100, 10.0, "ceiling"),
        (trainer(), 10, 4, 100, 10.0, "patience"),  # both hold: patience is checked first
        (trainer(patience=0), 9, 9, 90, 10.0, None),  # patience 0: no early stopping
        (trainer(limit_val_batches=0), 9, 9, 90, 10.0, None),  # no validation: none either
        (trainer(max_steps=40), 4, 0, 40, 10.0, "max_steps"),
        (trainer(max_steps=40), 3, 0, 39, 10.0, None),
        (trainer(max_time_min=2.0), 3, 0, 30, 120.0, "max_time"),
        (trainer(max_time_min=2.0), 3, 0, 30, 119.0, None),
    ],
)
def test_stop_rule_by_hand(
    settings: dict, epochs: int, wait: int, step: int, seconds: float, expected: str | None
) -> None:
    assert stop_rule(settings, epochs, wait, step, seconds) == expected


def test_effective_patience() -> None:
    assert effective_patience(trainer(patience=3)) == 3
    assert effective_patience(trainer(patience=0)) == math.inf
    assert effective_patience(trainer(patience=3, limit_val_batches=0)) == math.inf


def test_checkpoint_progress_reads_the_loop_the_stopper_and_the_timer() -> None:
    state = {
        "epoch": 6,
        "global_step": 700,
        "loops": {"fit_loop": {"epoch_progress": {"current": {"processed": 7}}}},
        "callbacks": {
            "FinalPhaseEarlyStopping{'monitor': 'val/rmse_horizons'}": {"wait_count": 3},
            "Timer": {"time_elapsed": {"train": 123.5, "validate": 9.0}},
            "LastCheckpoint": {"dirpath": "x"},
        },
    }
    progress = checkpoint_progress(state)
    assert (progress.epochs_trained, progress.epochs_without_improvement) == (7, 3)
    assert (progress.global_step, progress.train_seconds) == (700, 123.5)
    # an older checkpoint without the loops: the epoch index + 1; no stopper, no timer
    bare = checkpoint_progress({"epoch": 2, "global_step": 30, "callbacks": {}})
    assert (bare.epochs_trained, bare.epochs_without_improvement, bare.train_seconds) == (3, 0, 0)


def test_merged_log_drops_the_rows_the_resumed_session_logged_again() -> None:
    earlier = pd.DataFrame(
        {"epoch": [0, 0, 1, 1, 2], "step": [2, 3, 5, 6, 8], "v": [1, 2, 3, 4, 5]}
    )
    # resumed from the checkpoint at step 6 (epoch 1): step 8 of epoch 2 is logged again
    current = pd.DataFrame({"epoch": [2, 2], "step": [7, 8], "v": [6, 7]})
    merged = merged_log(earlier, current)
    assert list(merged["v"]) == [1, 2, 3, 4, 6, 7]
    assert list(merged_log(earlier, current.iloc[:0])["v"]) == [1, 2, 3, 4, 5]


def _log(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(path, index=False)


def test_validation_curve_includes_the_rows_a_running_resume_set_aside(tmp_path: Path) -> None:
    _log(
        tmp_path / EARLIER_LOG,
        [
            {"epoch": 0, "step": 3, "val/rmse_horizons": 2.0},
            {"epoch": 1, "step": 5, "train/loss": 1.0},
            {"epoch": 1, "step": 6, "val/rmse_horizons": 1.5},
        ],
    )
    _log(tmp_path / METRICS_LOG, [{"epoch": 2, "step": 9, "val/rmse_horizons": 1.7}])
    curve = validation_curve(tmp_path)
    assert list(curve.index) == [0, 1, 2] and list(curve) == [2.0, 1.5, 1.7]
    assert validation_curve(tmp_path / "nothing").empty


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("data"))


@pytest.fixture(scope="module")
def finished_run(cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three epochs, early stopping off: stopped by the ceiling."""
    config = resolve_config(
        kind="student",
        overrides=[*QUICK, "trainer.epochs=3", "trainer.patience=0", "seed=5"],
        flags={"data.cache": str(cache)},
    )
    return train(config, tmp_path_factory.mktemp("runs") / "experiment" / "student").run_dir


def test_a_finished_run_reads_back(finished_run: Path) -> None:
    status = read_run_status(finished_run)
    log = pd.read_csv(finished_run / METRICS_LOG)
    validations = log["val/rmse_horizons"].dropna()
    assert (status.kind, status.variant, status.seed) == ("student", "none", 5)
    assert (status.epochs_trained, status.epochs_ceiling) == (3, 3)
    assert status.patience == math.inf and status.epochs_without_improvement == 0
    assert status.stopped_by == "ceiling" and status.finished
    assert status.best_val_m == pytest.approx(validations.min())
    assert status.last_val_m == pytest.approx(validations.iloc[-1])
    best_row = log.loc[validations.idxmin()]
    assert status.best_epoch == int(best_row["epoch"]) + 1
    assert status.continued_from is None
    assert status.checkpoint_age_s is not None and status.checkpoint_age_s >= 0


def test_a_higher_ceiling_makes_it_unfinished(finished_run: Path, tmp_path: Path) -> None:
    """The same run under a config with a higher ceiling (what an interrupted run of 5 epochs
    looks like after 3) is unfinished."""
    copy = tmp_path / "run"
    shutil.copytree(finished_run, copy)
    text = (copy / "config.yaml").read_text()
    (copy / "config.yaml").write_text(text.replace("epochs: 3\n", "epochs: 5\n"))
    status = read_run_status(copy, now=(copy / "checkpoints" / "last.ckpt").stat().st_mtime + 600)
    assert status.epochs_ceiling == 5 and status.stopped_by is None and not status.finished
    assert status.checkpoint_age_s == pytest.approx(600)


def test_runs_cli_table_and_json(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    root = tmp_path / "out"
    run = root / "runs" / "student-none" / "seed5-0123"
    shutil.copytree(finished_run, run)
    partial = root / "runs" / "student-none" / ".seed5-4567.partial"  # being copied: left out
    shutil.copytree(finished_run, partial)
    assert find_run_dirs(root) == [run]
    assert find_run_dirs(run) == [run]
    assert main(["runs", str(root)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:4] == ["run", "kind", "seed", "epochs"]
    status = read_run_status(run)
    assert lines[1].split()[:6] == [
        "runs/student-none/seed5-0123",
        "student/none",
        "5",
        "3/3",
        f"{status.best_val_m:.4f}",
        str(status.best_epoch),
    ]
    assert lines[1].endswith("finished: ceiling reached")
    assert main(["runs", str(root), "--json"]) == 0
    (record,) = json.loads(capsys.readouterr().out)
    assert record["run_dir"] == str(run)
    assert record["finished"] is True and record["stopped_by"] == "ceiling"
    assert record["patience"] is None and record["epochs_trained"] == 3


def test_runs_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["runs", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["runs", str(tmp_path)]) == 2
    assert "no training runs found" in capsys.readouterr().err


def test_a_damaged_checkpoint_is_skipped_with_a_warning(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    good, bad = tmp_path / "a", tmp_path / "b"
    shutil.copytree(finished_run, good)
    shutil.copytree(finished_run, bad)
    (bad / "checkpoints" / "last.ckpt").write_bytes(b"not a checkpoint")
    assert main(["runs", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert len(captured.out.splitlines()) == 2  # the header and the good run
    assert f"skipped {bad}" in captured.err and "not a readable training checkpoint" in captured.err
