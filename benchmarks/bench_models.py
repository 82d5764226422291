"""Latency and throughput of the HLTP student, HLTP (s) and the teacher on the CPU.

Prints, per model: batch-1 latency (median ms per scene) and batch-128 throughput
(scenes/s), eager PyTorch (``torch.inference_mode``) and, for the students, the package
compiled ahead of time by ``torch.export`` and AOTInductor (``hltp.models.compiled``; about a
minute of C++ compilation per model, skipped with ``--no-aoti``) and the ONNX export run by
ONNX Runtime (``hltp[onnx]``), on ``--threads`` threads (default 2, the setting of the
released code's figures).

Reference, the authors' released student on 2 CPU threads: 2.7 ms for one scene,
290 ms for 128 scenes (441 scenes/s). Goals here: student batch 1 < 1.5 ms, batch 128
>= 5,000 scenes/s.

Scenes are synthetic (random neighbours around a target on a 3-lane road): ``typical``
batches draw each scene's neighbour count uniformly from 0..14 (the batch is padded to the
largest), ``full`` has 38 neighbours in every scene (the whole 13 x 3 grid). Timings on a
shared machine are noisy: each figure is the median of ``--repeats`` runs after warm-up, with
the best run in brackets; the load average is printed with them.

Usage::

    python benchmarks/bench_models.py [--threads 2] [--repeats 200] [--json out.json]
        [--models "student;student-s;teacher;student:decoder_chunk=1"] [--derived-baseline]
        [--no-aoti] [--no-onnx]

``--derived-baseline`` adds "eager-nocache" rows: the same model, same run, with the
tensors derived from the weights alone recomputed on every call (``hltp.models.derived``),
as before they were kept between inference calls; the ratio is the cache's gain.

The physical anchor, for the students: their inference FLOPs per scene (counted by
``torch.utils.flop_counter`` on the batch of 128, recurrent layers included) and what this
CPU's ``torch.mm`` reaches at their dominant shapes (the value map over every slot and step,
one step of the per-vehicle GRU). Their ratio is the most scenes/s the model's arithmetic
allows at that rate; the achieved share is the eager throughput against it. The products
are not all of the arithmetic: every (slot, step) also costs the GRU's gates (two sigmoids
and a tanh per hidden unit), an ELU per state and a tanh per value. Their count per scene
(``TranscendentalCounter``) at this CPU's measured rate for each function is added to the
products' time for the tighter cap ("cap with them"), and at the cheapest function's rate for
the cap of every one rewritten in terms of the cheapest, as ``common.tanh_`` rewrites the
values' tanh as a sigmoid ("at cheapest"). A goal above the
cap needs fewer operations or faster arithmetic, not less overhead.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from hltp.models import build_model
from hltp.models.derived import derived_cache_disabled
from hltp.samples.batch import SceneBatch

RELEASED_STUDENT = {"batch1_ms": 2.7, "batch128_ms": 290.0}
GOALS = {"batch1_ms": 1.5, "scenes_per_s": 5000.0}


def synthetic_batch(
    batch_size: int, history: int, max_neighbours: int, full: bool, seed: int = 0
) -> SceneBatch:
    """Random scenes: the target at the origin driving +y at 8-30 m/s, neighbours in three
    lanes within +-27 m, constant speeds; observed at every step (S in SI units)."""
    g = torch.Generator().manual_seed(seed)
    slots = max_neighbours + 1
    counts = (
        torch.full((batch_size,), max_neighbours)
        if full
        else torch.randint(0, max_neighbours + 1, (batch_size,), generator=g)
    )
    counts[0] = max_neighbours  # the batch is padded to its largest scene
    vehicle = torch.arange(slots)[None, :] <= counts[:, None]
    speed = 8.0 + 22.0 * torch.rand(batch_size, slots, generator=g)
    x0 = (torch.randint(0, 3, (batch_size, slots), generator=g) - 1) * 3.7
    y0 = (torch.rand(batch_size, slots, generator=g) - 0.5) * 54.0
    x0[:, 0] = 0.0
    y0[:, 0] = 0.0
    t = torch.arange(-(history - 1), 1).float() * 0.2
    y = y0[..., None] + speed[..., None] * t
    x = x0[..., None].expand_as(y)
    is_target = torch.arange(slots)[None, :, None] == 0
    rel_speed = torch.where(is_target, speed[..., None], speed[..., None] - speed[:, :1, None])
    visual = torch.stack([x, y, rel_speed.expand_as(y), torch.zeros_like(y)], dim=-1)
    step_mask = vehicle[..., None].expand(batch_size, slots, history).clone()
    visual = visual * step_mask[..., None]
    context = (
        torch.stack([rel_speed.expand_as(y), torch.zeros_like(y)], dim=-1) * step_mask[..., None]
    )
    cells = torch.randint(0, 39, (batch_size, slots), generator=g)
    cells[:, 0] = 19
    return SceneBatch(
        visual=visual.float(),
        context=context.float(),
        step_mask=step_mask,
        vehicle_mask=vehicle,
        grid_cell=torch.where(vehicle, cells, torch.full_like(cells, -1)),
        target_speed=speed[:, 0].float(),
        lat_onehot=torch.zeros(batch_size, 3),
        lon_onehot=torch.zeros(batch_size, 3),
        future=torch.zeros(batch_size, 25, 2),
        future_mask=torch.ones(batch_size, 25, dtype=torch.bool),
    )


def timed(fn: Callable[[], object], repeats: int, warmup: int = 10) -> tuple[float, float]:
    """(median, best) seconds of ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times)


def row(
    name: str, runtime: str, scenes: str, b1: tuple[float, float], b128: tuple[float, float]
) -> dict:
    return dict(
        model=name,
        runtime=runtime,
        scenes=scenes,
        batch1_ms=b1[0] * 1e3,
        batch1_best_ms=b1[1] * 1e3,
        batch128_ms=b128[0] * 1e3,
        batch128_best_ms=b128[1] * 1e3,
        scenes_per_s=128 / b128[0],
        scenes_per_s_best=128 / b128[1],
    )


@functools.cache
def counter_sees_recurrent() -> bool:
    """Whether ``FlopCounterMode`` counts a CPU GRU's matrix products under inference mode
    (it does where the layer runs as ATen's decomposition; not where it is one fused op)."""
    from torch.utils.flop_counter import FlopCounterMode

    probe = torch.nn.GRU(2, 2, batch_first=True)
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        probe(torch.zeros(1, 1, 2))
    return counter.get_total_flops() > 0


def inference_flops_per_scene(model: torch.nn.Module, batch: SceneBatch) -> float:
    """Forward FLOPs per scene of ``model`` on ``batch`` (matrix products, the recurrent
    layers' included: ``FlopCounterMode`` sees them under inference mode on the CPU).

    Raises:
        SystemExit: this torch's counter does not see a GRU's products (the figure would be
            short by the recurrent layers).
    """
    from torch.utils.flop_counter import FlopCounterMode

    if not counter_sees_recurrent():
        raise SystemExit("torch.utils.flop_counter does not count recurrent layers here")
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        model(batch)
    return float(counter.get_total_flops()) / len(batch.visual)


def matmul_limit(shapes: list[tuple[int, int, int]], seconds: float = 0.5) -> float:
    """Best FLOP/s of ``torch.mm`` over (rows, k, n) products, each run for ``seconds``."""
    best = 0.0
    for rows, k, n in shapes:
        a, b = torch.randn(rows, k), torch.randn(k, n)
        for _ in range(3):
            a @ b
        runs, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            a @ b
            runs += 1
        best = max(best, 2.0 * rows * k * n * runs / (time.perf_counter() - start))
    return best


#: ATen element-wise functions that evaluate one transcendental function per output element
#: (the softmaxes: one exponential each), by the name of the function they evaluate.
TRANSCENDENTAL = {
    "tanh": "tanh",
    "sigmoid": "sigmoid",
    "exp": "exp",
    "expm1": "expm1",
    "elu": "elu",
    "softplus": "softplus",
    "log": "log",
    "log1p": "log1p",
    "_softmax": "exp",
    "_log_softmax": "exp",
}


class TranscendentalCounter(TorchDispatchMode):
    """Counts the output elements of the :data:`TRANSCENDENTAL` functions of everything run
    under it, composite operators (``aten::gru``) decomposed into the ops they call, as
    ``torch.utils.flop_counter`` does for the matrix products. ``elements[name]``: count."""

    def __init__(self) -> None:
        super().__init__()
        self.elements: Counter[str] = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        kwargs = kwargs or {}
        with self:
            decomposed = func.decompose(*args, **kwargs)
        if decomposed is not NotImplemented:
            return decomposed
        out = func(*args, **kwargs)
        name = TRANSCENDENTAL.get(func.overloadpacket.__name__.rstrip("_"))  # tanh_ -> tanh
        if name is not None and isinstance(out, torch.Tensor):
            self.elements[name] += out.numel()
        return out


def transcendental_elements_per_scene(
    model: torch.nn.Module, batch: SceneBatch
) -> dict[str, float]:
    """Transcendental evaluations per scene of ``model``'s forward on ``batch``, by function
    (:class:`TranscendentalCounter`): the element-wise work no matrix-product rate covers."""
    counter = TranscendentalCounter()
    with torch.inference_mode(), counter:
        model(batch)
    return {name: count / len(batch.visual) for name, count in sorted(counter.elements.items())}


def elementwise_seconds(
    names: list[str], elements: int = 1 << 20, repeats: int = 30
) -> dict[str, float]:
    """Best seconds per element of each function in ``names`` (keys of the values of
    :data:`TRANSCENDENTAL`) over ``repeats`` calls (:func:`timed`) on ``elements`` float32
    values (positive ones for the logarithms)."""
    x = torch.randn(elements)
    positive = x.abs() + 1e-3
    out = torch.empty_like(x)
    functions: dict[str, Callable[[], object]] = {
        "tanh": lambda: torch.tanh(x, out=out),
        "sigmoid": lambda: torch.sigmoid(x, out=out),
        "exp": lambda: torch.exp(x, out=out),
        "expm1": lambda: torch.expm1(x, out=out),
        "elu": lambda: torch._C._nn.elu(x, out=out),
        "softplus": lambda: torch._C._nn.softplus(x, out=out),
        "log": lambda: torch.log(positive, out=out),
        "log1p": lambda: torch.log1p(positive, out=out),
    }
    return {name: timed(functions[name], repeats, warmup=3)[1] / elements for name in names}


def arithmetic_floor(
    flops: float, matmul_rate: float, elements: dict[str, float], per_element_s: dict[str, float]
) -> tuple[float, float]:
    """Seconds per scene below which the model cannot run on this CPU: its products at the
    measured matmul rate plus its transcendental evaluations (``elements`` per scene) at
    their measured rates (first value), or all at the cheapest measured rate (second; the
    bound if every function were rewritten in terms of the cheapest, e.g. tanh from a sigmoid)."""
    products = flops / matmul_rate
    as_run = sum(count * per_element_s[name] for name, count in elements.items())
    cheapest = min(per_element_s.values(), default=0.0) * sum(elements.values())
    return products + as_run, products + cheapest


def student_shapes(model: torch.nn.Module, batch: SceneBatch) -> list[tuple[int, int, int]]:
    """The student's dominant products on ``batch``: the value map over every (slot, step)
    and one step of the per-vehicle GRU over every slot."""
    c = model.config  # type: ignore[attr-defined]
    scenes, slots = batch.vehicle_mask.shape
    width = c.num_heads * c.head_dim
    return [
        (scenes * slots * c.history_steps, c.rnn_hidden, width),
        (scenes * slots, c.rnn_hidden, 3 * c.rnn_hidden),
    ]


def parse_model(spec: str) -> tuple[str, dict]:
    """``"student"`` or ``"student:decoder_chunk=1,attention=mha"`` -> (name, overrides)."""
    name, _, rest = spec.strip().partition(":")
    overrides = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        overrides[key] = int(value) if value.lstrip("-").isdigit() else value
    return name, overrides


def safe_name(label: str) -> str:
    """A file name for a model spec such as ``student:decoder_chunk=1``."""
    return label.replace(":", "_").replace(",", "_").replace("=", "-")


def bench_model(spec: str, args: argparse.Namespace, workdir: Path) -> list[dict]:
    name, overrides = parse_model(spec)
    model = build_model(name, **overrides).eval()
    label = spec.strip()
    steps = model.history_steps
    rows = []
    for occupancy in ("typical", "full"):
        full = occupancy == "full"
        one = synthetic_batch(1, steps, 38 if full else 8, full=True, seed=1)
        many = synthetic_batch(128, steps, 38 if full else 14, full=full, seed=2)
        with torch.inference_mode():
            b1 = timed(functools.partial(model, one), args.repeats)
            b128 = timed(functools.partial(model, many), max(5, args.repeats // 10))
            if args.derived_baseline:
                with derived_cache_disabled():
                    b1_fresh = timed(functools.partial(model, one), args.repeats)
                    b128_fresh = timed(functools.partial(model, many), max(5, args.repeats // 10))
        rows.append(row(label, "eager", occupancy, b1, b128))
        if name.startswith("student"):
            flops = inference_flops_per_scene(model, many)
            limit = matmul_limit(student_shapes(model, many))
            elements = transcendental_elements_per_scene(model, many)
            floor_as_run, floor_cheapest = arithmetic_floor(
                flops, limit, elements, elementwise_seconds(list(elements))
            )
            rows[-1] |= {
                "mflop_per_scene": flops / 1e6,
                "matmul_gflops": limit / 1e9,
                "cap_scenes_per_s": limit / flops,
                "achieved_share": rows[-1]["scenes_per_s"] * flops / limit,
                "transcendentals_per_scene": elements,
                "floor_cap_scenes_per_s": 1.0 / floor_as_run,
                "floor_cap_cheapest_scenes_per_s": 1.0 / floor_cheapest,
            }
        if args.derived_baseline:
            rows.append(row(label, "eager-nocache", occupancy, b1_fresh, b128_fresh))
        if name.startswith("student") and not args.no_aoti:
            from hltp.models.compiled import compile_student, load_compiled

            path = workdir / f"{safe_name(label)}.pt2"
            if not path.exists():
                compile_student(model, path, max_batch=128)
            compiled = load_compiled(path)
            b1 = timed(
                functools.partial(compiled, one.visual, one.step_mask, one.vehicle_mask),
                args.repeats,
            )
            b128 = timed(
                functools.partial(compiled, many.visual, many.step_mask, many.vehicle_mask),
                max(5, args.repeats // 10),
            )
            rows.append(row(label, "aoti", occupancy, b1, b128))
        if name.startswith("student") and not args.no_onnx:
            from hltp.models.export import export_onnx, onnx_session, run_onnx

            path = workdir / f"{safe_name(label)}.onnx"
            if not path.exists():
                export_onnx(model, path)
            session = onnx_session(path, threads=args.threads)
            b1 = timed(
                functools.partial(run_onnx, session, one.visual, one.step_mask, one.vehicle_mask),
                args.repeats,
            )
            b128 = timed(
                functools.partial(
                    run_onnx, session, many.visual, many.step_mask, many.vehicle_mask
                ),
                max(5, args.repeats // 10),
            )
            rows.append(row(label, "onnxruntime", occupancy, b1, b128))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--repeats", type=int, default=200, help="timed batch-1 runs (batch 128: a tenth)"
    )
    parser.add_argument(
        "--models",
        default="student,student-s,teacher",
        help="registry names separated by ',' (or ';' when overrides are given), each optionally "
        "with overrides: 'student;student:decoder_chunk=1,attention=mha'",
    )
    parser.add_argument(
        "--no-onnx", action="store_true", help="skip the exported (ONNX Runtime) runs"
    )
    parser.add_argument(
        "--no-aoti",
        action="store_true",
        help="skip the ahead-of-time compiled (torch.export + AOTInductor) runs",
    )
    parser.add_argument(
        "--derived-baseline",
        action="store_true",
        help="also time eager inference with the weight-derived tensors recomputed on every "
        "call (hltp.models.derived), the code path before they were cached",
    )
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        specs = args.models.split(";") if ";" in args.models else args.models.split(",")
        for spec in specs:
            rows += bench_model(spec, args, Path(tmp))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"torch {torch.__version__}, {args.threads} threads, median (best) of {args.repeats} "
        f"(batch 1) / {max(5, args.repeats // 10)} (batch 128) runs; load average {load:.1f} "
        f"on {os.cpu_count()} CPUs"
    )
    width = max(10, *(len(r["model"]) for r in rows))
    print(
        f"{'model':<{width}} {'runtime':<14} {'scenes':<8} {'batch 1 ms':>16} "
        f"{'batch 128 ms':>16} {'scenes/s':>15}"
    )
    for r in rows:
        print(
            f"{r['model']:<{width}} {r['runtime']:<14} {r['scenes']:<8} "
            f"{r['batch1_ms']:>7.3f} ({r['batch1_best_ms']:>6.3f}) "
            f"{r['batch128_ms']:>7.1f} ({r['batch128_best_ms']:>6.1f}) "
            f"{r['scenes_per_s']:>6.0f} ({r['scenes_per_s_best']:>6.0f})"
        )
    anchored = [r for r in rows if "mflop_per_scene" in r]
    if anchored:
        print(
            f"\n{'model':<{width}} {'scenes':<8} {'MFLOP/scene':>11} {'mm GFLOP/s':>10} "
            f"{'cap scenes/s':>12} {'eager share':>11} {'k transc./scene':>15} "
            f"{'cap with them':>13} {'at cheapest':>11}"
        )
        for r in anchored:
            print(
                f"{r['model']:<{width}} {r['scenes']:<8} {r['mflop_per_scene']:>11.1f} "
                f"{r['matmul_gflops']:>10.1f} {r['cap_scenes_per_s']:>12.0f} "
                f"{100 * r['achieved_share']:>10.0f}% "
                f"{sum(r['transcendentals_per_scene'].values()) / 1e3:>15.1f} "
                f"{r['floor_cap_scenes_per_s']:>13.0f} {r['floor_cap_cheapest_scenes_per_s']:>11.0f}"
            )
        print(
            "cap: the scenes/s the model's FLOPs allow at this CPU's torch.mm rate at its "
            "dominant shapes (batch 128); share: the eager throughput against it; "
            "transc.: its tanh, sigmoid, exp and ELU evaluations (thousands per scene); cap "
            "with them: the products at the mm rate plus those at this CPU's measured rate "
            "for each function; at cheapest: all of them at the rate of the cheapest one (the "
            "cap with every one rewritten in terms of the cheapest)"
        )
    ref = RELEASED_STUDENT
    print(
        f"released student (reference, 2 threads): {ref['batch1_ms']} ms at batch 1, "
        f"{ref['batch128_ms']:.0f} ms per 128 ({128 / ref['batch128_ms'] * 1e3:.0f} scenes/s)"
    )
    print(
        f"goals: student batch 1 < {GOALS['batch1_ms']} ms, "
        f">= {GOALS['scenes_per_s']:.0f} scenes/s at batch 128"
    )
    if args.json:
        from hltp.io import write_json

        write_json(
            args.json,
            {
                "threads": args.threads,
                "repeats": args.repeats,
                "rows": rows,
                "released_student": RELEASED_STUDENT,
                "goals": GOALS,
            },
        )


if __name__ == "__main__":
    main()
