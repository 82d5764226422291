"""Experiment tables: mean and spread over seeds, written as Markdown and CSV with a header.

Both files start with the same facts (command, seeds, dataset summary, evaluation mode, hltp
version): ``#`` comment lines in the CSV (``pandas.read_csv(path, comment="#")`` reads the
table), a bullet list in the Markdown.
"""

from __future__ import annotations

import csv
import io
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hltp.io import write_text


@dataclass
class Table:
    """A table of numbers over seeds.

    Attributes:
        title: the Markdown heading.
        key_columns: names of the leading text columns (e.g. ``["model"]``).
        value_columns: names of the number columns (e.g. ``["1 s", ..., "AVG"]``).
        rows: ``(keys, values)`` with ``values`` of shape (seeds, len(value_columns)).
        unit: the unit of the values, for the heading (``"m"``) or "".
        decimals: digits after the point.
    """

    title: str
    key_columns: list[str]
    value_columns: list[str]
    rows: list[tuple[list[str], np.ndarray]] = field(default_factory=list)
    unit: str = ""
    decimals: int = 2

    def add(self, keys: Sequence[str], values: Sequence[Sequence[float]] | np.ndarray) -> None:
        """A row: its key texts and its values, one row of numbers per seed."""
        array = np.atleast_2d(np.asarray(values, dtype=float))
        if array.shape[1] != len(self.value_columns):
            raise ValueError(
                f"{self.title}: {array.shape[1]} values for {len(self.value_columns)} columns"
            )
        self.rows.append((list(keys), array))


def mean_and_spread(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column: the mean over seeds and the sample standard deviation (ddof 1; 0 for one
    seed). NaNs (e.g. a horizon without samples) are ignored.

    Args:
        values: (seeds, columns).
    """
    values = np.atleast_2d(np.asarray(values, dtype=float))
    count = np.sum(np.isfinite(values), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns give NaN
        mean = np.nanmean(values, axis=0)
        std = (
            np.nanstd(values, axis=0, ddof=1) if values.shape[0] > 1 else np.zeros(values.shape[1])
        )
    return mean, np.where(count > 1, std, 0.0)


def _fmt(value: float, decimals: int) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.{decimals}f}"


def markdown(table: Table) -> str:
    """The table as Markdown: ``mean ± sd (n)`` per cell when more than one seed."""
    unit = f" ({table.unit})" if table.unit else ""
    lines = [f"### {table.title}{unit}", ""]
    header = table.key_columns + table.value_columns
    lines += ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    for keys, values in table.rows:
        mean, std = mean_and_spread(values)
        if values.shape[0] > 1:
            cells = [
                f"{_fmt(m, table.decimals)} ± {_fmt(s, table.decimals)}"
                for m, s in zip(mean, std, strict=True)
            ]
        else:
            cells = [_fmt(m, table.decimals) for m in mean]
        lines.append("| " + " | ".join(keys + cells) + " |")
    return "\n".join(lines) + "\n"


def csv_rows(table: Table) -> list[list[str]]:
    """Header + one row per table row: keys, seeds, then ``<column>_mean`` and ``<column>_sd``."""
    header = [*table.key_columns, "seeds"]
    for column in table.value_columns:
        header += [f"{column}_mean", f"{column}_sd"]
    out = [header]
    for keys, values in table.rows:
        mean, std = mean_and_spread(values)
        row = [*keys, str(values.shape[0])]
        for m, s in zip(mean, std, strict=True):
            row += [repr(float(m)), repr(float(s))]
        out.append(row)
    return out


def write_tables(
    path_stem: Path,
    head: dict[str, str],
    tables: Sequence[Table],
    notes: str = "",
    title: str | None = None,
) -> list[Path]:
    """Write ``<stem>.md`` (every table) and ``<stem>.csv`` (the first table; the others as
    ``<stem>_<n>.csv``). Returns the paths written.

    Args:
        path_stem: a ``Path`` without suffix.
        title: the Markdown heading (default ``hltp experiment <stem name>``).
        head: label -> text of the header facts.
        tables: the tables, the main one first.
        notes: Markdown paragraphs after the tables.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    md = [f"# {title or f'hltp experiment {stem.name}'}", ""]
    md += [f"- **{k}**: {v}" for k, v in head.items()] + [""]
    for table in tables:
        md += [markdown(table)]
    if notes:
        md += [notes.rstrip() + "\n"]
    written = [stem.with_suffix(".md")]
    write_text(written[0], "\n".join(md))
    for index, table in enumerate(tables):
        path = (
            stem.with_suffix(".csv") if index == 0 else stem.parent / f"{stem.name}_{index + 1}.csv"
        )
        buffer = io.StringIO()
        for k, v in head.items():
            buffer.write(f"# {k}: {' '.join(str(v).splitlines())}\n")
        buffer.write(f"# table: {table.title}{f' ({table.unit})' if table.unit else ''}\n")
        csv.writer(buffer, lineterminator="\n").writerows(csv_rows(table))
        write_text(path, buffer.getvalue())
        written.append(path)
    return written
