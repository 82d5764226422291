"""``hltp runs``: where each training run under a folder stands (one line a run, or JSON).

For a long experiment (``hltp experiment ... --out OUT``, runs in ``OUT/runs``) or a single
``hltp train --out RUN``: the kind and seed, epochs trained against the ceiling, the best
validation RMSE (mean of the 1-5 s horizons, m) and its epoch, the early stopper's count
against the patience, and whether the run is finished (which rule stopped it) or unfinished
(still training, or interrupted: the age of its last checkpoint tells which). No model is
built (:mod:`hltp.training.run_status` says what is read). The table names each run by its
path below DIR; ``--json`` gives absolute paths.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from hltp.errors import ConfigError

if TYPE_CHECKING:
    from hltp.training.run_status import RunStatus

STOPPED_BY_TEXT: dict[str, str] = {
    "patience": "finished: patience used up",
    "non_finite": "finished: validation not finite",
    "ceiling": "finished: ceiling reached",
    "max_steps": "finished: step limit reached",
    "max_time": "finished: time budget used",
}
"""How each of :data:`hltp.training.run_status.STOP_RULES` prints."""


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``runs`` subcommand."""
    p = subparsers.add_parser(
        "runs",
        help="where each training run under a folder stands (epochs, best validation, "
        "finished or not)",
        description=(
            "List the training runs in DIR (a run directory of hltp train, or any folder "
            "above run directories, e.g. an hltp experiment --out): kind, seed, epochs "
            "trained / ceiling, best validation RMSE (mean of the 1-5 s RMSEs, m) and its "
            "epoch, validations without improvement / patience, and the state: finished "
            "(which rule stopped it) or unfinished (still training or interrupted; the age "
            "of its last checkpoint tells which)."
        ),
    )
    p.add_argument("dir", metavar="DIR", help="a run directory, or a folder holding runs")
    p.add_argument("--json", action="store_true", help="print one JSON list instead of a table")
    p.set_defaults(func=run)


def _age(seconds: float | None) -> str:
    if seconds is None:
        return "no checkpoint yet"
    minutes = max(seconds, 0.0) / 60.0
    if minutes < 90:
        return f"last checkpoint {minutes:.0f} min ago"
    if minutes < 48 * 60:
        return f"last checkpoint {minutes / 60:.1f} h ago"
    return f"last checkpoint {minutes / 1440:.0f} days ago"


def _state(status: RunStatus) -> str:
    if status.stopped_by is not None:
        text = STOPPED_BY_TEXT[status.stopped_by]
    else:
        text = f"unfinished ({_age(status.checkpoint_age_s)})"
    if status.continued_from:
        text += f"; continued from {status.continued_from}"
    return text


def run_name(run_dir: Path, root: Path) -> str:
    """How the table names ``run_dir``: its path below ``root``, or its folder's name where it
    is ``root`` itself (``hltp runs .`` inside a run)."""
    if run_dir == root:
        return root.resolve().name
    return str(run_dir.relative_to(root))


def table_lines(statuses: list[RunStatus], root: Path) -> list[str]:
    """The aligned text table of ``statuses`` (:class:`~hltp.training.run_status.RunStatus`),
    run folders named by :func:`run_name`."""
    header = ("run", "kind", "seed", "epochs", "best val (m)", "at epoch", "wait", "state")
    rows = [header]
    for s in statuses:
        name = run_name(s.run_dir, root)
        patience = "-" if math.isinf(s.patience) else str(int(s.patience))
        rows.append(
            (
                name,
                f"{s.kind}/{s.variant}" if s.variant else s.kind,
                str(s.seed),
                f"{s.epochs_trained}/{s.epochs_ceiling}",
                "-" if s.best_val_m is None else f"{s.best_val_m:.4f}",
                "-" if s.best_epoch is None else str(s.best_epoch),
                f"{s.epochs_without_improvement}/{patience}",
                _state(s),
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(header) - 1)]
    return [
        "  ".join(cell.ljust(w) for cell, w in zip(row[:-1], widths, strict=True)) + "  " + row[-1]
        for row in rows
    ]


def run(args: argparse.Namespace) -> int:
    from hltp.errors import CheckpointError
    from hltp.training.run_status import find_run_dirs, read_run_status

    root = Path(args.dir)
    if not root.exists():
        raise ConfigError(f"{root}: no such folder (expected a run directory or a folder of runs)")
    if not root.is_dir():
        raise ConfigError(f"{root}: not a folder (expected a run directory or a folder of runs)")
    run_dirs = find_run_dirs(root)
    if not run_dirs:
        raise ConfigError(
            f"{root}: no training runs found (a run directory holds config.yaml and "
            "checkpoints/ or logs/)"
        )
    statuses = []
    for run_dir in run_dirs:
        try:
            statuses.append(read_run_status(run_dir))
        except (ConfigError, CheckpointError, OSError, ValueError) as exc:
            # ValueError: pandas' parser errors, e.g. a log caught while the logger rewrites it
            detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            print(f"hltp runs: warning: skipped {run_dir}: {detail}", file=sys.stderr)
    if not statuses:
        raise ConfigError(f"{root}: none of its {len(run_dirs)} runs could be read (see above)")
    if args.json:
        print(json.dumps([s.as_dict() for s in statuses], indent=2, allow_nan=False))
    else:
        print("\n".join(table_lines(statuses, root)))
    return 0
