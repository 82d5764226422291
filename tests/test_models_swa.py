"""The shift-window attention block and the classical MHA of ablation D."""

from __future__ import annotations

import math

import pytest
import torch

from hltp.errors import ConfigError
from hltp.models.common import masked_softmax
from hltp.models.config import ModelConfig
from hltp.models.swa import (
    MultiHeadAttention,
    ShiftWindowAttention,
    shift_window_scores,
    shift_window_scores_reference,
    window_indicator,
    window_offsets,
)


def test_paper_windows_on_the_teacher_map():
    # L x D = 64 x 48 (16 steps x 4 heads, 48 columns), window 32 x 24, strides 8 / 6
    offsets = window_offsets((64, 48), (32, 24), (8, 6), "grid")
    assert len(offsets) == 25
    assert sorted({r for r, _ in offsets}) == [0, 8, 16, 24, 32]
    assert sorted({c for _, c in offsets}) == [0, 6, 12, 18, 24]
    assert window_offsets((64, 48), (32, 24), (8, 6), "diagonal") == [
        (0, 0),
        (8, 6),
        (16, 12),
        (24, 18),
        (32, 24),
    ]
    config = ModelConfig(kind="teacher", history_steps=16, num_heads=4, head_dim=48)
    assert config.swa_map_shape == (64, 48)
    assert config.swa_window_counts == (5, 5)


def test_window_indicator_covers_the_map():
    ind = window_indicator((64, 48), (32, 24), (8, 6))
    assert ind.shape == (25, 64, 48)
    assert (ind.sum(dim=(1, 2)) == 32 * 24).all()
    coverage = ind.sum(dim=0)
    assert coverage.min() >= 1  # the union of windows covers the whole map
    # a corner cell is in one window only; row 32 lies in the row windows starting at 8,
    # 16, 24, 32 and column 24 in the column windows starting at 6, 12, 18, 24: 4 x 4
    assert coverage[0, 0] == 1 and coverage[63, 47] == 1 and coverage[32, 24] == 16


@pytest.mark.parametrize(
    ("steps", "heads", "dim", "window", "stride", "traversal"),
    [
        (4, 2, 6, (4, 3), (2, 1), "grid"),
        (4, 2, 6, (4, 3), (2, 1), "diagonal"),
        (3, 2, 4, (2, 2), (2, 1), "grid"),
        (16, 4, 48, (32, 24), (8, 6), "grid"),
    ],
)
def test_vectorised_scores_equal_the_literal_window_loop(
    steps, heads, dim, window, stride, traversal
):
    g = torch.Generator().manual_seed(0)
    q = torch.randn(2, steps, heads, dim, generator=g, dtype=torch.float64)
    k = torch.randn(2, 3, steps, heads, dim, generator=g, dtype=torch.float64)
    count = len(window_offsets((steps * heads, dim), window, stride, traversal))
    w_a = torch.randn(count, generator=g, dtype=torch.float64)
    ind = window_indicator((steps * heads, dim), window, stride, traversal).double()
    fast = shift_window_scores(q, k, w_a, ind)
    slow = shift_window_scores_reference(q, k, w_a, window, stride, traversal)
    torch.testing.assert_close(fast, slow)


def test_one_full_window_is_plain_dot_product_attention():
    g = torch.Generator().manual_seed(1)
    q = torch.randn(2, 3, 2, 5, generator=g)
    k = torch.randn(2, 4, 3, 2, 5, generator=g)
    ind = window_indicator((6, 5), (6, 5), (1, 1))
    scores = shift_window_scores(q, k, torch.ones(1), ind)
    torch.testing.assert_close(scores, torch.einsum("bthd,bsthd->bths", q, k))


def test_hand_computed_two_window_scores():
    # one step, one head, D = 4; windows of 1 x 2 columns at column 0 and 2 (stride 2):
    # score = w0 * (q0 k0 + q1 k1) + w1 * (q2 k2 + q3 k3)
    q = torch.tensor([1.0, 2.0, 3.0, 4.0]).reshape(1, 1, 1, 4)
    k = torch.tensor([1.0, 1.0, 2.0, -1.0]).reshape(1, 1, 1, 1, 4)
    ind = window_indicator((1, 4), (1, 2), (1, 2))
    scores = shift_window_scores(q, k, torch.tensor([0.5, 2.0]), ind)
    assert scores.item() == pytest.approx(0.5 * (1 + 2) + 2.0 * (6 - 4))


def _blocks(seed: int = 0):
    torch.manual_seed(seed)
    swa = ShiftWindowAttention(
        8,
        8,
        4,
        num_heads=2,
        head_dim=6,
        history_steps=4,
        window=(4, 3),
        stride=(2, 1),
        value_hidden=8,
    )
    mha = MultiHeadAttention(8, 8, 4, num_heads=2, head_dim=6, value_hidden=8)
    return swa, mha


def _inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    query = torch.randn(3, 4, 8, generator=g)
    keys = torch.randn(3, 5, 4, 8, generator=g)
    values = torch.randn(3, 5, 4, 4, generator=g)
    mask = torch.rand(3, 5, 4, generator=g) > 0.3
    mask[:, 0] = True
    return query, keys, values, mask


def test_swa_starts_with_gate_average_one():
    swa, _ = _blocks()
    gate = torch.einsum("w,wld->ld", swa.window_weights.detach(), swa.window_indicator)
    assert gate.mean().item() == pytest.approx(1.0)


@pytest.mark.parametrize("block", [0, 1], ids=["swa", "mha"])
def test_masked_slots_do_not_change_the_output(block):
    module = _blocks()[block].eval()
    query, keys, values, mask = _inputs()
    out = module(query, keys, values, mask)
    garbage_k = torch.where(mask[..., None], keys, torch.full_like(keys, 1e4))
    garbage_v = torch.where(mask[..., None], values, torch.full_like(values, -1e4))
    assert torch.equal(module(query, garbage_k, garbage_v, mask), out)
    assert out.shape == (3, 4, 8)


def test_mha_matches_a_hand_written_reference():
    _, mha = _blocks()
    mha.eval()
    query, keys, values, mask = _inputs()
    q = mha.query(query).reshape(3, 4, 2, 6)
    k = mha.key(keys).reshape(3, 5, 4, 2, 6)
    v = mha.value(values).reshape(3, 5, 4, 2, 6)
    expected = torch.zeros(3, 4, 12)
    for b in range(3):
        for t in range(4):
            for h in range(2):
                valid = mask[b, :, t]
                logits = (k[b, valid, t, h] @ q[b, t, h]) / math.sqrt(6)
                expected[b, t, h * 6 : (h + 1) * 6] = torch.softmax(logits, 0) @ v[b, valid, t, h]
    reference = mha.norm(query + mha.output(expected))
    torch.testing.assert_close(mha(query, keys, values, mask), reference)


def test_swa_matches_a_hand_written_reference():
    swa, _ = _blocks()
    swa.eval()
    query, keys, values, mask = _inputs()
    q = swa.query(query).reshape(3, 4, 2, 6)
    k = swa.key(keys).reshape(3, 5, 4, 2, 6)
    v = swa.value(values).reshape(3, 5, 4, 2, 6)
    scores = shift_window_scores_reference(
        q.detach(), k.detach(), swa.window_weights.detach(), (4, 3), (2, 1)
    )
    summed = torch.zeros(3, 4, 6)
    for b in range(3):
        for t in range(4):
            valid = mask[b, :, t]
            for h in range(2):
                weights = torch.softmax(scores[b, t, h, valid] / math.sqrt(6), 0)
                summed[b, t] += weights @ torch.tanh(v[b, valid, t, h])
    reference = swa.norm(query + swa.output(summed))
    torch.testing.assert_close(swa(query, keys, values, mask), reference)


@pytest.mark.parametrize("block", [0, 1], ids=["swa", "mha"])
def test_folded_projection_equals_projecting_first(block):
    module = _blocks()[block]
    module.value = torch.nn.Linear(8, 12)  # a linear value map (as in the student)
    through = torch.nn.Linear(5, 8)
    g = torch.Generator().manual_seed(2)
    states = torch.randn(3, 5, 4, 5, generator=g)
    _, _, _, mask = _inputs()
    query = through(states[:, 0])
    direct = module(query, through(states), through(states), mask)
    folded = module(query, states, states, mask, through=through)
    torch.testing.assert_close(folded, direct, rtol=1e-5, atol=1e-5)


def test_every_slot_masked_gives_zero_weights_and_finite_gradients():
    logits = torch.randn(2, 5, requires_grad=True)
    mask = torch.zeros(2, 5, dtype=torch.bool)
    mask[0, 2] = True
    weights = masked_softmax(logits, mask, dim=-1)
    assert weights[1].abs().sum() == 0
    assert weights[0].tolist() == [0.0, 0.0, 1.0, 0.0, 0.0]
    weights.sum().backward()
    assert torch.isfinite(logits.grad).all()


@pytest.mark.parametrize(
    ("steps", "heads", "window", "stride", "message"),
    [
        (16, 4, (32, 24), (8, 8), "z_x = z_y"),  # z_x 5, z_y 4
        (16, 4, (80, 24), (8, 6), "does not fit"),
        (16, 4, (30, 24), (8, 6), "tile the map"),
        (8, 4, (32, 24), (8, 6), "z_x = z_y"),  # the teacher's windows on the student map
    ],
)
def test_inconsistent_windows_are_config_errors(steps, heads, window, stride, message):
    with pytest.raises(ConfigError, match=message):
        ModelConfig(
            kind="student",
            history_steps=steps,
            num_heads=heads,
            head_dim=48,
            swa_window=window,
            swa_stride=stride,
        )


def test_mha_ignores_window_settings():
    config = ModelConfig(kind="student", history_steps=8, attention="mha", swa_window=(999, 999))
    assert config.attention == "mha"


def test_in_place_tanh_matches_torch_with_and_without_autograd() -> None:
    from hltp.models.common import tanh_

    x = torch.linspace(-12.0, 12.0, 2001)
    with torch.no_grad():
        assert torch.allclose(tanh_(x.clone()), torch.tanh(x), atol=1e-6, rtol=0.0)
    leaf = x.clone().requires_grad_(True)
    out = tanh_(leaf * 1.0)
    out.sum().backward()
    assert torch.allclose(out, torch.tanh(x), atol=1e-6)
    assert leaf.grad is not None
    assert torch.allclose(leaf.grad, 1.0 - torch.tanh(x) ** 2, atol=1e-6)
