"""The student compiled ahead of time (torch.export + AOTInductor): the package gives the
eager outputs for any batch, slot count and history length it admits, round-trips through its
file with its metadata, and refuses what it cannot run with a clear error."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from _scenes import make_scenes
from hltp.cli.main import main
from hltp.errors import CheckpointError, ConfigError, ExportError
from hltp.inference import Predictor
from hltp.models import build_model
from hltp.models import compiled as compiled_module
from hltp.models.compiled import (
    compile_student,
    cpp_compiler,
    load_compiled,
    weights_fingerprint,
)
from hltp.tracks.schema import RecordingMeta, Tracks, make_table
from hltp.tracks.store import write_tracks
from hltp.training.checkpoint import save_checkpoint


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    # one compilation (one to two minutes on 2 cores) serves every test that needs a package
    if shutil.which(cpp_compiler()) is None:
        pytest.skip(f"AOTInductor needs a C++ compiler; '{cpp_compiler()}' is not on PATH")
    model = build_model("student", seed=3).eval()
    path = compile_student(model, tmp_path_factory.mktemp("aoti") / "student.pt2", max_batch=128)
    return model, path, load_compiled(path)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("batch_size", "neighbours", "history"),
    [(1, 0, 8), (1, 7, 8), (6, 4, 12), (128, 38, 8)],
)
def test_compiled_student_matches_eager(compiled, batch_size, neighbours, history):
    # compiled on 2 scenes of 3 slots: one scene alone, no neighbours, the full grid (39
    # slots), the batch limit and a longer history (the last 8 steps read) must all give the
    # eager outputs
    model, _path, student = compiled
    batch = make_scenes(batch_size, neighbours, history=history, seed=batch_size + neighbours)
    out = student(batch.visual, batch.step_mask, batch.vehicle_mask)
    with torch.no_grad():
        eager = model(batch)
    assert set(out) == {"trajectories", "mode_log_probs", "lat_logits", "lon_logits"}
    assert out["trajectories"].shape == eager.trajectories.shape
    largest = float(eager.trajectories.abs().max())
    # float32 rounding: 1e-5 absolute, or a few ulps of the largest output (means of 100+ m)
    assert (out["trajectories"] - eager.trajectories).abs().max() <= max(1e-5, 4e-7 * largest)
    for name, tensor in (
        ("mode_log_probs", eager.mode_log_probs),
        ("lat_logits", eager.lat_logits),
        ("lon_logits", eager.lon_logits),
    ):
        assert torch.allclose(out[name], tensor, atol=1e-5), name


@pytest.mark.slow
def test_absent_vehicles_change_nothing(compiled):
    # the graph follows the masks, not the example it was exported on
    _model, _path, student = compiled
    batch = make_scenes(2, 3, history=8, seed=5)
    vehicle_mask = batch.vehicle_mask.clone()
    vehicle_mask[:, 2] = False
    moved = batch.visual.clone()
    moved[:, 2] += 1000.0
    a = student(batch.visual, batch.step_mask, vehicle_mask)["trajectories"]
    b = student(moved, batch.step_mask, vehicle_mask)["trajectories"]
    c = student(moved, batch.step_mask, batch.vehicle_mask)["trajectories"]
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


@pytest.mark.slow
def test_the_package_keeps_its_metadata(compiled):
    model, path, student = compiled
    assert path.is_file() and not list(path.parent.glob(".student.pt2.*"))
    again = load_compiled(path)
    assert again.history_steps == model.history_steps == 8
    assert (again.max_batch, again.max_slots) == (128, 64)
    assert again.output_names == ("trajectories", "mode_log_probs", "lat_logits", "lon_logits")
    assert again.weights_sha256 == student.weights_sha256 == weights_fingerprint(model)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("short_history", "reads 8 history steps but the inputs have 5"),
        ("channels", r"visual must be \(B, S, T', 4\)"),
        ("step_mask", "step_mask must be"),
        ("vehicle_mask", "vehicle_mask must be"),
        ("too_many_scenes", "takes 1..128 scenes of 1..64 slots; got 129 scenes"),
        ("device", "runs on the CPU; got inputs on cpu, meta"),
    ],
)
def test_inputs_that_do_not_fit_are_config_errors(compiled, change, message):
    _model, _path, student = compiled
    batch = make_scenes(129 if change == "too_many_scenes" else 2, 3, history=8)
    visual, step_mask, vehicle_mask = batch.visual, batch.step_mask, batch.vehicle_mask
    if change == "short_history":
        visual, step_mask = visual[:, :, 3:], step_mask[:, :, 3:]
    elif change == "channels":
        visual = visual[..., :3]
    elif change == "step_mask":
        step_mask = step_mask[:, :2]
    elif change == "vehicle_mask":
        vehicle_mask = vehicle_mask[:, :2]
    elif change == "device":
        visual = visual.to("meta")
    with pytest.raises(ConfigError, match=message):
        student(visual, step_mask, vehicle_mask)


def test_what_cannot_be_compiled_is_refused_before_any_work(tmp_path):
    with pytest.raises(ConfigError, match="only the student"):
        compile_student(build_model("teacher"), tmp_path / "t.pt2")
    with pytest.raises(ConfigError, match=r"must end in \.pt2"):
        compile_student(build_model("student"), tmp_path / "s.so")
    with pytest.raises(ConfigError, match="must be >= 1"):
        compile_student(build_model("student"), tmp_path / "s.pt2", max_batch=0)
    assert not list(tmp_path.iterdir())


def test_loading_a_missing_or_broken_file_is_a_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="no such compiled model"):
        load_compiled(tmp_path / "absent.pt2")
    broken = tmp_path / "broken.pt2"
    broken.write_bytes(b"not a package")
    with pytest.raises(CheckpointError, match="cannot load as an AOTInductor package"):
        load_compiled(broken)


def test_a_failed_compilation_is_an_export_error_and_writes_nothing(tmp_path, monkeypatch):
    def no_compiler(*_args, **_kwargs):
        raise RuntimeError("CppCompileError: g++: command not found\nmore lines")

    monkeypatch.setattr(torch.export, "export", lambda *_args, **_kwargs: object())
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", no_compiler)
    monkeypatch.setattr(compiled_module.shutil, "which", lambda name: f"/usr/bin/{name}")
    model = build_model("student").train()
    with pytest.raises(ExportError, match=r"failed: CppCompileError: g\+\+: command not found$"):
        compile_student(model, tmp_path / "s.pt2")
    assert not list(tmp_path.iterdir())
    assert model.training


def test_no_compiler_is_an_export_error_before_any_work(tmp_path, monkeypatch):
    def must_not_run(*_args, **_kwargs):
        raise AssertionError("exported although no compiler is there")

    monkeypatch.setenv("CXX", "no-such-compiler++")
    monkeypatch.setattr(torch.export, "export", must_not_run)
    with pytest.raises(ExportError, match=r"'no-such-compiler\+\+' is not on PATH"):
        compile_student(build_model("student"), tmp_path / "s.pt2")
    assert not list(tmp_path.iterdir())


def _scene_tracks() -> Tracks:
    """Four vehicles on three lanes, 3 s at 10 Hz, each at its own speed and a slow drift."""
    rows = [
        {
            "recording_id": "scene",
            "vehicle_id": vid,
            "frame": frame,
            "time": frame / 10.0,
            "x": (lane - 0.5) * 3.7 + 0.02 * vid * frame / 10.0,
            "y": y0 + speed * frame / 10.0 + 0.1 * (frame / 10.0) ** 2,
            "speed": speed + 0.2 * frame / 10.0,
            "acceleration": 0.2,
            "lane": lane,
        }
        for vid, (lane, y0, speed) in {
            1: (2, 0.0, 14.0),
            2: (1, 12.0, 11.0),
            3: (3, -9.0, 16.5),
            4: (2, 25.0, 12.5),
        }.items()
        for frame in range(30)
    ]
    columns = {name: np.asarray([row[name] for row in rows]) for name in rows[0]}
    table = make_table(columns)
    meta = RecordingMeta(
        recording_id="scene", source="test", frame_rate=10.0, lane_count=3, lane_width=3.7
    )
    return Tracks(table, {"scene": meta})


@pytest.fixture(scope="module")
def checkpoint(compiled, tmp_path_factory):
    model, _path, _student = compiled
    path = tmp_path_factory.mktemp("ckpt") / "student.safetensors"
    return save_checkpoint(path, model, kind="student", config={}, history_steps=8)


@pytest.mark.slow
def test_the_predictor_gives_the_eager_predictions_with_the_package(compiled, checkpoint):
    _model, path, _student = compiled
    eager = Predictor.load(checkpoint).predict(_scene_tracks())
    fast = Predictor.load(checkpoint, compiled=path).predict(_scene_tracks())
    assert [v.vehicle_id for v in fast] == [v.vehicle_id for v in eager] == [1, 2, 3, 4]
    for a, b in zip(eager, fast, strict=True):
        np.testing.assert_allclose(b.means, a.means, atol=1e-4)
        np.testing.assert_allclose(b.probabilities, a.probabilities, atol=1e-6)
        np.testing.assert_allclose(b.sigmas, a.sigmas, atol=1e-5)


@pytest.mark.slow
def test_a_package_of_other_weights_is_refused(compiled, tmp_path):
    _model, path, _student = compiled
    other = save_checkpoint(
        tmp_path / "other.safetensors",
        build_model("student", seed=4),
        kind="student",
        config={},
        history_steps=8,
    )
    with pytest.raises(CheckpointError, match="compiled from other weights than"):
        Predictor.load(other, compiled=path)


@pytest.mark.slow
def test_cli_predict_with_the_package_writes_the_same_json(compiled, checkpoint, tmp_path):
    _model, path, _student = compiled
    tracks = write_tracks(_scene_tracks(), tmp_path / "scene.parquet")
    outs = []
    for extra in ([], ["--compiled", str(path)]):
        out = tmp_path / f"pred{len(extra)}.json"
        args = ["predict", "--checkpoint", str(checkpoint), "--tracks", str(tracks)]
        assert main([*args, "--out", str(out), *extra]) == 0
        outs.append(json.loads(out.read_text()))
    eager, fast = outs
    assert [v["vehicle_id"] for v in fast["vehicles"]] == [1, 2, 3, 4]
    for a, b in zip(eager["vehicles"], fast["vehicles"], strict=True):
        assert b["most_likely_mode"] == a["most_likely_mode"]
        for key in ("x_m", "y_m", "sigma_x_m", "probability"):
            np.testing.assert_allclose(
                np.asarray([m[key] for m in b["modes"]]),
                np.asarray([m[key] for m in a["modes"]]),
                atol=1e-4,
            )


def test_the_weights_fingerprint_follows_the_weights_only():
    a, b = build_model("student", seed=1), build_model("student", seed=1)
    assert weights_fingerprint(a) == weights_fingerprint(b)
    assert len(weights_fingerprint(a)) == 64
    with torch.no_grad():
        b.decoder.output.bias[0] += 1e-6
    assert weights_fingerprint(a) != weights_fingerprint(b)
    assert weights_fingerprint(a) != weights_fingerprint(build_model("student", seed=2))
