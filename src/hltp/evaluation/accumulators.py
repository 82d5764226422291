"""Accumulate one evaluation's metrics batch by batch (:class:`Accumulators`) and turn them
into the figures of the result (:func:`mode_figures`, :func:`calibration_figures`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchmetrics import Metric

from hltp.evaluation.calibration import (
    SIGMA_LEVELS,
    EllipseCoverage,
    ManeuverCalibration,
    MixtureCoverage,
)
from hltp.evaluation.metrics import (
    GaussianNLL,
    HorizonRMSE,
    ManeuverAccuracy,
    MinADE,
    MinFDE,
    MissRate,
    MixtureNLL,
    ModeSpread,
)
from hltp.evaluation.modes import MODE_LABELS, MOST_LIKELY, select_modes
from hltp.evaluation.result import COVERAGE_OF, CalibrationFigures, ModeFigures
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch
from hltp.samples.labels import LAT_KEEP


class Accumulators:
    """The metric objects of one evaluation, created once the step count is known.

    Args:
        future_steps: F, future steps of the data.
        scored_steps: 0-based future steps of the horizons (where coverage is scored).
        modes: evaluation modes.
        miss_threshold_m: the miss-rate threshold (m).
        with_maneuvers: the model has maneuver heads (accuracy and ECE are kept).
    """

    def __init__(
        self,
        future_steps: int,
        scored_steps: list[int],
        modes: Sequence[str],
        miss_threshold_m: float,
        with_maneuvers: bool,
    ) -> None:
        self.rmse = {m: HorizonRMSE(future_steps) for m in modes}
        self.rmse_axes = {
            m: (HorizonRMSE(future_steps, axis=0), HorizonRMSE(future_steps, axis=1)) for m in modes
        }
        self.nll = {m: GaussianNLL(future_steps) for m in modes}
        # the samples whose ground-truth lateral maneuver is a lane change (left or right)
        self.rmse_lane_change = {m: HorizonRMSE(future_steps) for m in modes}
        self.lane_change_samples = 0
        self.spread_lateral = ModeSpread(future_steps, axis=0)
        self.mixture = MixtureNLL(future_steps)
        self.min_ade, self.min_fde = MinADE(), MinFDE()
        self.miss = MissRate(miss_threshold_m)
        self.maneuvers = ManeuverAccuracy() if with_maneuvers else None
        self.scored = list(scored_steps)
        self.coverage: dict[str, Metric] = {
            "most_likely": EllipseCoverage(len(self.scored)),
            "mixture": MixtureCoverage(len(self.scored)),
        }
        self.maneuver_calibration = ManeuverCalibration() if with_maneuvers else None
        self.known = torch.zeros(future_steps, dtype=torch.long)

    def metrics(self) -> list[Metric]:
        """Every metric object (those that exist)."""
        out: list[Metric] = [
            *self.rmse.values(),
            *self.nll.values(),
            *(axis for pair in self.rmse_axes.values() for axis in pair),
            *self.rmse_lane_change.values(),
            self.spread_lateral,
            *self.coverage.values(),
            self.mixture,
            self.min_ade,
            self.min_fde,
            self.miss,
        ]
        out += [m for m in (self.maneuvers, self.maneuver_calibration) if m is not None]
        return out

    def to(self, device: str | torch.device) -> None:
        """Keep every metric's state on ``device`` (where the model runs)."""
        for metric in self.metrics():
            metric.to(device)

    def update(self, pred: Prediction, batch: SceneBatch) -> None:
        future, mask = batch.future, batch.future_mask
        changing = batch.lat_onehot.argmax(dim=1) != LAT_KEEP  # (B,)
        self.lane_change_samples += int(changing.sum())
        for mode in self.rmse:
            track = pred.select(select_modes(pred, batch, mode))  # (B, F, 5)
            self.rmse[mode].update(track[..., :2], future, mask)
            self.rmse_lane_change[mode].update(track[..., :2], future, mask & changing[:, None])
            for axis in self.rmse_axes[mode]:
                axis.update(track[..., :2], future, mask)
            self.nll[mode].update(track, future, mask)
        self.mixture.update(pred.trajectories, pred.mode_log_probs, future, mask)
        self.spread_lateral.update(pred.means, mask)
        for metric in (self.min_ade, self.min_fde, self.miss):
            metric.update(pred.means, future, mask)
        at = self.scored
        self.coverage["most_likely"].update(pred.most_likely()[:, at], future[:, at], mask[:, at])
        self.coverage["mixture"].update(
            pred.trajectories[:, :, at], pred.mode_log_probs, future[:, at], mask[:, at]
        )
        lat, lon = pred.lat_logits, pred.lon_logits
        if self.maneuvers is not None and self.maneuver_calibration is not None:
            assert lat is not None  # the heads exist: checked when the metrics were made
            assert lon is not None
            self.maneuvers.update(lat, lon, batch.lat_onehot, batch.lon_onehot)
            self.maneuver_calibration.update(lat, lon, batch.lat_onehot, batch.lon_onehot)
        self.known += mask.sum(dim=0).cpu()


def mode_figures(acc: Accumulators, mode: str, at: list[int]) -> ModeFigures:
    """The figures of one evaluation mode at the horizon steps ``at`` (0-based)."""
    rmse_all = acc.rmse[mode].compute().cpu()
    rmse_h = rmse_all[at].tolist()
    return ModeFigures(
        mode=mode,
        label=MODE_LABELS[mode],
        uses_ground_truth=mode != MOST_LIKELY,
        rmse_m=rmse_h,
        rmse_avg_m=float(sum(rmse_h) / len(rmse_h)),
        nll=acc.nll[mode].compute().cpu()[at].tolist(),
        rmse_all_steps_m=rmse_all.tolist(),
        rmse_lateral_m=acc.rmse_axes[mode][0].compute().cpu()[at].tolist(),
        rmse_longitudinal_m=acc.rmse_axes[mode][1].compute().cpu()[at].tolist(),
        rmse_lane_change_m=acc.rmse_lane_change[mode].compute().cpu()[at].tolist(),
    )


def calibration_figures(acc: Accumulators) -> CalibrationFigures:
    """Coverage per horizon (most likely mode, mixture) and the maneuver ECE."""
    shares = {name: acc.coverage[name].compute().cpu() for name in COVERAGE_OF}
    per_level = {
        k: {name: shares[name][i].tolist() for name in COVERAGE_OF}
        for i, k in enumerate(SIGMA_LEVELS)
    }
    cal = acc.maneuver_calibration
    return CalibrationFigures(
        coverage_1sigma=per_level[1],
        coverage_2sigma=per_level[2],
        maneuver_ece=None if cal is None else cal.as_dict(),
        maneuver_reliability=None if cal is None else cal.reliability(),
    )
