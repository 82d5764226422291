"""``hltp experiment``: each experiment's --quick form on a tiny SUMO scenario (the synthetic
highway where the 'sumo' extra is missing) writes well-formed tables and figures; a second run
reuses the trained runs; the table helpers by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _training_cache import make_cache, quick_experiment_args
from hltp.cli.main import main
from hltp.errors import ConfigError
from hltp.experiments.runs import DONE_NAME, Schedule, fingerprint
from hltp.experiments.specs import COMPONENTS, OVERALL, VARIANTS, with_teachers
from hltp.experiments.tables import Table, csv_rows, markdown, mean_and_spread
from hltp.training.config import resolve_config

HORIZONS = ["1 s", "2 s", "3 s", "4 s", "5 s", "AVG"]


SIMULATED_MINUTES = 1.5


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cache of 1.5 simulated minutes (a candidate every 2 s), or the synthetic highway."""
    root = tmp_path_factory.mktemp("data")
    try:
        import sumo  # noqa: F401
    except ImportError:
        return make_cache(root)
    from hltp.samples import ProtocolConfig, prepare_samples
    from hltp.simulation.run import simulate
    from hltp.tracks.store import write_tracks

    tracks = write_tracks(simulate(SIMULATED_MINUTES, 0).tracks, root / "tracks.parquet")
    prepare_samples([tracks], root / "cache", ProtocolConfig(stride=20))
    return root / "cache"


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("experiments")


PNG = b"\x89PNG\r\n\x1a\n"


def run_quick(name: str, cache: Path, out: Path) -> int:
    return main(quick_experiment_args(name, cache, out))


def read_table(path: Path) -> tuple[list[str], pd.DataFrame]:
    lines = path.read_text().splitlines()
    head = [line for line in lines if line.startswith("# ")]
    return head, pd.read_csv(path, comment="#")


def check_head(head: list[str], name: str) -> None:
    keys = {line[2:].split(":", 1)[0] for line in head}
    assert {"command", "seeds", "dataset", "evaluation mode", "hltp version"} <= keys
    command = next(line for line in head if line.startswith("# command:"))
    assert f"hltp experiment {name}" in command and "--quick" in command


def check_rmse_columns(frame: pd.DataFrame) -> None:
    for column in HORIZONS:
        values = frame[f"{column}_mean"].to_numpy()
        assert np.all(np.isfinite(values)) and np.all(values > 0)
        assert np.all(frame[f"{column}_sd"].to_numpy() == 0.0)  # one seed
    # errors accumulate: every row is worse at 5 s than at 1 s (a smoke-trained model need
    # not be monotonic in between); AVG is the mean of the five horizons
    means = frame[[f"{c}_mean" for c in HORIZONS[:5]]].to_numpy()
    assert np.all(means[:, -1] > means[:, 0])
    np.testing.assert_allclose(frame["AVG_mean"], means.mean(axis=1), rtol=1e-9)


@pytest.mark.slow
def test_overall_then_protocols_reuse_the_trained_runs(cache: Path, out: Path, capsys) -> None:
    assert run_quick("overall", cache, out) == 0
    log = capsys.readouterr().err  # one line per trained model and seed, before its training
    assert "hltp experiment: student seed 0: training " in log
    assert log.index("teacher seed 0: training") < log.index("student seed 0: training")
    head, frame = read_table(out / "overall.csv")
    check_head(head, "overall")
    labels = [VARIANTS[name].label for name in OVERALL]
    assert frame["model"].tolist() == labels
    check_rmse_columns(frame)
    cv = frame.set_index("model").loc["Constant velocity", [f"{c}_mean" for c in HORIZONS[:5]]]
    assert np.all(np.diff(cv.to_numpy(dtype=float)) > 0)  # its error grows with the horizon
    _, params = read_table(out / "overall_2.csv")
    counts = dict(zip(params["kind"], params["parameters_mean"], strict=True))
    assert (
        counts["cv"] == 0
        and counts["cs-lstm"] > 100_000
        and counts["student-s"] < counts["student"]
    )
    assert (out / "overall.png").read_bytes()[:8] == PNG
    md = (out / "overall.md").read_text()
    assert "Table II" in md and "Table III" in md and "| Constant velocity |" in md
    done = sorted(out.glob(f"runs/*/*/{DONE_NAME}"))
    assert [p.parent.parent.name for p in done] == sorted(
        ["cs-lstm", "mha-lstm", "teacher", "student", "student-s"]
    )
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/best.safetensors")}

    assert run_quick("protocols", cache, out) == 0
    assert "hltp experiment: student seed 0: reused " in capsys.readouterr().err
    assert {
        p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/best.safetensors")
    } == stamps  # reused, not trained again
    head, frame = read_table(out / "protocols.csv")
    check_head(head, "protocols")
    assert len(frame) == 3 * len(OVERALL)
    assert set(frame["protocol"]) == {"most-likely", "oracle", "best-of-9"}
    check_rmse_columns(frame)
    # the same most-likely numbers as overall (same runs, same split)
    overall = pd.read_csv(out / "overall.csv", comment="#").set_index("model")
    ml = frame[frame["protocol"] == "most-likely"].set_index("model")
    np.testing.assert_allclose(
        ml.loc[labels, "5 s_mean"], overall.loc[labels, "5 s_mean"], rtol=1e-12
    )
    # best-of-9 picks the mode of the lowest ADE, which does not bound its RMSE (a pooled
    # square per horizon) by the most likely mode's; what is guaranteed: a single-mode model
    # scores the same under the three protocols (the ADE bound is tested on the metrics)
    by = frame.set_index(["model", "protocol"])
    cv = by.loc["Constant velocity"]
    rmse = [f"{c}_mean" for c in HORIZONS]
    for protocol in ("oracle", "best-of-9"):
        np.testing.assert_array_equal(cv.loc[protocol, rmse], cv.loc["most-likely", rmse])


@pytest.mark.slow
def test_missing_reuses_overall_runs_and_writes_every_test_set(cache: Path, out: Path) -> None:
    if not (out / "overall.csv").is_file():
        assert run_quick("overall", cache, out) == 0
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/best.safetensors")}
    assert run_quick("missing", cache, out) == 0
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/best.safetensors")} == stamps
    head, frame = read_table(out / "missing.csv")
    check_head(head, "missing")
    assert len(frame) == 6 * len(OVERALL)
    assert (out / "missing.png").read_bytes()[:8] == PNG
    assert frame["test set"].tolist()[:6] == ["complete", "3-10", "4-11", "5-12", "6-13", "7-14"]
    check_rmse_columns(frame)
    # constant velocity reads steps 15 and 16 only: the sets 3-10 .. 7-14 leave them alone
    cv = frame[frame["model"] == "Constant velocity"]
    np.testing.assert_allclose(cv["5 s_mean"].to_numpy(), cv["5 s_mean"].iloc[0], rtol=1e-12)


@pytest.mark.slow
def test_components_quick(cache: Path, tmp_path: Path) -> None:
    assert run_quick("components", cache, tmp_path) == 0
    head, frame = read_table(tmp_path / "components.csv")
    check_head(head, "components")
    assert frame["method"].iloc[0].startswith("G:")
    assert [m[0] for m in frame["method"]] == ["G", "A", "B", "C", "D", "E", "F"]
    assert (tmp_path / "components.png").read_bytes()[:8] == PNG
    check_rmse_columns(frame)
    teachers = sorted(p.name for p in (tmp_path / "runs").iterdir() if p.name.startswith("teacher"))
    assert teachers == ["teacher", "teacher-B", "teacher-C"]


def test_interrupted_run_without_checkpoint_is_trained_again(cache: Path, tmp_path: Path) -> None:
    from hltp.experiments.runs import train_or_reuse
    from hltp.samples.cache import SampleCache

    summary = SampleCache.open(cache).summary
    schedule = Schedule(quick=True, accelerator="cpu")
    variant = VARIANTS["cs-lstm"]
    first = train_or_reuse(
        variant, 0, cache_dir=cache, data_summary=summary, runs_root=tmp_path, schedule=schedule
    )
    assert not first.reused
    again = train_or_reuse(
        variant, 0, cache_dir=cache, data_summary=summary, runs_root=tmp_path, schedule=schedule
    )
    assert again.reused and again.run_dir == first.run_dir
    # interrupted after a checkpoint (no marker, last.ckpt there): continued, not restarted
    (first.run_dir / DONE_NAME).unlink()
    config_before = (first.run_dir / "config.yaml").read_text()
    resumed = train_or_reuse(
        variant, 0, cache_dir=cache, data_summary=summary, runs_root=tmp_path, schedule=schedule
    )
    assert not resumed.reused and resumed.run_dir == first.run_dir
    assert (
        first.run_dir / "config.yaml"
    ).read_text() == config_before and resumed.checkpoint.is_file()
    # an attempt that died before its first checkpoint: no marker, no last.ckpt -> trained anew
    (first.run_dir / DONE_NAME).unlink()
    for ckpt in (first.run_dir / "checkpoints").glob("*.ckpt"):
        ckpt.unlink()
    redo = train_or_reuse(
        variant, 0, cache_dir=cache, data_summary=summary, runs_root=tmp_path, schedule=schedule
    )
    assert not redo.reused and (redo.run_dir / DONE_NAME).is_file()
    # another seed is another run
    other = train_or_reuse(
        variant, 1, cache_dir=cache, data_summary=summary, runs_root=tmp_path, schedule=schedule
    )
    assert other.run_dir != first.run_dir


def test_fingerprint_ignores_paths_but_not_settings() -> None:
    from hltp.training.config import resolve_config, to_dict

    summary = {
        "samples": 10,
        "sources": [{"file": "a/x.parquet", "name": "x.parquet", "sha256": "00"}],
    }
    moved = {
        "samples": 10,
        "sources": [{"file": "b/x.parquet", "name": "x.parquet", "sha256": "00"}],
    }
    a = to_dict(resolve_config(kind="cs-lstm", flags={"data.cache": "one"}))
    b = to_dict(resolve_config(kind="cs-lstm", flags={"data.cache": "two"}))
    c = to_dict(
        resolve_config(kind="cs-lstm", overrides=["optim.lr=5e-4"], flags={"data.cache": "one"})
    )
    assert fingerprint(a, summary, None) == fingerprint(b, moved, None)
    assert fingerprint(a, summary, None) != fingerprint(c, summary, None)
    assert fingerprint(a, summary, None) != fingerprint(a, {**summary, "samples": 11}, None)
    assert fingerprint(a, summary, "t1") != fingerprint(a, summary, "t2")


def test_schedule_scales_epochs_and_phases() -> None:
    assert "trainer.epochs=8" in Schedule(epochs=8).overrides("student")
    assert "loss.pretrain_epochs=2" in Schedule(epochs=8).overrides("student")
    teacher = Schedule(epochs=8, teacher_epochs=12).overrides("teacher")
    assert "trainer.epochs=12" in teacher and "optim.restart_epochs=3" in teacher
    assert not any(o.startswith("trainer.epochs") for o in Schedule().overrides("cs-lstm"))
    halves = Schedule(epochs=4, teacher_epochs=2, teacher_fraction=0.5)
    assert "trainer.limit_train_batches=0.5" in halves.overrides("teacher")
    assert "loss.pretrain_epochs=1" in halves.overrides("teacher")  # one half MSE, one half NLL
    assert not any(o.startswith("trainer.limit_train") for o in halves.overrides("student"))


def test_settings_apply_to_every_model_and_teacher_settings_to_teachers() -> None:
    schedule = Schedule(
        epochs=4,
        settings=("trainer.patience=2", "trainer.epochs=6"),
        teacher_settings=("model.overrides.embed_size=64",),
    )
    student, teacher = schedule.overrides("student"), schedule.overrides("teacher")
    assert "trainer.patience=2" in student and "trainer.patience=2" in teacher
    assert "model.overrides.embed_size=64" in teacher
    assert "model.overrides.embed_size=64" not in student
    # given after the schedule's own, so they win
    assert student.index("trainer.epochs=6") > student.index("trainer.epochs=4")
    config = resolve_config(kind="teacher", overrides=teacher)
    assert config.trainer.epochs == 6 and config.model.overrides["embed_size"] == 64


def test_training_order_is_teachers_then_students_then_the_rest() -> None:
    from hltp.experiments.runner import training_order

    names = [v.name for v in training_order(with_teachers(OVERALL))]
    assert names[0] == "teacher" and set(names[1:3]) == {"student", "student-s"}
    assert names[3:] == ["cv", "cv-kalman", "cs-lstm", "mha-lstm"]


def test_with_teachers_puts_each_teacher_first_once() -> None:
    names = [v.name for v in with_teachers(COMPONENTS)]
    assert names[:3] == ["teacher", "teacher-B", "teacher-C"]
    assert sorted(names[3:]) == sorted(COMPONENTS)
    assert [v.name for v in with_teachers(("cv", "student"))] == ["teacher", "cv", "student"]


@pytest.mark.parametrize(
    ("values", "mean", "sd"),
    [
        ([[1.0, 2.0]], [1.0, 2.0], [0.0, 0.0]),
        ([[1.0, 2.0], [3.0, 6.0]], [2.0, 4.0], [np.sqrt(2.0), np.sqrt(8.0)]),
        ([[1.0, np.nan], [3.0, 5.0]], [2.0, 5.0], [np.sqrt(2.0), 0.0]),
    ],
)
def test_mean_and_spread_by_hand(values, mean, sd) -> None:
    m, s = mean_and_spread(np.array(values))
    np.testing.assert_allclose(m, mean)
    np.testing.assert_allclose(s, sd)


def test_markdown_and_csv_cells() -> None:
    table = Table("T", ["model"], ["1 s"], unit="m")
    table.add(["a"], [[1.0], [3.0]])
    table.add(["b"], [[0.5]])
    text = markdown(table)
    assert "### T (m)" in text and "| a | 2.00 ± 1.41 |" in text and "| b | 0.50 |" in text
    rows = csv_rows(table)
    assert rows[0] == ["model", "seeds", "1 s_mean", "1 s_sd"]
    assert rows[1][:2] == ["a", "2"] and float(rows[1][2]) == 2.0
    with pytest.raises(ValueError, match="2 values for 1 columns"):
        table.add(["c"], [[1.0, 2.0]])


@pytest.mark.parametrize("seeds", ["", "a,b", "0,0"])
def test_bad_seeds_are_one_line_errors(seeds: str, cache: Path, tmp_path: Path, capsys) -> None:
    code = main(
        ["experiment", "overall", "--data", str(cache), "--out", str(tmp_path), "--seeds", seeds]
    )
    assert code == 2
    assert "--seeds" in capsys.readouterr().err


def test_unknown_split_is_refused(cache: Path, tmp_path: Path) -> None:
    from hltp.experiments import run_experiment

    with pytest.raises(ConfigError, match="no split 'nope'"):
        run_experiment("overall", data=cache, out=tmp_path, seeds=(0,), split="nope")


@pytest.mark.slow
def test_observation_quick_trains_one_student_per_history_length_and_window(
    cache: Path, tmp_path: Path
) -> None:
    from hltp.inference.predictor import view_for_model
    from hltp.training.checkpoint import load_model

    assert run_quick("observation", cache, tmp_path) == 0
    head, frame = read_table(tmp_path / "observation.csv")
    check_head(head, "observation")
    assert frame["T_obs"].tolist() == [4, 6, 8, 10, 12, 16] * 2
    assert frame["window"].tolist() == ["recent"] * 6 + ["initial"] * 6
    assert (tmp_path / "observation.png").read_bytes()[:8] == PNG
    np.testing.assert_allclose(frame["history (s)"], [0.6, 1.0, 1.4, 1.8, 2.2, 3.0] * 2)
    check_rmse_columns(frame)
    # T_obs = 16 is the whole window: one model for both rows
    assert frame.iloc[5, 3:].tolist() == frame.iloc[11, 3:].tolist()
    views = []
    for path in tmp_path.glob("runs/student*/*/best.safetensors"):
        loaded = load_model(path)
        views.append(
            (view_for_model(loaded.history_steps, loaded.meta).window, loaded.history_steps)
        )
    assert sorted(views) == sorted(
        [("recent", t) for t in (4, 6, 8, 10, 12, 16)] + [("initial", t) for t in (4, 6, 8, 10, 12)]
    )


@pytest.mark.slow
def test_swa_quick_writes_both_tables_with_equal_window_counts(cache: Path, tmp_path: Path) -> None:
    assert run_quick("swa", cache, tmp_path) == 0
    assert (tmp_path / "swa.png").read_bytes()[:8] == PNG
    for name, column, expected in [
        ("swa.csv", "strides (x / y)", ["4 / 4", "4 / 6", "4 / 8", "4 / 12", "8 / 12"]),
        ("swa_2.csv", "window (l x d)", ["8 x 12", "12 x 18", "16 x 24", "20 x 30", "24 x 36"]),
    ]:
        head, frame = read_table(tmp_path / name)
        check_head(head, "swa")
        assert frame[column].tolist() == expected
        check_rmse_columns(frame)
    _, sizes = read_table(tmp_path / "swa_2.csv")
    assert sizes["windows z"].tolist() == [7, 6, 5, 4, 3]  # (48 - d) / 6 + 1
    # the default student (16 x 24, 4 / 6) is one run shared by both tables
    assert len(list(tmp_path.glob("runs/student/*/best.safetensors"))) == 1


@pytest.mark.parametrize(
    ("stride", "width", "rows"),
    [((4, 6), 24, 16), ((4, 4), 24, 8), ((8, 12), 24, 16), ((4, 6), 12, 8), ((4, 6), 36, 24)],
)
def test_swa_window_rows_by_hand(stride, width, rows) -> None:
    from hltp.experiments.specs import swa_window_rows

    assert swa_window_rows(stride, width) == rows


def test_swa_window_rows_refuses_untileable() -> None:
    from hltp.experiments.specs import swa_window_rows

    with pytest.raises(ValueError, match="stride_y 5 does not tile"):
        swa_window_rows((4, 5), 24)
    with pytest.raises(ValueError, match="no window fits"):
        swa_window_rows((16, 4), 24)  # l = 32 - 16 * 6 < 1


def test_cli_lists_every_experiment() -> None:
    from hltp.cli.experiment import EXPERIMENT_NAMES
    from hltp.experiments import EXPERIMENTS

    assert set(EXPERIMENT_NAMES) == set(EXPERIMENTS)
