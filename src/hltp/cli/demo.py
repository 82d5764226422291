"""``hltp demo``: the whole pipeline on the embedded SUMO highway, end to end.

simulate -> prepare -> train the teacher -> distil the student -> evaluate both and constant
velocity on the test split -> print the RMSE table -> plot test scenes -> say where it all is.

Two presets (:data:`PRESETS`): the default run, and ``--quick``, a smoke run (what the tests
run): a narrower teacher, a few training steps, numbers that only show the pipeline works.

Every stage prints a line when it starts and when it ends, with its duration; in between, the
training stages show Lightning's progress bar per epoch with its ETA on a terminal (a line
every few seconds elsewhere), and the other stages a line at least every
:data:`PROGRESS_EVERY_S` seconds (:mod:`hltp.cli.stage_progress`). ``--quiet`` keeps only the
stage lines and the result.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hltp.errors import ConfigError

MARKER = "demo.json"
"""Written last into the demo folder: its presence marks a folder a demo may replace."""

PROGRESS_EVERY_S = 10.0
"""Seconds between two progress lines of a stage that reports no bar."""

TRAINING_HEARTBEAT_S = 25.0
"""Seconds between two "still running" lines of a training stage (besides Lightning's)."""

OUTPUTS = ("tracks.parquet", "cache", "teacher", "student", "results", "scenes.png", MARKER)
"""What a demo writes into its folder (and, with --force, removes first)."""


@dataclass(frozen=True)
class DemoPreset:
    """The sizes of one demo run.

    Attributes:
        minutes: simulated minutes of traffic (after SUMO's warm-up).
        stride: candidate sample frames every ``stride`` source frames (10 Hz).
        batch_size: training scenes per batch.
        teacher_epochs, student_epochs: training epochs.
        pretrain_epochs: MSE-only epochs of each.
        train_batches: batches per training epoch (int) or fraction of the split (float).
        student_train_batches: the student's, if different (its steps are cheaper).
        val_batches: validation batches per epoch.
        teacher_overrides, student_overrides: model-config overrides (``--set model.overrides``).
        plot_scenes: test scenes drawn.
        patience: stop a training once validation has not improved for this many epochs (0:
            train every epoch); the epochs are then a ceiling.
        teacher_minutes, student_minutes: wall-clock budget of each training (None: none).
    """

    minutes: float
    stride: int
    batch_size: int
    teacher_epochs: int
    student_epochs: int
    pretrain_epochs: int
    train_batches: int | float
    val_batches: int | float
    teacher_overrides: dict[str, Any] = field(default_factory=dict)
    student_overrides: dict[str, Any] = field(default_factory=dict)
    plot_scenes: int = 4
    student_train_batches: int | float | None = None
    patience: int = 0
    teacher_minutes: float | None = None
    student_minutes: float | None = None


PRESETS: dict[str, DemoPreset] = {
    "full": DemoPreset(
        minutes=4.0,
        stride=10,
        batch_size=128,
        teacher_epochs=12,
        student_epochs=12,
        pretrain_epochs=2,
        train_batches=60,
        val_batches=4,
        student_train_batches=100,
        teacher_overrides={"embed_size": 64, "transformer_ff": 128, "surround_channels": [16, 32]},
        patience=2,
        teacher_minutes=4.0,
        student_minutes=2.0,
    ),
    "quick": DemoPreset(
        minutes=1.0,
        stride=20,
        batch_size=32,
        teacher_epochs=1,
        student_epochs=1,
        pretrain_epochs=0,
        train_batches=3,
        val_batches=1,
        plot_scenes=2,
        teacher_overrides={
            "embed_size": 32,
            "transformer_ff": 64,
            "surround_channels": [8, 16],
            "transformer_heads": 2,
        },
    ),
}


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="simulate, prepare, train teacher and student, evaluate, plot (prints its progress)",
        description=(
            "The whole pipeline on the embedded SUMO highway: simulate traffic, prepare samples, "
            "train the teacher, distil the student, evaluate both against constant velocity on "
            "the test split, print the table and plot test scenes. It prints its training "
            "budget first, then each stage as it starts and ends with its duration, and progress "
            "within the long ones (a bar per epoch with its ETA on a terminal, a line every few "
            "seconds elsewhere). --quick is a short smoke run."
        ),
    )
    parser.add_argument(
        "--out", default="hltp-demo", metavar="DIR", help="output folder (default hltp-demo)"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run: a few training batches, numbers that only show the pipeline works",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="no progress bars or lines: only stages and results"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the simulation, split and training"
    )
    parser.add_argument(
        "--force", action="store_true", help="replace the outputs of an earlier demo in --out"
    )
    parser.set_defaults(func=run)


def _prepare_out(out: Path, force: bool) -> None:
    present = [name for name in OUTPUTS if (out / name).exists()]
    if not present:
        out.mkdir(parents=True, exist_ok=True)
        return
    if not force:
        raise ConfigError(
            f"{out} holds the outputs of an earlier demo ({', '.join(present)}): pass --force "
            "to replace them or choose another --out"
        )
    if not (out / MARKER).is_file():
        raise ConfigError(
            f"{out} holds {', '.join(present)} but no {MARKER}: not a demo folder, "
            "refusing to delete anything"
        )
    for name in present:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()


def _train_overrides(
    preset: DemoPreset,
    epochs: int,
    batches: int | float,
    overrides: dict[str, Any],
    minutes: float | None = None,
) -> list[str]:
    settings = [
        f"trainer.patience={preset.patience}",
        f"trainer.max_time_min={'null' if minutes is None else minutes}",
        f"data.batch_size={preset.batch_size}",
        f"trainer.epochs={epochs}",
        f"trainer.limit_train_batches={batches}",
        f"trainer.limit_val_batches={preset.val_batches}",
        f"loss.pretrain_epochs={preset.pretrain_epochs}",
        f"optim.restart_epochs={max(1, preset.pretrain_epochs)}",
        "trainer.log_every_n_steps="
        f"{5 if isinstance(batches, float) else max(1, min(5, batches // 2))}",
        "trainer.accelerator=cpu",
    ]
    return settings + [f"model.overrides.{k}={json.dumps(v)}" for k, v in overrides.items()]


def _quiet_lightning() -> None:
    """Keep the demo's output to its own stages: no Lightning banners, tips or summaries."""
    import logging
    import warnings

    for name in ("lightning.pytorch", "lightning.fabric", "lightning"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*LeafSpec.*")
    warnings.filterwarnings("ignore", message=r".*smaller than the logging interval.*")


def _budget(preset: DemoPreset) -> str:
    """The work a preset asks for, printed before the first stage."""

    def epochs(count: int, batches: int | float, minutes: float | None) -> str:
        per_epoch = f"{batches:g} of the training split" if isinstance(batches, float) else batches
        text = f"{count} epoch(s) of {per_epoch} batches of {preset.batch_size}"
        if preset.patience:
            text = f"until validation stops improving ({preset.patience} epochs), at most {text}"
        return text if minutes is None else f"{text} or {minutes:g} min"

    student_batches = preset.student_train_batches or preset.train_batches
    return (
        f"{preset.minutes:g} min of simulated traffic; the teacher trains "
        f"{epochs(preset.teacher_epochs, preset.train_batches, preset.teacher_minutes)}, the "
        f"student {epochs(preset.student_epochs, student_batches, preset.student_minutes)}"
        " (its budget starts after one pass of the frozen teacher over the training split, "
        "whose outputs the distillation reads)"
    )


def run(args: argparse.Namespace) -> int:
    from hltp.cli.stage_progress import StageProgress
    from hltp.evaluation import evaluate_on_cache, format_rmse_table
    from hltp.io import write_json, write_text
    from hltp.plotting.scenes import plot_from_cache
    from hltp.samples import ProtocolConfig, prepare_samples
    from hltp.simulation.run import simulate
    from hltp.tracks.store import write_tracks
    from hltp.training.config import resolve_config
    from hltp.training.trainer import train

    _quiet_lightning()
    preset_name = "quick" if args.quick else "full"
    preset = PRESETS[preset_name]
    out = Path(args.out)
    _prepare_out(out, args.force)
    began = time.monotonic()
    quiet = bool(args.quiet)
    stages = StageProgress(6, quiet=quiet, every_s=PROGRESS_EVERY_S)
    # Lightning's lines do not reach `stages`: a slower heartbeat covers the parts of a
    # training stage that print nothing (loading, the teacher-outputs pass before the bar)
    training_beat = StageProgress(6, quiet=quiet, every_s=TRAINING_HEARTBEAT_S)
    print(f"hltp demo{' --quick' if args.quick else ''}: {_budget(preset)}", flush=True)

    stages.start(1, f"simulate {preset.minutes:g} min of traffic on the embedded I-80-like highway")

    def simulated(done_s: float, total_s: float) -> None:
        stages.update(f"simulated {done_s:,.0f} of {total_s:,.0f} s of traffic")

    with stages.heartbeat("simulation"):
        sim = simulate(preset.minutes, args.seed, progress=simulated)
        tracks = write_tracks(sim.tracks, out / "tracks.parquet")
    stages.done(f"{sim.vehicles:,} vehicles, {sim.lane_changes:,} lane changes, {sim.rows:,} rows")

    stages.start(2, f"prepare samples (every {preset.stride} frames)")
    with stages.heartbeat("preparing samples"):
        summary = prepare_samples(
            [tracks], out / "cache", ProtocolConfig(stride=preset.stride, split_seed=args.seed)
        )
    splits = {name: info["samples"] for name, info in summary["splits"].items()}
    stages.done(", ".join(f"{name} {count:,}" for name, count in splits.items()))

    # the training stages show Lightning's bar (a terminal) or lines (elsewhere), unless quiet
    flags = {"data.cache": str(out / "cache"), "seed": args.seed, "trainer.progress_bar": not quiet}
    stages.start(3, "train the teacher (3 s of history)")
    teacher_config = resolve_config(
        kind="teacher",
        overrides=_train_overrides(
            preset,
            preset.teacher_epochs,
            preset.train_batches,
            preset.teacher_overrides,
            preset.teacher_minutes,
        ),
        flags=flags,
    )
    with training_beat.heartbeat("training the teacher"):
        teacher = train(teacher_config, out / "teacher")
    stages.done(f"best val RMSE {teacher.best_val_rmse:.2f} m (mean of 1-5 s)")

    stages.start(4, "distil the student (1.5 s of history) from the frozen teacher")
    student_config = resolve_config(
        kind="student",
        overrides=_train_overrides(
            preset,
            preset.student_epochs,
            preset.student_train_batches or preset.train_batches,
            preset.student_overrides,
            preset.student_minutes,
        ),
        flags={**flags, "distill.teacher": str(teacher.best)},
    )
    with training_beat.heartbeat("distilling the student"):
        student = train(student_config, out / "student")
    stages.done(f"best val RMSE {student.best_val_rmse:.2f} m (mean of 1-5 s)")

    stages.start(5, "evaluate teacher, student and constant velocity on the test split")
    results = []
    for name, model in (("teacher", teacher.best), ("student", student.best), ("cv", None)):
        started = time.monotonic()
        with stages.heartbeat(f"evaluating the {name}"):
            result = (
                evaluate_on_cache(out / "cache", checkpoint=model, split="test")
                if model is not None
                else evaluate_on_cache(out / "cache", baseline="cv", split="test")
            )
        result.write_json(out / "results" / f"{name}.json")
        results.append(result)
        stages.note(
            f"{name}: {result.samples:,} test samples in {time.monotonic() - started:.0f} s"
        )
    table = format_rmse_table(results)
    write_text(out / "results" / "table.txt", table + "\n")
    stages.done()

    stages.start(6, f"plot {preset.plot_scenes} test scenes with the student's predictions")
    with stages.heartbeat("plotting"):
        png, indices = plot_from_cache(
            out / "cache",
            out / "scenes.png",
            checkpoint=student.best,
            split="test",
            count=preset.plot_scenes,
            seed=args.seed,
            ncols=2,
        )
    stages.done(f"scenes {indices}")

    write_json(
        out / MARKER,
        {
            "preset": preset_name,
            "settings": dataclasses.asdict(preset),
            "seed": args.seed,
            "minutes": round((time.monotonic() - began) / 60.0, 2),
            "samples": splits,
        },
    )
    print()
    print(table)
    if args.quick:
        print(
            "(--quick trains on a few batches only: these figures show that the pipeline runs,\n"
            " not what the models can do; run 'hltp demo' without --quick for that)"
        )
    print()
    print(
        f"hltp demo{' --quick' if args.quick else ''}: finished in "
        f"{(time.monotonic() - began) / 60:.1f} min"
    )
    print(f"  tracks:        {tracks}")
    print(f"  sample cache:  {out / 'cache'}")
    print(f"  teacher:       {teacher.best}   (curves {teacher.curves})")
    print(f"  student:       {student.best}   (curves {student.curves})")
    print(f"  evaluations:   {out / 'results'}  (teacher.json, student.json, cv.json, table.txt)")
    print(f"  scene plot:    {png}")
    print(
        f"  next:          hltp evaluate --checkpoint {student.best} --data {out / 'cache'} "
        "--mode all"
    )
    return 0
