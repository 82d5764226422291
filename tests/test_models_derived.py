"""Weight-derived tensors kept between inference calls (hltp.models.derived): reused only
while nothing they depend on changed, never under autograd, never stale."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from _training_cache import random_batch
from hltp.models import build_model
from hltp.models.derived import DerivedTensors, derived_cache_disabled, state_key


class Doubler(DerivedTensors):
    """A module whose derived value is 2 W; counts how often it was computed."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.tensor([1.0, 2.0]))
        self.computed = 0

    def doubled(self) -> torch.Tensor:
        def compute() -> torch.Tensor:
            self.computed += 1
            return 2.0 * self.weight

        return self.derived("doubled", (self.weight,), compute)


def test_reused_while_autograd_is_off_and_the_weight_unchanged() -> None:
    m = Doubler()
    with torch.no_grad():
        first = m.doubled()
        second = m.doubled()
    assert second is first
    assert m.computed == 1
    assert torch.equal(first, torch.tensor([2.0, 4.0]))


def test_disabled_within_the_block_only() -> None:
    m = Doubler()
    with torch.no_grad():
        with derived_cache_disabled():
            m.doubled()
            m.doubled()
        assert m.computed == 2
        m.doubled()
        m.doubled()
    assert m.computed == 3


def test_recomputed_after_an_in_place_update() -> None:
    m = Doubler()
    with torch.no_grad():
        m.doubled()
        m.weight.add_(1.0)  # as an optimiser step does
        after = m.doubled()
    assert m.computed == 2
    assert torch.equal(after, torch.tensor([4.0, 6.0]))


def test_recomputed_after_load_state_dict() -> None:
    m = Doubler()
    with torch.no_grad():
        m.doubled()
    m.load_state_dict({"weight": torch.tensor([5.0, 7.0])})
    with torch.no_grad():
        assert torch.equal(m.doubled(), torch.tensor([10.0, 14.0]))


def test_never_cached_under_autograd() -> None:
    m = Doubler()
    a = m.doubled()
    b = m.doubled()
    assert m.computed == 2
    assert a.requires_grad and b.requires_grad
    a.sum().backward()
    assert m.weight.grad is not None
    assert torch.equal(m.weight.grad, torch.tensor([2.0, 2.0]))


def test_inference_mode_entries_stay_in_inference_mode() -> None:
    m = Doubler()
    with torch.inference_mode():
        inside = m.doubled()
    with torch.no_grad():
        outside = m.doubled()
    assert m.computed == 2
    assert inside.is_inference()
    assert not outside.is_inference()


def test_dtype_conversion_drops_the_cache() -> None:
    m = Doubler()
    with torch.no_grad():
        m.doubled()
    m.double()
    with torch.no_grad():
        value = m.doubled()
    assert value.dtype == torch.float64
    assert m.computed == 2


def test_copies_carry_no_cache() -> None:
    m = Doubler()
    with torch.no_grad():
        m.doubled()
    clone = copy.deepcopy(m)
    assert clone._derived_cache == {}


def test_no_key_for_inference_tensors() -> None:
    with torch.inference_mode():
        t = torch.ones(2)
    assert state_key([t]) is None
    assert state_key([torch.ones(2), None]) is not None


@pytest.mark.parametrize("grad_off", [torch.inference_mode, torch.no_grad])
@pytest.mark.parametrize("kind", ["student", "student-s", "teacher"])
def test_model_outputs_follow_every_weight_update(kind: str, grad_off: type) -> None:
    """Evaluate without autograd (which fills the cache), update every weight in place (as
    an optimiser step does), evaluate again the same way: the second output is the one the
    updated weights give with everything recomputed (autograd on)."""
    torch.manual_seed(0)
    model = build_model(kind).eval()
    batch = random_batch(steps=16 if kind == "teacher" else 8)
    with grad_off():
        before = model(batch).trajectories
    with torch.no_grad():
        g = torch.Generator().manual_seed(1)
        for p in model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    with grad_off():
        after = model(batch).trajectories
    fresh = model(batch).trajectories.detach()  # autograd on: nothing read from a cache
    # the update changed the outputs far beyond float rounding; the paths agree to rounding
    # (the eval and autograd paths may take different kernels: the teacher's transformer
    # differs by up to about 1e-4 m between them, with outputs up to 174 m)
    assert (before - fresh).abs().max() > 1e-2
    torch.testing.assert_close(after, fresh, rtol=1e-4, atol=1e-3)
