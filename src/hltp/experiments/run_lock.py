"""One process at a time trains a run folder of ``hltp experiment``.

Several ``hltp experiment`` processes may share one ``--out`` (each with other ``--seeds`` or
other ``--train-only`` variants, to use more cores or machines). Two that reached the same run
would both write into its folder and leave it corrupt, so the process that trains a run holds
``.NAME.lock`` beside its folder (``runs/<variant>/.seed<k>-<fingerprint>.lock``, holding
``PID HOST``) and removes it when it is done. A lock whose process has gone (same host, no
such PID) is taken over; a live one, or one of another host (its process cannot be checked
from here), stops the other process with one line naming the lock.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hltp.errors import ConfigError

LOCK_SUFFIX = ".lock"


def lock_path(run_dir: Path) -> Path:
    """The lock file of ``run_dir``: ``.NAME.lock`` in the same folder."""
    return run_dir.with_name(f".{run_dir.name}{LOCK_SUFFIX}")


def holder_alive(holder: str, *, host: str | None = None) -> bool:
    """Whether the process ``holder`` (``"PID HOST"``) may still be running: True unless it
    is of this host (``host``, default this machine's name) and no process has its PID.
    An unreadable holder counts as gone."""
    pid_text, _, holder_host = holder.strip().partition(" ")
    try:
        pid = int(pid_text)
    except ValueError:
        return False
    if holder_host != (host if host is not None else socket.gethostname()):
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@contextmanager
def run_lock(run_dir: Path) -> Iterator[None]:
    """Hold the lock of ``run_dir`` within the block.

    Raises:
        ConfigError: another live process holds it.
    """
    lock = lock_path(run_dir)
    lock.parent.mkdir(parents=True, exist_ok=True)
    me = f"{os.getpid()} {socket.gethostname()}"
    for _ in range(3):
        try:
            handle = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                holder = lock.read_text()
            except FileNotFoundError:  # released meanwhile: try again
                continue
            if holder_alive(holder):
                raise ConfigError(
                    f"{run_dir}: being trained by another process ({holder.strip()}, lock "
                    f"{lock}); give each process other --seeds or --train-only models, or "
                    "remove the lock if that process has gone"
                ) from None
            lock.unlink(missing_ok=True)  # its process has gone: take it over
            continue
        with os.fdopen(handle, "w") as file:
            file.write(me + "\n")
        break
    else:
        raise ConfigError(f"{run_dir}: could not take its lock {lock}; run the command again")
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)
