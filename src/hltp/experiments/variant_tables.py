"""RMSE tables of a list of variants, on the training cache and (``--transfer-data``) on
another one: the shared body of ``parametrisation`` and ``robustness``.

Each call writes ``OUT/<stem>.md`` with two tables, most likely mode and best of 9 modes
(``<stem>.csv``, ``<stem>_2.csv``), mean ± sd over the seeds; with ``ctx.transfer`` set, the
same trained runs evaluated without retraining on the other cache go to
``OUT/<transfer_stem>.md`` and ``.csv``, with the baselines re-evaluated there.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from hltp.evaluation.modes import BEST_OF_9, MODE_LABELS, MOST_LIKELY
from hltp.experiments.runner import (
    RMSE_COLUMNS,
    Context,
    Runs,
    dataset_text,
    head,
    rmse_row,
    variant_results,
)
from hltp.experiments.specs import VARIANTS
from hltp.experiments.tables import Table, write_tables

MODE_TEXT = f"{MODE_LABELS[MOST_LIKELY]}; {MODE_LABELS[BEST_OF_9]}"


def rmse_tables(ctx: Context, runs: Runs, names: Sequence[str], where: str = "") -> list[Table]:
    """Most likely and best-of-9 RMSE tables (m) of the variants ``names`` on ``ctx``'s cache.

    ``where``: appended to the table titles (for example ``" on us101c"``).
    """
    likely = Table(f"RMSE per horizon{where}, most likely mode", ["model"], RMSE_COLUMNS, unit="m")
    best = Table(f"RMSE per horizon{where}, best of 9 modes", ["model"], RMSE_COLUMNS, unit="m")
    for name in names:
        results = variant_results(ctx, runs, name, modes=(MOST_LIKELY, BEST_OF_9))
        label = VARIANTS[name].label
        likely.add([label], [rmse_row(r) for r in results])
        best.add([label], [rmse_row(r, BEST_OF_9) for r in results])
    return [likely, best]


def write_here_and_there(
    ctx: Context,
    runs: Runs,
    names: Sequence[str],
    *,
    stem: str,
    transfer_stem: str,
    notes: str,
    title: str,
) -> list[Path]:
    """Write the tables of ``names`` on ``ctx``'s cache and, when ``ctx.transfer`` is set, on
    the transfer cache; returns every path written.

    Args:
        stem: the file stem of the in-domain tables (``OUT/<stem>.md``).
        transfer_stem: the file stem of the transfer tables.
        notes: the Markdown paragraph under the in-domain tables.
        title: the heading of the transfer file.
    """
    written = write_tables(
        ctx.out / stem, head(ctx, MODE_TEXT), rmse_tables(ctx, runs, names), notes
    )
    if ctx.transfer is None:
        return written
    elsewhere = dataclasses.replace(
        ctx, cache=ctx.transfer, cache_dir=ctx.transfer_dir or ctx.cache_dir, transfer=None
    )
    tables = rmse_tables(elsewhere, runs, names, f" on {elsewhere.cache_dir.name}")
    facts = head(elsewhere, MODE_TEXT)
    facts["trained on"] = dataset_text(ctx)
    transfer_notes = (
        f"The models of `{stem}.md`, trained on {ctx.cache_dir.name}, evaluated without "
        f"retraining on the {ctx.split} split of {elsewhere.cache_dir.name}."
    )
    return written + write_tables(ctx.out / transfer_stem, facts, tables, transfer_notes, title)
