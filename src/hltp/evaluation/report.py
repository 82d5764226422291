"""Terminal tables of evaluation results, laid out like a row of the paper's Table II.

:func:`format_rmse_table` gives one row per (model, evaluation mode): RMSE (m) at each
horizon and AVG. Rows whose mode uses the ground truth carry a mark and a footnote that
says so, so an oracle number is never printed without its label.
:func:`format_details` adds the figures that do not fit the paper's table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hltp.evaluation.evaluate import EvaluationResult
from hltp.evaluation.modes import MODE_LABELS, MOST_LIKELY


def _num(value: float | None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.{digits}f}"


def _horizon_header(h: float) -> str:
    return f"{h:g} s"


def format_rmse_table(results: Sequence[EvaluationResult], title: str | None = None) -> str:
    """RMSE (m) per horizon and AVG, one row per model and mode.

    Args:
        results: evaluations with the same horizons (e.g. teacher, student, cv on one split).
        title: first line; by default names the split(s) and sample count(s).

    Returns:
        The table as text (no trailing newline).
    """
    if not results:
        return "(no results)"
    horizons = results[0].horizons_s
    mark = {m: "" if m == MOST_LIKELY else "*" if m == "oracle" else "+" for m in MODE_LABELS}
    rows = []
    for r in results:
        for mode, fig in r.modes.items():
            name = f"{r.model} ({mode}){mark[mode]}"
            rows.append([name, *(_num(v) for v in fig.rmse_m), _num(fig.rmse_avg_m)])
    header = ["RMSE (m)", *(_horizon_header(h) for h in horizons), "AVG"]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = "  ".join(c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True))
        return f"{first}  {rest}"

    if title is None:
        splits = sorted({(r.split, r.samples) for r in results})
        title = "; ".join(f"{s} split, {n:,} samples" for s, n in splits)
    out = [title, line(header), "-" * len(line(header)), *(line(r) for r in rows)]
    used = {mode for r in results for mode in r.modes}
    if "oracle" in used:
        out.append(f"* {MODE_LABELS['oracle']}")
    if "best-of-9" in used:
        out.append(f"+ {MODE_LABELS['best-of-9']}")
    return "\n".join(out)


def format_details(result: EvaluationResult) -> str:
    """The other figures of one evaluation: NLL per horizon, minADE/minFDE, miss rate, maneuvers."""
    nll_rows = [("mixture of all modes", result.nll_mixture)]
    nll_rows += [(f"{mode} mode's Gaussian", fig.nll) for mode, fig in result.modes.items()]
    header = [f"{h:g} s" for h in result.horizons_s]
    cells = [[_num(v) for v in values] for _, values in nll_rows]
    width = max(len(c) for c in [*header, *(c for row in cells for c in row)])
    label_width = max(len(name) for name, _ in nll_rows)
    history = result.history_steps if result.history_steps is not None else "?"
    lines = [
        f"{result.model}: {result.samples:,} {result.split} samples, {result.num_modes} mode(s), "
        f"history {history} steps"
        + (f", checkpoint {result.checkpoint}" if result.checkpoint else ""),
        f"  {'NLL (nats; density per m^2)':<{label_width}}  "
        + "  ".join(h.rjust(width) for h in header),
    ]
    for (name, _), row in zip(nll_rows, cells, strict=True):
        lines.append(f"  {name:<{label_width}}  " + "  ".join(c.rjust(width) for c in row))
    for mode, fig in result.modes.items():
        if fig.rmse_lateral_m:
            lines.append(
                f"  RMSE by axis, {mode} (m): lateral "
                + " / ".join(_num(v) for v in fig.rmse_lateral_m)
                + ", longitudinal "
                + " / ".join(_num(v) for v in fig.rmse_longitudinal_m)
            )
    if result.lane_change_samples:
        for mode, fig in result.modes.items():
            if fig.rmse_lane_change_m:
                lines.append(
                    f"  RMSE on the {result.lane_change_samples:,} lane changes, {mode} (m): "
                    + " / ".join(_num(v) for v in fig.rmse_lane_change_m)
                )
    if result.num_modes > 1 and result.mode_spread_lateral_m:
        lines.append(
            f"  lateral spread of the {result.num_modes} modes (m, mean sd of their lateral "
            "means): " + " / ".join(_num(v) for v in result.mode_spread_lateral_m)
        )
    lines.append(
        f"  minADE {_num(result.min_ade_m)} m, minFDE {_num(result.min_fde_m)} m over {result.num_modes} mode(s); "
        f"miss rate (minFDE > {result.miss_threshold_m:g} m) {_num(100 * result.miss_rate, 1)} %"
    )
    if result.maneuver_accuracy is not None:
        a = result.maneuver_accuracy
        lines.append(
            "  maneuver accuracy: " + ", ".join(f"{k} {_num(100 * v, 1)} %" for k, v in a.items())
        )
    return "\n".join(lines)
