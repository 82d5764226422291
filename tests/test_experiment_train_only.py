"""Sharing an experiment's training between processes: ``--train-only`` trains the chosen
models and writes no tables, the full run afterwards reuses them, and a run folder is trained
by one process at a time (its lock)."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest

from _training_cache import make_cache
from hltp.cli.main import main
from hltp.errors import ConfigError
from hltp.experiments.run_lock import holder_alive, lock_path, run_lock
from hltp.experiments.runner import chosen_models
from hltp.experiments.runs import DONE_NAME, Schedule, train_or_reuse
from hltp.experiments.specs import EXPERIMENT_MODELS, VARIANTS
from hltp.samples.cache import SampleCache

HOST = socket.gethostname()


def _dead_pid() -> int:
    """A PID no process has (the highest PIDs are free on any normal machine)."""
    for pid in range(4_194_000, 4_194_304):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            continue
    pytest.skip("no free PID found to stand for a process that has gone")


def test_holder_alive_by_hand() -> None:
    assert holder_alive(f"{os.getpid()} {HOST}")  # this process
    assert not holder_alive(f"{_dead_pid()} {HOST}")  # gone
    assert holder_alive(f"{_dead_pid()} another-host")  # cannot be checked from here
    assert not holder_alive("garbage")
    assert not holder_alive("")


def test_run_lock_is_held_within_and_removed_after(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "student" / "seed0-abc"
    with run_lock(run_dir):
        lock = lock_path(run_dir)
        assert lock == tmp_path / "runs" / "student" / ".seed0-abc.lock"
        assert lock.read_text().split() == [str(os.getpid()), HOST]
        with (
            pytest.raises(ConfigError, match="being trained by another process"),
            run_lock(run_dir),
        ):
            pass
        assert lock.is_file()  # the refused attempt left the holder's lock alone
    assert not lock.exists()
    with pytest.raises(RuntimeError), run_lock(run_dir):  # released on errors too
        raise RuntimeError("training failed")
    assert not lock.exists()


def test_a_lock_whose_process_has_gone_is_taken_over(tmp_path: Path) -> None:
    run_dir = tmp_path / "seed0-abc"
    lock_path(run_dir).write_text(f"{_dead_pid()} {HOST}\n")
    with run_lock(run_dir):
        assert lock_path(run_dir).read_text().split()[0] == str(os.getpid())
    assert not lock_path(run_dir).exists()


def test_chosen_models() -> None:
    assert chosen_models("distillation", ()) == EXPERIMENT_MODELS["distillation"]
    assert chosen_models("distillation", ("student-none",)) == ("student-none",)
    assert chosen_models("distillation", ("teacher", "student")) == ("teacher", "student")
    # components trains the teacher ablations B and C for its students B and C
    assert chosen_models("components", ("teacher-B",)) == ("teacher-B",)
    with pytest.raises(ConfigError, match="cs-lstm: not a model of the distillation experiment"):
        chosen_models("distillation", ("cs-lstm",))


def test_every_experiment_lists_its_models() -> None:
    from hltp.experiments import EXPERIMENTS

    assert set(EXPERIMENT_MODELS) == set(EXPERIMENTS)
    for names in EXPERIMENT_MODELS.values():
        assert all(name in VARIANTS for name in names)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("train-only"))


def test_a_run_locked_by_a_live_process_is_not_trained(cache: Path, tmp_path: Path) -> None:
    summary = SampleCache.open(cache).summary

    def cs_lstm():
        return train_or_reuse(
            VARIANTS["cs-lstm"],
            0,
            cache_dir=cache,
            data_summary=summary,
            runs_root=tmp_path,
            schedule=Schedule(quick=True, accelerator="cpu"),
        )

    trained = cs_lstm()
    lock = lock_path(trained.run_dir)
    assert not lock.exists()
    # the same run, not finished, with a live holder: refused, nothing touched
    (trained.run_dir / DONE_NAME).unlink()
    lock.write_text(f"{os.getpid()} {HOST}\n")
    before = (trained.run_dir / "best.safetensors").read_bytes()
    with pytest.raises(ConfigError, match=str(lock)):
        cs_lstm()
    assert (trained.run_dir / "best.safetensors").read_bytes() == before
    assert not (trained.run_dir / DONE_NAME).exists()


def _args(cache: Path, out: Path, *extra: str) -> list[str]:
    return [
        "experiment",
        "distillation",
        "--data",
        str(cache),
        "--out",
        str(out),
        "--quick",
        "--seeds",
        "0",
        "--accelerator",
        "cpu",
        *extra,
    ]


@pytest.mark.slow
def test_train_only_then_the_experiment_reuses_the_runs(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(_args(cache, tmp_path, "--train-only", "student-none")) == 0
    captured = capsys.readouterr()
    assert "trained (--train-only: no tables written)" in captured.out
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["student-none"]
    (none_run,) = (tmp_path / "runs" / "student-none").iterdir()
    assert json.loads((none_run / DONE_NAME).read_text())["variant"] == "student-none"
    assert not list(tmp_path.glob("distillation*"))
    assert not list((tmp_path / "runs" / "student-none").glob(".*.lock"))
    # the whole experiment afterwards: the teacher-free student is reused, the others trained
    assert main(_args(cache, tmp_path)) == 0
    log = capsys.readouterr().err
    assert f"student-none seed 0: reused {none_run}" in log
    assert "teacher seed 0: training" in log and "student seed 0: training" in log
    assert (tmp_path / "distillation.md").is_file()


def test_train_only_refuses_a_model_of_another_experiment(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(_args(cache, tmp_path, "--train-only", "student,cs-lstm")) == 2
    err = capsys.readouterr().err
    assert "--train-only: cs-lstm: not a model of the distillation experiment" in err
    assert not (tmp_path / "runs").exists()
