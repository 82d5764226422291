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
from hltp.cli.runs import STOPPED_BY_TEXT
from hltp.training.config import resolve_config
from hltp.training.run_dir import EARLIER_LOG, METRICS_LOG, checkpoint_progress, merged_log
from hltp.training.run_status import (
    STOP_RULES,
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


def test_the_stoppers_own_reason_comes_first() -> None:
    # a NaN validation stops the run without counting; the stopper records why
    assert stop_rule(trainer(), 5, 0, early_stop="non_finite") == "non_finite"
    assert stop_rule(trainer(), 10, 0, early_stop="non_finite") == "non_finite"
    assert stop_rule(trainer(), 5, 0, early_stop="patience") == "patience"


def test_every_stop_rule_has_its_text() -> None:
    assert set(STOPPED_BY_TEXT) == set(STOP_RULES)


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
    assert progress.early_stop is None
    # an older checkpoint without the loops: the epoch index + 1; no stopper, no timer
    bare = checkpoint_progress({"epoch": 2, "global_step": 30, "callbacks": {}})
    assert (bare.epochs_trained, bare.epochs_without_improvement, bare.train_seconds) == (3, 0, 0)


@pytest.mark.parametrize(
    ("reason", "stopped_epoch", "expected"),
    [
        (4, 6, "non_finite"),  # Lightning's NON_FINITE_METRIC in the last epoch
        (3, 6, "patience"),  # PATIENCE_EXHAUSTED
        (3, 4, None),  # stopped at epoch 5, then resumed and trained on: no longer the reason
        (0, 0, None),  # NOT_STOPPED
    ],
)
def test_checkpoint_progress_takes_the_stoppers_reason_for_its_last_epoch_only(
    reason: int, stopped_epoch: int, expected: str | None
) -> None:
    stopper = {"wait_count": 0, "stopped_epoch": stopped_epoch, "stopping_reason": reason}
    state = {
        "epoch": 6,
        "global_step": 70,
        "loops": {"fit_loop": {"epoch_progress": {"current": {"processed": 7}}}},
        "callbacks": {"FinalPhaseEarlyStopping{}": stopper},
    }
    assert checkpoint_progress(state).early_stop == expected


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


def _train(cache: Path, run_dir: Path, *settings: str) -> Path:
    config = resolve_config(
        kind="student", overrides=[*QUICK, *settings], flags={"data.cache": str(cache)}
    )
    return train(config, run_dir).run_dir


@pytest.fixture(scope="module")
def finished_run(cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three epochs, early stopping off: stopped by the ceiling."""
    run_dir = tmp_path_factory.mktemp("runs") / "experiment" / "student"
    return _train(cache, run_dir, "trainer.epochs=3", "trainer.patience=0", "seed=5")


def _validations(run_dir: Path) -> pd.Series:
    log = pd.read_csv(run_dir / METRICS_LOG)
    rows = log[log["val/rmse_horizons"].notna()]
    return pd.Series(rows["val/rmse_horizons"].to_numpy(), index=rows["epoch"].to_numpy())


def test_a_run_stopped_by_its_patience_reads_back(cache: Path, tmp_path: Path) -> None:
    """A learning rate of 1e-30 leaves the weights as they are (below float32's resolution),
    so the validation never improves after the first one of the final phase (epoch 2) and
    patience 1 ends the run after epoch 3, whatever the machine."""
    run = _train(
        cache,
        tmp_path / "run",
        "optim.lr=1e-30",
        "optim.lr_min=1e-31",
        "trainer.epochs=6",
        "trainer.patience=1",
    )
    validations = _validations(run)
    assert list(validations.index) == [0, 1, 2] and validations.nunique() == 1
    status = read_run_status(run)
    assert (status.epochs_trained, status.epochs_without_improvement) == (3, 1)
    assert status.patience == 1 and status.stopped_by == "patience"
    assert status.best_epoch == 1  # the first of equal values, as the best checkpoint keeps
    assert status.best_val_m == pytest.approx(validations.iloc[0])


def test_runs_stopped_by_a_step_limit_and_a_time_budget(cache: Path, tmp_path: Path) -> None:
    # 4 steps of 3-batch epochs: cut inside epoch 2, which counts as trained
    steps = read_run_status(
        _train(cache, tmp_path / "steps", "trainer.epochs=5", "trainer.max_steps=4")
    )
    assert steps.stopped_by == "max_steps" and steps.epochs_trained == 2
    # a budget of 6 ms is used up by the first batch
    timed = read_run_status(
        _train(cache, tmp_path / "time", "trainer.epochs=5", "trainer.max_time_min=0.0001")
    )
    assert timed.stopped_by == "max_time" and timed.epochs_trained < 5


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
    validations = _validations(finished_run)
    assert lines[1].split()[:7] == [
        "runs/student-none/seed5-0123",
        "student/none",
        "5",
        "3/3",
        f"{validations.min():.4f}",
        str(int(validations.idxmin()) + 1),
        "0/-",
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


def test_a_run_without_a_checkpoint_yet(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "starting"
    (run / "logs").mkdir(parents=True)
    shutil.copy(finished_run / "config.yaml", run / "config.yaml")
    status = read_run_status(run)
    assert (status.epochs_trained, status.best_epoch, status.best_val_m) == (0, None, None)
    assert status.stopped_by is None and status.checkpoint_age_s is None
    assert main(["runs", str(run)]) == 0
    row = capsys.readouterr().out.splitlines()[1]
    assert row.split()[:4] == ["starting", "student/none", "5", "0/3"]
    assert row.endswith("unfinished (no checkpoint yet)")


def test_runs_dot_inside_a_run_and_absolute_json_paths(
    finished_run: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.chdir(finished_run)
    assert main(["runs", "."]) == 0
    assert capsys.readouterr().out.splitlines()[1].split()[0] == finished_run.name
    assert main(["runs", ".", "--json"]) == 0
    (record,) = json.loads(capsys.readouterr().out)
    assert record["run_dir"] == str(finished_run.resolve())


def test_a_folder_named_partial_is_searched(finished_run: Path, tmp_path: Path) -> None:
    """Only folders *below* DIR that are being copied are left out, not DIR itself."""
    run = tmp_path / "old.partial" / "run"
    shutil.copytree(finished_run, run)
    assert find_run_dirs(tmp_path / "old.partial") == [run]


def _reject_constant(name: str) -> float:
    raise AssertionError(f"not strict JSON: {name}")


def test_a_non_finite_validation_is_strict_json_null(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    log = pd.read_csv(run / METRICS_LOG)
    extra = {column: float("nan") for column in log.columns}
    last_epoch = int(log["epoch"].max())
    extra.update({"epoch": last_epoch + 1, "step": int(log["step"].max()) + 1, "val/rmse": 2.0})
    extra["val/rmse_horizons"] = float("inf")
    pd.concat([log, pd.DataFrame([extra])]).to_csv(run / METRICS_LOG, index=False)
    status = read_run_status(run)
    assert status.last_val_m == math.inf
    assert status.best_val_m == pytest.approx(_validations(finished_run).min())
    assert main(["runs", str(run), "--json"]) == 0
    (record,) = json.loads(capsys.readouterr().out, parse_constant=_reject_constant)
    assert record["last_val_m"] is None and record["patience"] is None


def test_an_unreadable_log_is_skipped_and_none_readable_is_an_error(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    (run / METRICS_LOG).write_text("")  # caught while the logger rewrites it
    assert main(["runs", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert f"warning: skipped {run}" in captured.err
    assert "none of its 1 runs could be read" in captured.err
