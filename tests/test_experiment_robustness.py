"""``hltp experiment robustness``: the input frame, the prior and history noise."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import pytest

from _training_cache import make_cache
from _variant_tables import check_rmse_tables, read_table, run_configs
from hltp.cli.main import main
from hltp.experiments.specs import ROBUSTNESS, ROBUSTNESS_NOISE, VARIANTS


def test_each_student_adds_one_change_to_the_one_before() -> None:
    trained = [VARIANTS[n] for n in ROBUSTNESS if VARIANTS[n].trainable]
    assert [v.kind for v in trained] == ["student"] * 4
    for variant in trained:
        assert "distill.modulation=none" in variant.overrides and variant.teacher is None
    for before, after in pairwise(trained):
        assert set(before.overrides) < set(after.overrides)
    added = [set(b.overrides) ^ set(a.overrides) for a, b in pairwise(trained)]
    assert added[0] == {"model.overrides.input_frame=moving"}
    assert added[1] == {"model.overrides.prior=constant_speed"}
    assert all(o.startswith("data.noise_") for o in added[2]) and len(added[2]) == 3
    assert [VARIANTS[n].kind for n in ROBUSTNESS if not VARIANTS[n].trainable] == [
        "cv",
        "cv-speed",
    ]


@pytest.mark.slow
def test_robustness_quick_with_transfer(tmp_path: Path) -> None:
    trained_on, elsewhere = make_cache(tmp_path / "a"), make_cache(tmp_path / "b", seed=7)
    out = tmp_path / "out"
    args = ["experiment", "robustness", "--data", str(trained_on), "--out", str(out)]
    args += ["--quick", "--seeds", "0", "--accelerator", "cpu"]
    assert main([*args, "--transfer-data", str(elsewhere)]) == 0
    labels = [VARIANTS[n].label for n in ROBUSTNESS]
    for stem in ("robustness", "robustness_transfer"):
        check_rmse_tables(out, stem, labels)
    assert "trained on" in (out / "robustness_transfer.md").read_text()
    configs = run_configs(out)
    assert set(configs) == {n for n in ROBUSTNESS if VARIANTS[n].trainable}
    assert configs["student-none"]["model"]["overrides"].get("input_frame", "road") == "road"
    noisy = configs["student-none-moving-speed-noise"]
    assert noisy["model"]["overrides"]["input_frame"] == "moving"
    assert noisy["model"]["overrides"]["prior"] == "constant_speed"
    for key, value in ROBUSTNESS_NOISE.items():
        assert noisy["data"][key] == pytest.approx(value)
        assert configs["student-none-moving-speed"]["data"][key] == 0.0
    # the two constant-velocity baselines differ, and each cache gets its own figures
    table = read_table(out / "robustness.csv").set_index("model")["AVG_mean"]
    there = read_table(out / "robustness_transfer.csv").set_index("model")["AVG_mean"]
    cv, cv_speed = VARIANTS["cv"].label, VARIANTS["cv-speed"].label
    assert table[cv] != table[cv_speed]
    assert table[cv] != there[cv]
