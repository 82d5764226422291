"""``hltp experiment distillation``: does the teacher help the student, and does KDM help?

Three students of the same architecture, every seed: trained without a teacher (no
distillation terms at all, ``distill.modulation: none``), distilled with fixed unit weights
(ablation F) and distilled with KDM (the default student); constant velocity and the teacher
as reference rows. Tables (``OUT/distillation.md``, ``.csv``, ``_2.csv`` ...):

1. RMSE per horizon, most likely mode, mean ± sd over seeds;
2. paired differences over seeds (fixed - none, KDM - none, KDM - fixed, and teacher - none:
   the paper's premise, a teacher better than the student trained without it) with the
   verdict ``|mean| > 2 sd / sqrt(n)`` (:func:`hltp.experiments.paired.paired_differences`);
   a teacher given with ``--teacher`` is one run, set against every seed of the student;
3. a cluster bootstrap over test vehicles of the RMSE difference, the per-sample squared
   errors averaged over seeds (:func:`hltp.experiments.paired.vehicle_bootstrap`);
4. RMSE per horizon, best of 9 modes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hltp.errors import ConfigError
from hltp.evaluation.evaluate import DEFAULT_HORIZONS_S, horizon_steps, load_model_under_test
from hltp.evaluation.metrics import squared_errors
from hltp.evaluation.modes import BEST_OF_9, MODE_LABELS, MOST_LIKELY, select_modes
from hltp.experiments import figures
from hltp.experiments.paired import (
    paired_differences,
    paired_t_p_value,
    vehicle_bootstrap,
)
from hltp.experiments.runner import (
    RMSE_COLUMNS,
    Context,
    Runs,
    head,
    rmse_row,
    seeds_of,
    train_variants,
    variant_results,
)
from hltp.experiments.specs import EXPERIMENT_MODELS, VARIANTS
from hltp.experiments.tables import Table, write_tables
from hltp.samples.dataset import SampleDataset

COMPARISONS: tuple[tuple[str, str, str], ...] = (
    ("fixed - none", "student-F", "student-none"),
    ("KDM - none", "student", "student-none"),
    ("KDM - fixed", "student", "student-F"),
    ("teacher - none", "teacher", "student-none"),
)
"""(label, model A, model B) of the differences ``A - B`` reported (negative: A is better)."""

BOOTSTRAP_RESAMPLES = 1000
BOOTSTRAP_SEED = 0


@torch.no_grad()
def sample_squared_errors(
    model: nn.Module,
    dataset: SampleDataset,
    *,
    mode: str = MOST_LIKELY,
    horizons_s: Sequence[float] = DEFAULT_HORIZONS_S,
    batch_size: int = 256,
) -> np.ndarray:
    """Per test sample, the squared error of one mode's mean at each horizon.

    The same selection (:func:`hltp.evaluation.modes.select_modes`), horizons
    (:func:`hltp.evaluation.evaluate.horizon_steps`) and errors
    (:func:`hltp.evaluation.metrics.squared_errors`) as :func:`hltp.evaluation.evaluate`:
    the root of a column's mean (NaNs left out) is the evaluation's RMSE at that horizon.

    Args:
        model: ``forward(SceneBatch) -> Prediction`` (put in eval mode here, run on CPU).
        dataset: the split in the model's view.
        mode: the evaluation mode whose selected mode is scored.
        horizons_s: the horizons (s).
        batch_size: samples per forward pass.

    Returns:
        (S, H) float64 squared errors (m^2), NaN where the sample has no ground truth at
        that horizon.
    """
    model.eval()
    n = len(dataset)
    out: list[np.ndarray] = []
    for start in range(0, n, batch_size):
        batch = dataset.batch(list(range(start, min(start + batch_size, n))))
        pred = model(batch)
        at = [k - 1 for k in horizon_steps(float(batch.dt), batch.future.shape[1], horizons_s)]
        track = pred.select(select_modes(pred, batch, mode))  # (B, F, 5)
        sq = squared_errors(track[..., :2].double(), batch.future.double())[:, at]
        sq = torch.where(batch.future_mask[:, at], sq, torch.nan)
        out.append(sq.cpu().numpy())
    return np.concatenate(out, axis=0).astype(np.float64)


def vehicle_labels(dataset: SampleDataset) -> np.ndarray:
    """(S,) one label per sample naming its vehicle: ``recording_id/vehicle_id``."""
    info = dataset.sample_info()
    return np.array(
        [f"{r}/{v}" for r, v in zip(info["recording_id"], info["vehicle_id"], strict=True)],
        dtype=object,
    )


def _seed_averaged_errors(ctx: Context, runs: Runs, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(S, H) squared errors of variant ``name`` averaged over its seeds, and the (S,)
    vehicle labels of the samples."""
    per_seed: list[np.ndarray] = []
    labels: np.ndarray | None = None
    for seed in seeds_of(ctx, VARIANTS[name]):
        run = runs[(name, seed)]
        if run is None:
            raise ConfigError(f"{name}: a student is trained, not built")
        under = load_model_under_test(checkpoint=run.checkpoint, cache=ctx.cache)
        dataset = SampleDataset.from_cache(ctx.cache, ctx.split, under.view)
        per_seed.append(sample_squared_errors(under.model, dataset, batch_size=ctx.batch_size))
        if labels is None:
            labels = vehicle_labels(dataset)
    assert labels is not None
    return np.mean(np.stack(per_seed), axis=0), labels


def per_seed_rows(figures: np.ndarray, seeds: int) -> np.ndarray:
    """(n, H) one row per seed: ``figures`` as they are, or its single row (a model evaluated
    once, such as a given teacher) repeated for each of the ``seeds``.

    Raises:
        ValueError: neither one row nor ``seeds`` rows.
    """
    rows = np.atleast_2d(figures)
    if rows.shape[0] == seeds:
        return rows
    if rows.shape[0] == 1:
        return np.repeat(rows, seeds, axis=0)
    raise ValueError(f"{rows.shape[0]} rows of figures for {seeds} seeds: need 1 or {seeds}")


def _verdict(exceeds: np.ndarray, columns: Sequence[str], defined: bool) -> str:
    """The columns where a check holds, as text."""
    if not defined:
        return "n/a (one seed)"
    hits = [c for c, e in zip(columns, exceeds, strict=True) if e]
    return ", ".join(hits) if hits else "none"


def _notes(seeds: int, given_teacher: bool) -> str:
    """What the tables mean and how far they can be trusted."""
    teacher = (
        "the one given teacher (`--teacher`; its row is that model, evaluated once)"
        if given_teacher
        else "the same teacher run of their seed"
    )
    t_note = (
        f" With n = {seeds} seeds, |t| > 2 corresponds to a two-sided paired-t p of "
        f"{paired_t_p_value(2.0, seeds):.2f} (the 95 % t quantile with {seeds - 1} "
        f"degree{'s' if seeds > 2 else ''} of freedom is larger than 2): a loose screen, "
        "not a significance test."
        if seeds > 1
        else " With one seed there is no spread: the paired check is not defined."
    )
    return (
        "Students: *without teacher* is `distill.modulation: none` (trained on the "
        "trajectory losses alone, no distillation terms, no teacher); *fixed* is ablation F "
        "(distillation terms with fixed unit weights); *KDM* is the default student. All "
        "three have the same architecture and history (8 steps), the distilled ones learn "
        f"from {teacher}.\n\n"
        "Paired differences: seed k of one model against seed k of the other, A - B "
        "(negative: A has the lower RMSE); mean ± sd over the seeds. *Exceeds the seed "
        "spread at* lists the columns where |mean| > 2 sd / sqrt(n)."
        + (
            " *teacher - none* sets the one given teacher against every seed of the student "
            "without teacher, so its sd is the student's spread alone (the teacher's own "
            "is not measured)."
            if given_teacher
            else ""
        )
        + t_note
        + "\n\n"
        f"Vehicle bootstrap: each sample's squared error per horizon is averaged over the "
        f"seeds, then the test vehicles are resampled with replacement "
        f"({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}; all samples of a vehicle "
        "together) and the RMSE difference A - B recomputed; the rows give the difference "
        "on the whole test set and the 95 % percentile interval. *Excludes 0 at* lists the "
        "columns whose interval lies on one side of zero. It measures the uncertainty from "
        "the test vehicles, not from training (that is the paired check's). In its CSV "
        "each row is one number per column: the `seeds` column (1) and the `_sd` columns "
        "(0) carry no spread there."
    )


def distillation(ctx: Context) -> list[Path]:
    """The three students (without teacher, fixed weights, KDM) with constant velocity and
    the teacher as references: RMSE, paired differences, vehicle bootstrap, best of 9."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["distillation"])
    rmse = Table(
        "RMSE per horizon, most likely mode, by distillation", ["model"], RMSE_COLUMNS, unit="m"
    )
    best = Table("RMSE per horizon, best of 9 modes", ["model"], RMSE_COLUMNS, unit="m")
    per_seed: dict[str, np.ndarray] = {}
    for name in EXPERIMENT_MODELS["distillation"]:
        variant = VARIANTS[name]
        results = variant_results(ctx, runs, name, modes=(MOST_LIKELY, BEST_OF_9))
        per_seed[name] = np.array([rmse_row(r) for r in results])
        rmse.add([variant.label], per_seed[name])
        best.add([variant.label], [rmse_row(r, BEST_OF_9) for r in results])

    n = len(ctx.seeds)
    paired = Table(
        "Paired differences over seeds, A - B, most likely mode",
        ["comparison", "exceeds the seed spread at"],
        RMSE_COLUMNS,
        unit="m",
        decimals=3,
    )
    boot = Table(
        "Vehicle bootstrap of the RMSE difference A - B, most likely mode",
        ["comparison", "quantity", "excludes 0 at"],
        RMSE_COLUMNS,
        unit="m",
        decimals=3,
    )
    # every model a comparison names; the teacher reads 16 history steps, the students 8
    # (the same test samples in another view, checked by their vehicle labels below)
    compared = dict.fromkeys(name for _, *pair in COMPARISONS for name in pair)
    errors = {name: _seed_averaged_errors(ctx, runs, name) for name in compared}
    for label, a, b in COMPARISONS:
        diff = paired_differences(per_seed_rows(per_seed[a], n), per_seed_rows(per_seed[b], n))
        paired.add([label, _verdict(diff.exceeds, RMSE_COLUMNS, n > 1)], diff.differences)
        (sq_a, vehicles), (sq_b, vehicles_b) = errors[a], errors[b]
        if not np.array_equal(vehicles, vehicles_b):
            raise ConfigError(f"{a} and {b} were evaluated on different samples")
        interval = vehicle_bootstrap(
            sq_a,
            sq_b,
            vehicles,
            resamples=BOOTSTRAP_RESAMPLES,
            seed=BOOTSTRAP_SEED,
            with_average=True,
        )
        verdict = _verdict(interval.excludes_zero, RMSE_COLUMNS, True)
        for quantity, values in (
            ("difference", interval.difference),
            ("2.5 %", interval.low),
            ("97.5 %", interval.high),
        ):
            boot.add([label, quantity, verdict], values[None, :])
    boot.title += f" ({len(np.unique(errors['student'][1]))} test vehicles)"
    written = write_tables(
        ctx.out / "distillation",
        head(ctx, MODE_LABELS[MOST_LIKELY] + "; best of 9 in the last table"),
        [rmse, paired, boot, best],
        _notes(n, ctx.teacher is not None),
    )
    return [*written, figures.horizon_bars([rmse], ctx.out / "distillation.png")]
