"""The student compiled ahead of time (torch.export + AOTInductor): the package gives the
eager outputs for any batch, slot count and history length it admits, round-trips through its
file with its metadata, and refuses what it cannot run with a clear error."""

from __future__ import annotations

import shutil

import pytest
import torch

from _scenes import make_scenes
from hltp.errors import CheckpointError, ConfigError, ExportError
from hltp.models import build_model
from hltp.models import compiled as compiled_module
from hltp.models.compiled import compile_student, cpp_compiler, load_compiled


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
    assert again.meta() == student.meta()
    assert again.history_steps == model.history_steps == 8
    assert (again.max_batch, again.max_slots) == (128, 64)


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
