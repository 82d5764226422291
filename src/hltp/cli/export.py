"""``hltp export``: a trained student as a deployable file (AOTInductor package or ONNX)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hltp.errors import ConfigError

FORMATS: dict[str, str] = {"aoti": ".pt2", "onnx": ".onnx"}
"""Export formats and the file suffix each writes."""


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``export`` subcommand."""
    p = subparsers.add_parser(
        "export",
        help="write a trained student as an AOTInductor package (.pt2) or ONNX (.onnx)",
        description=(
            "Export a student checkpoint for deployment. 'aoti' (default): torch.export and "
            "AOTInductor compile it to C++ for this CPU (needs a C++ compiler, about a minute); "
            "load it with hltp.models.compiled.load_compiled. 'onnx': an ONNX graph for ONNX "
            "Runtime (needs hltp[onnx]). Both take visual (B, S, T, 4), step_mask (B, S, T) "
            "and vehicle_mask (B, S) and give the eager student's outputs (docs/models.md, "
            "Export)."
        ),
    )
    p.add_argument(
        "--checkpoint",
        required=True,
        metavar="CKPT",
        help="a student's .safetensors checkpoint or run directory",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="the file to write")
    p.add_argument(
        "--format", choices=sorted(FORMATS), default="aoti", help="aoti (default) or onnx"
    )
    p.add_argument(
        "--max-batch",
        type=int,
        default=None,
        metavar="N",
        help="aoti: the most scenes per call the package takes (default 4096)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hltp.models.student import HLTPStudent
    from hltp.training.checkpoint import load_model

    out = Path(args.out)
    suffix = FORMATS[args.format]
    if out.suffix != suffix:
        raise ConfigError(f"--out {out}: the {args.format} format writes a {suffix} file")
    if args.max_batch is not None and args.format != "aoti":
        raise ConfigError("--max-batch is for --format aoti")
    loaded = load_model(args.checkpoint)
    if not isinstance(loaded.model, HLTPStudent):
        raise ConfigError(
            f"{args.checkpoint}: only a student exports; this checkpoint holds a {loaded.kind}"
        )
    start = time.perf_counter()
    if args.format == "aoti":
        from hltp.models.compiled import DEFAULT_MAX_BATCH, compile_student

        max_batch = DEFAULT_MAX_BATCH if args.max_batch is None else args.max_batch
        compile_student(loaded.model, out, max_batch=max_batch)
    else:
        from hltp.models.export import export_onnx

        export_onnx(loaded.model, out)
    print(
        f"wrote {out} ({args.format}, {loaded.kind}, {loaded.history_steps} history steps) "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0
