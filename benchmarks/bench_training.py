"""Training throughput: scenes per second of teacher and student training steps.

A step is what ``hltp train`` runs per batch: the model's forward and backward pass, the
losses, Adam with gradient clipping and the schedule; the student's step also takes the frozen
teacher's outputs (looked up when precomputed, the default; run on the batch with
``distill.teacher_outputs=online``, timed too for the ratio) and the distillation + KDM terms.
The CS-LSTM and MHA-LSTM baselines train like the teacher. Timed inside Lightning from
``on_train_batch_start`` to ``on_train_batch_end`` (data loading excluded), after warm-up
steps; the data-loading rate of the same batches is printed beside it.

The teacher is also timed with the library of another git revision (``--baseline-ref``,
by default the last revision before the teacher's fused-attention rewrite), in alternating
subprocesses on the same cache, so the printed ratio compares the two under the same load.
Beside it: the teacher's FLOPs per training scene (forward and backward, counted by
``torch.utils.flop_counter`` plus the recurrent layers, which it does not count), the
matmul rate this machine reaches at the teacher's largest shapes, and the fraction of that
limit the training step achieves.

Usage::

    python benchmarks/bench_training.py                      # 1 thread, batch 128
    python benchmarks/bench_training.py --threads 2 --steps 8
    python benchmarks/bench_training.py --simulate 3         # on `hltp simulate` traffic
    python benchmarks/bench_training.py --baseline-ref none  # without the reference run

Without ``--simulate`` the scenes come from a small synthetic three-lane highway.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import torch

from hltp.models.registry import build_model
from hltp.samples import HistoryView, ProtocolConfig, SampleCache, prepare_samples
from hltp.samples.dataset import SampleDataset
from hltp.training.checkpoint import save_checkpoint
from hltp.training.config import resolve_config
from hltp.training.datamodule import SceneDataModule
from hltp.training.module import module_for

BASELINE_REF = "2dff32f"
"""The revision before the teacher's transformers used fused attention."""


class StepTimer(pl.Callback):
    """Wall time of every training step (batch start to batch end)."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self._start = 0.0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._start = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.times.append(time.perf_counter() - self._start)


def synthetic_cache(root: Path) -> Path:
    """The tests' synthetic three-lane highway (tests/_training_cache.py, loaded from its file)."""
    path = Path(__file__).resolve().parents[1] / "tests" / "_training_cache.py"
    spec = importlib.util.spec_from_file_location("_training_cache", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot load the synthetic highway from {path}")
    helper = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(helper)
    cache: Path = helper.make_cache(root, stride=5, vehicles=60)
    return cache


def simulated_cache(root: Path, minutes: float) -> Path:
    from hltp.simulation.run import simulate
    from hltp.tracks.store import write_tracks

    result = simulate(minutes, 0)
    tracks = write_tracks(result.tracks, root / "tracks.parquet")
    cache = root / "cache"
    prepare_samples([tracks], cache, ProtocolConfig(stride=5))
    return cache


def time_steps(
    kind: str,
    cache: Path,
    teacher: Path | None,
    batch: int,
    warmup: int,
    steps: int,
    extra: tuple[str, ...] = (),
) -> list[float]:
    overrides = [
        *extra,
        f"data.batch_size={batch}",
        "trainer.accelerator=cpu",
        "trainer.progress_bar=false",
        "trainer.limit_val_batches=0",
        "loss.pretrain_epochs=0",
        "trainer.log_every_n_steps=1000",
        f"trainer.max_steps={warmup + steps}",
        "trainer.epochs=1000",
    ]
    flags = {"data.cache": str(cache), "distill.teacher": str(teacher) if teacher else None}
    config = resolve_config(kind=kind, overrides=overrides, flags=flags)
    timer = StepTimer()
    with tempfile.TemporaryDirectory() as run:
        trainer = pl.Trainer(
            accelerator="cpu",
            devices=1,
            max_steps=warmup + steps,
            max_epochs=1000,
            limit_val_batches=0,
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            callbacks=[timer],
            gradient_clip_val=config.optim.grad_clip,
            use_distributed_sampler=False,
            default_root_dir=run,
        )
        data = SceneDataModule(str(cache), batch_size=batch, seed=0)
        trainer.fit(module_for(config), datamodule=data)
    return timer.times[warmup:]


def loading_rate(cache: Path, batch: int, batches: int) -> float:
    dataset = SampleDataset.from_cache(SampleCache.open(cache), "train", HistoryView(steps=16))
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(batches):
        dataset.batch(np.sort(rng.choice(len(dataset), size=batch, replace=False)))
    return batches * batch / (time.perf_counter() - start)


def teacher_forward_times(
    teacher_model: torch.nn.Module, cache: Path, batch: int, steps: int
) -> list[float]:
    """The frozen teacher's share of a student step: eval-mode forward under no_grad."""
    dataset = SampleDataset.from_cache(SampleCache.open(cache), "train", HistoryView(steps=16))
    rng = np.random.default_rng(1)
    teacher_model.eval()
    times = []
    with torch.no_grad():
        for _ in range(steps + 1):
            scenes = dataset.batch(np.sort(rng.choice(len(dataset), size=batch, replace=False)))
            start = time.perf_counter()
            teacher_model(scenes)
            times.append(time.perf_counter() - start)
    return times[1:]


def recurrent_flops(model: torch.nn.Module, sequences: int, steps: int) -> float:
    """FLOPs of the model's LSTM/GRU layers over ``sequences`` x ``steps`` (forward and
    backward, backward counted as twice the forward), which ``FlopCounterMode`` omits."""
    total = 0.0
    for module in model.modules():
        if isinstance(module, torch.nn.LSTM | torch.nn.GRU):
            gates = 4 if isinstance(module, torch.nn.LSTM) else 3
            h, i = module.hidden_size, module.input_size
            total += 3 * 2 * sequences * steps * gates * h * (i + h)
    return total


def teacher_flops_per_scene(cache: Path, batch: int) -> float:
    """Forward + backward FLOPs of one teacher training scene on this cache's batches."""
    from torch.utils.flop_counter import FlopCounterMode

    dataset = SampleDataset.from_cache(SampleCache.open(cache), "train", HistoryView(steps=16))
    scenes = dataset.batch(np.arange(min(batch, len(dataset))))
    model = build_model("teacher").train()
    counter = FlopCounterMode(display=False)
    with counter:
        prediction = model(scenes)
        prediction.trajectories.sum().backward()
    present = int(scenes.vehicle_mask.sum())
    total = counter.get_total_flops() + recurrent_flops(model, present, 16)
    return total / len(scenes.visual)


def matmul_limit(batch: int, width: int = 128, ff: int = 256, seconds: float = 1.0) -> float:
    """FLOP/s of ``torch.mm`` at the teacher's dominant shapes (the decoder's 225 tokens per
    scene times the batch, against E x 3E, E x E, E x ff and ff x E weights): the best of
    the shapes, the physical anchor for its step."""
    # imported here: the reference-code subprocesses of this script never need it, and
    # bench_models imports modules an older reference source may lack
    from bench_models import matmul_limit as mm_rate

    rows = batch * 225
    shapes = [(width, 3 * width), (width, width), (width, ff), (ff, width)]
    return mm_rate([(rows, k, n) for k, n in shapes], seconds)


def reference_source(ref: str, root: Path) -> Path:
    """The ``src`` folder of git revision ``ref`` of this repository, exported under root."""
    repo = Path(__file__).resolve().parents[1]
    target = root / "reference"
    target.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(repo), "archive", ref, "src"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(target)], input=archive, check=True)
    return target / "src"


def teacher_in_subprocess(source: Path, cache: Path, args: argparse.Namespace) -> float:
    """Median teacher step (s) with the library found in ``source`` (a fresh process)."""
    out = cache.parent / "teacher-step.json"
    command = [
        sys.executable, __file__, "--only-teacher", str(cache), "--json", str(out),
        "--threads", str(args.threads), "--batch", str(args.batch),
        "--warmup", str(args.warmup), "--steps", str(args.steps),
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(source))
    subprocess.run(command, check=True, env=env)
    return float(json.loads(out.read_text())["median_s"])


def compare_teacher(cache: Path, root: Path, args: argparse.Namespace) -> None:
    """Reference and current teacher steps in alternating subprocesses; FLOPs; the limit."""
    current = Path(__file__).resolve().parents[1] / "src"
    reference = reference_source(args.baseline_ref, root)
    medians: dict[str, list[float]] = {"reference": [], "current": []}
    for _ in range(args.repeats):
        medians["reference"].append(teacher_in_subprocess(reference, cache, args))
        medians["current"].append(teacher_in_subprocess(current, cache, args))
    ref, new = (statistics.median(medians[k]) for k in ("reference", "current"))
    flops = teacher_flops_per_scene(cache, args.batch)
    limit = matmul_limit(args.batch)
    achieved = args.batch / new * flops
    print(
        f"teacher, reference {args.baseline_ref}: {args.batch / ref:8.1f} scenes/s; "
        f"current: {args.batch / new:8.1f} scenes/s; ratio {ref / new:.2f}x "
        f"(medians of {args.repeats} alternating runs)"
    )
    print(
        f"teacher FLOPs per training scene (forward + backward): {flops / 1e6:.0f} MFLOP; "
        f"matmul limit at its shapes: {limit / 1e9:.1f} GFLOP/s; achieved "
        f"{achieved / 1e9:.1f} GFLOP/s = {100 * achieved / limit:.0f} % of the limit"
    )


def only_teacher(args: argparse.Namespace) -> None:
    """Subprocess mode: time the teacher on an existing cache, write the median as JSON."""
    times = time_steps(
        "teacher", Path(args.only_teacher), None, args.batch, args.warmup, args.steps
    )
    Path(args.json).write_text(json.dumps({"median_s": statistics.median(times)}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--simulate", type=float, metavar="MINUTES", help="use simulated traffic")
    parser.add_argument(
        "--baseline-ref",
        default=BASELINE_REF,
        metavar="GIT_REF",
        help=f"time the teacher of this revision too (default {BASELINE_REF}; 'none' to skip)",
    )
    parser.add_argument("--repeats", type=int, default=3, help="alternating teacher runs each")
    parser.add_argument("--only-teacher", metavar="CACHE", help=argparse.SUPPRESS)
    parser.add_argument("--json", help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    import logging
    import warnings

    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message=r".*LeafSpec.*")
    if args.only_teacher:
        only_teacher(args)
        return
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cache = simulated_cache(root, args.simulate) if args.simulate else synthetic_cache(root)
        teacher_model = build_model("teacher")
        teacher = save_checkpoint(
            root / "teacher.safetensors",
            teacher_model,
            kind="teacher",
            config=teacher_model.config.to_dict(),
            history_steps=16,
        )
        samples = len(SampleDataset.from_cache(SampleCache.open(cache), "train"))
        print(
            f"torch {torch.__version__}, {args.threads} thread(s), batch {args.batch}, "
            f"{args.steps} timed steps after {args.warmup} warm-up; {samples:,} training scenes; "
            f"load average {os.getloadavg()[0]:.2f}"
        )
        print(f"data loading: {loading_rate(cache, args.batch, 10):,.0f} scenes/s")
        if args.baseline_ref.lower() != "none":
            compare_teacher(cache, root, args)
        runs = [] if args.baseline_ref.lower() != "none" else [("teacher", "teacher", ())]
        for kind in ("student", "student-s", "cs-lstm", "mha-lstm"):
            runs.append((kind, kind, ()))
            if kind.startswith("student"):
                runs.append((kind, f"{kind} (online teacher)", ("distill.teacher_outputs=online",)))
        rates = {}
        for kind, label, extra in runs:
            times = time_steps(
                kind,
                cache,
                teacher if kind.startswith("student") else None,
                args.batch,
                args.warmup,
                args.steps,
                extra,
            )
            median = statistics.median(times)
            rates[label] = args.batch / median
            print(
                f"{label:28s} step: median {median * 1e3:8.1f} ms  ->  "
                f"{rates[label]:8.1f} scenes/s (min {min(times) * 1e3:.1f} ms, max {max(times) * 1e3:.1f} ms)"
            )
        for kind in ("student", "student-s"):
            print(
                f"{kind}: precomputed teacher outputs train "
                f"{rates[kind] / rates[kind + ' (online teacher)']:.1f}x "
                "as many scenes/s as running the teacher on every batch (the outputs are computed "
                "once per teacher before the first epoch, not timed here)"
            )
        forward = statistics.median(
            teacher_forward_times(teacher_model, cache, args.batch, args.steps)
        )
        print(
            "of which the frozen teacher's forward (no_grad) in a student step: "
            f"{forward * 1e3:.1f} ms"
        )


if __name__ == "__main__":
    main()
