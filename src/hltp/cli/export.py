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
    p.add_argument(
        "--max-slots",
        type=int,
        default=None,
        metavar="N",
        help="aoti: the most vehicle slots per scene, target included (default 64; the "
        "protocol's grid has 39)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hltp.models.student import HLTPStudent
    from hltp.training.checkpoint import load_model

    out = Path(args.out)
    suffix = FORMATS[args.format]
    if out.suffix != suffix:
        raise ConfigError(f"--out {out}: the {args.format} format writes a {suffix} file")
    for flag in ("max_batch", "max_slots"):
        value = getattr(args, flag)
        option = "--" + flag.replace("_", "-")
        if value is not None and args.format != "aoti":
            raise ConfigError(f"{option} is for --format aoti")
        if value is not None and value < 1:
            raise ConfigError(f"{option} must be >= 1, got {value}")
    loaded = load_model(args.checkpoint)
    if not isinstance(loaded.model, HLTPStudent):
        raise ConfigError(
            f"{args.checkpoint}: only a student exports; this checkpoint holds a {loaded.kind}"
        )
    start = time.perf_counter()
    if args.format == "aoti":
        from hltp.models import compiled

        compiled.compile_student(
            loaded.model,
            out,
            max_batch=args.max_batch or compiled.DEFAULT_MAX_BATCH,
            max_slots=args.max_slots or compiled.DEFAULT_MAX_SLOTS,
        )
    else:
        from hltp.models.export import export_onnx

        export_onnx(loaded.model, out)
    print(
        f"wrote {out} ({args.format}, {loaded.kind}, {loaded.history_steps} history steps) "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0
