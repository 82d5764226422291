"""Losses: bivariate Gaussian NLL vs torch.distributions, masked MSE, maneuver CE, track loss."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch.distributions import MultivariateNormal

from hltp.gaussian import bivariate_gaussian_nll
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch
from hltp.training.losses import (
    TrackLossConfig,
    ground_truth_mode,
    maneuver_cross_entropy,
    masked_mean,
    masked_mse,
    masked_nll,
    nll_lower_bound,
    track_loss,
    training_mode,
    trajectory_mixture_nll,
)


def make_batch(future: torch.Tensor, lat: list[int], lon: list[int], mask=None) -> SceneBatch:
    """A SceneBatch with only what the losses read filled meaningfully."""
    b, f, _ = future.shape
    return SceneBatch(
        visual=torch.zeros(b, 1, 4, 4),
        context=torch.zeros(b, 1, 4, 2),
        step_mask=torch.ones(b, 1, 4, dtype=torch.bool),
        vehicle_mask=torch.ones(b, 1, dtype=torch.bool),
        grid_cell=torch.full((b, 1), 19),
        target_speed=torch.full((b,), 10.0),
        lat_onehot=F.one_hot(torch.tensor(lat), 3).float(),
        lon_onehot=F.one_hot(torch.tensor(lon), 3).float(),
        future=future,
        future_mask=torch.ones(b, f, dtype=torch.bool) if mask is None else mask,
    )


def gaussians(mu: torch.Tensor, sigma: float = 1.0, rho: float = 0.0) -> torch.Tensor:
    """(..., 5) tracks with the given means (..., 2) and constant sigma / rho."""
    ones = torch.ones((*mu.shape[:-1], 1))
    return torch.cat([mu, sigma * ones, sigma * ones, rho * ones], dim=-1)


def mvn(track: torch.Tensor) -> MultivariateNormal:
    sx, sy, rho = track[..., 2], track[..., 3], track[..., 4]
    cov = torch.stack(
        [torch.stack([sx**2, rho * sx * sy], -1), torch.stack([rho * sx * sy, sy**2], -1)], -2
    )
    return MultivariateNormal(track[..., :2], covariance_matrix=cov)


@pytest.mark.parametrize("rho", [-0.9, -0.3, 0.0, 0.5, 0.95])
@pytest.mark.parametrize("seed", [0, 1])
def test_nll_matches_torch_distributions(rho: float, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    mu = torch.randn(6, 25, 2, generator=g, dtype=torch.float64) * 3
    sigma = torch.rand(6, 25, 2, generator=g, dtype=torch.float64) * 2 + 0.05
    track = torch.cat([mu, sigma, torch.full((6, 25, 1), rho, dtype=torch.float64)], -1)
    target = mu + torch.randn(6, 25, 2, generator=g, dtype=torch.float64) * 2
    expected = -mvn(track).log_prob(target)
    torch.testing.assert_close(bivariate_gaussian_nll(track, target), expected)


@pytest.mark.parametrize(
    ("target", "sigma", "rho", "expected"),
    [
        ((0.0, 0.0), 1.0, 0.0, math.log(2 * math.pi)),
        ((1.0, 0.0), 1.0, 0.0, math.log(2 * math.pi) + 0.5),
        ((2.0, 0.0), 2.0, 0.0, math.log(2 * math.pi) + 2 * math.log(2.0) + 0.5),
        # rho = 0.6: 0.5 log(0.64) + (1 - 2*0.6*1*1 + 1) / (2 * 0.64)
        ((1.0, 1.0), 1.0, 0.6, math.log(2 * math.pi) + 0.5 * math.log(0.64) + 0.8 / 1.28),
    ],
)
def test_nll_hand_computed(target, sigma, rho, expected) -> None:
    track = torch.tensor([[0.0, 0.0, sigma, sigma, rho]], dtype=torch.float64)
    value = bivariate_gaussian_nll(track, torch.tensor([target], dtype=torch.float64))
    assert value.item() == pytest.approx(expected, abs=1e-12)


def test_nll_clamps_give_the_documented_lower_bound() -> None:
    track = torch.tensor([[0.0, 0.0, 1e-6, 1e-6, 0.999999], [0.0, 0.0, 0.5, 0.5, 0.0]])
    target = torch.zeros(2, 2)
    bound = nll_lower_bound(0.01, 0.99)
    nll = bivariate_gaussian_nll(track, target, sigma_min=0.01, rho_max=0.99)
    assert nll[0].item() == pytest.approx(bound, abs=1e-4)  # exactly at the floor
    assert (nll >= bound - 1e-5).all()
    assert bivariate_gaussian_nll(track, target)[0] < bound  # unclamped goes far below
    with pytest.raises(ValueError, match="bounded below only with sigma_min > 0"):
        nll_lower_bound(0.0, 0.5)


def test_masked_mse_and_mean_hand_computed() -> None:
    # 2 samples x 2 steps; squared errors 1, 4 | 9, (25 masked out) -> (1 + 4 + 9) / 3
    means = torch.zeros(2, 2, 2)
    future = torch.tensor([[[1.0, 0.0], [0.0, 2.0]], [[3.0, 0.0], [0.0, 5.0]]])
    mask = torch.tensor([[True, True], [True, False]])
    assert masked_mse(means, future, mask).item() == pytest.approx(14.0 / 3.0)
    assert masked_mean(torch.ones(2, 2), torch.zeros(2, 2, dtype=torch.bool)).item() == 0.0


def test_masked_nll_ignores_unknown_steps() -> None:
    track = gaussians(torch.zeros(1, 2, 2))
    future = torch.tensor([[[0.0, 0.0], [100.0, 100.0]]])
    mask = torch.tensor([[True, False]])
    assert masked_nll(track, future, mask).item() == pytest.approx(math.log(2 * math.pi))


@pytest.mark.parametrize(("lat", "lon", "mode"), [(0, 0, 0), (1, 2, 5), (2, 1, 7), (2, 2, 8)])
def test_ground_truth_mode_is_lat_times_three_plus_lon(lat, lon, mode) -> None:
    lat_1h = F.one_hot(torch.tensor([lat]), 3).float()
    lon_1h = F.one_hot(torch.tensor([lon]), 3).float()
    assert ground_truth_mode(lat_1h, lon_1h).item() == mode


def test_maneuver_cross_entropy_matches_torch() -> None:
    g = torch.Generator().manual_seed(3)
    lat_logits, lon_logits = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g)
    lat, lon = [0, 1, 2, 0, 1], [2, 2, 0, 1, 0]
    batch = make_batch(torch.zeros(5, 3, 2), lat, lon)
    pred = Prediction(
        torch.zeros(5, 9, 3, 5), torch.full((5, 9), -math.log(9)), lat_logits, lon_logits
    )
    expected = F.cross_entropy(lat_logits, torch.tensor(lat)) + F.cross_entropy(
        lon_logits, torch.tensor(lon)
    )
    torch.testing.assert_close(maneuver_cross_entropy(pred, batch), expected)
    single = Prediction(torch.zeros(5, 1, 3, 5), torch.zeros(5, 1))
    assert maneuver_cross_entropy(single, batch).item() == 0.0
    # no heads but 9 modes: -log p(gt mode); uniform -> log 9
    no_heads = Prediction(torch.zeros(5, 9, 3, 5), torch.full((5, 9), -math.log(9)))
    assert maneuver_cross_entropy(no_heads, batch).item() == pytest.approx(math.log(9))


def test_trajectory_mixture_nll_hand_computed() -> None:
    # two modes at x = 0 and x = 2 with probabilities 0.25 / 0.75, one step, target x = 0
    traj = torch.stack(
        [gaussians(torch.tensor([[[0.0, 0.0]]])), gaussians(torch.tensor([[[2.0, 0.0]]]))], 1
    )
    log_p = torch.log(torch.tensor([[0.25, 0.75]]))
    pred = Prediction(traj, log_p)
    future, mask = torch.zeros(1, 1, 2), torch.ones(1, 1, dtype=torch.bool)
    density = 0.25 / (2 * math.pi) + 0.75 / (2 * math.pi) * math.exp(-2.0)
    assert trajectory_mixture_nll(pred, future, mask).item() == pytest.approx(
        -math.log(density), rel=1e-6
    )
    # a single mode: equals the plain NLL
    single = Prediction(traj[:, :1], torch.zeros(1, 1))
    assert trajectory_mixture_nll(single, future, mask).item() == pytest.approx(
        math.log(2 * math.pi), rel=1e-6
    )


def nine_mode_prediction(future: torch.Tensor, good_mode: torch.Tensor) -> Prediction:
    """Every mode 3 m off the truth in x, except ``good_mode[b]`` which is exact."""
    b, _f, _ = future.shape
    means = future[:, None].repeat(1, 9, 1, 1) + torch.tensor([3.0, 0.0])
    means[torch.arange(b), good_mode] = future
    traj = gaussians(means).requires_grad_(True)
    return Prediction(traj, torch.full((b, 9), -math.log(9)), torch.zeros(b, 3), torch.zeros(b, 3))


def test_track_loss_uses_the_ground_truth_maneuver_mode() -> None:
    future = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(0))
    batch = make_batch(future, [1, 0, 2], [0, 2, 1])
    good = torch.tensor([3, 2, 7])
    pred = nine_mode_prediction(future, good)
    loss = track_loss(pred, batch, phase="mse")
    assert loss.mse.item() == pytest.approx(0.0, abs=1e-12)
    assert loss.coordinate.item() == pytest.approx(0.0, abs=1e-12)
    assert loss.maneuver.item() == pytest.approx(2 * math.log(3), rel=1e-6)
    assert loss.total.item() == pytest.approx(2 * math.log(3), rel=1e-6)
    # the wrong mode gives the 3 m error: MSE = 9
    wrong = nine_mode_prediction(future, (good + 1) % 9)
    assert track_loss(wrong, batch, phase="mse").mse.item() == pytest.approx(9.0, rel=1e-6)


def test_track_loss_gradient_reaches_only_the_training_mode() -> None:
    future = torch.zeros(2, 3, 2)
    batch = make_batch(future, [0, 1], [1, 0])
    pred = nine_mode_prediction(future + 1.0, torch.tensor([0, 0]))
    track_loss(pred, batch, phase="nll").coordinate.backward()
    grad_norm = pred.trajectories.grad.abs().sum(dim=(2, 3))  # (B, M)
    expected = torch.zeros(2, 9, dtype=torch.bool)
    expected[0, 1] = expected[1, 3] = True
    assert torch.equal(grad_norm > 0, expected)


@pytest.mark.parametrize("nll_kind", ["gt-mode", "mixture"])
def test_nll_phase_is_nll_plus_weighted_mse_and_bounded_below(nll_kind: str) -> None:
    future = torch.randn(4, 5, 2, generator=torch.Generator().manual_seed(1))
    batch = make_batch(future, [0, 1, 2, 0], [0, 1, 2, 2])
    pred = nine_mode_prediction(future * 0.5, torch.tensor([0, 4, 8, 2]))
    config = TrackLossConfig(mse_weight=0.5, nll=nll_kind)
    loss = track_loss(pred, batch, phase="nll", config=config)
    assert loss.coordinate.item() == pytest.approx(
        loss.nll.item() + 0.5 * loss.mse.item(), rel=1e-6
    )
    assert loss.coordinate_floor == pytest.approx(nll_lower_bound(0.01, 0.99))
    assert loss.coordinate_nonnegative.item() >= 0.0
    with pytest.raises(ValueError, match="unknown training phase 'pretrain'"):
        track_loss(pred, batch, phase="pretrain")  # type: ignore[arg-type]


def test_single_mode_model_uses_its_only_mode() -> None:
    future = torch.ones(2, 3, 2)
    batch = make_batch(future, [1, 2], [2, 1])
    pred = Prediction(gaussians(future[:, None]), torch.zeros(2, 1))
    loss = track_loss(pred, batch, phase="mse")
    assert loss.mse.item() == 0.0 and loss.maneuver.item() == 0.0


# ------------------------------------------------------------------ beta-NLL


def _one_step_track(mu_x: float, sx: float, sy: float, rho: float = 0.0) -> torch.Tensor:
    return torch.tensor([[[mu_x, 0.0, sx, sy, rho]]], requires_grad=True)


def test_beta_nll_zero_is_the_nll_and_one_weights_by_the_scale() -> None:
    from hltp.training.losses import gaussian_scale

    future = torch.tensor([[[0.3, 0.0]]])
    mask = torch.ones(1, 1, dtype=torch.bool)
    track = _one_step_track(0.0, 0.2, 0.5, 0.5)
    plain = masked_nll(track, future, mask)
    assert masked_nll(track, future, mask, beta=0.0).item() == plain.item()
    scale = 0.2 * 0.5 * math.sqrt(1.0 - 0.25)
    assert gaussian_scale(track, 0.0, 1.0).item() == pytest.approx(scale)
    assert masked_nll(track, future, mask, beta=1.0).item() == pytest.approx(plain.item() * scale)
    assert masked_nll(track, future, mask, beta=0.5).item() == pytest.approx(
        plain.item() * math.sqrt(scale)
    )


def test_beta_nll_one_gives_the_mean_an_error_times_sy_over_sx_gradient() -> None:
    # rho = 0: d NLL / d mu_x = -(x - mu_x) / sx^2; times sg(sx sy): -(x - mu_x) sy / sx
    future = torch.tensor([[[0.3, 0.0]]])
    mask = torch.ones(1, 1, dtype=torch.bool)
    for sx, sy in ((0.01, 0.08), (2.0, 4.0)):
        plain, beta = _one_step_track(0.0, sx, sy), _one_step_track(0.0, sx, sy)
        masked_nll(plain, future, mask).backward()
        masked_nll(beta, future, mask, beta=1.0).backward()
        assert plain.grad[0, 0, 0].item() == pytest.approx(-0.3 / sx**2)
        assert beta.grad[0, 0, 0].item() == pytest.approx(-0.3 * sy / sx)
        # the sigmas still get the NLL's gradient, scaled by the (stopped) weight
        assert beta.grad[0, 0, 2].item() == pytest.approx(plain.grad[0, 0, 2].item() * sx * sy)


@pytest.mark.parametrize("beta", [0.25, 0.5, 1.0])
def test_beta_nll_lower_bound_holds(beta: float) -> None:
    from hltp.training.losses import beta_nll_lower_bound, gaussian_scale

    g = torch.Generator().manual_seed(0)
    track = torch.cat(
        [
            torch.randn(4000, 1, 2, generator=g),
            torch.exp(4.0 * torch.randn(4000, 1, 2, generator=g)),
            0.98 * (2.0 * torch.rand(4000, 1, 1, generator=g) - 1.0),
        ],
        dim=-1,
    )
    future = track[..., :2] + 1e-3 * torch.randn(4000, 1, 2, generator=g)  # near the means
    nll = bivariate_gaussian_nll(track, future)
    weighted = nll * gaussian_scale(track, 0.0, 1.0) ** beta
    assert weighted.min().item() >= beta_nll_lower_bound(beta)
    # the bound is reached where the scale is exp(-1 / beta) / (2 pi) and the error 0
    s = math.exp(-1.0 / beta) / (2.0 * math.pi)
    at_bound = torch.tensor([[[0.0, 0.0, math.sqrt(s), math.sqrt(s), 0.0]]])
    value = masked_nll(
        at_bound, torch.zeros(1, 1, 2), torch.ones(1, 1, dtype=torch.bool), beta=beta
    )
    assert value.item() == pytest.approx(beta_nll_lower_bound(beta))
    with pytest.raises(ValueError, match="beta"):
        beta_nll_lower_bound(0.0)


def test_track_loss_with_beta_uses_the_weighted_nll_and_logs_the_plain_one() -> None:
    from hltp.training.losses import TrackLossConfig, beta_nll_lower_bound

    future = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(0))
    batch = make_batch(future, [1, 0, 2], [0, 2, 1])
    base = nine_mode_prediction(future, torch.tensor([0, 0, 0]))  # the gt modes 3 m off
    traj = base.trajectories.detach().clone()
    traj[..., 2:4] = 0.5  # sigmas of 0.5 m: scale 0.25 m^2
    pred = Prediction(traj, base.mode_log_probs, base.lat_logits, base.lon_logits)
    plain = track_loss(pred, batch, phase="nll")
    beta = track_loss(pred, batch, phase="nll", config=TrackLossConfig(nll_beta=1.0))
    assert beta.nll.item() == pytest.approx(plain.nll.item())  # logged: the plain NLL
    assert beta.coordinate.item() != pytest.approx(plain.coordinate.item())
    assert beta.coordinate_floor == pytest.approx(beta_nll_lower_bound(1.0))
    assert beta.coordinate_nonnegative.item() >= 0.0
    mse_phase = track_loss(pred, batch, phase="mse", config=TrackLossConfig(nll_beta=1.0))
    assert mse_phase.coordinate.item() == pytest.approx(mse_phase.mse.item())
    # the weighted term is the masked beta-NLL of the gt modes, with the clamps applied once
    gt_tracks = pred.select(training_mode(pred, batch))
    expected = masked_nll(gt_tracks, batch.future, batch.future_mask, beta=1.0)
    assert beta.coordinate.item() == pytest.approx(expected.item() + beta.mse.item())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"nll_beta": 1.5}, r"nll_beta must be in \[0, 1\]"),
        ({"nll_beta": -0.1}, r"nll_beta must be in \[0, 1\]"),
        ({"nll_beta": 0.5, "nll": "mixture"}, "does not apply to nll='mixture'"),
    ],
)
def test_track_loss_config_refuses_a_beta_it_cannot_apply(
    kwargs: dict[str, object], message: str
) -> None:
    from hltp.training.losses import TrackLossConfig

    with pytest.raises(ValueError, match=message):
        TrackLossConfig(**kwargs)  # type: ignore[arg-type]
