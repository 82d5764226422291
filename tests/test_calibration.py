"""Calibration metrics (coverage, maneuver ECE), the post-hoc fix and their place in evaluate."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import pytest
import torch
from torch import nn

from _training_cache import make_cache
from hltp.cli.main import main
from hltp.evaluation.calibration import (
    IDEAL_COVERAGE,
    EllipseCoverage,
    ManeuverCalibration,
    MixtureCoverage,
    gaussian_points,
    mahalanobis_sq,
    mixture_hdr_mass,
    mixture_log_density,
    standard_normal_points,
)
from hltp.evaluation.evaluate import EvaluationOptions, evaluate
from hltp.evaluation.recalibration import (
    RecalibratedModel,
    Recalibration,
    fit_recalibration,
    minimise_log_scalar,
)
from hltp.models.common import mode_log_probs
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch

F = 25
SIGMA = (1.5, 0.8)  # true scatter of the truths around the predicted mean (m)
RHO = 0.4


def _correlated_noise(n: int, steps: int, seed: int) -> torch.Tensor:
    """(n, steps, 2) draws of N(0, Sigma) with the SIGMA / RHO above."""
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n, steps, 2, generator=g, dtype=torch.float64)
    sx, sy = SIGMA
    x = sx * z[..., 0]
    y = sy * (RHO * z[..., 0] + math.sqrt(1 - RHO**2) * z[..., 1])
    return torch.stack([x, y], dim=-1)


def _track(n: int, steps: int, scale: float = 1.0) -> torch.Tensor:
    """(n, steps, 5) zero-mean Gaussians with the true sigmas times ``scale``."""
    track = torch.zeros(n, steps, 5, dtype=torch.float64)
    track[..., 2], track[..., 3], track[..., 4] = SIGMA[0] * scale, SIGMA[1] * scale, RHO
    return track


def test_mahalanobis_by_hand() -> None:
    track = torch.tensor([[1.0, 2.0, 2.0, 1.0, 0.0]], dtype=torch.float64)
    assert mahalanobis_sq(track, torch.tensor([[3.0, 3.0]])).item() == pytest.approx(2.0)


@pytest.mark.parametrize(("scale", "expected_k1"), [(1.0, IDEAL_COVERAGE[1]), (0.5, None)])
def test_ellipse_coverage_of_true_and_overconfident_gaussians(
    scale: float, expected_k1: float | None
) -> None:
    n = 40_000
    truth = _correlated_noise(n, 2, seed=0)
    metric = EllipseCoverage(2)
    metric.update(_track(n, 2, scale), truth, torch.ones(n, 2, dtype=torch.bool))
    shares = metric.compute()
    if expected_k1 is None:  # sigma halved: inside the k-ellipse iff true d^2 <= k^2 / 4
        expected = [1 - math.exp(-0.5 * k * k / 4) for k in (1, 2)]
    else:
        expected = [IDEAL_COVERAGE[1], IDEAL_COVERAGE[2]]
    for k in range(2):
        assert shares[k].tolist() == pytest.approx([expected[k]] * 2, abs=0.01)


def test_mixture_coverage_is_ideal_for_truths_drawn_from_the_mixture() -> None:
    n, m = 6000, 3
    g = torch.Generator().manual_seed(1)
    weights = torch.tensor([0.6, 0.3, 0.1], dtype=torch.float64)
    means = torch.tensor([[0.0, 0.0], [3.0, 4.0], [-2.0, 8.0]], dtype=torch.float64)
    mode = torch.multinomial(weights, n, replacement=True, generator=g)
    truth = (means[mode] + _correlated_noise(n, 1, seed=2)[:, 0])[:, None]  # (n, 1, 2)
    traj = _track(n, 1)[:, None].repeat(1, m, 1, 1)
    traj[..., :2] = means[None, :, None, :]
    log_w = weights.log()[None].expand(n, m)
    metric = MixtureCoverage(1)
    metric.update(traj, log_w, truth, torch.ones(n, 1, dtype=torch.bool))
    shares = metric.compute()[:, 0].tolist()
    assert shares == pytest.approx([IDEAL_COVERAGE[1], IDEAL_COVERAGE[2]], abs=0.02)
    # a mixture of one Gaussian is scored by its ellipse, exactly
    one = MixtureCoverage(1)
    ellipse = EllipseCoverage(1)
    mask = torch.ones(n, 1, dtype=torch.bool)
    one.update(traj[:, :1], torch.zeros(n, 1), truth, mask)
    ellipse.update(traj[:, 0], truth, mask)
    assert torch.equal(one.compute(), ellipse.compute())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hdr_mass_matches_the_log_density_definition(seed: int) -> None:
    """The batched quadratic-form mass equals the mass computed from the log densities
    (:func:`mixture_log_density`, in float64) on random 9-mode mixtures with positions up to
    100 m and sigmas from 5 cm: the same points are above the truth's density."""
    g = torch.Generator().manual_seed(seed)
    b, m, h = 400, 9, 5
    means = torch.randn(b, m, h, 2, generator=g) * torch.tensor([1.0, 30.0]) + torch.tensor(
        [0.0, 60.0]
    )
    sigmas = torch.rand(b, m, h, 2, generator=g) * 3.0 + 0.05
    rho = (torch.rand(b, m, h, 1, generator=g) * 2.0 - 1.0) * 0.95
    traj = torch.cat([means, sigmas, rho], dim=-1)
    log_w = torch.log_softmax(torch.randn(b, m, generator=g) * 3.0, dim=1)
    truth = means[:, 0] + torch.randn(b, h, 2, generator=g) * sigmas[:, 0]
    normals = standard_normal_points()
    mass = mixture_hdr_mass(traj, log_w, truth, normals.float())
    t64, w64 = traj.double(), log_w.double()
    points = gaussian_points(t64, normals).permute(0, 2, 1, 3, 4).reshape(b, h, -1, 2)
    log_p = mixture_log_density(t64, w64, points).reshape(b, h, m, -1)
    log_truth = mixture_log_density(t64, w64, truth.double()[:, :, None])
    above = (log_p > log_truth[..., None]).double().mean(dim=-1)
    reference = (above * w64.exp()[:, None, :]).sum(dim=-1)
    assert mass.shape == (b, h)
    # a point whose density ties the truth's to float32 rounding may flip: a few in 1000
    assert (mass.double() - reference).abs().mean().item() < 1e-3
    for level in IDEAL_COVERAGE.values():
        assert ((mass.double() <= level) != (reference <= level)).double().mean().item() <= 3e-3


def test_masked_steps_are_not_counted() -> None:
    truth = torch.zeros(2, 1, 2, dtype=torch.float64)
    truth[1] = 100.0  # far outside, but unknown
    metric = EllipseCoverage(1)
    metric.update(_track(2, 1), truth, torch.tensor([[True], [False]]))
    assert metric.compute()[:, 0].tolist() == [1.0, 1.0]


def test_maneuver_ece_by_hand() -> None:
    # lateral: confidence 0.8 for class 0 on 4 samples, 2 of them right -> |0.5 - 0.8| = 0.3
    p = torch.tensor([0.8, 0.1, 0.1]).log()
    logits = p.expand(4, 3)
    lat_true = torch.eye(3)[[0, 0, 1, 2]]
    lon_true = torch.eye(3)[[0, 0, 0, 0]]  # all right at 0.8 -> |1 - 0.8| = 0.2
    metric = ManeuverCalibration()
    metric.update(logits, logits, lat_true, lon_true)
    ece = metric.as_dict()
    assert ece["lateral"] == pytest.approx(0.3)
    assert ece["longitudinal"] == pytest.approx(0.2)
    assert ece["joint"] == pytest.approx(abs(0.5 - 0.64))  # confidence 0.8 * 0.8, 2 of 4 right
    bins = metric.reliability()["lateral"]
    assert bins["count"][8] == 4
    assert bins["accuracy"][8] == pytest.approx(0.5)


def test_minimise_log_scalar_finds_the_minimum() -> None:
    assert minimise_log_scalar(lambda s: (math.log(s) - math.log(2.5)) ** 2) == pytest.approx(
        2.5, rel=1e-3
    )


class _Noise:
    """A split whose truths scatter around 0 as N(0, Sigma) and whose maneuvers are drawn
    from the probabilities p_true (lateral class 0 with 0.7, else 1)."""

    def __init__(self, n: int, seed: int) -> None:
        g = torch.Generator().manual_seed(seed + 100)
        self.future = _correlated_noise(n, F, seed).float()
        self.lat = (torch.rand(n, generator=g) > 0.7).long()
        self.lon = (torch.rand(n, generator=g) > 0.7).long()

    def __len__(self) -> int:
        return len(self.lat)

    def batch(self, indices: Sequence[int]) -> SceneBatch:
        idx = torch.tensor(list(indices))
        b = len(idx)
        return SceneBatch(
            visual=torch.zeros(b, 1, 2, 4),
            context=torch.zeros(b, 1, 2, 2),
            step_mask=torch.ones(b, 1, 2, dtype=torch.bool),
            vehicle_mask=torch.ones(b, 1, dtype=torch.bool),
            grid_cell=torch.full((b, 1), 19),
            target_speed=torch.zeros(b),
            lat_onehot=torch.eye(3)[self.lat[idx]],
            lon_onehot=torch.eye(3)[self.lon[idx]],
            future=self.future[idx],
            future_mask=torch.ones(b, F, dtype=torch.bool),
            dt=0.2,
            sample_index=idx,
        )


class _Overconfident(nn.Module):
    """9 equal modes at 0 with half the true sigmas; maneuver logits 3x too sharp."""

    def __init__(self) -> None:
        super().__init__()
        self.anchor = nn.Parameter(torch.zeros(()))

    def forward(self, batch: SceneBatch) -> Prediction:
        b = batch.batch_size
        traj = _track(b, F, 0.5).float()[:, None].repeat(1, 9, 1, 1)
        logits = 3.0 * torch.tensor([0.7, 0.3, 1e-6]).log().expand(b, 3)
        return Prediction(traj, mode_log_probs(logits, logits), logits, logits.clone())


def test_recalibration_restores_coverage_and_keeps_the_means() -> None:
    model = _Overconfident()
    fitted = fit_recalibration(model, _Noise(3000, seed=3), split="val")
    assert fitted.lateral_temperature == pytest.approx(3.0, rel=0.1)
    assert fitted.longitudinal_temperature == pytest.approx(3.0, rel=0.1)
    assert fitted.sigma_scale == pytest.approx([2.0] * F, rel=0.06)
    test = _Noise(3000, seed=4)
    before = evaluate(model, test)
    after = evaluate(RecalibratedModel(model, fitted), test)
    assert after.modes["most-likely"].rmse_m == before.modes["most-likely"].rmse_m
    assert before.calibration.coverage_1sigma["most_likely"][0] < 0.2
    for level, ideal in ((1, IDEAL_COVERAGE[1]), (2, IDEAL_COVERAGE[2])):
        shares = getattr(after.calibration, f"coverage_{level}sigma")
        assert shares["most_likely"] == pytest.approx([ideal] * 5, abs=0.03)
        assert shares["mixture"] == pytest.approx([ideal] * 5, abs=0.03)
    assert after.calibration.maneuver_ece["lateral"] < 0.03
    assert before.calibration.maneuver_ece["lateral"] > 0.2


def test_recalibration_refuses_other_step_counts() -> None:
    fix = Recalibration(1.0, 1.0, [1.0] * 10, "val", 1)
    with pytest.raises(Exception, match="10 sigma scales"):
        RecalibratedModel(_Overconfident(), fix)(_Noise(2, 0).batch([0, 1]))


def test_evaluation_json_has_the_calibration_keys(tmp_path: Path) -> None:
    result = evaluate(
        _Overconfident(), _Noise(50, seed=5), options=EvaluationOptions(batch_size=16)
    )
    doc = json.loads(result.write_json(tmp_path / "e.json").read_text())
    figures = doc["all_modes"]
    for key in ("coverage_1sigma", "coverage_2sigma"):
        assert set(figures[key]) == {"most_likely", "mixture"}
        assert len(figures[key]["most_likely"]) == 5
    assert set(figures["maneuver_ece"]) == {"lateral", "longitudinal", "joint"}
    assert figures["coverage_ideal"]["1sigma"] == pytest.approx(0.3935, abs=1e-4)


@pytest.fixture(scope="module")
def student_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A tiny cache and an (untrained, seeded) student checkpoint."""
    from hltp.models.registry import build_model
    from hltp.samples import SampleCache
    from hltp.training.checkpoint import save_checkpoint

    cache = make_cache(tmp_path_factory.mktemp("calibration"))
    ckpt = save_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "student.safetensors",
        build_model("student", seed=2),
        kind="student",
        config={},
        history_steps=8,
        meta={"data": {"protocol": SampleCache.open(cache).summary["protocol"]}},
    )
    return cache, ckpt


def test_cli_recalibrate_writes_before_after_and_figure(
    student_run: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    cache, ckpt = student_run
    out, fig = tmp_path / "cal.json", tmp_path / "rel.png"
    args = ["evaluate", "--checkpoint", str(ckpt), "--baseline", "cv", "--data", str(cache)]
    args += ["--recalibrate", "--reliability", str(fig), "--json", str(out), "--no-progress"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "student+recalibrated" in printed
    assert "maneuver ECE" in printed
    docs = json.loads(out.read_text())["evaluations"]
    assert [d["model"] for d in docs] == ["student", "student+recalibrated", "cv"]
    assert docs[0]["recalibration"] is None
    fix = docs[1]["recalibration"]
    assert fix["fitted_on"] == "val"
    assert len(fix["sigma_scale"]) == 25
    assert (
        docs[1]["results"]["most-likely"]["rmse_m"] == docs[0]["results"]["most-likely"]["rmse_m"]
    )
    assert fig.stat().st_size > 10_000


def test_cli_recalibrate_refuses_the_fitting_split(
    student_run: tuple[Path, Path], capsys: pytest.CaptureFixture
) -> None:
    cache, ckpt = student_run
    args = ["evaluate", "--checkpoint", str(ckpt), "--data", str(cache), "--split", "val"]
    code = main([*args, "--recalibrate", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert "fitted on the 'val' split" in err
