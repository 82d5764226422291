"""The paper's experiments as functions: train (or reuse) every variant and seed, evaluate on
the test split, write the tables.

Each experiment writes ``OUT/<name>.md`` and ``OUT/<name>.csv`` (more tables: ``<name>_2.csv``
...) and keeps its trained runs in ``OUT/runs/`` (shared between experiments with the same
``--out``: ``overall`` and ``protocols`` train the same models once).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hltp import __version__
from hltp.errors import ConfigError
from hltp.evaluation.evaluate import (
    DEFAULT_HORIZONS_S,
    EvaluationOptions,
    EvaluationResult,
    Provenance,
    evaluate,
    load_model_under_test,
)
from hltp.evaluation.modes import BEST_OF_9, EVALUATION_MODES, MODE_LABELS, MOST_LIKELY, ORACLE
from hltp.experiments import figures
from hltp.experiments.runs import Schedule, TrainedRun, given_teacher, train_or_reuse
from hltp.experiments.specs import (
    EXPERIMENT_MODELS,
    MISSING_SETS,
    OBSERVATION,
    OBSERVATION_INITIAL,
    OBSERVATION_STEPS,
    SWA_SIZE_NAMES,
    SWA_STRIDE_NAMES,
    TEACHER,
    VARIANTS,
    Variant,
    with_teachers,
)
from hltp.experiments.tables import Table, write_tables
from hltp.models.config import ModelConfig
from hltp.samples.cache import SampleCache
from hltp.samples.dataset import SampleDataset
from hltp.samples.views import HistoryView

RMSE_COLUMNS: list[str] = [f"{h:g} s" for h in DEFAULT_HORIZONS_S] + ["AVG"]


@dataclass
class Context:
    """What every experiment needs.

    Attributes:
        cache: the opened sample cache. cache_dir: its folder. out: the output folder.
        seeds: the seeds of every trained model. schedule: how long to train.
        command: the command line, for the table heads. split: the evaluated split.
        batch_size: evaluation batch size (scenes).
        transfer: another opened cache the trained models are also evaluated on (its split
            ``split``), by the experiments that report transfer; transfer_dir: its folder.
        teacher: a teacher trained elsewhere (:func:`~hltp.experiments.runs.given_teacher`)
            that stands in for the ``teacher`` variant: not trained, evaluated once, every
            seed's students distil from it. None: the experiment trains one per seed.
    """

    cache: SampleCache
    cache_dir: Path
    out: Path
    seeds: tuple[int, ...]
    schedule: Schedule
    command: str
    split: str = "test"
    batch_size: int = 256
    transfer: SampleCache | None = None
    transfer_dir: Path | None = None
    teacher: TrainedRun | None = None

    @property
    def full_history_steps(self) -> int:
        """Steps of the protocol's whole history window (16 = 3 s at 5 Hz)."""
        protocol = self.cache.protocol
        return round(protocol.history_s * protocol.sample_rate_hz) + 1


Runs = dict[tuple[str, int], TrainedRun | None]
"""(variant name, seed) -> its trained run (None: evaluated as built)."""


def training_order(variants: Sequence[Variant]) -> list[Variant]:
    """Teachers first, then the students distilled from them, then everything else (stable)."""
    rank = {"teacher": 0, "student": 1, "student-s": 1}
    return sorted(variants, key=lambda v: rank.get(v.kind, 2))


def train_variants(ctx: Context, names: Sequence[str]) -> Runs:
    """Every variant of ``names`` (and the teachers they need) for every seed: seed by seed, so
    an interrupted experiment has whole seeds done; within a seed teachers first, then their
    students, then the baselines."""
    runs: Runs = {}
    summary = ctx.cache.summary
    variants = training_order(with_teachers(tuple(names)))
    for variant in variants:
        if not variant.trainable:
            runs[(variant.name, 0)] = None
    for seed in ctx.seeds:
        for variant in variants:
            if not variant.trainable:
                continue
            if variant.name == TEACHER.name and ctx.teacher is not None:
                runs[(variant.name, seed)] = ctx.teacher
                continue
            teacher = runs[(variant.teacher, seed)] if variant.teacher else None
            runs[(variant.name, seed)] = train_or_reuse(
                variant,
                seed,
                cache_dir=ctx.cache_dir,
                data_summary=summary,
                runs_root=ctx.out / "runs",
                schedule=ctx.schedule,
                teacher=teacher,
                report=_report,
            )
    return runs


def _report(line: str) -> None:
    """A line of the experiment's log on stderr (stdout carries the written files)."""
    print(f"hltp experiment: {line}", file=sys.stderr, flush=True)


def seeds_of(ctx: Context, variant: Variant) -> tuple[int, ...]:
    """The seeds a variant has runs for: one for the models with nothing to train (seed 0)
    and for a given teacher (the first seed; every seed has the same run)."""
    if not variant.trainable:
        return (0,)
    if variant.name == TEACHER.name and ctx.teacher is not None:
        return ctx.seeds[:1]
    return ctx.seeds


def evaluate_variant(
    ctx: Context,
    variant: Variant,
    run: TrainedRun | None,
    *,
    modes: Sequence[str] = (MOST_LIKELY,),
    missing: tuple[int, int] | None = None,
) -> EvaluationResult:
    """One variant (its checkpoint, or built when untrained) on the test split.

    Args:
        missing: ``(a, b)``: the model sees the full 16-step history with steps a..b removed
            and refilled by linear interpolation (it takes the most recent steps it reads).
    """
    under = load_model_under_test(
        checkpoint=run.checkpoint if run is not None else None,
        baseline=None if run is not None else variant.kind,
        cache=ctx.cache,
    )
    view = under.view
    if missing is not None:
        view = HistoryView(
            steps=ctx.full_history_steps,
            rate_hz=view.rate_hz,
            future_steps=view.future_steps,
            missing=missing,
        )
    return evaluate(
        under.model,
        SampleDataset.from_cache(ctx.cache, ctx.split, view),
        modes=modes,
        provenance=Provenance(
            model_name=variant.name,
            checkpoint=under.checkpoint,
            split=ctx.split,
            history_steps=view.steps,
            data_summary=ctx.cache.summary,
        ),
        options=EvaluationOptions(batch_size=ctx.batch_size),
    )


def rmse_row(result: EvaluationResult, mode: str = MOST_LIKELY) -> list[float]:
    """RMSE (m) at 1..5 s and their average, of one mode."""
    figures = result.modes[mode]
    return [
        *(float(v) if v is not None else np.nan for v in figures.rmse_m),
        float(figures.rmse_avg_m),
    ]


def dataset_text(ctx: Context) -> str:
    """One line: the cache, its samples (vehicles) per split and its source files."""
    summary = ctx.cache.summary
    sizes = ", ".join(
        f"{name} {info.get('samples', '?')} ({info.get('vehicles', '?')} vehicles)"
        for name, info in summary.get("splits", {}).items()
        if isinstance(info, dict)
    )
    names = [src.get("name", "?") for src in summary.get("sources", []) if isinstance(src, dict)]
    parts = [
        f"cache {ctx.cache_dir.name}",
        f"samples per split: {sizes}" if sizes else "",
        f"sources: {', '.join(names)}" if names else "",
    ]
    return "; ".join(p for p in parts if p)


def head(ctx: Context, mode_text: str) -> dict[str, str]:
    """The facts at the head of every table."""
    s = ctx.schedule
    schedule = "quick (smoke run: numbers meaningless)" if s.quick else "full"
    if s.epochs is not None:
        schedule += f", {s.epochs} epochs"
    if s.teacher_epochs is not None:
        schedule += f", teacher {s.teacher_epochs} epochs"
    if s.teacher_fraction is not None:
        schedule += f" of {s.teacher_fraction:g} of the training split each"
    if s.settings:
        schedule += "; every model: " + ", ".join(s.settings)
    if s.teacher_settings:
        schedule += "; teachers: " + ", ".join(s.teacher_settings)
    seeds = ", ".join(map(str, ctx.seeds)) + " (models without parameters: evaluated once"
    seeds += ", the given teacher too)" if ctx.teacher is not None else ")"
    facts = {
        "command": ctx.command,
        "seeds": seeds,
        "dataset": dataset_text(ctx),
        "split evaluated": ctx.split,
        "evaluation mode": mode_text,
        "schedule": schedule,
        "hltp version": __version__,
    }
    if ctx.teacher is not None:
        facts["teacher"] = (
            f"{ctx.teacher.checkpoint.name} of {ctx.teacher.run_dir.name} (sha256 "
            f"{ctx.teacher.fingerprint}), trained elsewhere; every seed's students distil from it"
        )
    return facts


def variant_results(
    ctx: Context,
    runs: Runs,
    name: str,
    *,
    modes: Sequence[str] = (MOST_LIKELY,),
    missing: tuple[int, int] | None = None,
) -> list[EvaluationResult]:
    """The evaluations of variant ``name`` on ``ctx``'s cache and split, one per seed (one for
    a model with nothing to train), each under the evaluation ``modes``."""
    variant = VARIANTS[name]
    return [
        evaluate_variant(ctx, variant, runs[(name, seed)], modes=modes, missing=missing)
        for seed in seeds_of(ctx, variant)
    ]


def overall(ctx: Context) -> list[Path]:
    """Table II (models x RMSE at 1-5 s and AVG) and Table III (parameter counts)."""
    from hltp.models.registry import count_parameters

    runs = train_variants(ctx, EXPERIMENT_MODELS["overall"])
    rmse = Table("RMSE per horizon, most likely mode (Table II)", ["model"], RMSE_COLUMNS, unit="m")
    params = Table("Parameters (Table III)", ["model", "kind"], ["parameters"], decimals=0)
    for name in EXPERIMENT_MODELS["overall"]:
        variant = VARIANTS[name]
        rmse.add([variant.label], [rmse_row(r) for r in variant_results(ctx, runs, name)])
        run = runs[(name, seeds_of(ctx, variant)[0])]
        under = load_model_under_test(
            checkpoint=run.checkpoint if run else None,
            baseline=None if run else variant.kind,
            cache=ctx.cache,
        )
        params.add([variant.label, variant.kind], [[count_parameters(under.model)]])
    written = write_tables(ctx.out / "overall", head(ctx, MODE_LABELS[MOST_LIKELY]), [rmse, params])
    return [*written, figures.horizon_lines(rmse, ctx.out / "overall.png")]


def components(ctx: Context) -> list[Path]:
    """Table IV a/b: the ablations A-F against the full student (G)."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["components"])
    table = Table(
        "RMSE per horizon of the ablations, most likely mode (Table IV a/b)",
        ["method"],
        RMSE_COLUMNS,
        unit="m",
    )
    for name in EXPERIMENT_MODELS["components"]:
        label = "G: full model (HLTP)" if name == "student" else VARIANTS[name].label
        table.add([label], [rmse_row(r) for r in variant_results(ctx, runs, name)])
    notes = (
        "B and C remove teacher components: their students distil from a teacher trained "
        "with the same ablation. F replaces KDM by fixed unit weights."
    )
    written = write_tables(
        ctx.out / "components", head(ctx, MODE_LABELS[MOST_LIKELY]), [table], notes
    )
    return [*written, figures.horizon_bars([table], ctx.out / "components.png")]


def protocols(ctx: Context) -> list[Path]:
    """Most likely vs oracle vs best-of-9 RMSE for every model of ``overall``."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["protocols"])
    table = Table(
        "RMSE per horizon and evaluation protocol", ["model", "protocol"], RMSE_COLUMNS, unit="m"
    )
    for name in EXPERIMENT_MODELS["protocols"]:
        results = variant_results(ctx, runs, name, modes=EVALUATION_MODES)
        for mode in (MOST_LIKELY, ORACLE, BEST_OF_9):
            table.add([VARIANTS[name].label, mode], [rmse_row(r, mode) for r in results])
    notes = "\n".join(f"- `{m}`: {MODE_LABELS[m]}" for m in EVALUATION_MODES)
    notes += (
        "\n\nOracle and best-of-9 use the ground-truth future to choose the mode; only the "
        "most likely mode is a prediction a user could act on. Single-mode models score the "
        "same under all three."
    )
    return write_tables(
        ctx.out / "protocols", head(ctx, "all three (see the protocol column)"), [table], notes
    )


def missing(ctx: Context) -> list[Path]:
    """Table IV d: the five missing-data test sets (steps a..b of the 16 removed, refilled
    linearly), evaluated with the models trained on complete histories (no retraining)."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["missing"])
    table = Table(
        "RMSE per horizon with missing history, most likely mode (Table IV d)",
        ["model", "test set"],
        RMSE_COLUMNS,
        unit="m",
    )
    for name in EXPERIMENT_MODELS["missing"]:
        variant = VARIANTS[name]
        table.add(
            [variant.label, "complete"], [rmse_row(r) for r in variant_results(ctx, runs, name)]
        )
        for a, b in MISSING_SETS:
            results = variant_results(ctx, runs, name, missing=(a, b))
            table.add([variant.label, f"{a}-{b}"], [rmse_row(r) for r in results])
    notes = (
        "Steps are 1-based among the 16 history steps (3 s at 5 Hz, step 16 = now); a..b are "
        "removed from every vehicle and refilled by linear interpolation between steps a-1 "
        "and b+1. Models reading fewer steps (the students: 8) take the most recent ones of "
        "the refilled history."
    )
    written = write_tables(ctx.out / "missing", head(ctx, MODE_LABELS[MOST_LIKELY]), [table], notes)
    return [
        *written,
        figures.column_lines(
            table,
            ctx.out / "missing.png",
            x_key="test set",
            series_key="model",
            value_columns=["AVG", "5 s"],
        ),
    ]


def observation(ctx: Context) -> list[Path]:
    """Table IV c: the student trained and tested on T_obs = 4, 6, 8, 10, 12, 16 history steps,
    the most recent ones (ending now) and the initial ones (starting 3 s before now); one model
    per T_obs and window, the teacher shared."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["observation"])
    table = Table(
        "RMSE per horizon by observed history steps and window, most likely mode (Table IV c)",
        ["T_obs", "history (s)", "window"],
        RMSE_COLUMNS,
        unit="m",
    )
    rate = ctx.cache.protocol.sample_rate_hz
    for window, names in (("recent", OBSERVATION), ("initial", OBSERVATION_INITIAL)):
        for steps, name in zip(OBSERVATION_STEPS, names, strict=True):
            table.add(
                [str(steps), f"{(steps - 1) / rate:g}", window],
                [rmse_row(r) for r in variant_results(ctx, runs, name)],
            )
    notes = (
        "Each T_obs and window is its own student (history_steps = T_obs; SWA window "
        "2 T_obs x 24 with strides T_obs/2 x 6, so z_x = z_y = 5 as in the default 8-step "
        "student), distilled from the same teacher (which reads its recent 16 steps: its "
        "outputs are precomputed). A history of T steps spans (T - 1) / 5 Hz seconds; the "
        "initial window of T steps ends (16 - T) / 5 Hz seconds before now, and positions "
        "stay relative to the target now. T_obs = 16 is the whole window, the same model "
        "in both rows."
    )
    written = write_tables(
        ctx.out / "observation", head(ctx, MODE_LABELS[MOST_LIKELY]), [table], notes
    )
    return [
        *written,
        figures.column_lines(
            table,
            ctx.out / "observation.png",
            x_key="T_obs",
            series_key="window",
            value_columns=["AVG", "5 s"],
        ),
    ]


def _swa_table(ctx: Context, runs: Runs, title: str, names: Sequence[str]) -> Table:
    table = Table(title, ["window (l x d)", "strides (x / y)", "windows z"], RMSE_COLUMNS, unit="m")
    for name in names:
        run = runs[(name, ctx.seeds[0])]
        if run is None:
            raise ConfigError(f"{name}: an SWA variant is a trained student, not a fixed model")
        config = load_model_under_test(checkpoint=run.checkpoint, cache=ctx.cache).model.config
        if not isinstance(config, ModelConfig):
            raise ConfigError(f"{name}: {run.checkpoint} is not an HLTP model with an SWA")
        (l, d), (sx, sy) = config.swa_window, config.swa_stride
        table.add(
            [f"{l} x {d}", f"{sx} / {sy}", str(config.swa_window_counts[0])],
            [rmse_row(r) for r in variant_results(ctx, runs, name)],
        )
    return table


def swa(ctx: Context) -> list[Path]:
    """Table V a/b: the student's SWA window strides and window sizes."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["swa"])
    tables = [
        _swa_table(
            ctx,
            runs,
            "RMSE per horizon by SWA strides, most likely mode (Table V a)",
            SWA_STRIDE_NAMES,
        ),
        _swa_table(
            ctx,
            runs,
            "RMSE per horizon by SWA window size, most likely mode (Table V b)",
            SWA_SIZE_NAMES,
        ),
    ]
    notes = (
        "On the student's 32 x 48 query/key map (8 steps x 4 heads, head_dim 48). The paper's "
        "x values (window 32, stride_x 8 or 16) refer to the teacher's 64-row map and are "
        "halved here; its table also breaks its own condition z_x = z_y for most columns, so "
        "each variant's window height l is chosen to keep z_x = z_y (docs/experiments.md)."
    )
    written = write_tables(ctx.out / "swa", head(ctx, MODE_LABELS[MOST_LIKELY]), tables, notes)
    return [*written, figures.horizon_bars(tables, ctx.out / "swa.png")]


EXPERIMENTS: dict[str, Callable[[Context], list[Path]]] = {
    "overall": overall,
    "components": components,
    "observation": observation,
    "missing": missing,
    "swa": swa,
    "protocols": protocols,
}
"""Experiment name -> function (``hltp experiment NAME``)."""

TRANSFER_EXPERIMENTS: tuple[str, ...] = ("parametrisation", "robustness")
"""The experiments that evaluate their models on a second cache (``--transfer-data``)."""

TEACHER_EXPERIMENTS: tuple[str, ...] = (
    "overall",
    "protocols",
    "missing",
    "observation",
    "swa",
    "distillation",
)
"""The experiments that can take a teacher trained elsewhere (``--teacher``): those whose
students all distil from the ``teacher`` variant (``components`` also trains the teacher
ablations B and C, ``parametrisation`` and ``robustness`` have no teacher)."""


def run_experiment(
    name: str,
    *,
    data: str | Path,
    out: str | Path,
    seeds: Sequence[int] = (0, 1, 2),
    schedule: Schedule | None = None,
    command: str = "",
    split: str = "test",
    transfer_data: str | Path | None = None,
    teacher: str | Path | None = None,
    train_only: bool = False,
    models: Sequence[str] = (),
) -> list[Path]:
    """Run the experiment ``name`` on the sample cache ``data``; returns the files written.

    ``train_only``: train (or reuse) the experiment's models, or only ``models`` and the
    teachers they need, for every seed, and stop: nothing is evaluated or written. So several
    processes can share the training of one ``out`` (each its own models or seeds; a run is
    trained by one process at a time, the others wait for it:
    :mod:`hltp.experiments.run_lock`); the experiment run without it afterwards reuses what
    they trained.

    ``transfer_data``: a second cache the trained models are also evaluated on (its split
    ``split``); only the experiments in :data:`TRANSFER_EXPERIMENTS` take one.
    ``teacher``: a trained teacher checkpoint (or run directory) used instead of training one
    per seed (:attr:`Context.teacher`); only the experiments in
    :data:`TEACHER_EXPERIMENTS` take one.

    Raises:
        ConfigError: an unknown experiment or no seeds.
        CacheError, CheckpointError: from the data and the training.
    """
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; experiments: {', '.join(EXPERIMENTS)}")
    if not seeds:
        raise ConfigError("--seeds: give at least one seed")
    if models and not train_only:
        raise ConfigError("--models: only with --train-only (the tables need every model)")
    chosen = chosen_models(name, models, teacher_given=teacher is not None) if train_only else ()
    cache_dir = Path(data)
    cache = SampleCache.open(cache_dir)
    if split not in cache.summary.get("splits", {split: None}):
        raise ConfigError(f"{cache_dir}: no split {split!r} in this cache")
    transfer, transfer_dir = None, None
    if transfer_data is not None:
        if name not in TRANSFER_EXPERIMENTS:
            raise ConfigError(
                f"--transfer-data: only {', '.join(TRANSFER_EXPERIMENTS)} report transfer"
            )
        transfer_dir = Path(transfer_data)
        transfer = SampleCache.open(transfer_dir)
        if split not in transfer.summary.get("splits", {split: None}):
            raise ConfigError(f"{transfer_dir}: no split {split!r} in this cache")
    given = None
    if teacher is not None:
        if name not in TEACHER_EXPERIMENTS:
            raise ConfigError(
                f"--teacher: only {', '.join(TEACHER_EXPERIMENTS)} distil from the teacher "
                "variant (the others train teacher ablations or no teacher)"
            )
        given = given_teacher(teacher)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(
        cache=cache,
        cache_dir=cache_dir,
        out=out,
        seeds=tuple(int(s) for s in seeds),
        schedule=schedule or Schedule(),
        command=command or f"hltp experiment {name}",
        split=split,
        transfer=transfer,
        transfer_dir=transfer_dir,
        teacher=given,
    )
    if train_only:
        train_variants(ctx, chosen)
        return []
    return EXPERIMENTS[name](ctx)


def chosen_models(
    name: str, wanted: Sequence[str], *, teacher_given: bool = False
) -> tuple[str, ...]:
    """The models of experiment ``name`` that ``--train-only --models`` names (all of its
    models where ``wanted`` is empty), checked against the models it trains and the teachers
    they need.

    Raises:
        ConfigError: a name that is not one of them, one with nothing to train (constant
            velocity), or the teacher where one is given (``--teacher``).
    """
    models = EXPERIMENT_MODELS[name]
    allowed = [v.name for v in with_teachers(models) if v.trainable]
    if teacher_given:
        allowed = [n for n in allowed if n != TEACHER.name]
    unknown = [n for n in wanted if n not in allowed]
    if unknown:
        raise ConfigError(
            f"--models: {', '.join(unknown)}: not a model that the {name} experiment trains "
            f"here (it trains: {', '.join(allowed)})"
        )
    return tuple(wanted) or models
