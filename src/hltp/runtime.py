"""CPU threads for the commands that compute (train, evaluate, predict, plot, demo,
experiment).

PyTorch's CPU kernels run on OpenMP threads that, by default, spin for a while before they
sleep when they wait for work. On a machine whose cores are shared with other processes,
more threads than idle cores is what hurts: measured on a 2-core machine with one core kept
busy by another process, a student training step with 2 threads ran at 85 scenes/s against
1,304 with 1 thread. So the default thread count (``--threads auto``) is the number of cores
of this process's affinity mask that are idle when the command starts, measured from
``/proc/stat`` over a quarter of a second, at least 1 (:func:`idle_cores`). A user who knows
better passes ``--threads N``.

The OpenMP wait policy is left to the user (``OMP_WAIT_POLICY``, read when torch loads).
Forcing ``PASSIVE`` (threads sleep at once), as earlier versions did, helps only where more
threads run than cores are free, and it makes every parallel region wake a sleeping thread:
on an idle 2-core AMD EPYC (Zen 4), 150 student training steps took 44.6 s with 2 passive
threads against 33.0 s with OpenMP's default policy (``benchmarks/bench_threads.py``, both in
one run; 1 thread: 42.6 s), and the student's batch-1 inference 6.0-6.9 ms against 1.5-2.1
ms (``OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_models.py`` against the same without
it). With one core busy elsewhere ``auto`` takes 1 thread and the policy does not matter
(41.1 against 41.3 s). Set ``OMP_WAIT_POLICY=PASSIVE`` yourself where a run's threads share
cores with jobs that start after it.

Nothing here imports torch at module level.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

from hltp.errors import ConfigError

AUTO = "auto"


def available_cores() -> int:
    """Cores this process may run on (its affinity mask; ``os.cpu_count()`` elsewhere)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _busy_and_total(stat: Path) -> tuple[int, int] | None:
    """(busy, total) jiffies summed over all CPUs from a ``/proc/stat`` file."""
    try:
        fields = stat.read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    if not fields or fields[0] != "cpu":
        return None
    values = [int(v) for v in fields[1:]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)  # idle + iowait
    return sum(values) - idle, sum(values)


def idle_cores(interval_s: float = 0.25, stat: Path = Path("/proc/stat")) -> int:
    """Cores of the affinity mask that were idle over the next ``interval_s`` seconds: the
    mask's size minus the machine's busy cores (rounded, half up), at least 1. Without ``/proc/stat``
    (not Linux) every core of the mask counts as idle."""
    cores = available_cores()
    first = _busy_and_total(stat)
    if first is None:
        return cores
    time.sleep(interval_s)
    second = _busy_and_total(stat)
    if second is None or second[1] <= first[1]:
        return cores
    busy_share = (second[0] - first[0]) / (second[1] - first[1])
    busy = math.floor(busy_share * (os.cpu_count() or cores) + 0.5)  # half a core counts
    return max(1, min(cores, cores - busy))


def parse_threads(text: str) -> int | str:
    """``--threads`` values: a positive integer or ``auto``."""
    if text.strip().lower() == AUTO:
        return AUTO
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a positive integer or 'auto', got {text!r}"
        ) from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'auto', got {text!r}")
    return value


def resolve_threads(threads: int | str | None) -> int:
    """The number of intra-op threads for ``--threads`` (None or ``auto``: :func:`idle_cores`)."""
    if threads is None or threads == AUTO:
        return idle_cores()
    if not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads: expected a positive integer or 'auto', got {threads!r}")
    return threads


def apply_threads(threads: int | str | None) -> int:
    """Set torch's intra-op threads from ``--threads``; returns the number set."""
    import torch

    count = resolve_threads(threads)
    torch.set_num_threads(count)
    return count


def add_threads_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--threads N|auto`` to a subcommand's parser."""
    parser.add_argument(
        "--threads",
        type=parse_threads,
        default=AUTO,
        metavar="N|auto",
        help=(
            "CPU threads (default auto: the cores idle when the command starts, at least 1; "
            "the OpenMP wait policy is OMP_WAIT_POLICY's)"
        ),
    )
