"""``hltp experiment parametrisation`` and its transfer table."""

from __future__ import annotations

from pathlib import Path

import pytest

from _training_cache import make_cache
from _variant_tables import check_rmse_tables, read_table, run_configs
from hltp.cli.main import main
from hltp.experiments.specs import PARAMETRISATION, VARIANTS


@pytest.fixture(scope="module")
def caches(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("data")
    return make_cache(root / "a"), make_cache(root / "b", seed=7)


def test_the_variants_differ_only_in_the_parametrisation() -> None:
    trained = [VARIANTS[n] for n in PARAMETRISATION if VARIANTS[n].trainable]
    assert [v.kind for v in trained] == ["student"] * 3
    for variant in trained:
        assert "distill.modulation=none" in variant.overrides and variant.teacher is None
    model_settings = {tuple(o for o in v.overrides if o.startswith("model.")) for v in trained}
    assert len(model_settings) == 3


@pytest.mark.slow
def test_parametrisation_quick_with_transfer(caches: tuple[Path, Path], tmp_path: Path) -> None:
    trained_on, elsewhere = caches
    args = ["experiment", "parametrisation", "--data", str(trained_on), "--out", str(tmp_path)]
    args += ["--quick", "--seeds", "0", "--accelerator", "cpu"]
    assert main([*args, "--transfer-data", str(elsewhere)]) == 0
    labels = [VARIANTS[n].label for n in PARAMETRISATION]
    for stem in ("parametrisation", "transfer"):
        check_rmse_tables(tmp_path, stem, labels)
    assert "trained on" in (tmp_path / "transfer.md").read_text()
    # each trained run is a teacher-free student with its own parametrisation
    configs = run_configs(tmp_path)
    assert configs["student-none-paper"]["model"]["overrides"]["prior"] == "none"
    assert configs["student-none-velocity"]["model"]["overrides"]["residual"] == "velocity"
    assert all(c["distill"]["modulation"] == "none" for c in configs.values())
    assert all(c["distill"]["teacher"] is None for c in configs.values())
    # the transfer table's constant velocity is the other cache's, not the training cache's
    cv = VARIANTS["cv"].label
    here = read_table(tmp_path / "parametrisation.csv").set_index("model").loc[cv, "AVG_mean"]
    there = read_table(tmp_path / "transfer.csv").set_index("model").loc[cv, "AVG_mean"]
    assert here != there


def test_transfer_data_is_refused_by_other_experiments(
    caches: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trained_on, elsewhere = caches
    args = ["experiment", "overall", "--data", str(trained_on), "--out", str(tmp_path / "o")]
    code = main([*args, "--quick", "--transfer-data", str(elsewhere)])
    assert code == 2
    assert "--transfer-data" in capsys.readouterr().err
