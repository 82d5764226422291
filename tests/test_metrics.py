"""Metrics against hand-computed cases, torch.distributions, and batch-wise accumulation."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hltp.errors import ConfigError
from hltp.evaluation import metrics as M
from hltp.evaluation.modes import BEST_OF_9, MOST_LIKELY, ORACLE, parse_modes, select_modes
from hltp.gaussian import bivariate_gaussian_nll
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch


def _track(means: torch.Tensor, sx: float = 1.0, sy: float = 1.0, rho: float = 0.0) -> torch.Tensor:
    """(..., F, 2) means -> (..., F, 5) Gaussian track with constant sigmas / rho."""
    shape = means.shape[:-1]
    return torch.cat(
        [
            means,
            torch.full((*shape, 1), sx),
            torch.full((*shape, 1), sy),
            torch.full((*shape, 1), rho),
        ],
        dim=-1,
    )


# 2 samples x 2 steps, prediction at the origin: squared errors
#   sample 0: (3, 4) -> 25, (0, 1) -> 1;  sample 1: (0, 0) -> 0, (1, 1) -> 2
_FUTURE = torch.tensor([[[3.0, 4.0], [0.0, 1.0]], [[0.0, 0.0], [1.0, 1.0]]])


@pytest.mark.parametrize(
    ("mask", "expected"),
    [
        ([[True, True], [True, True]], [math.sqrt(12.5), math.sqrt(1.5)]),
        ([[True, True], [True, False]], [math.sqrt(12.5), 1.0]),
        ([[False, True], [True, True]], [0.0, math.sqrt(1.5)]),
        ([[True, False], [True, False]], [math.sqrt(12.5), float("nan")]),
    ],
)
def test_rmse_per_step_by_hand(mask: list[list[bool]], expected: list[float]) -> None:
    mask_t = torch.tensor(mask)
    pred = torch.zeros_like(_FUTURE)
    got = M.rmse_per_step(pred, _FUTURE, mask_t)
    torch.testing.assert_close(got, torch.tensor(expected, dtype=torch.float64), equal_nan=True)
    metric = M.HorizonRMSE(num_steps=2)
    metric.update(pred, _FUTURE, mask_t)
    torch.testing.assert_close(
        metric.compute(), torch.tensor(expected, dtype=torch.float64), equal_nan=True
    )


def test_rmse_pools_squares_before_the_root() -> None:
    # errors of 0 m and 2 m at one step: RMSE = sqrt((0 + 4) / 2) = sqrt(2), not the mean (1)
    pred = torch.zeros(2, 1, 2)
    future = torch.tensor([[[0.0, 0.0]], [[0.0, 2.0]]])
    got = M.rmse_per_step(pred, future, torch.ones(2, 1, dtype=torch.bool))
    assert got.item() == pytest.approx(math.sqrt(2.0))


def test_rmse_ignores_garbage_at_masked_steps() -> None:
    future = _FUTURE.clone()
    future[1, 1] = torch.tensor([float("nan"), 1e9])
    mask = torch.tensor([[True, True], [True, False]])
    got = M.rmse_per_step(torch.zeros_like(future), future, mask)
    torch.testing.assert_close(got, torch.tensor([math.sqrt(12.5), 1.0], dtype=torch.float64))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gaussian_nll_matches_torch_distributions(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    n = 64
    mu = torch.randn(n, 2, generator=g, dtype=torch.float64) * 3
    sigma = torch.rand(n, 2, generator=g, dtype=torch.float64) * 2 + 0.1
    rho = (torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1) * 0.95
    target = torch.randn(n, 2, generator=g, dtype=torch.float64) * 3
    cov = torch.stack(
        [
            torch.stack([sigma[:, 0] ** 2, rho * sigma[:, 0] * sigma[:, 1]], dim=-1),
            torch.stack([rho * sigma[:, 0] * sigma[:, 1], sigma[:, 1] ** 2], dim=-1),
        ],
        dim=-2,
    )
    reference = -torch.distributions.MultivariateNormal(mu, covariance_matrix=cov).log_prob(target)
    track = torch.cat([mu, sigma, rho[:, None]], dim=-1)
    torch.testing.assert_close(bivariate_gaussian_nll(track, target), reference)


def test_gaussian_nll_by_hand_at_the_mean() -> None:
    # at the mean of N(0, diag(2^2, 3^2)): log(2 pi) + log 2 + log 3
    track = torch.tensor([[0.0, 0.0, 2.0, 3.0, 0.0]], dtype=torch.float64)
    got = bivariate_gaussian_nll(track, torch.zeros(1, 2, dtype=torch.float64))
    assert got.item() == pytest.approx(math.log(2 * math.pi) + math.log(6.0))


def test_marginal_mixture_nll_matches_torch_distributions() -> None:
    g = torch.Generator().manual_seed(3)
    b, m, f = 5, 9, 4
    mu = torch.randn(b, m, f, 2, generator=g, dtype=torch.float64)
    sigma = torch.rand(b, m, f, 2, generator=g, dtype=torch.float64) + 0.2
    rho = torch.rand(b, m, f, 1, generator=g, dtype=torch.float64) * 1.6 - 0.8
    logits = torch.randn(b, m, generator=g, dtype=torch.float64)
    log_probs = logits.log_softmax(dim=1)
    future = torch.randn(b, f, 2, generator=g, dtype=torch.float64)
    traj = torch.cat([mu, sigma, rho], dim=-1)

    sx, sy, r = sigma[..., 0], sigma[..., 1], rho[..., 0]
    cov = torch.stack(
        [torch.stack([sx**2, r * sx * sy], -1), torch.stack([r * sx * sy, sy**2], -1)], -2
    )  # (B, M, F, 2, 2)
    comp = torch.distributions.MultivariateNormal(
        mu.transpose(1, 2), covariance_matrix=cov.transpose(1, 2)
    )
    mix = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(logits=logits[:, None].expand(b, f, m)), comp
    )
    reference = -mix.log_prob(future)  # (B, F)
    torch.testing.assert_close(M.marginal_mixture_nll(traj, log_probs, future), reference)


def test_mixture_of_identical_modes_equals_single_gaussian() -> None:
    track = _track(
        torch.tensor([[[1.0, 2.0], [3.0, 4.0]]]), sx=0.5, sy=2.0, rho=0.3
    ).double()  # (1, 2, 5)
    traj = track[:, None].expand(1, 9, 2, 5)
    log_probs = torch.full((1, 9), -math.log(9), dtype=torch.float64)
    future = torch.tensor([[[0.0, 0.0], [3.0, 5.0]]], dtype=torch.float64)
    torch.testing.assert_close(
        M.marginal_mixture_nll(traj, log_probs, future), bivariate_gaussian_nll(track, future)
    )


def _two_mode_case() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """2 samples, 2 modes, 2 steps; truth at (0, 1), (0, 2) for both samples.

    sample 0: mode 0 at (0, 1), (0, 2) exact -> ADE 0, FDE 0; mode 1 shifted 3 m -> 3, 3.
    sample 1: mode 0 errors 1 m then 3 m -> ADE 2, FDE 3; mode 1 errors 4, 2.5 -> ADE 3.25, FDE 2.5.
    """
    truth = torch.tensor([[0.0, 1.0], [0.0, 2.0]])
    future = truth[None].expand(2, 2, 2).clone()
    means = torch.zeros(2, 2, 2, 2)
    means[0, 0] = truth
    means[0, 1] = truth + torch.tensor([3.0, 0.0])
    means[1, 0] = truth + torch.tensor([[1.0, 0.0], [0.0, 3.0]])
    means[1, 1] = truth + torch.tensor([[0.0, 4.0], [2.5, 0.0]])
    return means, future, torch.ones(2, 2, dtype=torch.bool)


def test_min_ade_fde_miss_by_hand() -> None:
    means, future, mask = _two_mode_case()
    torch.testing.assert_close(
        M.mode_ade(means, future, mask), torch.tensor([[0.0, 3.0], [2.0, 3.25]])
    )
    torch.testing.assert_close(M.min_ade(means, future, mask), torch.tensor([0.0, 2.0]))
    torch.testing.assert_close(M.min_fde(means, future, mask), torch.tensor([0.0, 2.5]))
    ade, fde, miss = M.MinADE(), M.MinFDE(), M.MissRate(threshold=2.0)
    for metric in (ade, fde, miss):
        metric.update(means, future, mask)
    assert ade.compute().item() == pytest.approx(1.0)
    assert fde.compute().item() == pytest.approx(1.25)
    assert miss.compute().item() == pytest.approx(0.5)  # sample 1: 2.5 m > 2 m
    loose = M.MissRate(threshold=3.0)
    loose.update(means, future, mask)
    assert loose.compute().item() == 0.0


def test_min_ade_fde_with_masks() -> None:
    means, future, _ = _two_mode_case()
    # sample 1 knows only its first step: ADE over it (mode 0: 1 m, mode 1: 4 m); no FDE
    mask = torch.tensor([[True, True], [True, False]])
    torch.testing.assert_close(M.min_ade(means, future, mask), torch.tensor([0.0, 1.0]))
    fde = M.min_fde(means, future, mask)
    assert fde[0].item() == 0.0 and fde[1].isnan()
    miss = M.MissRate()
    miss.update(means, future, mask)
    assert miss.compute().item() == 0.0  # only sample 0 counts
    nothing = torch.zeros(2, 2, dtype=torch.bool)
    assert M.min_ade(means, future, nothing).isnan().all()


def test_maneuver_accuracy_by_hand() -> None:
    eye = torch.eye(3)
    lat_true = eye[[0, 1, 2, 0]]
    lon_true = eye[[0, 0, 1, 2]]
    lat_logits = eye[[0, 1, 0, 0]] * 5  # right, right, wrong, right
    lon_logits = eye[[0, 2, 1, 2]] * 5  # right, wrong, right, right
    hits = M.maneuver_hits(lat_logits, lon_logits, lat_true, lon_true)
    assert hits["joint"].tolist() == [True, False, False, True]
    acc = M.ManeuverAccuracy()
    acc.update(lat_logits, lon_logits, lat_true, lon_true)
    assert acc.as_dict() == pytest.approx({"lateral": 0.75, "longitudinal": 0.75, "joint": 0.5})


def _accumulation_case() -> tuple[torch.Tensor, ...]:
    """37 random samples: trajectories, mode log-probabilities, future, mask, maneuvers."""
    g = torch.Generator().manual_seed(7)
    b, m, f = 37, 9, 5
    traj = torch.cat(
        [
            torch.randn(b, m, f, 2, generator=g) * 2,
            torch.rand(b, m, f, 2, generator=g) + 0.3,
            torch.rand(b, m, f, 1, generator=g) - 0.5,
        ],
        dim=-1,
    )
    log_probs = torch.randn(b, m, generator=g).log_softmax(dim=1)
    future = torch.randn(b, f, 2, generator=g) * 2
    mask = torch.rand(b, f, generator=g) > 0.2
    lat_logits, lon_logits = torch.randn(b, 3, generator=g), torch.randn(b, 3, generator=g)
    lat_oh = torch.eye(3)[torch.randint(0, 3, (b,), generator=g)]
    lon_oh = torch.eye(3)[torch.randint(0, 3, (b,), generator=g)]
    return traj, log_probs, future, mask, lat_logits, lon_logits, lat_oh, lon_oh


ACCUMULATION_CASE = _accumulation_case()


def _accumulate(chunks: list[slice], pool_steps: bool = False) -> list[torch.Tensor]:
    """Every metric class fed ``ACCUMULATION_CASE`` chunk by chunk."""
    traj, log_probs, future, mask, lat_logits, lon_logits, lat_oh, lon_oh = ACCUMULATION_CASE
    f = future.shape[1]
    ms = [
        M.HorizonRMSE(f, pool_steps=pool_steps),
        M.GaussianNLL(f, sigma_min=0.5, rho_max=0.3, pool_steps=pool_steps),
        M.MixtureNLL(f, pool_steps=pool_steps),
        M.MinADE(),
        M.MinFDE(),
        M.MissRate(),
        M.ManeuverAccuracy(),
    ]
    for s in chunks:
        ms[0].update(traj[s, 0, :, :2], future[s], mask[s])
        ms[1].update(traj[s, 0], future[s], mask[s])
        ms[2].update(traj[s], log_probs[s], future[s], mask[s])
        for k in (3, 4, 5):
            ms[k].update(traj[s, ..., :2], future[s], mask[s])
        ms[6].update(lat_logits[s], lon_logits[s], lat_oh[s], lon_oh[s])
    return [mm.compute() for mm in ms]


ONE_SHOT = _accumulate([slice(0, 37)])
ONE_SHOT_POOLED = _accumulate([slice(0, 37)], pool_steps=True)


@settings(max_examples=20)
@given(
    cuts=st.lists(st.integers(min_value=0, max_value=37), max_size=6),
    pool_steps=st.booleans(),
)
def test_accumulation_across_batches_equals_one_shot(cuts: list[int], pool_steps: bool) -> None:
    bounds = sorted({0, 37, *cuts})
    chunks = [slice(a, b) for a, b in itertools.pairwise(bounds)]
    expected = ONE_SHOT_POOLED if pool_steps else ONE_SHOT
    for a, c in zip(expected, _accumulate(chunks, pool_steps), strict=True):
        torch.testing.assert_close(a, c)


def test_one_shot_metrics_equal_the_pure_functions() -> None:
    traj, _, future, mask, *_ = ACCUMULATION_CASE
    torch.testing.assert_close(ONE_SHOT[0], M.rmse_per_step(traj[:, 0, :, :2], future, mask))
    nll = bivariate_gaussian_nll(traj[:, 0].double(), future.double(), sigma_min=0.5, rho_max=0.3)
    torch.testing.assert_close(ONE_SHOT_POOLED[1], nll[mask].mean())
    squared = ((traj[:, 0, :, :2] - future) ** 2).sum(dim=-1).double()
    torch.testing.assert_close(ONE_SHOT_POOLED[0], squared[mask].mean().sqrt())


def test_step_count_is_checked() -> None:
    metric = M.HorizonRMSE(num_steps=3)
    with pytest.raises(ValueError, match="3 future steps"):
        metric.update(
            torch.zeros(1, 2, 2), torch.zeros(1, 2, 2), torch.ones(1, 2, dtype=torch.bool)
        )


# --------------------------------------------------------------------------- modes


def _mode_batch(future: torch.Tensor, lat: list[int], lon: list[int]) -> SceneBatch:
    b, f = future.shape[:2]
    return SceneBatch(
        visual=torch.zeros(b, 1, 2, 4),
        context=torch.zeros(b, 1, 2, 2),
        step_mask=torch.ones(b, 1, 2, dtype=torch.bool),
        vehicle_mask=torch.ones(b, 1, dtype=torch.bool),
        grid_cell=torch.full((b, 1), 19),
        target_speed=torch.zeros(b),
        lat_onehot=torch.eye(3)[lat],
        lon_onehot=torch.eye(3)[lon],
        future=future,
        future_mask=torch.ones(b, f, dtype=torch.bool),
    )


def test_select_modes_by_hand() -> None:
    b, f = 2, 3
    future = torch.zeros(b, f, 2)
    means = torch.ones(b, 9, f, 2) * 10.0
    means[0, 4] = 0.0  # sample 0: mode 4 is exact
    means[1, 8] = 0.5  # sample 1: mode 8 is the closest
    log_probs = torch.full((b, 9), -10.0)
    log_probs[0, 2] = 0.0
    log_probs[1, 6] = 0.0
    pred = Prediction(_track(means), log_probs.log_softmax(dim=1))
    batch = _mode_batch(future, lat=[1, 2], lon=[0, 2])  # oracle: 1*3+0 = 3, 2*3+2 = 8
    assert select_modes(pred, batch, MOST_LIKELY).tolist() == [2, 6]
    assert select_modes(pred, batch, ORACLE).tolist() == [3, 8]
    assert select_modes(pred, batch, BEST_OF_9).tolist() == [4, 8]


@settings(max_examples=25)
@given(seed=st.integers(0, 2**31 - 1), known_steps=st.integers(1, 4))
def test_best_of_9_has_the_lowest_ade_of_every_sample(seed: int, known_steps: int) -> None:
    # guaranteed: per sample, the best-of-9 mode's ADE is the minimum over the modes, so no
    # larger than the most likely mode's or the oracle's (its RMSE per horizon is not bounded)
    g = torch.Generator().manual_seed(seed)
    b, f = 6, 4
    future = torch.randn(b, f, 2, generator=g) * 3
    pred = Prediction(
        _track(torch.randn(b, 9, f, 2, generator=g) * 3),
        torch.randn(b, 9, generator=g).log_softmax(dim=1),
    )
    lat, lon = torch.randint(0, 3, (b,), generator=g), torch.randint(0, 3, (b,), generator=g)
    batch = _mode_batch(future, lat=lat.tolist(), lon=lon.tolist())
    batch.future_mask[:, known_steps:] = False
    ade = M.mode_ade(pred.means, future, batch.future_mask)  # (B, 9)
    rows = torch.arange(b)
    best = ade[rows, select_modes(pred, batch, BEST_OF_9)]
    torch.testing.assert_close(best, ade.amin(dim=1))
    for other in (MOST_LIKELY, ORACLE):
        assert (best <= ade[rows, select_modes(pred, batch, other)]).all()


def test_single_mode_model_every_mode_is_zero() -> None:
    pred = Prediction(_track(torch.zeros(2, 1, 3, 2)), torch.zeros(2, 1))
    batch = _mode_batch(torch.zeros(2, 3, 2), lat=[0, 1], lon=[2, 2])
    for mode in (MOST_LIKELY, ORACLE, BEST_OF_9):
        assert select_modes(pred, batch, mode).tolist() == [0, 0]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("most-likely", ("most-likely",)),
        ("all", ("most-likely", "oracle", "best-of-9")),
        ("oracle,best-of-9", ("oracle", "best-of-9")),
    ],
)
def test_parse_modes(text: str, expected: tuple[str, ...]) -> None:
    assert parse_modes(text) == expected


def test_parse_modes_rejects_unknown() -> None:
    with pytest.raises(ConfigError, match="unknown evaluation mode"):
        parse_modes("best-of-6")


@pytest.mark.parametrize(("axis", "expected"), [(None, 5.0), (0, 3.0), (1, 4.0)])
def test_rmse_by_axis_by_hand(axis: int | None, expected: float) -> None:
    # a 3 m lateral and 4 m longitudinal miss: 5 m Euclidean, 3 m and 4 m by axis
    metric = M.HorizonRMSE(num_steps=1, axis=axis)
    metric.update(
        torch.tensor([[[3.0, 4.0]]]), torch.zeros(1, 1, 2), torch.ones(1, 1, dtype=torch.bool)
    )
    assert metric.compute().item() == pytest.approx(expected)


def test_rmse_axes_add_up_in_squares() -> None:
    g = torch.Generator().manual_seed(0)
    pred, future = torch.randn(7, 4, 2, generator=g), torch.randn(7, 4, 2, generator=g)
    mask = torch.rand(7, 4, generator=g) > 0.3
    total, lat, lon = (M.HorizonRMSE(4, axis=a) for a in (None, 0, 1))
    for metric in (total, lat, lon):
        metric.update(pred, future, mask)
    torch.testing.assert_close(lat.compute() ** 2 + lon.compute() ** 2, total.compute() ** 2)


def test_rmse_axis_must_be_lateral_or_longitudinal() -> None:
    with pytest.raises(ValueError, match="axis"):
        M.HorizonRMSE(num_steps=1, axis=2)


@pytest.mark.parametrize(
    ("lateral", "expected"),
    [
        ([0.0, 0.0, 0.0], 0.0),  # modes that agree
        ([-3.66, 0.0, 3.66], 3.66 * math.sqrt(2.0 / 3.0)),  # left, keep, right one lane apart
        ([1.0, 3.0], 1.0),  # two modes 2 m apart: sd 1 m (population)
        ([5.0], 0.0),  # one mode
    ],
)
def test_mode_spread_by_hand(lateral: list[float], expected: float) -> None:
    means = torch.zeros(1, len(lateral), 1, 2)
    means[0, :, 0, 0] = torch.tensor(lateral)
    means[0, :, 0, 1] = torch.arange(len(lateral), dtype=torch.float32) * 10.0  # other axis
    metric = M.ModeSpread(num_steps=1, axis=0)
    metric.update(means, torch.ones(1, 1, dtype=torch.bool))
    assert metric.compute().item() == pytest.approx(expected)


def test_mode_spread_averages_known_steps_over_samples() -> None:
    means = torch.zeros(3, 2, 2, 2)
    means[0, :, :, 0] = torch.tensor([[0.0, 0.0], [2.0, 4.0]])[:, :]  # spreads 1, 2 m
    means[1, :, :, 0] = torch.tensor([[0.0, 0.0], [6.0, 8.0]])  # 3, 4 m
    means[2, :, :, 0] = 1e6 * torch.tensor([[0.0, 0.0], [1.0, 1.0]])  # never known
    mask = torch.tensor([[True, True], [True, False], [False, False]])
    metric = M.ModeSpread(num_steps=2, axis=0)
    metric.update(means, mask)
    assert metric.compute().tolist() == pytest.approx([(1.0 + 3.0) / 2, 2.0])
    longitudinal = M.ModeSpread(num_steps=2, axis=1)
    longitudinal.update(means, mask)
    assert longitudinal.compute().tolist() == pytest.approx([0.0, 0.0])
    with pytest.raises(ValueError, match="axis"):
        M.ModeSpread(num_steps=1, axis=2)
