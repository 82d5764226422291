"""--threads: parsing, the idle-core default, and the CLI applying it."""

from __future__ import annotations

import argparse
import itertools
import os

import pytest
import torch

from hltp import runtime
from hltp.cli.main import COMPUTE_COMMANDS, build_parser, main
from hltp.errors import ConfigError


@pytest.mark.parametrize(
    ("text", "expected"), [("1", 1), ("4", 4), ("auto", "auto"), ("AUTO", "auto")]
)
def test_parse_threads(text, expected):
    assert runtime.parse_threads(text) == expected


@pytest.mark.parametrize("text", ["0", "-2", "two", ""])
def test_parse_threads_refuses(text):
    with pytest.raises(argparse.ArgumentTypeError, match="positive integer or 'auto'"):
        runtime.parse_threads(text)


def test_resolve_threads_refuses_a_bad_value_from_the_library():
    with pytest.raises(ConfigError, match="threads"):
        runtime.resolve_threads(0)


def _fake_stat(monkeypatch, samples, cores=2):
    """idle_cores reads (busy, total) twice: feed it these samples."""
    values = itertools.chain(samples)
    monkeypatch.setattr(runtime, "_busy_and_total", lambda stat: next(values))
    monkeypatch.setattr(runtime, "available_cores", lambda: cores)
    monkeypatch.setattr(runtime.os, "cpu_count", lambda: cores)
    monkeypatch.setattr(runtime.time, "sleep", lambda s: None)


@pytest.mark.parametrize(
    ("busy_delta", "expected"),
    [(0, 2), (40, 2), (50, 1), (100, 1), (200, 1)],  # of 200 jiffies on 2 cores
)
def test_idle_cores_subtracts_the_busy_cores(monkeypatch, busy_delta, expected):
    _fake_stat(monkeypatch, [(1000, 5000), (1000 + busy_delta, 5200)])
    assert runtime.idle_cores() == expected


def test_idle_cores_without_proc_stat_uses_every_core(monkeypatch):
    _fake_stat(monkeypatch, [None], cores=3)
    assert runtime.idle_cores() == 3


def test_busy_and_total_reads_a_proc_stat_file(tmp_path):
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 50 800 50 0 0 0 0 0\ncpu0 1 2 3 4\n")
    assert runtime._busy_and_total(stat) == (150, 1000)
    stat.write_text("garbage\n")
    assert runtime._busy_and_total(stat) is None


def test_every_compute_command_takes_threads():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name in COMPUTE_COMMANDS:
        options = {o for a in sub.choices[name]._actions for o in a.option_strings}
        assert "--threads" in options, name
    assert "--threads" not in {o for a in sub.choices["convert"]._actions for o in a.option_strings}


def test_cli_applies_threads_and_refuses_bad_ones(capsys):
    before = torch.get_num_threads()
    try:
        # evaluate of nothing fails after the threads are applied; the count is what we check
        main(["evaluate", "--threads", "1", "--baseline", "cv", "--data", "does-not-exist"])
        assert torch.get_num_threads() == 1
        with pytest.raises(SystemExit) as exc:
            main(["evaluate", "--threads", "0", "--baseline", "cv", "--data", "x"])
        assert exc.value.code == 2
        assert "positive integer or 'auto'" in capsys.readouterr().err
    finally:
        torch.set_num_threads(before)


def test_cli_leaves_the_openmp_wait_policy_to_the_user(monkeypatch):
    # forcing PASSIVE made training 1.35x and batch-1 inference 3-4x slower on an idle
    # 2-core machine (runtime's docstring); the CLI must not set it, and must keep the user's value
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    before = torch.get_num_threads()
    try:
        main(["evaluate", "--threads", "1", "--baseline", "cv", "--data", "does-not-exist"])
        assert "OMP_WAIT_POLICY" not in os.environ
        monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
        main(["evaluate", "--threads", "1", "--baseline", "cv", "--data", "does-not-exist"])
        assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    finally:
        torch.set_num_threads(before)


def test_cli_prints_its_own_warnings_as_one_line(tmp_path, capsys):
    # a valid schedule that works against itself: warned before training starts, as
    # "hltp train: warning: ...", without a source location; the missing cache still fails
    code = main(
        [
            "train", "teacher", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "run"),
            "--set", "trainer.patience=2", "--set", "optim.restart_epochs=3",
        ]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    warning_lines = [line for line in err.splitlines() if "warning" in line]
    assert len(warning_lines) == 1
    assert warning_lines[0].startswith("hltp train: warning: trainer.patience=2 is shorter")
    assert ".py:" not in err  # no file:line of Python's warning format
    assert "no sample cache" in err


def test_other_warnings_keep_pythons_format(capsys):
    import warnings

    from hltp.cli.main import own_warnings_as_lines

    # handed on to Python's own handler (pytest.warns records what reaches it)
    with pytest.warns(UserWarning, match="not ours"), own_warnings_as_lines("evaluate"):
        warnings.warn("not ours", UserWarning, stacklevel=1)
    assert "hltp evaluate: warning" not in capsys.readouterr().err
