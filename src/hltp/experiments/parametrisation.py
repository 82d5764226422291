"""``hltp experiment parametrisation``: what the decoder's outputs are relative to, measured.

Three students of the same architecture, trained without a teacher (so the teacher's quality
does not enter), every seed: the paper's absolute offsets (``prior=none``), offsets from the
constant-velocity prior (``residual=position``) and integrated velocity corrections on the
prior (``residual=velocity``, the students' default; docs/models.md); constant velocity as the reference.
Tables (``OUT/parametrisation.md``, ``.csv``, ``_2.csv``): RMSE per horizon of the most likely
mode and of the best of 9 modes, mean ± sd over seeds.

With ``--transfer-data DIR`` the same trained models are also evaluated on another cache (for
example the US-101 CommonRoad windows, prepared with ``--split 0,0,1``):
``OUT/transfer.md`` and ``.csv``, most likely mode, with constant velocity beside them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from hltp.evaluation.modes import BEST_OF_9, MODE_LABELS, MOST_LIKELY
from hltp.experiments.runner import (
    RMSE_COLUMNS,
    Context,
    Runs,
    dataset_text,
    head,
    rmse_row,
    train_variants,
    variant_results,
)
from hltp.experiments.specs import PARAMETRISATION, VARIANTS
from hltp.experiments.tables import Table, write_tables


def _rmse_tables(ctx: Context, runs: Runs, what: str) -> list[Table]:
    """Most likely and best-of-9 RMSE tables of the parametrisation variants on ``ctx``."""
    likely = Table(f"RMSE per horizon{what}, most likely mode", ["model"], RMSE_COLUMNS, unit="m")
    best = Table(f"RMSE per horizon{what}, best of 9 modes", ["model"], RMSE_COLUMNS, unit="m")
    for name in PARAMETRISATION:
        results = variant_results(ctx, runs, name, modes=(MOST_LIKELY, BEST_OF_9))
        label = VARIANTS[name].label
        likely.add([label], [rmse_row(r) for r in results])
        best.add([label], [rmse_row(r, BEST_OF_9) for r in results])
    return [likely, best]


def parametrisation(ctx: Context) -> list[Path]:
    """The parametrisation tables, and the transfer table when ``ctx.transfer`` is set."""
    runs = train_variants(ctx, PARAMETRISATION)
    notes = (
        "Every student is trained without a teacher (`distill.modulation: none`), with the "
        "same schedule and seeds; only the output parametrisation differs (docs/models.md: "
        "`prior`, `residual`). Constant velocity has nothing to train and is evaluated once."
    )
    mode_text = f"{MODE_LABELS[MOST_LIKELY]}; {MODE_LABELS[BEST_OF_9]}"
    written = write_tables(
        ctx.out / "parametrisation", head(ctx, mode_text), _rmse_tables(ctx, runs, ""), notes
    )
    if ctx.transfer is None:
        return written
    elsewhere = dataclasses.replace(
        ctx, cache=ctx.transfer, cache_dir=ctx.transfer_dir or ctx.cache_dir, transfer=None
    )
    tables = _rmse_tables(elsewhere, runs, f" on {elsewhere.cache_dir.name}")
    facts = head(elsewhere, mode_text)
    facts["trained on"] = dataset_text(ctx)
    transfer_notes = (
        f"The models of `parametrisation.md`, trained on {ctx.cache_dir.name}, evaluated "
        f"without retraining on the {ctx.split} split of {elsewhere.cache_dir.name}."
    )
    title = "hltp experiment parametrisation: transfer to another cache"
    return written + write_tables(ctx.out / "transfer", facts, tables, transfer_notes, title)
