"""The arithmetic anchor of benchmarks/bench_models.py: FLOPs per scene, hand-counted."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from torch import nn

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_models.py"
_SPEC = importlib.util.spec_from_file_location("bench_models", _PATH)
assert _SPEC is not None and _SPEC.loader is not None
bench_models = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench_models)


@dataclass
class _Scenes:
    visual: torch.Tensor  # (B, T, C): all the anchor reads of a batch is its length


class _LinearThenGru(nn.Module):
    def __init__(self, inputs: int, width: int, hidden: int) -> None:
        super().__init__()
        self.linear = nn.Linear(inputs, width)
        self.gru = nn.GRU(width, hidden, batch_first=True)

    def forward(self, scenes: _Scenes) -> torch.Tensor:
        return self.gru(self.linear(scenes.visual))[0]


@pytest.mark.parametrize(
    ("scenes", "steps", "inputs", "width", "hidden"), [(2, 7, 4, 3, 5), (3, 2, 1, 6, 2)]
)
def test_inference_flops_per_scene_counts_the_linear_and_the_recurrent_products(
    scenes, steps, inputs, width, hidden
):
    model = _LinearThenGru(inputs, width, hidden)
    batch = _Scenes(torch.randn(scenes, steps, inputs))
    linear = 2 * scenes * steps * inputs * width  # multiply-adds of the linear map, x2
    recurrent = 2 * scenes * steps * 3 * hidden * (width + hidden)  # 3 gates, input + hidden
    expected = (linear + recurrent) / scenes
    assert bench_models.inference_flops_per_scene(model, batch) == pytest.approx(expected)


def test_matmul_limit_is_a_positive_rate():
    rate = bench_models.matmul_limit([(64, 16, 32)], seconds=0.01)
    assert rate > 0.0


class _GruEluSoftmax(nn.Module):
    def __init__(self, inputs: int, hidden: int) -> None:
        super().__init__()
        self.gru = nn.GRU(inputs, hidden, batch_first=True)

    def forward(self, scenes: _Scenes) -> torch.Tensor:
        states = nn.functional.elu(self.gru(scenes.visual)[0])
        return torch.softmax(states, dim=-1)


@pytest.mark.parametrize(("scenes", "steps", "inputs", "hidden"), [(2, 7, 3, 5), (4, 1, 2, 8)])
def test_transcendental_elements_per_scene_counts_the_gates_the_elu_and_the_softmax(
    scenes, steps, inputs, hidden
):
    model = _GruEluSoftmax(inputs, hidden)
    batch = _Scenes(torch.randn(scenes, steps, inputs))
    states = steps * hidden  # per scene: one value per step and hidden unit
    counted = bench_models.transcendental_elements_per_scene(model, batch)
    # a GRU cell: sigmoid on the reset and update gates, tanh on the candidate state
    assert counted == {
        "sigmoid": pytest.approx(2 * states),
        "tanh": pytest.approx(states),
        "elu": pytest.approx(states),
        "exp": pytest.approx(states),  # the softmax's exponentials
    }


def test_arithmetic_floor_adds_the_products_and_the_transcendentals():
    flops, rate = 2.0e6, 1.0e9  # 2 ms of products
    elements = {"tanh": 1000.0, "sigmoid": 3000.0}
    per_element = {"tanh": 4e-9, "sigmoid": 1e-9}
    as_run, cheapest = bench_models.arithmetic_floor(flops, rate, elements, per_element)
    assert as_run == pytest.approx(2e-3 + 1000 * 4e-9 + 3000 * 1e-9)
    assert cheapest == pytest.approx(2e-3 + 4000 * 1e-9)


def test_elementwise_seconds_are_positive_for_every_counted_function():
    names = sorted(set(bench_models.TRANSCENDENTAL.values()))
    rates = bench_models.elementwise_seconds(names, elements=1024, repeats=3)
    assert set(rates) == set(names)
    assert all(r > 0.0 for r in rates.values())
