"""``hltp train teacher|student|student-s|cs-lstm|mha-lstm``: train a model on a prepared-sample
cache (``cv`` / ``cv-speed`` / ``cv-kalman`` are accepted only to say they have nothing to train)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from hltp.cli.output_checks import check_output_dir
from hltp.errors import ConfigError

if TYPE_CHECKING:
    from hltp.training.trainer import TrainResult
from hltp.training.config import (
    ABLATIONS,
    BASELINE_KINDS,
    MODEL_KINDS,
    UNTRAINABLE_KINDS,
    load_config,
    resolve_config,
)

RESUME_FLAGS = ("config", "set", "teacher", "seed", "ablation")
"""Options that would change a run's definition: refused together with --resume."""


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train the teacher or a baseline, or distil a student from a teacher checkpoint",
        description=(
            "Train a model on a sample cache (hltp prepare --out DIR). Defaults come from the "
            "packaged train.yaml (the paper's settings); --config, --set and the flags below "
            "override them. The run directory receives config.yaml, best.safetensors, "
            "last.safetensors, checkpoints/, logs/metrics.csv and loss_curves.png."
        ),
    )
    parser.add_argument(
        "kind",
        choices=MODEL_KINDS + UNTRAINABLE_KINDS,
        help="the model to train (cv, cv-speed and cv-kalman have nothing to train)",
    )
    parser.add_argument("--data", metavar="DIR", help="the sample cache (not needed with --resume)")
    parser.add_argument("--out", required=True, metavar="RUN_DIR", help="the run directory")
    parser.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="YAML",
        help="a YAML file of config overrides (repeatable)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="set",
        help="one dotted override, e.g. --set optim.lr=5e-4 (repeatable)",
    )
    parser.add_argument("--epochs", type=int, help="training epochs (trainer.epochs)")
    parser.add_argument("--max-steps", type=int, help="stop after this many optimizer steps")
    parser.add_argument(
        "--patience",
        type=int,
        metavar="N",
        help="stop after N validations without improvement (trainer.patience; 0: never). "
        "With --resume, a run stopped by patience continues with the longer one",
    )
    parser.add_argument(
        "--batch-size", type=int, help="scenes per batch and device (data.batch_size)"
    )
    parser.add_argument("--teacher", metavar="CKPT", help="teacher checkpoint (students only)")
    parser.add_argument("--devices", type=int, help="devices per node; > 1 uses DDP")
    parser.add_argument("--num-nodes", type=int, help="nodes; > 1 uses DDP")
    parser.add_argument("--accelerator", choices=("cpu", "gpu", "auto"), help="cpu, gpu or auto")
    parser.add_argument("--seed", type=int, help="seed of everything random")
    parser.add_argument("--ablation", choices=ABLATIONS, help="the paper's ablation method A-F")
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hltp.training.trainer import resume, train

    if args.kind in UNTRAINABLE_KINDS:
        raise ConfigError(
            f"{args.kind} has no parameters to train; evaluate it as built: "
            f"hltp evaluate --baseline {args.kind} --data DIR"
        )
    if args.resume:
        given = [
            f"--{name}" for name in RESUME_FLAGS if getattr(args, name, None) not in (None, [])
        ]
        if given:
            raise ConfigError(
                f"--resume continues the saved run as configured; drop {', '.join(given)} "
                "(only --epochs, --max-steps, --patience, --devices, --num-nodes, --accelerator "
                "may change)"
            )
        saved = Path(args.out) / "config.yaml"
        if saved.is_file():
            saved_config = load_config(saved)
            if saved_config.kind != args.kind:
                raise ConfigError(
                    f"{args.out} holds a {saved_config.kind} run, not a {args.kind} run"
                )
            if (
                args.data
                and Path(args.data).resolve() != Path(saved_config.data.cache or "").resolve()
            ):
                raise ConfigError(
                    f"--resume continues on the run's own data ({saved_config.data.cache}), not {args.data}"
                )
        result = resume(
            args.out,
            trainer_overrides={
                "epochs": args.epochs,
                "max_steps": args.max_steps,
                "patience": args.patience,
                "devices": args.devices,
                "num_nodes": args.num_nodes,
                "accelerator": args.accelerator,
                "progress_bar": False if args.no_progress else None,
            },
        )
        return _report(args, result)
    if not args.data:
        raise ConfigError("--data DIR is required (the sample cache from hltp prepare)")
    inputs = [args.data, *args.config, *([args.teacher] if args.teacher else [])]
    check_output_dir(args.out, inputs=inputs)
    if (args.kind == "teacher" or args.kind in BASELINE_KINDS) and args.teacher:
        raise ConfigError(f"--teacher is for students; a {args.kind} trains from the data alone")
    flags = {
        "data.cache": str(Path(args.data).resolve()),
        "trainer.epochs": args.epochs,
        "trainer.max_steps": args.max_steps,
        "trainer.patience": args.patience,
        "data.batch_size": args.batch_size,
        "distill.teacher": str(Path(args.teacher).resolve()) if args.teacher else None,
        "trainer.devices": args.devices,
        "trainer.num_nodes": args.num_nodes,
        "trainer.accelerator": args.accelerator,
        "seed": args.seed,
        "ablation": args.ablation,
        "trainer.progress_bar": False if args.no_progress else None,
    }
    config = resolve_config(kind=args.kind, user_files=args.config, overrides=args.set, flags=flags)
    if config.is_student and not config.distill.teacher and config.distill.modulation != "none":
        raise ConfigError(
            f"training a {args.kind} needs --teacher CKPT (a teacher run's best.safetensors), "
            "or --set distill.modulation=none to train it without distillation"
        )
    return _report(args, train(config, args.out))


def _report(args: argparse.Namespace, result: TrainResult) -> int:
    """Say where everything is (once, from the first process of a DDP run)."""
    if not result.is_global_zero:
        return 0
    if result.metrics:
        metrics = ", ".join(f"{k} {v:.4f}" for k, v in sorted(result.metrics.items()))
        print(f"hltp train {args.kind}: done (last validation: {metrics})")
    else:
        print(
            f"hltp train {args.kind}: done (no validation ran: the run stopped before the end "
            "of its first epoch)"
        )
    if result.best_val_rmse is not None:
        print(f"  best val/rmse_horizons {result.best_val_rmse:.4f} m (mean of the 1-5 s RMSEs)")
    if Path(result.best).is_file():
        print(f"  best model:  {result.best}")
    else:
        print("  best model:  none (written at the first validation; use the last model)")
    print(f"  last model:  {result.last}")
    print(f"  config:      {Path(args.out) / 'config.yaml'}")
    print(f"  metrics:     {Path(args.out) / 'logs' / 'metrics.csv'}")
    if result.curves is not None:
        print(f"  loss curves: {result.curves}")
    return 0
