"""``hltp export``: a student checkpoint to an ONNX file or an AOTInductor package; anything
else is refused with one line and exit code 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from hltp.cli.main import main
from hltp.models import build_model
from hltp.training.checkpoint import save_checkpoint


@pytest.fixture
def checkpoints(tmp_path: Path) -> dict[str, Path]:
    student = build_model("student", seed=1)
    teacher = build_model("teacher", seed=1)
    return {
        "student": save_checkpoint(
            tmp_path / "student.safetensors", student, kind="student", config={}, history_steps=8
        ),
        "teacher": save_checkpoint(
            tmp_path / "teacher.safetensors", teacher, kind="teacher", config={}, history_steps=16
        ),
    }


def test_onnx_export_writes_a_model_that_gives_the_checkpoint_outputs(checkpoints, tmp_path):
    pytest.importorskip("onnxruntime")
    from _scenes import make_scenes
    from hltp.models.export import max_export_error, onnx_session
    from hltp.training.checkpoint import load_model

    out = tmp_path / "student.onnx"
    args = ["export", "--checkpoint", str(checkpoints["student"]), "--out", str(out)]
    assert main([*args, "--format", "onnx"]) == 0
    model = load_model(checkpoints["student"]).model
    batch = make_scenes(3, 4, history=8, seed=2)
    error = max_export_error(
        model, onnx_session(out, threads=1), batch.visual, batch.step_mask, batch.vehicle_mask
    )
    assert error < 1e-4


def test_aoti_is_the_default_and_passes_the_batch_limit(checkpoints, tmp_path, monkeypatch):
    # the compilation itself is tested in test_models_compiled; here: what the command asks
    import hltp.models.compiled as compiled

    calls = []

    def fake_compile(student, path, *, max_batch, max_slots):
        calls.append((type(student).__name__, Path(path), max_batch, max_slots))
        Path(path).write_bytes(b"package")
        return Path(path)

    monkeypatch.setattr(compiled, "compile_student", fake_compile)
    out = tmp_path / "student.pt2"
    args = ["export", "--checkpoint", str(checkpoints["student"]), "--out", str(out)]
    assert main(args) == 0
    assert main([*args, "--max-batch", "256", "--max-slots", "39"]) == 0
    assert calls == [
        ("HLTPStudent", out, compiled.DEFAULT_MAX_BATCH, compiled.DEFAULT_MAX_SLOTS),
        ("HLTPStudent", out, 256, 39),
    ]


@pytest.mark.parametrize(
    ("which", "extra", "message"),
    [
        ("teacher", ["--out", "t.pt2"], "only a student exports; this checkpoint holds a teacher"),
        ("student", ["--out", "s.onnx"], "the aoti format writes a .pt2 file"),
        ("student", ["--out", "s.pt2", "--format", "onnx"], "the onnx format writes a .onnx"),
        ("student", ["--out", "s.onnx", "--format", "onnx", "--max-batch", "8"], "--max-batch"),
        ("student", ["--out", "s.pt2", "--max-batch", "0"], "--max-batch must be >= 1, got 0"),
        ("student", ["--out", "s.pt2", "--max-slots", "-1"], "--max-slots must be >= 1, got -1"),
        ("missing", ["--out", "s.pt2"], "missing.safetensors"),
    ],
)
def test_what_cannot_be_exported_is_one_line_and_exit_code_2(
    checkpoints, tmp_path, monkeypatch, capsys, which, extra, message
):
    monkeypatch.chdir(tmp_path)
    checkpoint = checkpoints.get(which, tmp_path / "missing.safetensors")
    assert main(["export", "--checkpoint", str(checkpoint), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hltp export: error: ") and message in err
    assert len(err.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.pt2")) and not list(tmp_path.glob("*.onnx"))
