"""``hltp evaluate``: RMSE per horizon (and more) of checkpoints and baselines on a split.

Each checkpoint is evaluated on its own view of the data (teacher: 16 history steps,
student: its 8 most recent), the constant-velocity baseline on whichever history length is
asked (default: the full window). All of them on the same samples of the same split.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from hltp import __version__
from hltp.cli.output_checks import check_output_file
from hltp.errors import ConfigError
from hltp.samples.protocol import SPLITS

if TYPE_CHECKING:
    import torch

    from hltp.evaluation.evaluate import EvaluationResult

MODES_HELP = "most-likely (default), oracle, best-of-9, a comma list, or all"
BASELINES_HELP = (
    "a baseline to evaluate too (repeatable): cv (constant velocity), cv-speed (from the "
    "speed now), cv-kalman (Kalman-filtered)"
)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``evaluate`` subcommand."""
    p = subparsers.add_parser(
        "evaluate",
        help="RMSE at 1..5 s, NLL, minADE/minFDE, miss rate and maneuver accuracy on a split",
        description=(
            "Evaluate checkpoints and/or baselines on one split of a sample cache. The default "
            "mode scores the most likely predicted mode (the honest number); 'oracle' lets the "
            "ground-truth maneuver pick the mode (the released code's protocol, shown for "
            "comparison only); 'best-of-9' the mode closest to the truth."
        ),
    )
    p.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="CKPT",
        help="a .safetensors checkpoint or run directory (repeatable)",
    )
    p.add_argument("--baseline", action="append", default=[], metavar="NAME", help=BASELINES_HELP)
    p.add_argument(
        "--data", required=True, metavar="DIR", help="the sample cache (hltp prepare --out)"
    )
    p.add_argument(
        "--split", choices=SPLITS, default="test", help="the split to score (default test)"
    )
    p.add_argument("--mode", default="most-likely", metavar="MODE", help=MODES_HELP)
    p.add_argument("--json", metavar="OUT", help="write the figures as JSON here")
    p.add_argument(
        "--batch-size",
        type=int,
        default=256,
        metavar="N",
        help="samples per forward pass (default 256)",
    )
    p.add_argument(
        "--history-steps",
        type=int,
        metavar="T",
        help="history steps the baselines see (default: the protocol's full window)",
    )
    p.add_argument("--device", default="auto", help="cpu, cuda, cuda:1 ... or auto (default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--recalibrate",
        action="store_true",
        help="also fit the post-hoc calibration fix of each checkpoint on the val split "
        "(temperature on the maneuver logits, a scale per step on the sigmas) and score it",
    )
    p.add_argument(
        "--reliability",
        metavar="FIG.png",
        help="draw the reliability figure (maneuver reliability, coverage per horizon) here",
    )
    p.set_defaults(func=run)


def resolve_device(name: str) -> torch.device:
    import torch

    """``auto`` -> cuda if available else cpu; otherwise the named device (checked)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"unknown device '{name}'") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device '{name}' asked for but CUDA is not available")
    return device


def evaluation_document(results: list[EvaluationResult]) -> dict[str, Any]:
    """One evaluation -> its document; several ->
    ``{"format": "hltp-evaluations", "evaluations": [...]}``."""
    if len(results) == 1:
        return results[0].to_dict()
    return {
        "format": "hltp-evaluations",
        "format_version": 1,
        "hltp_version": __version__,
        "evaluations": [r.to_dict() for r in results],
    }


def _recalibrated(
    cache: Any, args: argparse.Namespace, common: dict[str, Any]
) -> list[EvaluationResult]:
    """Each checkpoint before and after its post-hoc fix (fitted on val), then the baselines."""
    from hltp.evaluation.evaluate import evaluate_on_cache
    from hltp.evaluation.recalibration import recalibrate_on_cache

    if not args.checkpoint:
        raise ConfigError("--recalibrate needs a --checkpoint (baselines have nothing to fit)")
    results: list[EvaluationResult] = []
    for checkpoint in args.checkpoint:
        before, after, _ = recalibrate_on_cache(cache, checkpoint, **common)
        results += [before, after]
    for name in args.baseline:
        results.append(
            evaluate_on_cache(cache, baseline=name, history_steps=args.history_steps, **common)
        )
    return results


def run(args: argparse.Namespace) -> int:
    """Evaluate every model given; print the table and details; write JSON if asked."""
    from hltp.evaluation.calibration_report import format_calibration
    from hltp.evaluation.evaluate import evaluate_on_cache
    from hltp.evaluation.modes import parse_modes
    from hltp.evaluation.report import format_details, format_rmse_table
    from hltp.io import write_json
    from hltp.samples.cache import SampleCache

    if not args.checkpoint and not args.baseline:
        raise ConfigError("give at least one --checkpoint or --baseline")
    if args.batch_size < 1:
        raise ConfigError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.history_steps is not None and not args.baseline:
        raise ConfigError(
            "--history-steps is for baselines; a checkpoint reads its own history length"
        )
    if args.json:
        check_output_file(args.json, flag="--json", inputs=[args.data, *args.checkpoint])
    modes = parse_modes(args.mode)
    device = resolve_device(args.device)
    cache = SampleCache.open(args.data)
    specs = [dict(checkpoint=c) for c in args.checkpoint] + [
        dict(baseline=b, history_steps=args.history_steps) for b in args.baseline
    ]
    common = dict(
        split=args.split,
        modes=modes,
        batch_size=args.batch_size,
        device=device,
        progress=not args.no_progress,
    )
    if args.recalibrate:
        results = _recalibrated(cache, args, common)
    else:
        results = [evaluate_on_cache(cache, **common, **spec) for spec in specs]
    print(format_rmse_table(results))
    for result in results:
        print(format_details(result))
        print(format_calibration(result))
    if args.reliability:
        from hltp.plotting.reliability import plot_reliability

        docs = [r.to_dict() for r in results[:4]]
        print(f"wrote {plot_reliability(docs, args.reliability)}")
    if args.json:
        write_json(args.json, evaluation_document(results))
        print(f"wrote {args.json}")
    return 0
