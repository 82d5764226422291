"""The result document of one evaluation: the figures per mode, the calibration figures and
:class:`EvaluationResult`, with its JSON form (NaN written as null).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hltp import __version__
from hltp.evaluation.calibration import IDEAL_COVERAGE, SIGMA_LEVELS
from hltp.io import write_json

FORMAT = "hltp-evaluation"
FORMAT_VERSION = 1

COVERAGE_OF: tuple[str, ...] = ("most_likely", "mixture")
"""Whose k-sigma regions the coverage scores: the most likely mode's Gaussian, the mixture."""


def _finite_or_none(values: Any) -> Any:
    """NaN / inf -> None (JSON has no NaN), recursively through lists and dicts."""
    if isinstance(values, float):
        return values if math.isfinite(values) else None
    if isinstance(values, (list, tuple)):
        return [_finite_or_none(v) for v in values]
    if isinstance(values, dict):
        return {k: _finite_or_none(v) for k, v in values.items()}
    return values


@dataclass
class ModeFigures:
    """The figures of one evaluation mode.

    Attributes:
        mode: one of :data:`~hltp.evaluation.modes.EVALUATION_MODES`.
        label: how the mode is named in print (oracle: labelled as the released code's protocol).
        uses_ground_truth: True where the future picks the mode (oracle, best-of-9).
        rmse_m: RMSE (m) at each horizon.
        rmse_avg_m: mean of ``rmse_m`` (the paper's AVG column).
        nll: mean NLL (nats, density per m^2) of the selected mode's Gaussian at each horizon.
        rmse_all_steps_m: RMSE (m) at every future step 1..F.
        rmse_lateral_m, rmse_longitudinal_m: RMSE (m) of the lateral (x) and the longitudinal
            (y) error alone at each horizon (their squares add up to ``rmse_m``'s).
        rmse_lane_change_m: RMSE (m) at each horizon over the samples whose ground-truth
            lateral maneuver is a lane change (NaN where there are none).
    """

    mode: str
    label: str
    uses_ground_truth: bool
    rmse_m: list[float]
    rmse_avg_m: float
    nll: list[float]
    rmse_all_steps_m: list[float]
    rmse_lateral_m: list[float] = field(default_factory=list)
    rmse_longitudinal_m: list[float] = field(default_factory=list)
    rmse_lane_change_m: list[float] = field(default_factory=list)


@dataclass
class CalibrationFigures:
    """Whether the predicted uncertainty means what it says (see :mod:`.calibration`).

    Attributes:
        coverage_1sigma, coverage_2sigma: share of truths inside the 1-sigma (2-sigma)
            region at each horizon, ``{"most_likely": [...], "mixture": [...]}``: the most
            likely mode's ellipse and the mixture's highest-density region of the same mass
            (ideal 0.393 and 0.865: ``coverage_ideal``).
        maneuver_ece: expected calibration error of the maneuver probabilities
            ``{"lateral", "longitudinal", "joint"}``, None for models without maneuver heads.
        maneuver_reliability: the reliability bins behind the ECE (count, mean confidence,
            accuracy per bin and kind), None likewise.
        coverage_ideal: the ideal shares, ``{"1sigma": 0.393, "2sigma": 0.865}``.
    """

    coverage_1sigma: dict[str, list[float]]
    coverage_2sigma: dict[str, list[float]]
    maneuver_ece: dict[str, float] | None
    maneuver_reliability: dict[str, dict[str, list[float]]] | None
    coverage_ideal: dict[str, float] = field(
        default_factory=lambda: {f"{k}sigma": IDEAL_COVERAGE[k] for k in SIGMA_LEVELS}
    )


@dataclass
class EvaluationResult:
    """Everything one evaluation run found; :meth:`to_dict` is the JSON document.

    Attributes:
        model: ``teacher``, ``student``, ``student-s``, ``cv``, ... (what was evaluated).
        checkpoint: the checkpoint file, or None for a baseline.
        split: the split evaluated (``test``, ``val``, ``train``).
        samples: number of samples in the split (all evaluated).
        history_steps: history steps the model saw.
        num_modes: M, modes the model predicts.
        dt_s: seconds per future step.
        horizons_s: horizons reported (s); ``horizon_steps`` their 1-based future steps.
        samples_at_horizon: samples whose ground truth is known at each horizon.
        modes: evaluation mode -> :class:`ModeFigures`, in the order evaluated.
        nll_mixture: mean NLL of the mixture of all modes at each horizon (nats per m^2).
        min_ade_m, min_fde_m: minADE / minFDE over the modes (m).
        miss_rate: share of samples whose minFDE exceeds ``miss_threshold_m``.
        maneuver_accuracy: ``{"lateral", "longitudinal", "joint"}``, None for models
            without maneuver heads.
        lane_change_samples: samples whose ground-truth lateral maneuver is a lane change
            (what each mode's ``rmse_lane_change_m`` is over).
        mode_spread_lateral_m: per horizon, the mean over samples of the standard deviation
            of the M modes' lateral means (m; :class:`~hltp.evaluation.metrics.ModeSpread`).
        calibration: coverage per horizon and maneuver ECE (:class:`CalibrationFigures`);
            written into the JSON's ``all_modes`` beside the maneuver accuracy.
        recalibration: the post-hoc parameters the model was evaluated with
            (:mod:`.recalibration`), None for the raw model.
        data: summary of the data (the sample cache's summary).
        hltp_version: the version that computed this.
    """

    model: str
    checkpoint: str | None
    split: str
    samples: int
    history_steps: int | None
    num_modes: int
    dt_s: float
    horizons_s: list[float]
    horizon_steps: list[int]
    samples_at_horizon: list[int]
    modes: dict[str, ModeFigures]
    nll_mixture: list[float]
    min_ade_m: float
    min_fde_m: float
    miss_rate: float
    miss_threshold_m: float
    maneuver_accuracy: dict[str, float] | None
    lane_change_samples: int = 0
    mode_spread_lateral_m: list[float] = field(default_factory=list)
    calibration: CalibrationFigures | None = None
    recalibration: dict[str, Any] | None = None
    data: dict[str, Any] = field(default_factory=dict)
    hltp_version: str = __version__

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (NaN written as null); see docs/evaluation.md for the schema."""
        body = asdict(self)
        results = body.pop("modes")
        data = body.pop("data")
        calibration = body.pop("calibration") or {}
        head = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "hltp_version": body.pop("hltp_version"),
        }
        mode_free = {
            k: body.pop(k)
            for k in (
                "nll_mixture",
                "min_ade_m",
                "min_fde_m",
                "miss_rate",
                "miss_threshold_m",
                "maneuver_accuracy",
                "lane_change_samples",
                "mode_spread_lateral_m",
            )
        }
        mode_free.update(calibration)
        document: dict[str, Any] = _finite_or_none(
            {
                **head,
                **body,
                "modes_evaluated": list(results),
                "results": results,
                "all_modes": mode_free,
                "data": data,
            }
        )
        return document

    def write_json(self, path: str | Path) -> Path:
        """Write :meth:`to_dict` to ``path`` atomically; returns the path."""
        write_json(path, self.to_dict())
        return Path(path)
