"""What ran a training run: one line per ``hltp train`` or ``--resume``, in ``RUN/sessions.jsonl``.

A run's numbers depend on more than its ``config.yaml``: the intra-op thread count changes the
order of the float sums, which a training run amplifies, and library versions change kernels.
On the I-80 piece two students of one config (they differed only in an early-stopping patience
that neither run reached) ended 4 cm apart at 5 s, and what else differed between them was not
recorded. So every session that trains into a run directory appends what it ran with; a run
resumed elsewhere shows both sessions.
"""

from __future__ import annotations

import json
import platform
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import lightning
import numpy
import torch

from hltp import __version__
from hltp.io import write_text

SESSIONS_NAME = "sessions.jsonl"


def session_record(*, resumed: bool, accelerator: str, devices: int | str) -> dict[str, Any]:
    """This process's training environment.

    Args:
        resumed: the session continues a run (``--resume``) rather than starting it.
        accelerator, devices: the trainer settings the session runs with.

    Returns:
        ``started_utc`` (ISO 8601, seconds), ``session`` (``start`` or ``resume``), ``threads``
        (``torch.get_num_threads()``), ``accelerator``, ``devices`` and the versions of
        ``hltp``, ``torch``, ``lightning``, ``numpy`` and Python, ``cuda`` (None on a CPU
        build) and ``platform`` (OS and machine type, no host name).
    """
    return {
        "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "session": "resume" if resumed else "start",
        "threads": torch.get_num_threads(),
        "accelerator": accelerator,
        "devices": devices,
        "hltp": __version__,
        "torch": torch.__version__,
        "lightning": lightning.__version__,
        "numpy": numpy.__version__,
        "python": platform.python_version(),
        "cuda": torch.version.cuda,
        "platform": f"{platform.system()}-{platform.machine()}",
    }


def append_session(run_dir: Path, record: dict[str, Any]) -> Path:
    """Append ``record`` as one JSON line to ``run_dir/sessions.jsonl`` (the file is rewritten
    atomically, so a crash leaves the earlier lines whole); returns the file."""
    path = Path(run_dir) / SESSIONS_NAME
    earlier = path.read_text() if path.is_file() else ""
    write_text(path, earlier + json.dumps(record, sort_keys=True) + "\n")
    return path


def read_sessions(run_dir: Path) -> list[dict[str, Any]]:
    """The sessions recorded in ``run_dir`` (empty for a run written before they were)."""
    path = Path(run_dir) / SESSIONS_NAME
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
