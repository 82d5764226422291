"""Checks shared by the tests of the experiments that write RMSE tables of variants
(``parametrisation``, ``robustness``): the most likely and best-of-9 tables, the run configs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

HORIZONS = ["1 s", "2 s", "3 s", "4 s", "5 s", "AVG"]


def read_table(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, comment="#")


def check_rmse_tables(out: Path, stem: str, labels: list[str]) -> None:
    """``out/<stem>.csv`` (most likely) and ``_2.csv`` (best of 9) have the rows ``labels``,
    positive RMSEs, and the best of 9 is never worse than the most likely mode."""
    likely, best = read_table(out / f"{stem}.csv"), read_table(out / f"{stem}_2.csv")
    assert likely["model"].tolist() == labels == best["model"].tolist()
    for column in HORIZONS:
        assert np.all(likely[f"{column}_mean"] > 0)
        assert np.all(best[f"{column}_mean"] <= likely[f"{column}_mean"] + 1e-9)


def run_configs(out: Path) -> dict[str, dict[str, Any]]:
    """Variant name -> the training config of its (single-seed) run under ``out/runs``."""
    return {
        path.parent.parent.name: yaml.safe_load(path.read_text())
        for path in (out / "runs").glob("*/*/config.yaml")
    }
