"""The constant-velocity prior of the decoders' means."""

from __future__ import annotations

import pytest
import torch

from _scenes import make_scenes
from hltp.errors import ConfigError
from hltp.models import build_model
from hltp.models.baselines.constant_velocity import ConstantVelocity
from hltp.models.config import ModelConfig
from hltp.models.prior import add_prior, constant_velocity_prior, last_velocity


def _silence_decoder(model: torch.nn.Module) -> None:
    """Zero the decoder's output map: raw outputs 0, so the means are the prior alone."""
    with torch.no_grad():
        model.decoder.output.weight.zero_()
        model.decoder.output.bias.zero_()


@pytest.mark.parametrize("name", ["teacher", "student", "student-s"])
def test_with_a_silent_decoder_every_mode_is_constant_velocity(name):
    model = build_model(name).eval()
    _silence_decoder(model)
    batch = make_scenes(5, 3, history=16, seed=2)
    with torch.no_grad():
        means = model(batch).means  # (B, 9, F, 2)
        # the baseline adds the target's position now, the models' origin by contract
        cv = ConstantVelocity()(batch).means[:, 0] - batch.history[:, 0, -1:]  # (B, F, 2)
    assert torch.allclose(means, cv[:, None].expand_as(means), atol=1e-4)


@pytest.mark.parametrize("name", ["teacher", "student"])
def test_a_new_model_predicts_constant_velocity(name):
    """With the prior the mean rows of the output map start at zero: before any training every
    mode's mean is the constant-velocity track (the sigmas are not zeroed)."""
    model = build_model(name).eval()
    batch = make_scenes(4, 3, history=16, seed=5)
    with torch.no_grad():
        prediction = model(batch)
        cv = ConstantVelocity()(batch).means[:, 0] - batch.history[:, 0, -1:]
    assert torch.allclose(prediction.means, cv[:, None].expand_as(prediction.means), atol=1e-4)
    assert bool((prediction.trajectories[..., 2:4] > 0).all())
    paper = build_model(name, prior="none")
    assert paper.decoder.output.weight.abs().sum() > 0


def test_the_paper_parametrisation_has_no_prior():
    model = build_model("student", prior="none").eval()
    _silence_decoder(model)
    with torch.no_grad():
        means = model(make_scenes(3, 2, history=8, seed=0)).means
    assert torch.equal(means, torch.zeros_like(means))


def test_predicted_displacement_follows_the_observed_speed():
    """A model that sees 20 m/s predicts about twice the displacement of one at 10 m/s, also
    with an untrained decoder whose outputs are small next to the prior."""
    model = build_model("student").eval()
    slow = make_scenes(8, 2, history=8, seed=0, speed_range=(9.9, 10.1))
    fast = make_scenes(8, 2, history=8, seed=0, speed_range=(19.9, 20.1))
    with torch.no_grad():
        d_slow = model(slow).most_likely()[:, -1, 1].mean()
        d_fast = model(fast).most_likely()[:, -1, 1].mean()
    assert 1.7 < float(d_fast / d_slow) < 2.3


@pytest.mark.parametrize(
    ("positions", "observed", "speed", "expected"),
    [
        ([[0.0, -4.0], [0.0, -2.0], [0.0, 0.0]], [True, True, True], 3.0, [0.0, 10.0]),
        ([[0.0, -4.0], [-0.5, -2.0], [0.0, 0.0]], [True, True, True], 3.0, [2.5, 10.0]),
        ([[0.0, -4.0], [0.0, -2.0], [0.0, 0.0]], [True, False, True], 3.0, [0.0, 3.0]),
        ([[0.0, 0.0]], [True], 7.0, [0.0, 7.0]),
    ],
)
def test_last_velocity_by_hand(positions, observed, speed, expected):
    v = last_velocity(
        torch.tensor([positions]), torch.tensor([observed]), torch.tensor([speed]), 0.2
    )
    assert torch.allclose(v, torch.tensor([expected]))


def test_prior_shape_and_times():
    visual = torch.zeros(1, 1, 2, 4)
    visual[0, 0, 0, 1] = -2.0  # 10 m/s along y at 0.2 s steps
    prior = constant_velocity_prior(visual, torch.ones(1, 1, 2, dtype=torch.bool), 25, 0.2)
    assert prior.shape == (1, 25, 2)
    assert torch.allclose(prior[0, :, 1], 2.0 * torch.arange(1, 26, dtype=torch.float32))
    trajectories = torch.ones(1, 9, 25, 5)
    shifted = add_prior(trajectories, prior)
    assert torch.equal(shifted[..., 2:], trajectories[..., 2:])
    assert torch.allclose(shifted[0, 4, :, 1], 1.0 + prior[0, :, 1])


def test_configs_saved_before_the_prior_read_as_the_paper_parametrisation():
    saved = ModelConfig(kind="student", history_steps=8, swa_window=(16, 24),
                        swa_stride=(4, 6)).to_dict()  # fmt: skip
    del saved["prior"]
    assert ModelConfig.from_dict(saved).prior == "none"
    assert ModelConfig.from_dict(ModelConfig.from_dict(saved).to_dict()).prior == "none"


def test_an_unknown_prior_is_a_config_error():
    with pytest.raises(ConfigError, match="prior"):
        build_model("student", prior="kalman")


def test_velocity_residuals_are_integrated_over_the_steps():
    """residual="velocity": a constant 1 m/s correction along x adds 0.2, 0.4, ... m."""
    prior = torch.zeros(1, 5, 2)
    prior[..., 1] = torch.arange(1, 6, dtype=torch.float32) * 2.0
    decoded = torch.zeros(1, 9, 5, 5)
    decoded[..., 0] = 1.0
    decoded[..., 2:4] = 0.7
    out = add_prior(decoded, prior, "velocity", 0.2)
    expected_x = 0.2 * torch.arange(1, 6, dtype=torch.float32)
    assert torch.allclose(out[0, 3, :, 0], expected_x)
    assert torch.allclose(out[0, 3, :, 1], prior[0, :, 1])
    assert torch.equal(out[..., 2:], decoded[..., 2:])
    # without a prior the velocities alone are integrated
    assert torch.allclose(add_prior(decoded, None, "velocity", 0.2)[0, 0, :, 0], expected_x)
    # "mean_velocity": 1 m/s on average since now, times t_f: also 0.2, 0.4, ... m
    assert torch.allclose(add_prior(decoded, prior, "mean_velocity", 0.2)[0, 3, :, 0], expected_x)
    # "mean_acceleration": 1 m/s^2 on average since now, times t_f^2 / 2
    expected_accel = 0.5 * (0.2 * torch.arange(1, 6, dtype=torch.float32)) ** 2
    assert torch.allclose(
        add_prior(decoded, prior, "mean_acceleration", 0.2)[0, 3, :, 0], expected_accel
    )
    # "position": added as they are
    assert torch.allclose(add_prior(decoded, prior, "position")[0, 0, :, 0], torch.ones(5))


def test_the_first_step_offset_is_small_with_velocity_residuals():
    """A decoder that emits the same output at every step moves the first step by a 25th of
    the last step's offset (integrated), not by the same amount (displacements)."""
    prior = torch.zeros(2, 25, 2)
    decoded = torch.full((2, 9, 25, 5), 0.5)
    velocity = add_prior(decoded, prior, "velocity", 0.2)[..., :2]
    position = add_prior(decoded, prior, "position")[..., :2]
    assert torch.allclose(velocity[:, :, 0] * 25, velocity[:, :, -1])
    assert torch.allclose(position[:, :, 0], position[:, :, -1])


def test_configs_saved_before_the_residual_read_as_displacements():
    saved = ModelConfig(kind="student", history_steps=8, swa_window=(16, 24),
                        swa_stride=(4, 6)).to_dict()  # fmt: skip
    assert saved["residual"] == "velocity"
    del saved["residual"]
    assert ModelConfig.from_dict(saved).residual == "position"
    with pytest.raises(ConfigError, match="residual"):
        build_model("student", residual="acceleration")


def test_mean_velocity_residuals_move_only_their_own_step():
    """An output at step 2 moves step 2 alone by t_2 * output (0.6 s * 1 m/s); integrated
    (velocity) it moves every step from 2 on by 0.2 s * 1 m/s."""
    decoded = torch.zeros(1, 1, 5, 5)
    decoded[0, 0, 2, 0] = 1.0
    mean_v = add_prior(decoded, torch.zeros(1, 5, 2), "mean_velocity", 0.2)[0, 0, :, 0]
    integrated = add_prior(decoded, torch.zeros(1, 5, 2), "velocity", 0.2)[0, 0, :, 0]
    assert torch.allclose(mean_v, torch.tensor([0.0, 0.0, 0.6, 0.0, 0.0]))
    assert torch.allclose(integrated, torch.tensor([0.0, 0.0, 0.2, 0.2, 0.2]))


@pytest.mark.parametrize("name", ["teacher", "student"])
def test_the_constant_speed_prior_is_the_cv_speed_baseline(name):
    """``prior="constant_speed"`` with a silent decoder predicts what ``cv-speed`` does: the
    speed now straight along the road, whatever the last position step says."""
    from hltp.models.baselines import build_baseline

    model = build_model(name, prior="constant_speed").eval()
    _silence_decoder(model)
    batch = make_scenes(5, 3, history=16, seed=4)
    batch.visual[:, 0, -1, :2] += 0.3  # the last position step off the speed (both axes)
    with torch.no_grad():
        means = model(batch).means  # (B, 9, F, 2)
        speed = build_baseline("cv-speed")(batch).means[:, 0] - batch.history[:, 0, -1:]
        cv = ConstantVelocity()(batch).means[:, 0] - batch.history[:, 0, -1:]
    assert torch.allclose(means, speed[:, None].expand_as(means), atol=1e-4)
    assert not torch.allclose(means[:, 0], cv, atol=1e-2)
