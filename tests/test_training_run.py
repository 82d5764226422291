"""End-to-end training on a tiny synthetic cache: outputs, schedule, determinism, resume."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pandas as pd
import pytest
import torch
from safetensors.torch import load_file

import hltp
from _training_cache import make_cache
from hltp.errors import ConfigError
from hltp.training import trainer as trainer_lib
from hltp.training.checkpoint import load_model
from hltp.training.config import load_config, resolve_config
from hltp.training.sessions import read_sessions
from hltp.training.trainer import resume, train

TINY_TEACHER = [
    "model.overrides.embed_size=32",
    "model.overrides.transformer_ff=64",
    "model.overrides.surround_channels=[8, 16]",
    "model.overrides.transformer_heads=2",
]
QUICK = [
    "data.batch_size=16",
    "data.eval_batch_size=64",
    "trainer.limit_train_batches=3",
    "trainer.limit_val_batches=1",
    "trainer.epochs=2",
    "trainer.log_every_n_steps=1",
    "trainer.progress_bar=false",
    "trainer.accelerator=cpu",
    "loss.pretrain_epochs=1",
    "optim.restart_epochs=1",
]
"""Two epochs of three batches of 16 scenes: MSE phase, then NLL phase."""


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("data"))


@pytest.fixture(scope="module")
def teacher_run(cache: Path, tmp_path_factory: pytest.TempPathFactory):
    config = resolve_config(
        kind="teacher", overrides=QUICK + TINY_TEACHER, flags={"data.cache": str(cache)}
    )
    return train(config, tmp_path_factory.mktemp("runs") / "teacher")


def student_config(cache: Path, teacher: Path, *extra: str, kind: str = "student"):
    return resolve_config(
        kind=kind,
        overrides=QUICK + list(extra),
        flags={"data.cache": str(cache), "distill.teacher": str(teacher)},
    )


def metrics(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "logs" / "metrics.csv")


def train_rows(run_dir: Path) -> pd.DataFrame:
    frame = metrics(run_dir)
    return frame[frame["train/loss"].notna()].reset_index(drop=True)


def test_a_teacher_run_writes_config_checkpoints_logs_and_curves(teacher_run, cache: Path) -> None:
    run = teacher_run.run_dir
    for name in (
        "config.yaml",
        "best.safetensors",
        "last.safetensors",
        "checkpoints/best.ckpt",
        "checkpoints/last.ckpt",
        "logs/metrics.csv",
        "loss_curves.png",
        "sessions.jsonl",
    ):
        assert (run / name).is_file(), name
    assert load_config(run / "config.yaml") == teacher_run.config
    assert (run / "loss_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded = load_model(teacher_run.best)
    assert loaded.kind == "teacher" and loaded.history_steps == 16
    summary = __import__("json").loads((cache / "summary.json").read_text())
    assert loaded.meta["data"]["samples"] == summary["samples"]
    assert loaded.meta["training"]["config"]["kind"] == "teacher"
    val = metrics(run)[lambda f: f["val/rmse"].notna()]
    assert list(val["epoch"]) == [0, 1]
    assert teacher_run.metrics["val/rmse"] == pytest.approx(val["val/rmse"].iloc[-1])


def test_mse_pretraining_then_nll_multitask(teacher_run) -> None:
    rows = train_rows(teacher_run.run_dir)
    first, second = rows[rows["epoch"] == 0], rows[rows["epoch"] == 1]
    assert len(first) == 3 and len(second) == 3
    np.testing.assert_allclose(first["train/track_coordinate"], first["train/mse"], rtol=1e-6)
    np.testing.assert_allclose(
        second["train/track_coordinate"], second["train/nll"] + second["train/mse"], rtol=1e-5
    )
    np.testing.assert_allclose(
        rows["train/loss"], rows["train/track_coordinate"] + rows["train/maneuver_ce"], rtol=1e-5
    )


def test_cosine_warm_restarts_from_1e3_towards_1e5_at_the_phase_switch(teacher_run) -> None:
    lr = train_rows(teacher_run.run_dir)["lr"].to_numpy()
    t0 = 3  # one epoch of three steps per cycle
    expected = [1e-5 + (1e-3 - 1e-5) * (1 + np.cos(np.pi * (s % t0) / t0)) / 2 for s in range(6)]
    np.testing.assert_allclose(lr, expected, rtol=1e-6)
    assert lr[0] == pytest.approx(1e-3) and lr[3] == pytest.approx(1e-3)  # restart = NLL phase


def test_a_warm_up_ramps_every_cycle_from_lr_min(cache: Path, tmp_path: Path) -> None:
    config = resolve_config(
        kind="teacher",
        overrides=[*QUICK, *TINY_TEACHER, "optim.restart_warmup_epochs=0.5"],
        flags={"data.cache": str(cache)},
    )
    lr = train_rows(train(config, tmp_path / "warm").run_dir)["lr"].to_numpy()
    # 3 steps a cycle, round(0.5 * 3) = 2 of them the ramp: 1e-5, half-way, then 1e-3
    one_cycle = [1e-5, 1e-5 + (1e-3 - 1e-5) / 2, 1e-3]
    np.testing.assert_allclose(lr, one_cycle * 2, rtol=1e-6)


def test_a_student_distils_from_the_teacher_checkpoint(
    teacher_run, cache: Path, tmp_path: Path
) -> None:
    result = train(student_config(cache, teacher_run.best), tmp_path / "student")
    rows = train_rows(result.run_dir)
    for column in (
        "train/distill_maneuver",
        "train/distill_coordinate",
        "kdm/sigma_1",
        "kdm/sigma_2",
        "kdm/sigma_t",
        "kdm/sigma_d",
    ):
        assert rows[column].notna().all(), column
    assert (rows["train/distill_coordinate"] > 0).all()
    assert not np.allclose(rows["kdm/sigma_t"].iloc[-1], 1.0)  # the uncertainties learn
    loaded = load_model(result.best)
    assert loaded.kind == "student" and loaded.history_steps == 8
    assert loaded.meta["training"]["teacher"] == str(teacher_run.best)


def test_a_student_without_a_teacher_has_no_distillation_terms(cache: Path, tmp_path: Path) -> None:
    config = resolve_config(
        kind="student",
        overrides=[*QUICK, "distill.modulation=none"],
        flags={"data.cache": str(cache)},
    )
    result = train(config, tmp_path / "alone")
    rows = train_rows(result.run_dir)
    assert "train/distill_coordinate" not in rows.columns
    assert not any(c.startswith("kdm/") for c in rows.columns)
    assert rows["train/loss"].notna().all()
    loaded = load_model(result.best)
    assert loaded.kind == "student" and loaded.meta["training"]["teacher"] is None


def test_a_teacher_with_modulation_none_is_refused(teacher_run, cache: Path) -> None:
    with pytest.raises(ConfigError, match="without a teacher"):
        student_config(cache, teacher_run.best, "distill.modulation=none")


def test_same_seed_same_numbers_other_seed_other_numbers(
    teacher_run, cache: Path, tmp_path: Path
) -> None:
    runs = [
        train(
            student_config(cache, teacher_run.best, "model.overrides.dropout=0.2", f"seed={seed}"),
            tmp_path / f"run{i}",
        )
        for i, seed in enumerate([5, 5, 6])
    ]
    losses = [train_rows(r.run_dir)["train/loss"].to_numpy() for r in runs]
    np.testing.assert_array_equal(losses[0], losses[1])
    assert not np.array_equal(losses[0], losses[2])
    weights = [load_file(str(r.last)) for r in runs]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert runs[0].metrics == runs[1].metrics


class _Crash(pl.Callback):
    def __init__(self, at_step: int) -> None:
        self.at_step = at_step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.at_step:
            raise RuntimeError("simulated crash")


_BUILD_TRAINER = trainer_lib.build_trainer


def _crash_at(monkeypatch: pytest.MonkeyPatch, step: int | None) -> None:
    """Make the next runs crash before optimizer step ``step`` (None: no crash)."""

    def crashing(*args, **kwargs):
        built = _BUILD_TRAINER(*args, **kwargs)
        built.callbacks.append(_Crash(at_step=step))
        return built

    monkeypatch.setattr(trainer_lib, "build_trainer", _BUILD_TRAINER if step is None else crashing)


def _crash_test_config(cache: Path, teacher: Path):
    return student_config(
        cache, teacher, "model.overrides.dropout=0.2", "trainer.checkpoint_every_n_steps=2"
    )


def test_resume_after_a_crash_mid_epoch_gives_the_uninterrupted_numbers(
    teacher_run, cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = _crash_test_config(cache, teacher_run.best)
    reference = train(config, tmp_path / "uninterrupted")
    _crash_at(monkeypatch, 5)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(config, tmp_path / "crashed")
    _crash_at(monkeypatch, None)
    saved = torch.load(tmp_path / "crashed" / "checkpoints" / "last.ckpt", weights_only=True)
    assert saved["global_step"] == 4 and saved["epoch"] == 1  # mid-epoch 1 (steps 3, 4, 5)

    resumed = resume(tmp_path / "crashed")
    ref_w, res_w = load_file(str(reference.last)), load_file(str(resumed.last))
    assert all(torch.equal(ref_w[k], res_w[k]) for k in ref_w)
    assert resumed.metrics == reference.metrics
    rows = train_rows(resumed.run_dir)
    assert list(rows["step"]) == list(range(6))  # each step logged once, earlier rows kept
    np.testing.assert_array_equal(rows["train/loss"], train_rows(reference.run_dir)["train/loss"])


def test_a_resumed_run_that_crashes_keeps_its_whole_log_for_the_next_resume(
    teacher_run, cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A resume that crashes too must not lose the rows logged before the first resume."""
    config = _crash_test_config(cache, teacher_run.best)
    reference = train(config, tmp_path / "uninterrupted")
    run = tmp_path / "crashed"
    _crash_at(monkeypatch, 3)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(config, run)  # last checkpoint: step 2
    _crash_at(monkeypatch, 5)
    with pytest.raises(RuntimeError, match="simulated crash"):
        resume(run)  # last checkpoint: step 4
    after_second_crash = train_rows(run)
    assert list(after_second_crash["step"]) == list(range(5))  # steps 0-1 before the resume kept
    _crash_at(monkeypatch, None)
    resumed = resume(run)
    rows = train_rows(resumed.run_dir)
    assert list(rows["step"]) == list(range(6))
    np.testing.assert_array_equal(rows["train/loss"], train_rows(reference.run_dir)["train/loss"])
    assert not (run / "logs" / ".metrics.before-resume.csv").exists()
    # three sessions (start, two resumes), each with the threads and versions it ran with
    sessions = read_sessions(run)
    assert [s["session"] for s in sessions] == ["start", "resume", "resume"]
    assert all(s["threads"] == torch.get_num_threads() for s in sessions)
    assert {s["torch"] for s in sessions} == {torch.__version__}
    assert {s["hltp"] for s in sessions} == {hltp.__version__}


def test_resume_can_extend_the_epochs(teacher_run, cache: Path, tmp_path: Path) -> None:
    config = student_config(cache, teacher_run.best, "trainer.epochs=1", kind="student-s")
    train(config, tmp_path / "run")
    extended = resume(tmp_path / "run", trainer_overrides={"epochs": 2})
    assert extended.config.trainer.epochs == 2
    assert load_config(tmp_path / "run" / "config.yaml").trainer.epochs == 2
    assert list(metrics(tmp_path / "run")[lambda f: f["val/rmse"].notna()]["epoch"]) == [0, 1]


def test_a_copied_run_resumes_with_its_best_score_and_a_longer_patience(
    teacher_run, cache: Path, tmp_path: Path
) -> None:
    """A run folder copied elsewhere and continued with more epochs and more patience keeps
    its best score (Lightning forgets it when the checkpoint folder moved, and the first
    validation would then overwrite best.safetensors) and takes the new patience (Lightning's
    early-stopping state would restore the old one)."""
    config = student_config(cache, teacher_run.best, "trainer.epochs=1", kind="student-s")
    train(config, tmp_path / "run")
    copy = tmp_path / "elsewhere" / "run"
    shutil.copytree(tmp_path / "run", copy)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resume(copy, trainer_overrides={"epochs": 3, "patience": 6})
    assert not [w for w in caught if "dirpath has changed" in str(w.message)]
    saved = torch.load(copy / "checkpoints" / "last.ckpt", weights_only=False)["callbacks"]
    best = next(v for k, v in saved.items() if k.startswith("BestCheckpoint"))
    stopper = next(v for k, v in saved.items() if k.startswith("FinalPhaseEarlyStopping"))
    validations = metrics(copy)["val/rmse_horizons"].dropna()
    assert len(validations) == 3
    assert float(best["best_model_score"]) == pytest.approx(float(validations.min()))
    assert Path(best["best_model_path"]).parent == (copy / "checkpoints").resolve()
    assert stopper["patience"] == 6
    assert load_config(copy / "config.yaml").trainer.patience == 6


def test_a_step_checkpoint_on_an_epochs_last_batch_resumes_twice_without_repeating(
    teacher_run, cache: Path, tmp_path: Path
) -> None:
    """When a step checkpoint falls on the last batch of an epoch, it used to stand for the
    epoch's end (the save after validation was skipped as the same step): a resume from it
    skipped that epoch's validation and left the epoch counters one behind, and a second
    resume trained the last epoch again."""
    config = student_config(
        cache,
        teacher_run.best,
        "trainer.epochs=1",
        "trainer.limit_train_batches=2",
        "trainer.checkpoint_every_n_steps=2",
        kind="student-s",
    )
    run = tmp_path / "run"
    train(config, run)
    resume(run, trainer_overrides={"epochs": 2})
    resume(run, trainer_overrides={"epochs": 3})
    frame = metrics(run)
    assert list(frame["epoch"][frame["val/rmse_horizons"].notna()]) == [0, 1, 2]
    assert list(train_rows(run)["step"]) == list(range(6))
    saved = torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)
    assert saved["global_step"] == 6
    assert saved["loops"]["fit_loop"]["epoch_progress"]["total"]["started"] == 3


def test_a_new_run_refuses_an_existing_run_dir(teacher_run, cache: Path) -> None:
    from hltp.errors import CheckpointError, ConfigError

    with pytest.raises(ConfigError, match="already holds a run"):
        train(teacher_run.config, teacher_run.run_dir)
    with pytest.raises(CheckpointError, match="nothing to resume"):
        resume(teacher_run.run_dir.parent / "nothing-here")
