"""The table of docs/training.md, section 4: what each warm restart of the cosine schedule costs.

Usage::

    python docs/results/restart_costs.py RUN [RUN ...] [--skip-epochs 8]

For each training run folder (its ``logs/metrics.csv``, and the rows earlier sessions set aside
in ``logs/.metrics.before-resume.csv``), counting restarts from epoch ``--skip-epochs`` on
(0-based epochs, cycles of ``optim.restart_epochs`` from the run's ``config.yaml``):

- the first training MSE logged in each cycle divided by the median of the other logged
  training MSEs (the median and the largest of these ratios over the restarts);
- the mean change of ``val/rmse_horizons`` (m) from the last epoch of a cycle to the first of
  the next, and the mean epoch-to-epoch change over the other epochs.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import pandas as pd

from hltp.training.config import load_config
from hltp.training.run_dir import CONFIG_NAME, EARLIER_LOG, METRICS_LOG


def run_rows(run_dir: Path) -> pd.DataFrame:
    """Every logged row of the run, earlier sessions' first, later rows winning per step."""
    logs = [run_dir / name for name in (EARLIER_LOG, METRICS_LOG) if (run_dir / name).is_file()]
    if not logs:
        raise SystemExit(f"{run_dir}: no {METRICS_LOG} (not a training run folder?)")
    return pd.concat([pd.read_csv(log) for log in logs], ignore_index=True)


def restart_costs(run_dir: Path, skip_epochs: int) -> str:
    """One line of the table for ``run_dir``."""
    cycle = load_config(run_dir / CONFIG_NAME).optim.restart_epochs
    rows = run_rows(run_dir)
    train = rows[rows["train/mse"].notna()].drop_duplicates("step", keep="last")
    train = train[train["epoch"] >= skip_epochs].sort_values("step")
    first = (train["epoch"] % cycle == 0) & ~train["epoch"].duplicated()
    ratios = train.loc[first, "train/mse"] / train.loc[~first, "train/mse"].median()
    val = rows[rows["val/rmse_horizons"].notna()].groupby("epoch")["val/rmse_horizons"].last()
    change = val.diff().dropna()
    change = change[change.index >= skip_epochs]
    at_restart = change[change.index % cycle == 0]
    others = change[change.index % cycle != 0]
    return (
        f"{run_dir}: restarts {len(ratios)}, first logged train MSE / median: "
        f"median {statistics.median(ratios):.1f}x, at most {ratios.max():.1f}x; validation change "
        f"over the restart's epoch {at_restart.mean():+.3f} m, over the other epochs "
        f"{others.mean():+.3f} m"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="training run folders")
    parser.add_argument("--skip-epochs", type=int, default=8, help="first epoch counted")
    args = parser.parse_args()
    for run in args.runs:
        print(restart_costs(run, args.skip_epochs))


if __name__ == "__main__":
    main()
