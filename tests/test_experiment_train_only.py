"""Sharing an experiment's training between processes: ``--train-only`` trains the chosen
models and writes no tables, the full run afterwards reuses them, and a run folder is trained
by one process at a time (its lock)."""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import shutil
import signal
import socket
import threading
from pathlib import Path

import pytest

from _training_cache import make_cache, quick_experiment_args
from hltp.cli.main import main
from hltp.errors import ConfigError
from hltp.experiments.run_lock import lock_path, run_lock
from hltp.experiments.runner import chosen_models
from hltp.experiments.runs import DONE_NAME, Schedule, train_or_reuse
from hltp.experiments.specs import EXPERIMENT_MODELS, VARIANTS
from hltp.samples.cache import SampleCache

HOST = socket.gethostname()


def _hold(run_dir: Path, held, release) -> None:  # type: ignore[no-untyped-def]
    """In a child process: take the lock, say so, hold it until told to let go."""
    with run_lock(run_dir):
        held.set()
        release.wait(30)
        (run_dir.parent / "child-done").write_text("yes")


def _child(run_dir: Path):  # type: ignore[no-untyped-def]
    context = multiprocessing.get_context("fork")
    held, release = context.Event(), context.Event()
    child = context.Process(target=_hold, args=(run_dir, held, release))
    child.start()
    assert held.wait(30), "the child did not take the lock"
    return child, release


def test_run_lock_is_held_within_and_removed_after(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "student" / "seed0-abc"
    with run_lock(run_dir):
        lock = lock_path(run_dir)
        assert lock == tmp_path / "runs" / "student" / ".seed0-abc.lock"
        assert lock.read_text().split() == [str(os.getpid()), HOST]
    assert not lock.exists()
    with pytest.raises(RuntimeError), run_lock(run_dir):  # released on errors too
        raise RuntimeError("training failed")
    assert not lock.exists()


def test_a_second_process_waits_for_the_holder(tmp_path: Path) -> None:
    run_dir = tmp_path / "seed0-abc"
    child, release = _child(run_dir)
    said: list[str] = []
    threading.Timer(0.5, release.set).start()  # the holder finishes half a second later
    with run_lock(run_dir, on_wait=said.append):
        # taken only after the holder had finished its work and let go
        assert (tmp_path / "child-done").read_text() == "yes"
        assert lock_path(run_dir).read_text().split()[0] == str(os.getpid())
    child.join(30)
    assert said == [f"waiting for {run_dir}, which process {child.pid} {HOST} is training"]


def test_a_killed_holder_leaves_no_lock_behind(tmp_path: Path) -> None:
    run_dir = tmp_path / "seed0-abc"
    child, _ = _child(run_dir)
    os.kill(child.pid, signal.SIGKILL)  # no clean-up runs: the file stays, the lock goes
    child.join(30)
    assert lock_path(run_dir).is_file()
    said: list[str] = []
    with run_lock(run_dir, on_wait=said.append):
        assert lock_path(run_dir).read_text().split()[0] == str(os.getpid())
    assert said == []  # taken at once
    assert not (tmp_path / "child-done").exists()


def test_chosen_models() -> None:
    assert chosen_models("distillation", ()) == EXPERIMENT_MODELS["distillation"]
    assert chosen_models("distillation", ("student-none",)) == ("student-none",)
    assert chosen_models("distillation", ("teacher", "student")) == ("teacher", "student")
    # components trains the teacher ablations B and C for its students B and C
    assert chosen_models("components", ("teacher-B",)) == ("teacher-B",)
    with pytest.raises(ConfigError, match="cs-lstm: not a model that the distillation"):
        chosen_models("distillation", ("cs-lstm",))
    with pytest.raises(ConfigError, match="cv: not a model"):  # nothing to train
        chosen_models("distillation", ("cv",))
    with pytest.raises(ConfigError, match="teacher: not a model"):  # given with --teacher
        chosen_models("distillation", ("teacher",), teacher_given=True)


def test_every_experiment_lists_its_models() -> None:
    from hltp.experiments import EXPERIMENTS

    assert set(EXPERIMENT_MODELS) == set(EXPERIMENTS)
    for names in EXPERIMENT_MODELS.values():
        assert all(name in VARIANTS for name in names)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("train-only"))


def test_a_run_trained_meanwhile_by_another_process_is_reused(
    cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The finished marker is checked again once the lock is taken: the process that waited
    for another one reuses what that one trained instead of training it again."""
    from hltp.experiments import runs as runs_module

    summary = SampleCache.open(cache).summary
    said: list[str] = []

    def cs_lstm(root: Path):  # type: ignore[no-untyped-def]
        return train_or_reuse(
            VARIANTS["cs-lstm"],
            0,
            cache_dir=cache,
            data_summary=summary,
            runs_root=root,
            schedule=Schedule(quick=True, accelerator="cpu"),
            report=said.append,
        )

    elsewhere = cs_lstm(tmp_path / "elsewhere")
    target = tmp_path / "here" / "cs-lstm" / elsewhere.run_dir.name
    real_lock = runs_module.run_lock

    @contextlib.contextmanager
    def finished_while_waiting(run_dir: Path, **kwargs):  # type: ignore[no-untyped-def]
        assert run_dir == target
        shutil.copytree(elsewhere.run_dir, run_dir)  # what the other process left
        with real_lock(run_dir, **kwargs):
            yield

    monkeypatch.setattr(runs_module, "run_lock", finished_while_waiting)
    said.clear()
    reused = cs_lstm(tmp_path / "here")
    assert reused.reused and reused.run_dir == target
    assert said == [f"cs-lstm seed 0: reused {target}, trained meanwhile by another process"]


def _args(cache: Path, out: Path, *extra: str) -> list[str]:
    return quick_experiment_args("distillation", cache, out, *extra)


@pytest.mark.slow
def test_train_only_then_the_experiment_reuses_the_runs(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(_args(cache, tmp_path, "--train-only", "--models", "student-none")) == 0
    captured = capsys.readouterr()
    assert "trained (--train-only: no tables written)" in captured.out
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["student-none"]
    (none_run,) = (tmp_path / "runs" / "student-none").iterdir()
    assert json.loads((none_run / DONE_NAME).read_text())["variant"] == "student-none"
    assert not list(tmp_path.glob("distillation*"))
    # all of its models: the teacher and the distilled students trained, the other reused
    assert main(_args(cache, tmp_path, "--train-only")) == 0
    log = capsys.readouterr().err
    assert f"student-none seed 0: reused {none_run}" in log
    for name in ("teacher", "student-F", "student"):
        assert f"{name} seed 0: training" in log
    assert not list(tmp_path.glob("distillation*"))
    assert not list((tmp_path / "runs").glob("*/.*.lock"))
    # the experiment itself trains nothing more
    assert main(_args(cache, tmp_path)) == 0
    log = capsys.readouterr().err
    assert "training" not in log and log.count(": reused ") == 4
    assert (tmp_path / "distillation.md").is_file()


def test_train_only_refuses_what_it_cannot_train(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(_args(cache, tmp_path, "--train-only", "--models", "student,cs-lstm")) == 2
    err = capsys.readouterr().err
    assert "--models: cs-lstm: not a model that the distillation experiment trains" in err
    assert main(_args(cache, tmp_path, "--models", "student")) == 2
    assert "--models: only with --train-only" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
