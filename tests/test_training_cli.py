"""``hltp train``: a teacher, a student from it, resume, and one-line errors with exit code 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from _training_cache import QUICK_TRAIN_FLAGS, TINY_TEACHER_FLAGS, make_cache
from hltp.cli.main import main

QUICK = QUICK_TRAIN_FLAGS
TINY_TEACHER = TINY_TEACHER_FLAGS


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cli")
    cache = make_cache(root / "data")
    teacher = root / "teacher"
    assert (
        main(
            ["train", "teacher", "--data", str(cache), "--out", str(teacher), *QUICK, *TINY_TEACHER]
        )
        == 0
    )
    return {"root": root, "cache": cache, "teacher": teacher}


def test_teacher_then_student_from_the_teacher_run_dir(runs, capsys: pytest.CaptureFixture) -> None:
    student = runs["root"] / "student"
    code = main(
        [
            "train",
            "student",
            "--data",
            str(runs["cache"]),
            "--out",
            str(student),
            "--teacher",
            str(runs["teacher"]),
            *QUICK,
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "hltp train student: done" in out and "val/rmse" in out
    assert f"best model:  {student / 'best.safetensors'}" in out
    assert (student / "best.safetensors").is_file() and (student / "loss_curves.png").is_file()
    # resume the finished run for one more epoch
    assert (
        main(
            [
                "train",
                "student",
                "--out",
                str(student),
                "--resume",
                "--epochs",
                "2",
                "--patience",
                "6",
                "--no-progress",
            ]
        )
        == 0
    )
    saved = (student / "config.yaml").read_text()
    assert "epochs: 2" in saved and "patience: 6" in saved


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "teacher", "--out", "{root}/x"], "--data DIR is required"),
        (["train", "student", "--data", "{cache}", "--out", "{root}/x"], "needs --teacher CKPT"),
        (
            ["train", "teacher", "--data", "{cache}", "--out", "{root}/x", "--teacher", "t"],
            "--teacher is for students",
        ),
        (["train", "teacher", "--data", "{cache}", "--out", "{teacher}"], "already holds a run"),
        (
            ["train", "teacher", "--out", "{teacher}", "--resume", "--set", "optim.lr=1"],
            "drop --set",
        ),
        (
            ["train", "student", "--out", "{teacher}", "--resume"],
            "holds a teacher run, not a student run",
        ),
        (["train", "teacher", "--out", "{root}/none", "--resume"], "nothing to resume"),
        (
            [
                "train",
                "teacher",
                "--data",
                "{cache}",
                "--out",
                "{root}/x",
                "--set",
                "optim.speed=2",
            ],
            "unknown config key 'speed'",
        ),
        (
            [
                "train",
                "student",
                "--data",
                "{cache}",
                "--out",
                "{root}/x",
                "--teacher",
                "{root}/missing.safetensors",
            ],
            "checkpoint not found",
        ),
        (["train", "teacher", "--data", "{root}/no-cache", "--out", "{root}/y"], "no-cache"),
    ],
)
def test_errors_are_one_line_with_exit_code_2(
    runs, capsys: pytest.CaptureFixture, args, message
) -> None:
    args = [a.format(root=runs["root"], cache=runs["cache"], teacher=runs["teacher"]) for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hltp train: error: ") and "\n" not in err
    assert message in err


# ----------------------------------------------------------------- reliability of runs


def _one_line_error(capsys: pytest.CaptureFixture, command: str = "train") -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hltp {command}: error: "), err
    assert "\n" not in err
    assert "Traceback" not in err
    return err


def test_a_failed_train_leaves_nothing_and_the_retry_runs(
    runs, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "r"
    assert (
        main(["train", "teacher", "--data", str(tmp_path / "not_a_cache"), "--out", str(run)]) == 2
    )
    _one_line_error(capsys)
    assert not run.exists()
    # an empty folder the user made is kept, and stays empty
    run.mkdir()
    assert (
        main(["train", "teacher", "--data", str(tmp_path / "not_a_cache"), "--out", str(run)]) == 2
    )
    assert run.is_dir()
    assert list(run.iterdir()) == []
    # the retry with the right data is not refused
    code = main(
        ["train", "teacher", "--data", str(runs["cache"]), "--out", str(run), *QUICK, *TINY_TEACHER]
    )
    assert code == 0
    assert (run / "checkpoints" / "last.ckpt").is_file()


@pytest.mark.parametrize(
    ("setup", "extra", "message"),
    [
        ("file", [], "is a file"),
        ("unrelated", [], "holds other files (notes.txt)"),
        ("none", ["--set", "trainer.precision=banana"], "trainer.precision: expected one of"),
        ("none", ["--set", "optim.lr=.nan"], "optim.lr: must be > 0 and finite, got nan"),
        ("none", ["--set", "optim.lr=inf"], "optim.lr: must be > 0 and finite, got inf"),
    ],
)
def test_train_refuses_bad_run_folders_and_settings(
    runs, tmp_path: Path, capsys: pytest.CaptureFixture, setup: str, extra: list, message: str
) -> None:
    run = tmp_path / "r"
    if setup == "file":
        run.write_text("not a folder")
    elif setup == "unrelated":
        run.mkdir()
        (run / "notes.txt").write_text("mine")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert main(["train", "teacher", "--data", str(runs["cache"]), "--out", str(run), *extra]) == 2
    assert message in _one_line_error(capsys)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_a_gpu_asked_for_without_one_is_one_line(
    runs, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA GPU")
    run = tmp_path / "r"
    args = ["train", "teacher", "--data", str(runs["cache"]), "--out", str(run)]
    assert main([*args, "--accelerator", "gpu"]) == 2
    assert "no CUDA GPU" in _one_line_error(capsys)
    assert not run.exists()


def test_a_corrupt_last_checkpoint_is_refused_on_resume(
    runs, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(runs["teacher"], run)
    last = run / "checkpoints" / "last.ckpt"
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])
    config_before = (run / "config.yaml").read_bytes()
    assert main(["train", "teacher", "--out", str(run), "--resume", "--no-progress"]) == 2
    assert "not a readable training checkpoint" in _one_line_error(capsys)
    assert (run / "config.yaml").read_bytes() == config_before


def test_short_run_reports_no_validation_and_resumes_from_another_folder(
    runs, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    shutil.copytree(runs["cache"], tmp_path / "cache")
    monkeypatch.chdir(tmp_path)
    args = ["train", "teacher", "--data", "cache", "--out", "run", *QUICK, *TINY_TEACHER]
    every_step = ["--set", "trainer.checkpoint_every_n_steps=1"]
    assert main([*args, *every_step, "--max-steps", "1"]) == 0
    out = capsys.readouterr().out
    assert "no validation ran" in out
    assert "last validation" not in out
    assert "best model:  none" in out
    assert "best.safetensors" not in out
    assert not (tmp_path / "run" / "best.safetensors").exists()
    assert f"cache: {tmp_path / 'cache'}" in (tmp_path / "run" / "config.yaml").read_text()
    # --resume from another working directory finds the cache and finishes the epoch
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    resume = ["train", "teacher", "--out", str(tmp_path / "run"), "--resume", "--no-progress"]
    code = main([*resume, "--max-steps", "2"])  # the epoch has 2 steps (limit_train_batches)
    assert code == 0
    out = capsys.readouterr().out
    assert "last validation: val/" in out
    assert f"best model:  {tmp_path / 'run' / 'best.safetensors'}" in out


def test_interrupt_before_the_first_checkpoint_exits_130_and_leaves_nothing(
    runs, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hltp.training import trainer

    def interrupt(self, *args, **kwargs) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer.LastCheckpoint, "on_train_batch_end", interrupt)
    run = tmp_path / "r"
    args = ["train", "teacher", "--data", str(runs["cache"]), "--out", str(run), *QUICK]
    assert main([*args, *TINY_TEACHER]) == 130
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == (
        "hltp train: interrupted: stopped before the first checkpoint: nothing to resume, "
        "run it again"
    )
    assert not run.exists()


@pytest.mark.slow
def test_sigint_during_training_exits_130_and_says_how_to_resume(runs, tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    run = tmp_path / "r"
    src = Path(__file__).resolve().parents[1] / "src"
    env = {**os.environ, "PYTHONPATH": f"{src}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    command = [sys.executable, "-m", "hltp.cli.main", "train", "teacher"]
    command += ["--data", str(runs["cache"]), "--out", str(run), *QUICK, *TINY_TEACHER]
    command += ["--epochs", "10000", "--set", "trainer.checkpoint_every_n_steps=1"]
    # early stopping off: a tiny run can otherwise stop on its own before the signal arrives
    command += ["--set", "trainer.patience=0"]
    # a shell starts background jobs with SIGINT ignored, and the child would inherit that;
    # give it the default disposition, as a terminal's foreground job has
    proc = subprocess.Popen(
        command,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    last = run / "checkpoints" / "last.ckpt"
    deadline = time.monotonic() + 120
    while not last.is_file() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert last.is_file(), proc.communicate(timeout=60)
    try:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:  # never leave the run behind
            proc.kill()
            proc.communicate()
    text = err.decode()
    assert proc.returncode == 130, text
    assert "Traceback" not in text
    assert (
        f"hltp train: interrupted: the last checkpoint is {last}; continue with: "
        f"hltp train teacher --out {run} --resume"
    ) in text
    assert last.is_file()
