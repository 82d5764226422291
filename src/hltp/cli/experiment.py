"""``hltp experiment NAME --data DIR --out DIR``: one of the paper's tables, trained, measured."""

from __future__ import annotations

import argparse
import shlex

from hltp.cli.output_checks import check_output_dir
from hltp.errors import ConfigError

EXPERIMENT_NAMES: tuple[str, ...] = (
    "overall",
    "components",
    "observation",
    "missing",
    "swa",
    "protocols",
    "distillation",
    "parametrisation",
    "robustness",
)
"""Experiments of :data:`hltp.experiments.EXPERIMENTS` (kept here so --help needs no torch)."""


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "experiment",
        help="run one of the paper's experiments and write its tables",
        description=(
            "Train (or reuse) every model an experiment needs on a sample cache, evaluate them "
            "on the test split and write OUT/NAME.md and OUT/NAME.csv (mean and spread over "
            "the seeds). Trained runs are kept in OUT/runs and reused by later runs with the "
            "same config and data: an interrupted experiment continues where it stopped. "
            "overall: models x RMSE at 1-5 s (Table II) and parameters (Table III); "
            "components: ablations A-F (Table IV a/b); observation: T_obs = 4..16, recent "
            "window (Table IV c); missing: the five missing-data test sets (Table IV d); swa: "
            "SWA strides and window sizes (Table V a/b); protocols: most likely vs oracle vs "
            "best-of-9; distillation: the student without teacher, with fixed weights and "
            "with KDM, paired differences over seeds and a bootstrap over test vehicles; "
            "parametrisation: the decoder's output forms (no prior, constant-velocity prior "
            "with displacements or with integrated velocities); robustness: the moving input "
            "frame, the constant-speed prior and history noise in training, against constant "
            "velocity. parametrisation and robustness with --transfer-data: the same models "
            "on another cache."
        ),
    )
    parser.add_argument("name", choices=EXPERIMENT_NAMES, help="the experiment")
    parser.add_argument(
        "--data", required=True, metavar="DIR", help="the sample cache (hltp prepare --out)"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="where tables and runs go")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    parser.add_argument("--epochs", type=int, help="epochs of every trained model (default: 16)")
    parser.add_argument(
        "--teacher-epochs", type=int, help="epochs of the teachers (default: --epochs)"
    )
    parser.add_argument(
        "--teacher-fraction",
        type=float,
        metavar="F",
        help="share of each teacher epoch trained, 0 < F <= 1 (default 1)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: a few batches of a small model (numbers meaningless)",
    )
    parser.add_argument(
        "--accelerator",
        choices=("cpu", "gpu", "auto"),
        default="auto",
        help="where the models train: cpu, gpu or auto (a GPU where one is found; default auto)",
    )
    parser.add_argument("--split", default="test", help="the split evaluated (default test)")
    parser.add_argument(
        "--transfer-data",
        metavar="DIR",
        help="parametrisation, robustness: also evaluate the trained models on this cache's "
        "--split (e.g. US-101 prepared with --split 0,0,1); writes OUT/transfer.md "
        "(parametrisation) or OUT/robustness_transfer.md (robustness) and their CSVs",
    )
    parser.add_argument(
        "--teacher",
        metavar="CKPT",
        help="a trained teacher (best.safetensors or its run directory) to distil every "
        "seed's students from, instead of training one teacher per seed; not with "
        "--teacher-epochs, --teacher-fraction or --teacher-set",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="settings",
        help="a training-config override for every trained model, as hltp train --set "
        "(repeatable; part of each run's fingerprint)",
    )
    parser.add_argument(
        "--teacher-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="teacher_settings",
        help="an override for the teachers only, after --set, e.g. "
        "model.overrides.embed_size=64 (repeatable)",
    )
    parser.add_argument(
        "--train-only",
        action="store_true",
        help="train (or reuse) the experiment's models for every seed and stop, without "
        "evaluating or writing tables; several processes can so share one --out (each its "
        "own --models or --seeds; one that reaches a run another is training waits for it), "
        "and the experiment run without it afterwards reuses their runs",
    )
    parser.add_argument(
        "--models",
        default="",
        metavar="NAMES",
        help="with --train-only: only these of the experiment's models (comma-separated, "
        "e.g. student-none,student-F) and the teachers they need",
    )
    parser.set_defaults(func=run)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``.

    Raises:
        ConfigError: empty, a non-integer, or a repeated seed.
    """
    try:
        seeds = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise ConfigError(
            f"--seeds {text!r}: expected comma-separated integers, e.g. 0,1,2"
        ) from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds {text!r}: expected distinct integers, e.g. 0,1,2")
    return seeds


def run(args: argparse.Namespace) -> int:
    from hltp.experiments import Schedule, run_experiment

    for flag in ("epochs", "teacher_epochs"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            raise ConfigError(f"--{flag.replace('_', '-')}: must be >= 1, got {value}")
    if args.teacher_fraction is not None and not 0.0 < args.teacher_fraction <= 1.0:
        raise ConfigError(f"--teacher-fraction: must be in (0, 1], got {args.teacher_fraction}")
    if args.teacher is not None:
        for flag in ("teacher_epochs", "teacher_fraction"):
            if getattr(args, flag) is not None:
                raise ConfigError(
                    f"--{flag.replace('_', '-')}: the teacher is given (--teacher), not trained"
                )
        if args.teacher_settings:
            raise ConfigError("--teacher-set: the teacher is given (--teacher), not trained")
    inputs = [args.data] + ([args.transfer_data] if args.transfer_data else [])
    check_output_dir(args.out, inputs=inputs)
    schedule = Schedule(
        quick=args.quick,
        epochs=args.epochs,
        teacher_epochs=args.teacher_epochs,
        teacher_fraction=args.teacher_fraction,
        accelerator=args.accelerator,
        settings=tuple(args.settings),
        teacher_settings=tuple(args.teacher_settings),
    )
    command = shlex.join(
        [
            "hltp",
            "experiment",
            args.name,
            "--data",
            str(args.data),
            "--out",
            str(args.out),
            "--seeds",
            args.seeds,
        ]
        + (["--quick"] if args.quick else [])
        + (["--epochs", str(args.epochs)] if args.epochs else [])
        + (["--teacher-epochs", str(args.teacher_epochs)] if args.teacher_epochs else [])
        + (["--teacher-fraction", f"{args.teacher_fraction:g}"] if args.teacher_fraction else [])
        + (["--transfer-data", str(args.transfer_data)] if args.transfer_data else [])
        + (["--teacher", str(args.teacher)] if args.teacher else [])
        + [part for value in args.settings for part in ("--set", value)]
        + [part for value in args.teacher_settings for part in ("--teacher-set", value)]
    )
    models = tuple(part.strip() for part in args.models.split(",") if part.strip())
    written = run_experiment(
        args.name,
        data=args.data,
        out=args.out,
        seeds=parse_seeds(args.seeds),
        schedule=schedule,
        command=command,
        split=args.split,
        transfer_data=args.transfer_data,
        teacher=args.teacher,
        train_only=args.train_only,
        models=models,
    )
    if args.train_only:
        print(f"hltp experiment {args.name}: trained (--train-only: no tables written)")
        return 0
    print(f"hltp experiment {args.name}: done")
    for path in written:
        print(f"  {path}")
    return 0
