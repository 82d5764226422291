"""The teacher, the student and HLTP (s) end to end: shapes, masks, gradients, ablations,
precision and determinism."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from _scenes import make_scenes, with_extra_padding, with_garbage
from hltp.errors import ConfigError
from hltp.models import HLTPStudent, HLTPTeacher, build_model
from hltp.models.decoders import GRUMultimodalDecoder, TransformerMultimodalDecoder
from hltp.models.output import Prediction
from hltp.models.swa import MultiHeadAttention, ShiftWindowAttention

MODEL_NAMES = ("teacher", "student", "student-s")


def scenes_for(
    name: str, batch_size: int = 4, neighbours: int = 5, extra_history: int = 2, seed: int = 0
):
    steps = 16 if name == "teacher" else 8
    return make_scenes(batch_size, neighbours, history=steps + extra_history, seed=seed)


def simple_loss(prediction: Prediction, batch) -> torch.Tensor:
    """A loss touching every output: squared error of every mode's mean, sigma and rho
    terms, and the cross-entropy of the ground-truth mode."""
    traj = prediction.trajectories
    error = (traj[..., :2] - batch.future[:, None]).pow(2).mean()
    spread = torch.log(traj[..., 2:4]).mean() + traj[..., 4].pow(2).mean()
    loss = error + spread
    if prediction.num_modes == 9:
        gt = batch.lat_onehot.argmax(1) * 3 + batch.lon_onehot.argmax(1)
        loss = loss - prediction.mode_log_probs.gather(1, gt[:, None]).mean()
    return loss


@pytest.fixture(scope="module")
def models():
    return {name: build_model(name).eval() for name in MODEL_NAMES}


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize(("batch_size", "neighbours"), [(1, 0), (1, 6), (5, 3)])
def test_output_shapes_and_valid_ranges(models, name, batch_size, neighbours):
    model = models[name]
    batch = scenes_for(name, batch_size, neighbours)
    with torch.no_grad():
        p = model(batch)
    assert isinstance(p, Prediction)
    assert p.trajectories.shape == (batch_size, 9, 25, 5)
    assert p.mode_log_probs.shape == (batch_size, 9)
    assert p.lat_logits.shape == p.lon_logits.shape == (batch_size, 3)
    assert p.trajectories.dtype == torch.float32
    assert torch.isfinite(p.trajectories).all()
    assert (p.trajectories[..., 2:4] > 0).all()
    assert (p.trajectories[..., 4].abs() < 1).all()
    torch.testing.assert_close(p.mode_log_probs.exp().sum(1), torch.ones(batch_size))


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_mode_order_is_lat_times_three_plus_lon(models, name):
    batch = scenes_for(name, 3)
    with torch.no_grad():
        p = models[name](batch)
    lat = torch.log_softmax(p.lat_logits, 1)
    lon = torch.log_softmax(p.lon_logits, 1)
    for i in range(3):
        for j in range(3):
            torch.testing.assert_close(p.mode_log_probs[:, i * 3 + j], lat[:, i] + lon[:, j])


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_mode_is_decoded_with_its_own_maneuver(models, name):
    # a new model's mean rows start at zero (it predicts its prior); give them weights first
    model = copy.deepcopy(models[name])
    model.decoder.output.reset_parameters()
    with torch.no_grad():
        p = model(scenes_for(name, 2))
    means = p.means
    for a in range(9):
        for b in range(a + 1, 9):
            assert not torch.allclose(means[:, a], means[:, b])


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_garbage_in_masked_entries_and_ground_truth_changes_nothing(models, name):
    batch = scenes_for(name, 5, 6)
    assert (~batch.vehicle_mask).any() and (~batch.step_mask[batch.vehicle_mask]).any()
    with torch.no_grad():
        clean = models[name](batch)
        dirty = models[name](with_garbage(batch))
    assert torch.equal(clean.trajectories, dirty.trajectories)
    assert torch.equal(clean.mode_log_probs, dirty.mode_log_probs)
    assert torch.equal(clean.lat_logits, dirty.lat_logits)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_garbage_changes_nothing_in_training_mode(name):
    # batch norm uses batch statistics in training mode; dropout off to compare exactly
    model = build_model(name, dropout=0.0).train()
    batch = scenes_for(name, 5, 6)
    clean = model(batch)
    dirty = model(with_garbage(batch))
    assert torch.equal(clean.trajectories, dirty.trajectories)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_extra_padding_slots_change_nothing(models, name):
    batch = scenes_for(name, 4, 4)
    with torch.no_grad():
        base = models[name](batch)
        padded = models[name](with_extra_padding(batch, extra=5))
    torch.testing.assert_close(padded.trajectories, base.trajectories, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(padded.mode_log_probs, base.mode_log_probs, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_a_scene_does_not_depend_on_the_rest_of_the_batch(models, name):
    batch = scenes_for(name, 4, 3, seed=5)
    with torch.no_grad():
        together = models[name](batch).trajectories
        for b in range(4):
            single = make_scenes(4, 3, history=batch.visual.shape[2], seed=5)
            one = type(single)(
                **{
                    k: (v[b : b + 1] if isinstance(v, torch.Tensor) else v)
                    for k, v in vars(single).items()
                }
            )
            alone = models[name](one).trajectories
            torch.testing.assert_close(alone[0], together[b], rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_only_the_most_recent_history_steps_are_read(models, name):
    batch = scenes_for(name, 3, 4, extra_history=4)
    older = batch.visual.clone()
    older[:, :, :4] = 123.0
    changed = type(batch)(**{**vars(batch), "visual": older})
    with torch.no_grad():
        assert torch.equal(models[name](batch).trajectories, models[name](changed).trajectories)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_too_short_a_history_is_a_config_error(models, name):
    steps = models[name].history_steps
    batch = make_scenes(2, 2, history=steps - 1)
    with pytest.raises(ConfigError, match=f"reads {steps} history steps"):
        models[name](batch)


def test_history_steps_of_the_paper():
    assert build_model("teacher").history_steps == 16
    assert build_model("student").history_steps == 8
    assert build_model("student-s").history_steps == 8


ABLATIONS = [
    ("teacher", {}),
    ("teacher", {"use_vision_pooling": False}),
    ("teacher", {"use_surround": False}),
    ("teacher", {"use_transformer": False}),
    ("teacher", {"use_surround": False, "use_transformer": False}),
    ("teacher", {"attention": "mha"}),
    ("teacher", {"multimodal": False}),
    ("teacher", {"gat_variant": "gat"}),
    ("teacher", {"swa_traversal": "diagonal"}),
    ("teacher", {"decoder": "gru", "decoder_chunk": 5}),
    ("teacher", {"decoder": "gru", "multimodal": False}),
    ("student", {}),
    ("student", {"use_vision_pooling": False}),
    ("student", {"attention": "mha"}),
    ("student", {"multimodal": False}),
    ("student", {"decoder_chunk": 1}),
    ("student", {"decoder_chunk": 7}),
    ("student-s", {}),
    ("student-s", {"attention": "mha", "multimodal": False}),
]


def _ids(case) -> str:
    name, overrides = case
    return name + ("-" + "-".join(f"{k}={v}" for k, v in overrides.items()) if overrides else "")


@pytest.mark.parametrize("case", ABLATIONS, ids=[_ids(c) for c in ABLATIONS])
def test_every_parameter_gets_a_gradient(case):
    name, overrides = case
    model = build_model(name, **overrides).train()
    batch = scenes_for(name, 6, 6)
    simple_loss(model(batch), batch).backward()
    missing = [
        n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0
    ]
    assert missing == []


@pytest.mark.parametrize("case", ABLATIONS, ids=[_ids(c) for c in ABLATIONS])
def test_each_ablation_builds_runs_and_removes_its_module(case):
    name, overrides = case
    model = build_model(name, **overrides).eval()
    batch = scenes_for(name, 3, 4)
    with torch.no_grad():
        p = model(batch)
    modes = 1 if overrides.get("multimodal") is False else 9
    assert p.trajectories.shape == (3, modes, 25, 5)
    names = {n.split(".")[0] for n, _ in model.named_parameters()}
    assert ("vision_pooling" in names) == overrides.get("use_vision_pooling", True)
    assert ("maneuver_head" in names) == (modes == 9)
    attention = MultiHeadAttention if overrides.get("attention") == "mha" else ShiftWindowAttention
    assert type(model.attention) is attention
    if name == "teacher":
        assert ("surround" in names) == overrides.get("use_surround", True)
        has_fusion = overrides.get("use_transformer", True) or overrides.get("use_surround", True)
        assert ("fusion" in names) == has_fusion
        decoder = GRUMultimodalDecoder if overrides.get("decoder") == "gru" else None
        decoder = decoder or TransformerMultimodalDecoder
        assert type(model.decoder) is decoder
    if modes == 1:
        assert p.lat_logits is None and p.lon_logits is None
        assert torch.equal(p.mode_log_probs, torch.zeros(3, 1))


@pytest.mark.parametrize("switch", ["use_surround", "use_transformer"])
def test_the_student_has_no_teacher_only_modules(switch):
    with pytest.raises(ConfigError, match="student has no"):
        build_model("student", **{switch: True})


def test_the_teacher_with_the_students_decoder_has_its_shape_and_no_transformer_decoder():
    model = build_model("teacher", decoder="gru", decoder_chunk=5)
    assert model.config.decoder_kind == "gru"
    assert build_model("teacher").config.decoder_kind == "transformer"
    assert build_model("student").config.decoder_kind == "gru"
    assert build_model("student", decoder="gru").config.decoder_kind == "gru"
    student_decoder = build_model("student").decoder
    # the same GRU decoder as the student's, reading the teacher's 16 steps
    assert model.decoder.gru.hidden_size == student_decoder.gru.hidden_size == 64
    assert model.decoder.mixing.shape == (6, 5, 16)
    assert student_decoder.mixing.shape == (6, 5, 8)
    decoder_parts = {
        n.split(".")[1] for n, _ in model.named_parameters() if n.startswith("decoder.")
    }
    assert decoder_parts == {"mixing", "context", "maneuver", "gru", "output"}


def test_the_student_refuses_the_transformer_decoder_and_unknown_decoders_are_refused():
    with pytest.raises(ConfigError, match="only its GRU decoder"):
        build_model("student", decoder="transformer")
    with pytest.raises(ConfigError, match="decoder must be one of"):
        build_model("teacher", decoder="lstm")


def test_a_config_saved_before_the_decoder_option_reads_as_the_models_own():
    from hltp.models.config import ModelConfig
    from hltp.models.registry import TEACHER_CONFIG

    data = TEACHER_CONFIG.to_dict()
    del data["decoder"]
    assert ModelConfig.from_dict(data).decoder_kind == "transformer"
    gru = TEACHER_CONFIG.replace(decoder="gru")
    assert ModelConfig.from_dict(gru.to_dict()) == gru


def test_wrong_kind_of_config_is_refused():
    from hltp.models.registry import STUDENT_CONFIG, TEACHER_CONFIG

    with pytest.raises(ConfigError):
        HLTPTeacher(STUDENT_CONFIG)
    with pytest.raises(ConfigError):
        HLTPStudent(TEACHER_CONFIG)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_bfloat16_autocast_runs_on_cpu(models, name):
    batch = scenes_for(name, 3, 4)
    with torch.no_grad():
        full = models[name](batch)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = models[name](batch)
    assert low.trajectories.dtype == torch.float32
    assert torch.isfinite(low.trajectories).all()
    assert (low.trajectories[..., 2:4] > 0).all() and (low.trajectories[..., 4].abs() < 1).all()
    # bfloat16 keeps ~3 significant digits: the means agree to a few per cent of their size
    scale = full.trajectories[..., :2].abs().max()
    assert (low.trajectories[..., :2] - full.trajectories[..., :2]).abs().max() < 0.05 * scale


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_bfloat16_autocast_backward(name):
    model = build_model(name).train()
    batch = scenes_for(name, 3, 4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = simple_loss(model(batch), batch)
    loss.backward()
    assert math.isfinite(loss.item())
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_eval_mode_is_deterministic_and_builds_are_seeded(models, name):
    batch = scenes_for(name, 3, 4)
    with torch.no_grad():
        first = models[name](batch).trajectories
        second = models[name](batch).trajectories
        rebuilt = build_model(name).eval()(batch).trajectories
        other_seed = build_model(name, seed=1).eval()(batch).trajectories
    assert torch.equal(first, second)
    assert torch.equal(first, rebuilt)
    assert not torch.allclose(first, other_seed)


def test_seeded_build_leaves_the_global_random_state_alone():
    torch.manual_seed(7)
    expected = torch.rand(3)
    torch.manual_seed(7)
    build_model("student")
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_the_batch_is_not_modified(models, name):
    batch = scenes_for(name, 3, 4)
    before = {k: v.clone() for k, v in vars(batch).items() if isinstance(v, torch.Tensor)}
    with torch.no_grad():
        models[name](batch)
    for k, v in before.items():
        assert torch.equal(getattr(batch, k), v), k


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_cuda_matches_cpu(models, name):  # pragma: no cover - needs a GPU
    batch = scenes_for(name, 3, 4)
    model = build_model(name).eval()
    with torch.no_grad():
        cpu = model(batch).trajectories
        gpu = model.cuda()(batch.to("cuda")).trajectories.cpu()
    torch.testing.assert_close(gpu, cpu, rtol=1e-3, atol=1e-3)
