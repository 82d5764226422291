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
