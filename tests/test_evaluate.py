"""evaluate(), EvaluationResult and the report on hand-built splits with known answers."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import pytest
import torch
from torch import nn

from hltp import __version__
from hltp.errors import ConfigError, ModelOutputError
from hltp.evaluation.evaluate import EvaluationOptions, Provenance, evaluate, horizon_steps
from hltp.evaluation.metrics import marginal_mixture_nll
from hltp.evaluation.report import format_details, format_rmse_table
from hltp.models.baselines import ConstantVelocity
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch

DT = 0.2
T_HIST = 4
F = 25


def _scenes(
    v0: Sequence[float], accel: Sequence[float], lat: Sequence[int], lon: Sequence[int]
) -> SceneBatch:
    """Targets driving straight with ``y(t) = v0 t + a t^2 / 2`` (t = 0 now), given maneuvers."""
    v = torch.tensor(v0, dtype=torch.float32)
    a = torch.tensor(accel, dtype=torch.float32)
    b = len(v)
    t_hist = (torch.arange(T_HIST) - (T_HIST - 1)) * DT
    t_fut = torch.arange(1, F + 1) * DT

    def pos(t: torch.Tensor) -> torch.Tensor:
        y = v[:, None] * t[None] + 0.5 * a[:, None] * t[None] ** 2
        return torch.stack([torch.zeros_like(y), y], dim=-1)

    visual = torch.zeros(b, 1, T_HIST, 4)
    visual[:, 0, :, :2] = pos(t_hist)
    return SceneBatch(
        visual=visual,
        context=torch.zeros(b, 1, T_HIST, 2),
        step_mask=torch.ones(b, 1, T_HIST, dtype=torch.bool),
        vehicle_mask=torch.ones(b, 1, dtype=torch.bool),
        grid_cell=torch.full((b, 1), 19),
        target_speed=v.clone(),
        lat_onehot=torch.eye(3)[list(lat)],
        lon_onehot=torch.eye(3)[list(lon)],
        future=pos(t_fut),
        future_mask=torch.ones(b, F, dtype=torch.bool),
        dt=DT,
        sample_index=torch.arange(b),
    )


class Split:
    """Stand-in for a cache split: serves slices of one fixed batch."""

    def __init__(self, batch: SceneBatch) -> None:
        self.full = batch
        self.requests: list[list[int]] = []

    def __len__(self) -> int:
        return self.full.batch_size

    def batch(self, indices: Sequence[int]) -> SceneBatch:
        self.requests.append(list(indices))
        idx = torch.tensor(list(indices))
        out = {}
        for name, value in vars(self.full).items():
            out[name] = value[idx] if isinstance(value, torch.Tensor) else value
        return SceneBatch(**out)


class OffsetModes(nn.Module):
    """9 modes: mode k is the truth shifted k * 0.5 m sideways; mode 8 is the most likely."""

    def forward(self, batch: SceneBatch) -> Prediction:
        b = batch.batch_size
        offsets = torch.arange(9, dtype=torch.float32) * 0.5
        means = batch.future[:, None].repeat(1, 9, 1, 1)
        means[..., 0] += offsets[None, :, None]
        traj = torch.cat([means, torch.ones(b, 9, F, 2), torch.zeros(b, 9, F, 1)], dim=-1)
        logits = torch.zeros(b, 9)
        logits[:, 8] = 3.0
        onehot2 = torch.tensor([0.0, 0.0, 4.0]).expand(b, 3)
        return Prediction(traj, logits.log_softmax(dim=1), lat_logits=onehot2, lon_logits=onehot2)


@pytest.mark.parametrize(
    ("dt", "future_steps", "expected"),
    [
        (0.2, 25, [5, 10, 15, 20, 25]),
        (0.1, 50, [10, 20, 30, 40, 50]),
        (0.04, 125, [25, 50, 75, 100, 125]),
        (0.5, 10, [2, 4, 6, 8, 10]),
    ],
)
def test_horizon_steps_from_dt(dt: float, future_steps: int, expected: list[int]) -> None:
    assert horizon_steps(dt, future_steps) == expected


@pytest.mark.parametrize(
    ("dt", "future_steps", "match"), [(0.2, 20, "needs 25 future steps"), (0.3, 30, "whole number")]
)
def test_horizon_steps_rejects(dt: float, future_steps: int, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        horizon_steps(dt, future_steps)


def test_constant_velocity_rmse_by_hand_and_batch_size_invariant() -> None:
    # CV error at time t for acceleration a: a t (t + dt) / 2 (see test_constant_velocity)
    accel = [1.0, -2.0, 0.0, 0.5]
    scenes = _scenes([20, 25, 30, 18], accel, lat=[0] * 4, lon=[0] * 4)
    splits = [Split(scenes) for _ in range(3)]
    results = [
        evaluate(
            ConstantVelocity(F),
            split,
            provenance=Provenance(model_name="cv"),
            options=EvaluationOptions(batch_size=bs),
        )
        for split, bs in zip(splits, (1, 3, 64), strict=True)
    ]
    expected = []
    for t in (1.0, 2.0, 3.0, 4.0, 5.0):
        errs = [a * t * (t + DT) / 2 for a in accel]
        expected.append(math.sqrt(sum(e * e for e in errs) / len(errs)))
    for r in results:
        fig = r.modes["most-likely"]
        assert fig.rmse_m == pytest.approx(expected, abs=2e-3)
        assert fig.rmse_avg_m == pytest.approx(sum(expected) / 5, abs=2e-3)
        assert r.samples == 4 and r.samples_at_horizon == [4] * 5
        assert r.horizon_steps == [5, 10, 15, 20, 25] and r.dt_s == pytest.approx(DT)
        assert r.num_modes == 1 and r.maneuver_accuracy is None
    assert results[0].modes["most-likely"].rmse_m == pytest.approx(
        results[2].modes["most-likely"].rmse_m, abs=1e-9
    )
    # every sample requested exactly once, in order, batch_size at a time
    assert splits[0].requests == [[0], [1], [2], [3]]
    assert splits[1].requests == [[0, 1, 2], [3]]
    assert splits[2].requests == [[0, 1, 2, 3]]


def test_three_modes_by_hand() -> None:
    # truths: sample 0 (keep_lane, brake) = mode 1, sample 1 (left, keep_speed) = mode 3,
    # sample 2 (right, accelerate) = mode 8; mode k sits k * 0.5 m beside the truth
    batch = _scenes([20, 22, 24], [0, 0, 0], lat=[0, 1, 2], lon=[1, 0, 2])
    result = evaluate(
        OffsetModes(),
        Split(batch),
        modes=("most-likely", "oracle", "best-of-9"),
        provenance=Provenance(model_name="fake"),
    )
    assert result.modes["most-likely"].rmse_m == pytest.approx([4.0] * 5)
    assert result.modes["oracle"].rmse_m == pytest.approx([math.sqrt((0.25 + 2.25 + 16) / 3)] * 5)
    assert result.modes["best-of-9"].rmse_m == pytest.approx([0.0] * 5)
    assert not result.modes["most-likely"].uses_ground_truth
    assert (
        result.modes["oracle"].uses_ground_truth and "released code" in result.modes["oracle"].label
    )
    assert result.min_ade_m == pytest.approx(0.0) and result.min_fde_m == pytest.approx(0.0)
    assert result.miss_rate == 0.0
    assert result.maneuver_accuracy == pytest.approx(
        {"lateral": 1 / 3, "longitudinal": 1 / 3, "joint": 1 / 3}
    )
    # NLL of the most likely mode: unit Gaussian 4 m off -> log(2 pi) + 16 / 2
    assert result.modes["most-likely"].nll == pytest.approx([math.log(2 * math.pi) + 8.0] * 5)
    pred = OffsetModes()(batch)
    reference = marginal_mixture_nll(
        pred.trajectories.double(), pred.mode_log_probs.double(), batch.future.double()
    ).mean(0)
    assert result.nll_mixture == pytest.approx(reference[[4, 9, 14, 19, 24]].tolist())


def test_lane_change_rmse_and_mode_spread_by_hand() -> None:
    # OffsetModes: mode k is 0.5 k m beside the truth, the most likely is mode 8 (4 m off).
    # samples 1 and 2 change lane (left, right); on them the oracle picks modes 3 and 8
    batch = _scenes([20, 22, 24], [0, 0, 0], lat=[0, 1, 2], lon=[1, 0, 2])
    result = evaluate(OffsetModes(), Split(batch), modes=("most-likely", "oracle", "best-of-9"))
    assert result.lane_change_samples == 2
    figures = result.modes
    assert figures["most-likely"].rmse_lane_change_m == pytest.approx([4.0] * 5)
    assert figures["oracle"].rmse_lane_change_m == pytest.approx([math.sqrt((2.25 + 16) / 2)] * 5)
    assert figures["best-of-9"].rmse_lane_change_m == pytest.approx([0.0] * 5)
    # the 9 lateral offsets 0, 0.5, ... 4 m: population sd 0.5 * sqrt(60 / 9) m, every sample
    assert result.mode_spread_lateral_m == pytest.approx([0.5 * math.sqrt(60.0 / 9.0)] * 5)
    details = format_details(result)
    assert "RMSE on the 2 lane changes, oracle (m): 3.02 / 3.02" in details
    assert "lateral spread of the 9 modes" in details
    document = result.to_dict()
    assert document["all_modes"]["lane_change_samples"] == 2
    assert document["results"]["oracle"]["rmse_lane_change_m"] == pytest.approx(
        [math.sqrt((2.25 + 16) / 2)] * 5
    )


def test_no_lane_changes_give_no_lane_change_rmse_and_no_line() -> None:
    batch = _scenes([20, 22], [0, 0], lat=[0, 0], lon=[0, 0])
    result = evaluate(ConstantVelocity(F), Split(batch))
    assert result.lane_change_samples == 0
    assert all(math.isnan(v) for v in result.modes["most-likely"].rmse_lane_change_m)
    assert result.mode_spread_lateral_m == pytest.approx([0.0] * 5)  # one mode
    details = format_details(result)
    assert "lane changes" not in details and "lateral spread" not in details


def test_masked_future_counts_per_horizon() -> None:
    batch = _scenes([20, 22, 24], [1.0, 1.0, 1.0], lat=[0] * 3, lon=[0] * 3)
    batch.future_mask[2, 12:] = False  # sample 2 known up to 2.4 s
    batch.future[2, 12:] = 1e6  # garbage where unknown
    result = evaluate(ConstantVelocity(F), Split(batch))
    assert result.samples_at_horizon == [3, 3, 2, 2, 2]
    err = [t * (t + DT) / 2 for t in (1.0, 2.0, 3.0, 4.0, 5.0)]
    assert result.modes["most-likely"].rmse_m == pytest.approx(err, abs=2e-3)
    assert result.modes["most-likely"].rmse_all_steps_m[12] == pytest.approx(
        2.6 * (2.6 + DT) / 2, abs=2e-3
    )
    assert result.min_fde_m == pytest.approx(
        err[-1], abs=2e-3
    )  # only samples 0, 1 have a final step


def test_json_document(tmp_path: Path) -> None:
    batch = _scenes([20, 22, 24], [0, 0, 0], lat=[0, 1, 2], lon=[1, 0, 2])
    result = evaluate(
        OffsetModes(),
        Split(batch),
        modes=("most-likely", "oracle"),
        provenance=Provenance(
            model_name="student",
            checkpoint="runs/s/best.ckpt",
            split="test",
            history_steps=T_HIST,
            data_summary={"samples": {"test": 3}},
        ),
    )
    out = result.write_json(tmp_path / "sub" / "eval.json")
    doc = json.loads(out.read_text())
    assert doc["format"] == "hltp-evaluation" and doc["hltp_version"] == __version__
    assert doc["model"] == "student" and doc["checkpoint"] == "runs/s/best.ckpt"
    assert doc["split"] == "test" and doc["samples"] == 3 and doc["history_steps"] == T_HIST
    assert doc["modes_evaluated"] == ["most-likely", "oracle"]
    assert (
        doc["results"]["oracle"]["mode"] == "oracle"
        and doc["results"]["oracle"]["uses_ground_truth"] is True
    )
    assert len(doc["results"]["most-likely"]["rmse_m"]) == 5
    assert len(doc["results"]["most-likely"]["rmse_all_steps_m"]) == F
    assert doc["all_modes"]["maneuver_accuracy"]["joint"] == pytest.approx(1 / 3)
    assert doc["data"] == {"samples": {"test": 3}}
    assert doc["horizons_s"] == [1.0, 2.0, 3.0, 4.0, 5.0]


def test_json_writes_nan_as_null(tmp_path: Path) -> None:
    batch = _scenes([20, 22], [0, 0], lat=[0, 0], lon=[0, 0])
    batch.future_mask[:, -1] = False  # no sample knows 5 s
    doc = json.loads(
        evaluate(ConstantVelocity(F), Split(batch)).write_json(tmp_path / "e.json").read_text()
    )
    assert doc["results"]["most-likely"]["rmse_m"][-1] is None
    assert doc["all_modes"]["min_fde_m"] is None


def test_table_labels_oracle_and_best_of() -> None:
    batch = _scenes([20, 22, 24], [0, 0, 0], lat=[0, 1, 2], lon=[1, 0, 2])
    fake = evaluate(
        OffsetModes(),
        Split(batch),
        modes=("most-likely", "oracle", "best-of-9"),
        provenance=Provenance(model_name="student"),
    )
    cv = evaluate(ConstantVelocity(F), Split(batch), provenance=Provenance(model_name="cv"))
    table = format_rmse_table([fake, cv])
    lines = table.splitlines()
    assert lines[0] == "test split, 3 samples"
    assert lines[1].split()[:2] == ["RMSE", "(m)"] and lines[1].split()[-1] == "AVG"
    assert any(
        line.startswith("student (most-likely) ") and line.split()[-1] == "4.00" for line in lines
    )
    assert any(line.startswith("student (oracle)*") for line in lines)
    assert any(line.startswith("cv (most-likely)") for line in lines)
    assert any(line.startswith("* oracle maneuver") and "released code" in line for line in lines)
    assert any(line.startswith("+ best of 9") for line in lines)
    details = format_details(fake)
    assert (
        "maneuver accuracy: lateral 33.3 %" in details
        and "miss rate (minFDE > 2 m) 0.0 %" in details
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"modes": ("best-of-6",)}, "unknown evaluation mode"),
        ({"options": EvaluationOptions(batch_size=0)}, "batch size"),
    ],
)
def test_bad_options(kwargs: dict, match: str) -> None:
    batch = _scenes([20], [0], lat=[0], lon=[0])
    with pytest.raises(ConfigError, match=match):
        evaluate(ConstantVelocity(F), Split(batch), **kwargs)


def test_empty_split_and_wrong_future_length() -> None:
    batch = _scenes([20, 21], [0, 0], lat=[0, 0], lon=[0, 0])

    class Empty(Split):
        def __len__(self) -> int:
            return 0

    with pytest.raises(ConfigError, match="no samples"):
        evaluate(ConstantVelocity(F), Empty(batch))
    with pytest.raises(ModelOutputError, match="predicts 30 future steps but the data has 25"):
        evaluate(ConstantVelocity(30), Split(batch))
