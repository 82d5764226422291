"""The constant-velocity baseline on hand-built scenes."""

from __future__ import annotations

import math

import pytest
import torch

from hltp.errors import ConfigError
from hltp.evaluation.metrics import rmse_per_step
from hltp.models.baselines import BASELINES, ConstantVelocity, build_baseline
from hltp.samples.batch import SceneBatch

DT = 0.2
T_HIST = 16
F = 25


def _scene(lateral_v: torch.Tensor, v0: torch.Tensor, accel: torch.Tensor) -> SceneBatch:
    """Targets with lateral speed ``vx``, longitudinal ``y(t) = v0 t + a t^2 / 2``, t = 0 now.

    Args: (B,) tensors. History steps t = -(T-1) dt .. 0, future t = dt .. F dt.
    """
    b = len(v0)
    t_hist = (torch.arange(T_HIST) - (T_HIST - 1)) * DT
    t_fut = torch.arange(1, F + 1) * DT

    def pos(t: torch.Tensor) -> torch.Tensor:
        x = lateral_v[:, None] * t[None]
        y = v0[:, None] * t[None] + 0.5 * accel[:, None] * t[None] ** 2
        return torch.stack([x, y], dim=-1)

    visual = torch.zeros(b, 1, T_HIST, 4)
    visual[:, 0, :, :2] = pos(t_hist)
    visual[:, 0, :, 2] = v0[:, None] + accel[:, None] * t_hist[None]
    visual[:, 0, :, 3] = accel[:, None]
    return SceneBatch(
        visual=visual,
        context=torch.zeros(b, 1, T_HIST, 2),
        step_mask=torch.ones(b, 1, T_HIST, dtype=torch.bool),
        vehicle_mask=torch.ones(b, 1, dtype=torch.bool),
        grid_cell=torch.full((b, 1), 19),
        target_speed=v0.clone(),
        lat_onehot=torch.eye(3)[[0] * b],
        lon_onehot=torch.eye(3)[[0] * b],
        future=pos(t_fut),
        future_mask=torch.ones(b, F, dtype=torch.bool),
        dt=DT,
    )


def test_built_and_registered_as_cv() -> None:
    from hltp.models.registry import build_model

    model = build_baseline("cv", history_steps=8, future_steps=7)
    assert isinstance(model, ConstantVelocity) and model.future_steps == 7
    assert "cv" in BASELINES
    assert isinstance(build_model("cv"), ConstantVelocity)  # the registry loads the baselines
    with pytest.raises(ConfigError, match="unknown baseline 'kalman'"):
        build_baseline("kalman")


@pytest.mark.parametrize(("vx", "vy"), [(0.0, 20.0), (0.5, 12.0), (-1.0, 0.0), (0.0, 33.3)])
def test_constant_velocity_has_zero_error(vx: float, vy: float) -> None:
    batch = _scene(torch.tensor([vx]), torch.tensor([vy]), torch.tensor([0.0]))
    pred = ConstantVelocity(future_steps=F)(batch)
    assert pred.trajectories.shape == (1, 1, F, 5)
    assert pred.mode_log_probs.shape == (1, 1) and pred.mode_log_probs.item() == 0.0
    assert pred.lat_logits is None and pred.lon_logits is None
    torch.testing.assert_close(pred.means[:, 0], batch.future, atol=1e-4, rtol=0)


def test_known_acceleration_gives_hand_computed_rmse() -> None:
    # CV speed from the last two points is v0 - a dt / 2, so the error at time t is
    # a t (t + dt) / 2: at 1 s, a = 1 -> 0.6 m; a = -2 -> -1.2 m; RMSE = sqrt((0.36 + 1.44) / 2)
    batch = _scene(torch.zeros(2), torch.tensor([20.0, 25.0]), torch.tensor([1.0, -2.0]))
    pred = ConstantVelocity(future_steps=F)(batch)
    rmse = rmse_per_step(pred.most_likely()[..., :2], batch.future, batch.future_mask)
    t = torch.arange(1, F + 1, dtype=torch.float64) * DT
    expected = torch.sqrt(((1.0 * t * (t + DT) / 2) ** 2 + (2.0 * t * (t + DT) / 2) ** 2) / 2)
    torch.testing.assert_close(rmse, expected, atol=2e-4, rtol=1e-5)
    assert rmse[4].item() == pytest.approx(math.sqrt(0.9), abs=1e-4)  # 1 s
    assert rmse[24].item() == pytest.approx(math.sqrt((13.0**2 + 26.0**2) / 2), abs=1e-3)  # 5 s


def test_fixed_sigma_and_zero_rho() -> None:
    batch = _scene(torch.zeros(3), torch.full((3,), 10.0), torch.zeros(3))
    pred = ConstantVelocity(future_steps=7, sigma=0.7)(batch)
    assert pred.trajectories.shape == (3, 1, 7, 5)
    assert torch.all(pred.trajectories[..., 2:4] == 0.7)
    assert torch.all(pred.trajectories[..., 4] == 0.0)


def test_falls_back_to_speed_along_road_when_previous_step_missing() -> None:
    batch = _scene(torch.tensor([1.0, 1.0]), torch.tensor([15.0, 15.0]), torch.zeros(2))
    batch.step_mask[1, 0, -2] = False
    batch.target_speed[1] = 14.0
    v = ConstantVelocity().velocity(batch)
    torch.testing.assert_close(v[0], torch.tensor([1.0, 15.0]), atol=1e-4, rtol=0)
    torch.testing.assert_close(v[1], torch.tensor([0.0, 14.0]))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"future_steps": 0}, "future_steps must be >= 1"), ({"sigma": 0.0}, "sigma must be > 0")],
)
def test_rejects_bad_parameters(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ConstantVelocity(**kwargs)


def test_cv_speed_extrapolates_the_speed_now_along_the_road() -> None:
    """``cv-speed`` ignores the positions: a target drifting sideways at 0.5 m/s, whose last
    position step says 12 m/s but whose speed now is 10 m/s, is predicted 10 t straight ahead
    (``cv`` follows the positions)."""
    from hltp.models.registry import build_model

    batch = _scene(torch.tensor([0.5]), torch.tensor([10.0]), torch.tensor([0.0]))
    batch.visual[0, 0, -1, 1] += 0.4  # the last step 0.4 m further: 12 m/s by differences
    speed = build_baseline("cv-speed", future_steps=F)
    assert isinstance(build_model("cv-speed"), ConstantVelocity)
    assert "cv-speed" in BASELINES
    times = torch.arange(1, F + 1) * DT
    means = speed(batch).means[0, 0]  # (F, 2), relative to the target's position now
    now = batch.visual[0, 0, -1, :2]
    assert torch.allclose(means - now, torch.stack([torch.zeros(F), 10.0 * times], -1), atol=1e-5)
    means_cv = ConstantVelocity(future_steps=F)(batch).means[0, 0] - now
    assert means_cv[-1, 1].item() == pytest.approx(12.0 * 5.0, abs=1e-3)
    assert means_cv[-1, 0].item() == pytest.approx(0.5 * 5.0, abs=1e-3)
    with pytest.raises(ValueError, match="velocity must be one of"):
        ConstantVelocity(velocity="kalman")
