"""ONNX export of the student: the exported model gives the eager outputs within 1e-5."""

from __future__ import annotations

import pytest
import torch

from _scenes import make_scenes
from hltp.errors import CheckpointError, ConfigError
from hltp.models import build_model
from hltp.models.export import (
    StudentInference,
    export_onnx,
    max_export_error,
    onnx_session,
    run_onnx,
)

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = {}
    for name, overrides in (
        ("student", {}),
        ("student-s", {}),
        ("student-e", {"multimodal": False}),
        ("student-moving", {"input_frame": "moving", "prior": "constant_speed"}),
    ):
        base = "student-s" if name == "student-s" else "student"
        model = build_model(base, **overrides).eval()
        path = export_onnx(model, tmp_path_factory.mktemp(name) / "model.onnx")
        out[name] = (model, onnx_session(path, threads=1), path)
    return out


@pytest.mark.parametrize("name", ["student", "student-s", "student-e", "student-moving"])
@pytest.mark.parametrize(
    ("batch_size", "neighbours", "history"), [(1, 0, 8), (1, 7, 8), (6, 4, 12), (64, 12, 8)]
)
def test_exported_student_matches_eager(exported, name, batch_size, neighbours, history):
    model, session, _ = exported[name]
    batch = make_scenes(batch_size, neighbours, history=history, seed=batch_size + neighbours)
    error = max_export_error(model, session, batch.visual, batch.step_mask, batch.vehicle_mask)
    with torch.no_grad():
        largest = float(model(batch).trajectories.abs().max())
    # float32 rounding: 1e-5 absolute, or a few ulps of the largest output (means of 100+ m)
    assert error < max(1e-5, 4e-7 * largest)


def test_exported_outputs_are_named_and_shaped(exported):
    _model, session, path = exported["student"]
    assert path.is_file() and not list(path.parent.glob(".model.onnx.*"))
    batch = make_scenes(3, 2, history=8)
    out = run_onnx(session, batch.visual, batch.step_mask, batch.vehicle_mask)
    assert set(out) == {"trajectories", "mode_log_probs", "lat_logits", "lon_logits"}
    assert out["trajectories"].shape == (3, 9, 25, 5)
    _, session_e, _ = exported["student-e"]
    assert set(run_onnx(session_e, batch.visual, batch.step_mask, batch.vehicle_mask)) == {
        "trajectories",
        "mode_log_probs",
    }


def test_wrapper_equals_the_model_forward():
    model = build_model("student").eval()
    batch = make_scenes(2, 3, history=8)
    with torch.no_grad():
        traj, _log_probs, lat, _lon = StudentInference(model)(
            batch.visual, batch.step_mask, batch.vehicle_mask
        )
        p = model(batch)
    assert torch.equal(traj, p.trajectories) and torch.equal(lat, p.lat_logits)


def test_only_the_student_exports(tmp_path):
    with pytest.raises(ConfigError, match="only the student"):
        export_onnx(build_model("teacher"), tmp_path / "t.onnx")
    assert not (tmp_path / "t.onnx").exists()


def test_loading_a_missing_or_broken_file_is_a_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="no such"):
        onnx_session(tmp_path / "absent.onnx")
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not a model")
    with pytest.raises(CheckpointError, match="cannot load"):
        onnx_session(broken)
