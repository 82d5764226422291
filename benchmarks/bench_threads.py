"""`hltp train` on a shared machine: the default threads against ``--threads 1``.

With another process keeping a core busy, OpenMP threads that spin-wait on a core they do not
get used to make training many times slower. This benchmark starts such a process (one
Python loop spinning on one core), then times the same short ``hltp train`` run (a fixed
number of batches, no validation) with the default ``--threads`` (``auto``) and with
``--threads 1``, alternating, and prints the wall times and their ratio. The same pair is
timed without the busy process first, for reference. A third setting, the default threads
with ``OMP_WAIT_POLICY=PASSIVE`` (what ``hltp`` forced before it left the wait policy to the
user), is timed in the same alternation; ``--no-passive`` skips it. Wall time is the whole command,
start-up included; a ratio below 1.5 meets the goal "no slower than ``--threads 1``, within
1.5x".

Usage::

    python benchmarks/bench_threads.py                 # student, 150 batches of 128
    python benchmarks/bench_threads.py --model teacher --batches 8
    python benchmarks/bench_threads.py --repeats 3 --json threads.json
    python benchmarks/bench_threads.py --already-busy  # another job keeps a core busy already
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_training import synthetic_cache


def spin(stop_at: float) -> None:
    """Keep one core busy until ``stop_at`` (time.time()); the other process of the test."""
    x = 0
    while time.time() < stop_at:
        x += 1


def train_seconds(
    cache: Path, out: Path, model: str, threads: str, batches: int, wait_policy: str | None = None
) -> float:
    """Wall time of one ``hltp train`` of ``batches`` optimiser steps on batches of 128 (no
    validation), start-up included; ``wait_policy``: ``OMP_WAIT_POLICY`` for the run (None:
    unset, OpenMP's default)."""
    command = [
        sys.executable,
        "-m",
        "hltp.cli.main",
        "train",
        model,
        "--data",
        str(cache),
        "--out",
        str(out),
        "--threads",
        threads,
        "--set",
        "trainer.epochs=1000",  # the small synthetic split is a few batches: epochs repeat
        "--set",
        f"trainer.max_steps={batches}",
        "--set",
        "trainer.limit_val_batches=0",
        "--set",
        "data.batch_size=128",
        "--set",
        "trainer.accelerator=cpu",
        "--set",
        "trainer.progress_bar=false",
    ]
    if model == "student":
        command += ["--set", "distill.modulation=none"]
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if wait_policy is not None:
        env["OMP_WAIT_POLICY"] = wait_policy
    start = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"hltp train failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return seconds


def timed_pair(
    cache: Path, root: Path, args: argparse.Namespace, label: str
) -> dict[str, list[float]]:
    """Alternating runs with the default threads, one thread and (unless ``--no-passive``) the
    default threads with passive OpenMP waiting; keyed ``auto``, ``1``, ``auto passive``."""
    settings = [("auto", "auto", None), ("1", "1", None)]
    if not args.no_passive:
        settings.append(("auto passive", "auto", "PASSIVE"))
    times: dict[str, list[float]] = {key: [] for key, _, _ in settings}
    for repeat in range(args.repeats):
        for key, threads, policy in settings:
            out = root / f"{label}-{key.replace(' ', '-')}-{repeat}"
            seconds = train_seconds(cache, out, args.model, threads, args.batches, policy)
            times[key].append(seconds)
            print(f"  {label:<9} --threads {key:<13} {seconds:6.1f} s", flush=True)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="student", choices=["student", "teacher", "cs-lstm"])
    parser.add_argument("--batches", type=int, default=150, help="training batches of 128")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each setting")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument(
        "--already-busy",
        action="store_true",
        help="another job already keeps one core busy: time only that condition, no spinner",
    )
    parser.add_argument(
        "--no-passive",
        action="store_true",
        help="skip the runs with OMP_WAIT_POLICY=PASSIVE (the wait policy hltp used to force)",
    )
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores; hltp train {args.model}, {args.batches} batches of 128")
    results: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cache = synthetic_cache(root / "data")
        if args.already_busy:
            results["one busy"] = timed_pair(cache, root, args, "one busy")
        else:
            results["idle"] = timed_pair(cache, root, args, "idle")
            budget = 3600.0
            busy = multiprocessing.Process(target=spin, args=(time.time() + budget,), daemon=True)
            busy.start()
            try:
                results["one busy"] = timed_pair(cache, root, args, "one busy")
            finally:
                busy.terminate()
                busy.join()
    print(
        "\nmedian wall time (s)   --threads auto  --threads 1  auto / 1"
        "  auto, PASSIVE  auto / auto, PASSIVE"
    )
    summary: dict[str, dict[str, float]] = {}
    for label, times in results.items():
        auto, one = statistics.median(times["auto"]), statistics.median(times["1"])
        summary[label] = {"auto_s": auto, "one_s": one, "ratio": auto / one}
        line = f"{label:<22} {auto:14.1f} {one:12.1f} {auto / one:9.2f}"
        if "auto passive" in times:
            passive = statistics.median(times["auto passive"])
            summary[label] |= {"auto_passive_s": passive, "ratio_to_passive": auto / passive}
            line += f" {passive:14.1f} {auto / passive:21.2f}"
        print(line)
    ratio = summary["one busy"]["ratio"]
    verdict = "meets" if ratio <= 1.5 else "misses"
    print(f"\nwith one core busy the default is {ratio:.2f}x --threads 1: {verdict} the 1.5x goal")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": results, "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
