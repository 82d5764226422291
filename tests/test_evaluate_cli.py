"""``hltp evaluate`` end to end: real checkpoints, views, JSON, errors, and real data."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from _training_cache import make_cache
from hltp.cli.main import main
from hltp.evaluation.evaluate import (
    EvaluationOptions,
    Provenance,
    evaluate,
    load_model_under_test,
)
from hltp.samples import HistoryView, SampleCache
from hltp.samples.dataset import SampleDataset


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("evaluate"))


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> dict[str, Path]:
    """An (untrained, seeded) teacher and student saved as real checkpoints."""
    from hltp.models.registry import build_model
    from hltp.training.checkpoint import save_checkpoint

    root = tmp_path_factory.mktemp("checkpoints")
    out = {}
    for kind, steps in (("teacher", 16), ("student", 8)):
        model = build_model(kind, seed=1)
        out[kind] = save_checkpoint(
            root / f"{kind}.safetensors",
            model,
            kind=kind,
            config={},
            history_steps=steps,
            meta={"data": {"protocol": SampleCache.open(cache_dir).summary["protocol"]}},
        )
    return out


def test_cv_json_matches_the_api(
    cache_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "cv.json"
    assert (
        main(
            [
                "evaluate",
                "--baseline",
                "cv",
                "--data",
                str(cache_dir),
                "--json",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    doc = json.loads(out.read_text())
    cache = SampleCache.open(cache_dir)
    under_test = load_model_under_test(baseline="cv", cache=cache)
    direct = evaluate(
        under_test.model,
        SampleDataset.from_cache(cache, "test", under_test.view),
        provenance=Provenance(model_name="cv"),
    )
    assert doc["model"] == "cv" and doc["split"] == "test" and doc["checkpoint"] is None
    assert doc["samples"] == len(SampleDataset.from_cache(cache, "test")) == direct.samples
    assert doc["results"]["most-likely"]["rmse_m"] == pytest.approx(
        direct.modes["most-likely"].rmse_m
    )
    assert doc["data"]["protocol"] == cache.summary["protocol"]
    row = next(line for line in printed.splitlines() if line.startswith("cv (most-likely)"))
    assert row.split()[-1] == f"{direct.modes['most-likely'].rmse_avg_m:.2f}"


def test_each_checkpoint_on_its_own_view(
    cache_dir: Path, checkpoints: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "all.json"
    code = main(
        [
            "evaluate",
            "--checkpoint",
            str(checkpoints["teacher"]),
            "--checkpoint",
            str(checkpoints["student"]),
            "--baseline",
            "cv",
            "--history-steps",
            "8",
            "--data",
            str(cache_dir),
            "--mode",
            "all",
            "--json",
            str(out),
            "--batch-size",
            "64",
            "--no-progress",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["format"] == "hltp-evaluations"
    runs = {e["model"]: e for e in doc["evaluations"]}
    assert {k: v["history_steps"] for k, v in runs.items()} == {
        "teacher": 16,
        "student": 8,
        "cv": 8,
    }
    assert len({e["samples"] for e in doc["evaluations"]}) == 1  # the same samples for all
    assert runs["student"]["checkpoint"] == str(checkpoints["student"])
    assert runs["student"]["modes_evaluated"] == ["most-likely", "oracle", "best-of-9"]
    assert runs["student"]["num_modes"] == 9 and runs["cv"]["num_modes"] == 1
    assert runs["student"]["all_modes"]["maneuver_accuracy"] is not None
    assert runs["cv"]["all_modes"]["maneuver_accuracy"] is None
    flags = {mode: r["uses_ground_truth"] for mode, r in runs["teacher"]["results"].items()}
    assert flags == {"most-likely": False, "oracle": True, "best-of-9": True}
    assert "* oracle maneuver" in printed and "released code" in printed
    # the student's figures are those of its 8-step view
    cache = SampleCache.open(cache_dir)
    student = load_model_under_test(checkpoint=checkpoints["student"], cache=cache)
    assert student.view == HistoryView(steps=8)
    direct = evaluate(student.model, SampleDataset.from_cache(cache, "test", HistoryView(steps=8)))
    assert runs["student"]["results"]["most-likely"]["rmse_m"] == pytest.approx(
        direct.modes["most-likely"].rmse_m
    )


def test_same_numbers_twice(cache_dir: Path, checkpoints: dict[str, Path], tmp_path: Path) -> None:
    docs = []
    for name in ("a.json", "b.json"):
        assert (
            main(
                [
                    "evaluate",
                    "--checkpoint",
                    str(checkpoints["student"]),
                    "--data",
                    str(cache_dir),
                    "--json",
                    str(tmp_path / name),
                    "--no-progress",
                ]
            )
            == 0
        )
        docs.append(json.loads((tmp_path / name).read_text()))
    assert docs[0]["results"] == docs[1]["results"] and docs[0]["all_modes"] == docs[1]["all_modes"]


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--baseline", "cv", "--mode", "best-of-6"], "unknown evaluation mode"),
        (["--checkpoint", "CKPT", "--history-steps", "8"], "--history-steps is for baselines"),
        (["--checkpoint", "MISSING"], "checkpoint not found"),
        (["--checkpoint", "CORRUPT"], "not a readable safetensors checkpoint"),
        ([], "at least one --checkpoint or --baseline"),
        (["--baseline", "cv", "--history-steps", "20"], "more than the protocol's history_s"),
    ],
)
def test_errors_are_one_line(
    cache_dir: Path,
    checkpoints: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    args: list[str],
    match: str,
) -> None:
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"not a checkpoint")
    names = {
        "CKPT": str(checkpoints["student"]),
        "MISSING": str(tmp_path / "nope.safetensors"),
        "CORRUPT": str(corrupt),
    }
    args = [names.get(a, a) for a in args]
    out = tmp_path / "e.json"
    code = main(["evaluate", *args, "--data", str(cache_dir), "--json", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and match in err
    assert not out.exists()


def test_missing_cache_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = main(
        ["evaluate", "--baseline", "cv", "--data", str(tmp_path / "nothing"), "--no-progress"]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "no sample cache here" in err and len(err.splitlines()) == 1


@pytest.mark.realdata
def test_constant_velocity_on_the_real_i80_piece(i80_csv: Path, tmp_path: Path) -> None:
    """CV on the I-80 piece against the reference measurement made with the CS-LSTM code base
    (anchors: 0.39 / 1.33 / 2.68 / 4.36 / 6.27 m on 8,886 test samples, split by vehicle-id
    rank). Same protocol, same samples: the figures agree to their printed digits."""
    tracks, cache_dir = tmp_path / "i80.parquet", tmp_path / "cache"
    assert main(["convert", "--source", "ngsim", "--out", str(tracks), str(i80_csv)]) == 0
    assert (
        main(
            [
                "prepare",
                str(tracks),
                "--out",
                str(cache_dir),
                "--split-method",
                "id_rank",
                "--quiet",
            ]
        )
        == 0
    )
    cache = SampleCache.open(cache_dir)
    under_test = load_model_under_test(baseline="cv", cache=cache)
    result = evaluate(
        under_test.model,
        SampleDataset.from_cache(cache, "test", under_test.view),
        options=EvaluationOptions(batch_size=1024),
    )
    assert result.samples == pytest.approx(8_886, rel=0.02)
    anchors = [0.39, 1.33, 2.68, 4.36, 6.27]
    for got, ref in zip(result.modes["most-likely"].rmse_m, anchors, strict=True):
        assert got == pytest.approx(ref, abs=0.02)


def test_most_likely_figures_never_see_the_labels(
    cache_dir: Path, checkpoints: dict[str, Path]
) -> None:
    """Scrambling the ground-truth maneuvers leaves the honest figures unchanged (the model
    and the mode choice do not read them) and changes the oracle's. The teacher, whose
    released version leaked the labels into its graph input; the first 64 test samples."""
    import dataclasses

    import torch

    cache = SampleCache.open(cache_dir)
    under_test = load_model_under_test(checkpoint=checkpoints["teacher"], cache=cache)
    # a new model's modes all start at the constant-velocity prior and a few training steps
    # barely separate them; give the means random weights so the oracle's choice matters
    torch.manual_seed(0)
    under_test.model.decoder.output.reset_parameters()
    split = SampleDataset.from_cache(cache, "test", under_test.view)

    class First64:
        def __init__(self, scramble: bool) -> None:
            self.scramble = scramble

        def __len__(self) -> int:
            return min(64, len(split))

        def batch(self, indices: list[int]):
            b = split.batch(indices)
            if not self.scramble:
                return b
            return dataclasses.replace(
                b,
                lat_onehot=torch.roll(b.lat_onehot, 1, dims=1),
                lon_onehot=torch.roll(b.lon_onehot, 1, dims=1),
            )

    modes = ("most-likely", "oracle")
    honest = evaluate(under_test.model, First64(scramble=False), modes=modes)
    scrambled = evaluate(under_test.model, First64(scramble=True), modes=modes)
    assert scrambled.modes["most-likely"].rmse_m == honest.modes["most-likely"].rmse_m
    assert scrambled.nll_mixture == honest.nll_mixture and scrambled.min_ade_m == honest.min_ade_m
    assert scrambled.modes["oracle"].rmse_m != honest.modes["oracle"].rmse_m


@pytest.mark.parametrize("where", ["a_folder", "under_a_file", "the_checkpoint", "cache_summary"])
def test_json_output_that_would_lose_input_or_cannot_be_written_is_refused(
    cache_dir: Path,
    checkpoints: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    where: str,
) -> None:
    import shutil

    cache = Path(shutil.copytree(cache_dir, tmp_path / "cache"))
    checkpoint = Path(shutil.copy(checkpoints["student"], tmp_path / "s.safetensors"))
    (tmp_path / "folder").mkdir()
    (tmp_path / "note.txt").write_text("x")
    out = {
        "a_folder": tmp_path / "folder",
        "under_a_file": tmp_path / "note.txt" / "e.json",
        "the_checkpoint": checkpoint,
        "cache_summary": cache / "summary.json",
    }[where]
    before = {p: p.read_bytes() for p in [checkpoint, *cache.rglob("*")] if p.is_file()}
    args = ["evaluate", "--checkpoint", str(checkpoint), "--data", str(cache)]
    code = main([*args, "--json", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("hltp evaluate: error: --json ") and "\n" not in err
    assert {p: p.read_bytes() for p in before} == before
    assert list((tmp_path / "folder").iterdir()) == []


def test_a_crafted_checkpoint_is_refused_before_building_it(
    cache_dir: Path, checkpoints: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    import json

    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(checkpoints["student"]), framework="pt") as handle:
        header = dict(handle.metadata())
    config = json.loads(header["config"])
    config["rnn_hidden"] = 8192
    header["config"] = json.dumps(config)
    crafted = tmp_path / "crafted.safetensors"
    save_file({"w": torch.zeros(4)}, str(crafted), metadata=header)
    assert crafted.stat().st_size < 8192
    code = main(
        ["evaluate", "--checkpoint", str(crafted), "--data", str(cache_dir), "--no-progress"]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "refusing to build it" in err or "weights do not match" in err
    assert "\n" not in err
