"""``hltp experiment distillation``: the paired statistics and the vehicle bootstrap by hand,
the per-sample errors against the evaluation, and one ``--quick`` run end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from _training_cache import QUICK_TRAIN_FLAGS, TINY_TEACHER_FLAGS, make_cache, quick_experiment_args
from hltp.cli.main import main
from hltp.experiments.distillation import _notes, per_seed_rows
from hltp.experiments.paired import (
    paired_differences,
    paired_t_p_value,
    rmse_columns,
    vehicle_bootstrap,
)
from hltp.experiments.specs import DISTILLATION, VARIANTS

HORIZONS = ["1 s", "2 s", "3 s", "4 s", "5 s", "AVG"]


# ------------------------------------------------------------------ paired differences


def test_paired_differences_by_hand() -> None:
    a = np.array([[1.0, 2.0, 1.1], [3.0, 4.0, 2.1], [5.0, 6.0, 3.1]])
    b = np.array([[0.5, 2.0, 1.0], [3.0, 4.5, 2.0], [4.0, 5.0, 3.0]])
    diff = paired_differences(a, b)
    np.testing.assert_allclose(diff.differences, a - b)
    np.testing.assert_allclose(diff.mean, [0.5, 1.0 / 6.0, 0.1])
    # column 0: 0.5, 0, 1 -> sd 0.5; column 1: 0, -0.5, 1 -> var (1 + 16 + 25) / 36 / 2
    np.testing.assert_allclose(diff.sd, [0.5, np.sqrt(42.0 / 72.0), 0.0], atol=1e-12)
    assert diff.seeds == 3
    # 2 sd / sqrt(3) = 0.577 > 0.5; column 2 a uniform shift: sd 0, the mean exceeds it
    assert diff.exceeds.tolist() == [False, False, True]


def test_identical_models_differ_by_exactly_zero_and_do_not_exceed() -> None:
    a = np.array([[1.0, 2.0], [1.5, 2.5]])
    diff = paired_differences(a, a.copy())
    assert np.all(diff.mean == 0.0) and np.all(diff.sd == 0.0)
    assert not diff.exceeds.any()


def test_one_seed_has_no_spread_and_no_verdict() -> None:
    diff = paired_differences([[1.0, 2.0]], [[0.0, 0.0]])
    assert np.all(np.isnan(diff.sd)) and not diff.exceeds.any()
    with pytest.raises(ValueError, match="equal"):
        paired_differences([[1.0]], [[1.0, 2.0]])


@pytest.mark.parametrize(
    ("figures", "seeds", "expected"),
    [
        ([[1.0, 2.0]], 3, [[1.0, 2.0]] * 3),  # one run (a given teacher) stands for every seed
        ([[1.0, 2.0], [3.0, 4.0]], 2, [[1.0, 2.0], [3.0, 4.0]]),  # one row per seed: as is
        ([1.0, 2.0], 1, [[1.0, 2.0]]),
    ],
)
def test_per_seed_rows(figures: list, seeds: int, expected: list) -> None:
    np.testing.assert_array_equal(per_seed_rows(np.array(figures), seeds), expected)


def test_per_seed_rows_refuses_another_count_of_rows() -> None:
    with pytest.raises(ValueError, match="2 rows of figures for 3 seeds"):
        per_seed_rows(np.zeros((2, 6)), 3)


def test_t_criterion_p_value_by_hand() -> None:
    # two degrees of freedom: P(|T| > t) = 1 - t / sqrt(t^2 + 2)
    assert paired_t_p_value(2.0, 3) == pytest.approx(1.0 - 2.0 / np.sqrt(6.0), rel=1e-9)
    with pytest.raises(ValueError, match="2 seeds"):
        paired_t_p_value(2.0, 1)


@pytest.mark.parametrize(
    ("seeds", "p", "freedom"),
    [(2, "0.30", "with 1 degree of freedom"), (3, "0.18", "with 2 degrees of freedom")],
)
def test_the_notes_state_the_screens_p_value_and_its_degrees_of_freedom(
    seeds: int, p: str, freedom: str
) -> None:
    # one degree of freedom: P(|T| > 2) = 1 - 2 atan(2) / pi = 0.295
    notes = _notes(seeds, given_teacher=True)
    assert f"n = {seeds} seeds, |t| > 2 corresponds to a two-sided paired-t p of {p}" in notes
    assert freedom + " is larger than 2" in notes


# ------------------------------------------------------------------ vehicle bootstrap


def _errors(seed: int = 0, samples: int = 40, horizons: int = 5) -> np.ndarray:
    return np.random.default_rng(seed).gamma(2.0, 1.0, size=(samples, horizons))


def test_rmse_columns_leave_out_missing_ground_truth() -> None:
    sq = np.array([[1.0, 4.0], [9.0, np.nan], [2.0, np.nan]])
    np.testing.assert_allclose(rmse_columns(sq), [np.sqrt(4.0), 2.0])
    assert np.isnan(rmse_columns(np.full((2, 1), np.nan))[0])


def test_identical_models_give_difference_zero_and_interval_zero() -> None:
    sq = _errors()
    vehicles = np.arange(40) // 4
    out = vehicle_bootstrap(sq, sq.copy(), vehicles, resamples=200, with_average=True)
    assert out.difference.shape == (6,)
    assert np.all(out.difference == 0.0) and np.all(out.low == 0.0) and np.all(out.high == 0.0)
    assert not out.excludes_zero.any() and out.clusters == 10


def test_uniformly_larger_errors_exclude_zero() -> None:
    sq = _errors()
    vehicles = np.arange(40) // 4
    out = vehicle_bootstrap(sq, 4.0 * sq, vehicles, resamples=200)  # B's errors doubled
    np.testing.assert_allclose(out.difference, -rmse_columns(sq))  # RMSE_a - 2 RMSE_a
    assert np.all(out.high < 0.0) and out.excludes_zero.all()
    assert np.all(out.low <= out.difference) and np.all(out.difference <= out.high)


def test_resampling_is_by_vehicle() -> None:
    a, b = _errors(1, samples=12), _errors(2, samples=12)
    one = vehicle_bootstrap(a, b, np.arange(12), resamples=300, seed=3)
    # every vehicle seen five times (the same samples): drawn together, the same intervals
    many = vehicle_bootstrap(
        np.repeat(a, 5, axis=0),
        np.repeat(b, 5, axis=0),
        np.repeat(np.arange(12), 5),
        seed=3,
        resamples=300,
    )
    assert many.clusters == 12
    np.testing.assert_allclose(many.difference, one.difference)
    np.testing.assert_allclose(many.low, one.low)
    np.testing.assert_allclose(many.high, one.high)
    # all samples of one vehicle: every resample is the whole set, the interval a point
    single = vehicle_bootstrap(a, b, np.full(12, "rec/7"), resamples=50)
    np.testing.assert_allclose(single.low, single.difference)
    np.testing.assert_allclose(single.high, single.difference)


def test_bootstrap_is_seeded_and_masks_missing_entries() -> None:
    a, b = _errors(4), _errors(5)
    a[:5, 4] = np.nan
    b[:5, 4] = np.nan
    vehicles = np.arange(40) // 2
    first = vehicle_bootstrap(a, b, vehicles, resamples=100, seed=7)
    again = vehicle_bootstrap(a, b, vehicles, resamples=100, seed=7)
    other = vehicle_bootstrap(a, b, vehicles, resamples=100, seed=8)
    np.testing.assert_array_equal(first.low, again.low)
    assert not np.array_equal(first.low, other.low)
    assert np.all(np.isfinite(first.difference))
    np.testing.assert_allclose(first.difference, rmse_columns(a) - rmse_columns(b))
    with pytest.raises(ValueError, match="clusters"):
        vehicle_bootstrap(a, b, vehicles[:-1])


# ------------------------------------------------------------------ with a model


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("data"))


def test_sample_squared_errors_give_the_evaluations_rmse(cache: Path) -> None:
    from hltp.evaluation.evaluate import evaluate, load_model_under_test
    from hltp.experiments.distillation import sample_squared_errors, vehicle_labels
    from hltp.samples.cache import SampleCache
    from hltp.samples.dataset import SampleDataset

    opened = SampleCache.open(cache)
    under = load_model_under_test(baseline="cv", cache=opened)
    dataset = SampleDataset.from_cache(opened, "test", under.view)
    sq = sample_squared_errors(under.model, dataset, batch_size=7)
    assert sq.shape == (len(dataset), 5)
    result = evaluate(under.model, dataset)
    np.testing.assert_allclose(rmse_columns(sq), result.modes["most-likely"].rmse_m, rtol=1e-9)
    labels = vehicle_labels(dataset)
    assert labels.shape == (len(dataset),) and 1 < len(set(labels)) < len(dataset)


def read_table(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, comment="#")


@pytest.mark.slow
def test_distillation_quick_end_to_end(cache: Path, tmp_path: Path) -> None:
    assert main(distillation_args(cache, tmp_path)) == 0
    for name in ("distillation.md", "distillation.csv", "distillation_2.csv"):
        assert (tmp_path / name).is_file()
    assert (tmp_path / "distillation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rmse = read_table(tmp_path / "distillation.csv")
    assert rmse["model"].tolist() == [VARIANTS[n].label for n in DISTILLATION]
    assert rmse["seeds"].tolist() == [1, 2, 2, 2, 2]
    for column in HORIZONS:
        assert np.all(rmse[f"{column}_mean"] > 0)
    paired = read_table(tmp_path / "distillation_2.csv")
    assert paired["comparison"].tolist() == [
        "fixed - none",
        "KDM - none",
        "KDM - fixed",
        "teacher - none",
    ]
    assert "exceeds the seed spread at" in paired.columns
    assert set(paired["seeds"]) == {2}
    by_model = rmse.set_index("model")
    kdm, none = VARIANTS["student"].label, VARIANTS["student-none"].label
    teacher = VARIANTS["teacher"].label
    assert by_model.loc[teacher, "seeds"] == 2  # one teacher per seed, paired with its seed
    for comparison, a in (("KDM - none", kdm), ("teacher - none", teacher)):
        np.testing.assert_allclose(
            paired.set_index("comparison").loc[comparison, "AVG_mean"],
            by_model.loc[a, "AVG_mean"] - by_model.loc[none, "AVG_mean"],
            rtol=1e-9,
        )
    boot = read_table(tmp_path / "distillation_3.csv")
    assert len(boot) == 12 and boot["quantity"].tolist()[:3] == ["difference", "2.5 %", "97.5 %"]
    assert boot["comparison"].tolist()[-3:] == ["teacher - none"] * 3
    for column in HORIZONS:
        low = boot[boot["quantity"] == "2.5 %"][f"{column}_mean"].to_numpy()
        high = boot[boot["quantity"] == "97.5 %"][f"{column}_mean"].to_numpy()
        assert np.all(low <= high)
    best = read_table(tmp_path / "distillation_4.csv")
    assert best["model"].tolist() == rmse["model"].tolist()
    md = (tmp_path / "distillation.md").read_text()
    assert "Paired differences" in md and "Vehicle bootstrap" in md and "--quick" in md
    # the teacher-free student: modulation none, no teacher
    configs = sorted((tmp_path / "runs" / "student-none").glob("*/config.yaml"))
    assert len(configs) == 2
    for path in configs:
        distill = yaml.safe_load(path.read_text())["distill"]
        assert distill["modulation"] == "none" and distill["teacher"] is None
    fixed = yaml.safe_load(
        next((tmp_path / "runs" / "student-F").glob("*/config.yaml")).read_text()
    )
    assert fixed["distill"]["modulation"] == "fixed" and fixed["distill"]["teacher"]


# ------------------------------------------------------------------ a teacher trained elsewhere


@pytest.fixture(scope="module")
def teacher_run(cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("given") / "teacher"
    assert (
        main(
            [
                "train",
                "teacher",
                "--data",
                str(cache),
                "--out",
                str(run),
                *QUICK_TRAIN_FLAGS,
                *TINY_TEACHER_FLAGS,
            ]
        )
        == 0
    )
    return run


def distillation_args(cache: Path, out: Path, *extra: str) -> list[str]:
    return quick_experiment_args("distillation", cache, out, *extra, seeds="0,1")


@pytest.mark.slow
def test_given_teacher_is_not_trained_and_every_seed_distils_from_it(
    cache: Path, teacher_run: Path, tmp_path: Path
) -> None:
    from hltp.experiments.runs import given_teacher

    assert main(distillation_args(cache, tmp_path, "--teacher", str(teacher_run))) == 0
    assert not (tmp_path / "runs" / "teacher").exists()  # nothing trained for the teacher
    checkpoint = (teacher_run / "best.safetensors").resolve()
    for variant in ("student-F", "student"):
        configs = sorted((tmp_path / "runs" / variant).glob("*/config.yaml"))
        assert len(configs) == 2  # seeds 0 and 1
        for path in configs:
            assert (
                Path(yaml.safe_load(path.read_text())["distill"]["teacher"]).resolve() == checkpoint
            )
    rmse = read_table(tmp_path / "distillation.csv")
    by_model = rmse.set_index("model")
    assert by_model.loc[VARIANTS["teacher"].label, "seeds"] == 1  # one model, evaluated once
    assert by_model.loc[VARIANTS["student"].label, "seeds"] == 2
    md = (tmp_path / "distillation.md").read_text()
    digest = given_teacher(teacher_run).fingerprint
    assert f"--teacher {teacher_run}" in md and digest in md
    assert "the one given teacher" in md
    # teacher - none: the one teacher against each seed of the teacher-free student
    paired = read_table(tmp_path / "distillation_2.csv").set_index("comparison")
    none = VARIANTS["student-none"].label
    for column in HORIZONS:
        np.testing.assert_allclose(
            paired.loc["teacher - none", f"{column}_mean"],
            by_model.loc[VARIANTS["teacher"].label, f"{column}_mean"]
            - by_model.loc[none, f"{column}_mean"],
            rtol=1e-9,
            atol=1e-12,
        )
        np.testing.assert_allclose(
            paired.loc["teacher - none", f"{column}_sd"], by_model.loc[none, f"{column}_sd"]
        )
    assert "its sd is the student's spread alone" in md
    # the same command reuses every run; the students of another teacher file are other runs
    before = sorted(p.name for p in (tmp_path / "runs" / "student").iterdir())
    assert main(distillation_args(cache, tmp_path, "--teacher", str(teacher_run))) == 0
    assert sorted(p.name for p in (tmp_path / "runs" / "student").iterdir()) == before


def test_given_teacher_fingerprint_is_the_file_hash(teacher_run: Path, tmp_path: Path) -> None:
    import hashlib
    import shutil

    from hltp.experiments.runs import given_teacher

    run = given_teacher(teacher_run)  # a run directory: its best.safetensors
    assert run.checkpoint == teacher_run / "best.safetensors" and run.reused
    expected = hashlib.sha256(run.checkpoint.read_bytes()).hexdigest()[:16]
    assert run.fingerprint == expected
    copy = tmp_path / "copy.safetensors"
    shutil.copyfile(run.checkpoint, copy)
    assert given_teacher(copy).fingerprint == expected  # where it lies does not matter


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--teacher-set", "model.overrides.embed_size=8"], "--teacher-set: the teacher is given"),
        (["--teacher-epochs", "2"], "--teacher-epochs: the teacher is given"),
        (["--teacher-fraction", "0.5"], "--teacher-fraction: the teacher is given"),
    ],
)
def test_given_teacher_refuses_teacher_training_flags(
    cache: Path, teacher_run: Path, tmp_path: Path, extra: list[str], message: str, capsys
) -> None:
    args = distillation_args(cache, tmp_path / "out", "--teacher", str(teacher_run), *extra)
    assert main(args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_given_teacher_must_be_a_teacher_checkpoint(cache: Path, tmp_path: Path, capsys) -> None:
    student = tmp_path / "student"
    assert (
        main(
            [
                "train",
                "student",
                "--data",
                str(cache),
                "--out",
                str(student),
                *QUICK_TRAIN_FLAGS,
                "--set",
                "distill.modulation=none",
            ]
        )
        == 0
    )
    out = tmp_path / "out"
    assert main(distillation_args(cache, out, "--teacher", str(student))) == 2
    err = capsys.readouterr().err
    assert f"--teacher {student}: a student checkpoint" in err
    assert (
        main(distillation_args(cache, out, "--teacher", str(tmp_path / "missing.safetensors"))) == 2
    )
    assert "missing.safetensors: checkpoint not found" in capsys.readouterr().err
    assert not (out / "runs").exists()


def test_given_teacher_is_refused_where_teacher_ablations_are_trained(
    cache: Path, teacher_run: Path, tmp_path: Path, capsys
) -> None:
    args = distillation_args(cache, tmp_path / "out", "--teacher", str(teacher_run))
    args[1] = "components"
    assert main(args) == 2
    assert "--teacher: only overall, protocols" in capsys.readouterr().err
