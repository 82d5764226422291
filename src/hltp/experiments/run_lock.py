"""One process at a time trains a run folder of ``hltp experiment``.

Several ``hltp experiment`` processes may share one ``--out`` (each with other ``--seeds`` or
other ``--train-only --models``, to use more cores). Two that reached the same run would both
write into its folder and leave it corrupt. So the process that trains a run holds an
exclusive ``flock`` on ``.NAME.lock`` beside the folder (``runs/<variant>/.seed<k>-<fp>.lock``;
the file says ``PID HOST`` of its holder, for the messages). A process that reaches a run
another one holds says so and waits for it: a teacher that two students' processes need is
trained once, and the second process then finds it finished and reuses it. The kernel
releases the lock when its process ends, however it ends (Ctrl-C, ``kill``, a crash), so no
lock outlives its process.

``flock`` is a lock of one machine's kernel: processes on other machines that share the
folder over a network file system are not kept apart (give each machine its own ``--out``
and copy the finished runs together). Where ``fcntl`` does not exist (Windows) there is no
lock.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

HAS_FLOCK = sys.platform != "win32"
"""Whether this platform has ``fcntl.flock`` (not Windows)."""

LOCK_SUFFIX = ".lock"


def lock_path(run_dir: Path) -> Path:
    """The lock file of ``run_dir``: ``.NAME.lock`` in the same folder."""
    return run_dir.with_name(f".{run_dir.name}{LOCK_SUFFIX}")


def _holder(fd: int) -> str:
    """What the lock file open as ``fd`` says of its holder (``PID HOST``), or ``"?"``."""
    try:
        text = os.pread(fd, 200, 0).decode(errors="replace").strip()
    except OSError:
        return "?"
    return text or "?"


@contextmanager
def run_lock(run_dir: Path, *, on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold the lock of ``run_dir`` within the block, waiting for another holder first.

    Args:
        run_dir: the run folder (it need not exist yet; its parent is created).
        on_wait: gets one line when the lock is held by another process, before waiting.
    """
    if not HAS_FLOCK:  # pragma: no cover - Windows
        yield
        return
    import fcntl

    lock = lock_path(run_dir)
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if on_wait is not None:
                on_wait(f"waiting for {run_dir}, which process {_holder(fd)} is training")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
            except BaseException:
                os.close(fd)
                raise
        # the holder removes the file as it leaves: a lock taken on that removed file is
        # no lock, so take the one now at the path instead
        try:
            current = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            current = False
        if current:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        lock.unlink(missing_ok=True)  # still held: a waiter re-checks the path, as above
        os.close(fd)
