"""``RUN/sessions.jsonl``: what each training session ran with, appended, never rewritten away."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from hltp.training.sessions import SESSIONS_NAME, append_session, read_sessions, session_record


@pytest.fixture
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_the_record_names_the_thread_count_set_now_and_the_versions(one_thread) -> None:
    record = session_record(resumed=False, accelerator="cpu", devices=1)
    assert record["threads"] == 1
    assert record["session"] == "start" and record["accelerator"] == "cpu"
    assert record["torch"] == torch.__version__
    assert session_record(resumed=True, accelerator="auto", devices=2)["session"] == "resume"
    json.dumps(record)  # one JSON line, nothing that does not serialise


def test_sessions_are_appended_in_order_and_read_back(tmp_path: Path) -> None:
    assert read_sessions(tmp_path) == []  # a run written before sessions were recorded
    append_session(tmp_path, {"session": "start", "threads": 2})
    path = append_session(tmp_path, {"session": "resume", "threads": 1})
    assert path == tmp_path / SESSIONS_NAME
    assert len(path.read_text().splitlines()) == 2
    assert [(s["session"], s["threads"]) for s in read_sessions(tmp_path)] == [
        ("start", 2),
        ("resume", 1),
    ]
