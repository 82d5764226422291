"""Predict from raw recent tracks: :class:`Predictor` and its result :class:`ScenePrediction`.

``Predictor.load(checkpoint).predict(tracks)`` takes the recent tracks of one scene (a
DataFrame in the canonical schema of :mod:`hltp.tracks.schema`, or :class:`Tracks`) and
returns, for every vehicle present at the prediction frame (the last frame by default, or the
vehicles asked for), every mode's probability and future trajectory - Gaussian means,
sigmas and correlation per future step - in metres in the **road frame** (absolute: the
vehicle's position now added). A vehicle whose track is too short for the model's history,
has a gap there, or is absent, gets an error message of its own; the others are predicted.

Before the scenes are built the tracks go through the same gap policy as converted data
(:func:`hltp.tracks.gaps.handle_gaps`: gaps up to 0.5 s are filled linearly, longer ones
split the track), so a dropped frame or two does not stop a prediction.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from hltp import __version__
from hltp.errors import CheckpointError, ConfigError, InputError
from hltp.io import write_json
from hltp.models.output import Prediction
from hltp.samples.protocol import ProtocolConfig
from hltp.samples.views import HistoryView
from hltp.tracks.gaps import GapPolicy, handle_gaps
from hltp.tracks.schema import COLUMNS, RecordingMeta, Tracks, make_table
from hltp.tracks.validate import validate_tracks

DEFAULT_GAP_POLICY = GapPolicy()
"""The gap policy of converted data (:func:`hltp.tracks.gaps.handle_gaps`), by default."""

FORMAT = "hltp-prediction"
FORMAT_VERSION = 1

OPTIONAL_COLUMNS = ("segment", "length", "width", "vehicle_class", "interpolated")
"""Canonical columns a scene table may leave out (:func:`~hltp.tracks.schema.make_table`
fills their defaults)."""

_REQUIRED = tuple(c for c in COLUMNS if c not in OPTIONAL_COLUMNS)


def mode_name(index: int, num_modes: int = 9) -> str:
    """Name of mode ``index``: ``"keep_lane/brake"`` (index ``lat * 3 + lon``) of a 9-mode
    model, ``"single"`` for a single-mode one (see :meth:`Prediction.mode_name`)."""
    return Prediction.mode_name(index, num_modes)


def view_for_model(history_steps: int, meta: dict[str, Any] | None = None) -> HistoryView:
    """The history view a model was trained on: its history steps, and the rate and future
    length and the window of its training data (``meta["training"]["config"]["data"]``; 5 Hz,
    25 steps, recent if absent)."""
    data = ((meta or {}).get("training") or {}).get("config", {}).get("data", {}) or {}
    return HistoryView(
        steps=int(history_steps),
        rate_hz=float(data.get("rate_hz", 5.0)),
        future_steps=int(data.get("future_steps", 25)),
        window=str(data.get("window", "recent")),
    )


def protocol_for_model(meta: dict[str, Any] | None = None) -> ProtocolConfig:
    """The protocol of the model's training data (grid geometry), default if not recorded."""
    stored = ((meta or {}).get("data") or {}).get("protocol")
    if not stored:
        return ProtocolConfig()
    try:
        return ProtocolConfig.from_dict(stored)
    except (ConfigError, TypeError):
        return ProtocolConfig()


def infer_frame_rate(table: pd.DataFrame) -> float:
    """Frames per second from the ``frame`` and ``time`` columns (median over consecutive rows
    of the same vehicle).

    Raises:
        InputError: no two rows of a vehicle to measure it from, or a non-positive rate.
    """
    t = table.sort_values(["vehicle_id", "frame"], kind="stable")
    same = t["vehicle_id"].to_numpy()[1:] == t["vehicle_id"].to_numpy()[:-1]
    d_frame = np.diff(t["frame"].to_numpy(dtype=np.float64))[same]
    d_time = np.diff(t["time"].to_numpy(dtype=np.float64))[same]
    ok = d_time > 0
    if not ok.any():
        raise InputError(
            "cannot infer the frame rate: no vehicle has two rows with increasing time",
            field="time",
        )
    rate = float(np.median(d_frame[ok] / d_time[ok]))
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(
            f"frame rate inferred from frame / time is {rate}, expected > 0", field="time"
        )
    return float(np.round(rate, 6))


def tracks_from_frame(
    table: pd.DataFrame, frame_rate: float | None = None, lane_count: int | None = None
) -> Tracks:
    """Canonical :class:`Tracks` from a DataFrame with the canonical columns.

    Optional columns (segment, length, width, vehicle_class, interpolated) get their defaults,
    a missing ``recording_id`` is ``"scene"``; the recordings' metadata is made up from the
    rows (frame rate from frame / time unless given, lane count from the largest lane).

    Raises:
        InputError: a required column missing, or rows that fail the canonical validator.
    """
    if "recording_id" not in table.columns:
        table = table.assign(recording_id="scene")
    missing = [c for c in _REQUIRED if c not in table.columns]
    if missing:
        raise InputError(f"tracks table lacks the canonical columns {missing}", field=missing[0])
    canonical = make_table({c: table[c].to_numpy() for c in COLUMNS if c in table.columns})
    recordings = {}
    for rid, rows in canonical.groupby("recording_id", sort=True):
        rate = float(frame_rate) if frame_rate else infer_frame_rate(rows)
        lanes = int(lane_count) if lane_count else int(rows["lane"].max())
        recordings[str(rid)] = RecordingMeta(
            recording_id=str(rid), source="dataframe", frame_rate=rate, lane_count=max(lanes, 1)
        )
    tracks = Tracks(canonical, recordings)
    validate_tracks(tracks, file="tracks table")
    return tracks


@dataclass
class VehiclePrediction:
    """The prediction for one vehicle. ``M`` modes, ``F`` future steps; metres, road frame.

    Attributes:
        vehicle_id: the vehicle.
        position: (2,) its position now (x lateral, y longitudinal).
        probabilities: (M,) mode probabilities (sum 1).
        means: (M, F, 2) absolute predicted positions.
        sigmas: (M, F, 2) standard deviations of x and y.
        rho: (M, F) correlation of x and y.
        mode_names: M names (``lat/lon`` maneuvers, or ``single``).
    """

    vehicle_id: int
    position: np.ndarray
    probabilities: np.ndarray
    means: np.ndarray
    sigmas: np.ndarray
    rho: np.ndarray
    mode_names: list[str]

    @property
    def most_likely(self) -> int:
        """Index of the most probable mode (its name: :attr:`most_likely_name`)."""
        return int(np.argmax(self.probabilities))

    @property
    def most_likely_name(self) -> str:
        """Maneuver name of the most probable mode, e.g. ``"keep_lane/brake"``."""
        return self.mode_names[self.most_likely]

    @property
    def mode_probabilities(self) -> dict[str, float]:
        """``{maneuver name: probability}`` of every mode, most probable first."""
        order = np.argsort(-self.probabilities, kind="stable")
        return {self.mode_names[m]: float(self.probabilities[m]) for m in order}

    @property
    def most_likely_trajectory(self) -> np.ndarray:
        """(F, 2) mean positions of the most probable mode."""
        means: np.ndarray = self.means[self.most_likely]
        return means

    def to_dict(self) -> dict[str, Any]:
        """Plain data: position, most likely mode, and per mode name, probability and per step
        ``x, y, sigma_x, sigma_y, rho`` lists."""
        modes = [
            {
                "name": self.mode_names[m],
                "probability": float(self.probabilities[m]),
                "x_m": self.means[m, :, 0].tolist(),
                "y_m": self.means[m, :, 1].tolist(),
                "sigma_x_m": self.sigmas[m, :, 0].tolist(),
                "sigma_y_m": self.sigmas[m, :, 1].tolist(),
                "rho": self.rho[m].tolist(),
            }
            for m in range(len(self.probabilities))
        ]
        return {
            "vehicle_id": int(self.vehicle_id),
            "position_m": [float(v) for v in self.position],
            "most_likely_mode": self.mode_names[self.most_likely],
            "modes": modes,
        }


@dataclass
class ScenePrediction:
    """Predictions for the vehicles of one scene at one frame.

    Attributes:
        recording_id, frame, time_s: where and when "now" is.
        model: the model kind; ``checkpoint`` the file it came from (None for a baseline).
        history_steps, dt_s: the model's history length and the step period (s).
        horizons_s: (F,) seconds ahead of each future step.
        vehicles: one :class:`VehiclePrediction` per predicted vehicle, ascending id
            (or in the order asked for).
        errors: ``{vehicle_id: reason}`` for vehicles that could not be predicted (e.g. a
            track too short for the model's history); ``print(scene)`` lists them.
    """

    recording_id: str
    frame: int
    time_s: float
    model: str
    checkpoint: str | None
    history_steps: int
    dt_s: float
    horizons_s: list[float]
    vehicles: list[VehiclePrediction] = field(default_factory=list)
    errors: dict[int, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.vehicles)

    def __iter__(self) -> Iterator[VehiclePrediction]:
        return iter(self.vehicles)

    def __str__(self) -> str:
        return self.summary()

    def summary(self) -> str:
        """A few lines for people: each predicted vehicle's most likely maneuver and its
        probability, then the vehicles that were skipped (:attr:`errors`) and why."""
        lines = [
            f"{self.model} at frame {self.frame} of '{self.recording_id}': "
            f"{len(self.vehicles)} vehicle(s) predicted, {len(self.errors)} skipped"
        ]
        lines += [
            f"  vehicle {v.vehicle_id}: {v.most_likely_name} (p = {v.probabilities.max():.2f})"
            for v in self.vehicles
        ]
        lines += [
            f"  skipped vehicle {vid}: {reason}" for vid, reason in sorted(self.errors.items())
        ]
        return "\n".join(lines)

    def vehicle(self, vehicle_id: int) -> VehiclePrediction:
        """The prediction of ``vehicle_id`` (KeyError with its reason if it has none)."""
        for v in self.vehicles:
            if v.vehicle_id == int(vehicle_id):
                return v
        raise KeyError(self.errors.get(int(vehicle_id), f"vehicle {vehicle_id} not predicted"))

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (see docs/evaluation.md)."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "hltp_version": __version__,
            "model": self.model,
            "checkpoint": self.checkpoint,
            "recording_id": self.recording_id,
            "frame": int(self.frame),
            "time_s": float(self.time_s),
            "history_steps": int(self.history_steps),
            "dt_s": float(self.dt_s),
            "horizons_s": [float(h) for h in self.horizons_s],
            "frame_of_coordinates": (
                "road (x lateral, to the right; y longitudinal, driving direction), metres"
            ),
            "vehicles": [v.to_dict() for v in self.vehicles],
            "errors": [{"vehicle_id": int(k), "reason": r} for k, r in sorted(self.errors.items())],
        }

    def to_json(self, path: str | Path | None = None) -> str:
        """The JSON text; written atomically to ``path`` if given."""
        doc = self.to_dict()
        if path is not None:
            write_json(path, doc)
        return json.dumps(doc, indent=2)


class Predictor:
    """A trained model (or a baseline) ready to predict from raw tracks.

    Args:
        model: ``forward(SceneBatch) -> Prediction``.
        kind: the model kind (``teacher``, ``student``, ``cv``, ...), for the output.
        view: the history view the model reads.
        protocol: the protocol of its training data (grid geometry).
        checkpoint: where the model came from, for the output.
        gap_policy: gaps filled / split before scenes are built (None: use the tracks as given).
    """

    def __init__(
        self,
        model: nn.Module,
        *,
        kind: str,
        view: HistoryView,
        protocol: ProtocolConfig | None = None,
        checkpoint: str | Path | None = None,
        gap_policy: GapPolicy | None = DEFAULT_GAP_POLICY,
    ) -> None:
        self.model = model.eval()
        self.kind = kind
        self.view = view
        self.protocol = protocol or ProtocolConfig()
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.gap_policy = gap_policy

    @classmethod
    def load(
        cls,
        checkpoint: str | Path,
        *,
        device: str | torch.device = "cpu",
        compiled: str | Path | None = None,
    ) -> Predictor:
        """Load a checkpoint (or a run directory's best) safely; see
        :func:`hltp.training.checkpoint.load_model`.

        Args:
            checkpoint: the checkpoint (its history view and protocol, and the weights).
            device: where the eager model runs.
            compiled: an AOTInductor package of the same student
                (:func:`hltp.models.compiled.compile_student`, ``hltp export``) to predict
                with instead of the eager model, on the CPU; its weights must be the
                checkpoint's.

        Raises:
            CheckpointError: missing, corrupt, or another model version; a package whose
                weights are not the checkpoint's.
        """
        from hltp.training.checkpoint import load_model

        loaded = load_model(checkpoint, device=device)
        model = loaded.model
        if compiled is not None:
            from hltp.models.compiled import (
                CompiledStudentModel,
                load_compiled,
                weights_fingerprint,
            )

            package = load_compiled(compiled)
            if package.weights_sha256 != weights_fingerprint(loaded.model):
                raise CheckpointError(
                    f"{compiled}: compiled from other weights than {loaded.path or checkpoint}; "
                    "export this checkpoint again (hltp export)"
                )
            model = CompiledStudentModel(package)
        return cls(
            model,
            kind=loaded.kind,
            view=view_for_model(loaded.history_steps, loaded.meta),
            protocol=protocol_for_model(loaded.meta),
            checkpoint=loaded.path or checkpoint,
        )

    @property
    def device(self) -> torch.device:
        return next((p.device for p in self.model.parameters()), torch.device("cpu"))

    def _scene_tracks(self, tracks: pd.DataFrame | Tracks, recording_id: str | None) -> Tracks:
        if isinstance(tracks, pd.DataFrame):
            tracks = tracks_from_frame(tracks)
        elif not isinstance(tracks, Tracks):
            raise ConfigError(
                f"tracks must be a DataFrame or hltp Tracks, got {type(tracks).__name__}"
            )
        ids = sorted(tracks.recordings) if tracks.recordings else []
        present = sorted(set(tracks.table["recording_id"].astype(str).unique()))
        if recording_id is None:
            if len(present) != 1:
                raise ConfigError(
                    f"the tracks hold {len(present)} recordings ({', '.join(present[:5])}); "
                    "say which with recording_id"
                )
            recording_id = present[0]
        elif recording_id not in ids:
            raise ConfigError(
                f"recording '{recording_id}' is not in the tracks; recordings: {', '.join(ids)}"
            )
        scene = tracks.recording(recording_id)
        if self.gap_policy is not None:
            scene, _ = handle_gaps(scene, self.gap_policy)
        return scene

    @torch.no_grad()
    def predict(
        self,
        tracks: pd.DataFrame | Tracks,
        at_frame: int | None = None,
        vehicle_ids: list[int] | None = None,
        recording_id: str | None = None,
    ) -> ScenePrediction:
        """Predict every vehicle present at ``at_frame`` (default: the last frame), or those asked.

        Args:
            tracks: recent canonical tracks of one scene (DataFrame or :class:`Tracks`); rows
                after ``at_frame`` are not used.
            at_frame: the frame to predict from.
            vehicle_ids: the vehicles to predict (default: all present at ``at_frame``).
            recording_id: which recording, if ``tracks`` holds several.

        Returns:
            A :class:`ScenePrediction`; vehicles that cannot be predicted are in its ``errors``.

        Raises:
            InputError: malformed tracks, or no vehicle at all at ``at_frame``.
            ConfigError: several recordings and no ``recording_id``; a view that does not fit
                the tracks' frame rate.
        """
        from hltp.samples.scenes import build_scenes

        scene = self._scene_tracks(tracks, recording_id)
        table = scene.table
        rid = str(table["recording_id"].iat[0])
        frames = table["frame"].to_numpy()
        frame = int(frames.max()) if at_frame is None else int(at_frame)
        now = table[table["frame"] == frame]
        if now.empty:
            raise InputError(
                f"no vehicle at frame {frame}; the tracks of '{rid}' cover frames "
                f"{int(frames.min())}..{int(frames.max())}",
                field="frame",
            )
        ids = None if vehicle_ids is None else [int(v) for v in vehicle_ids]
        batch, predicted_ids, errors = build_scenes(scene, frame, ids, self.view, self.protocol)
        result = ScenePrediction(
            recording_id=rid,
            frame=frame,
            time_s=float(now["time"].iat[0]),
            model=self.kind,
            checkpoint=self.checkpoint,
            history_steps=self.view.steps,
            dt_s=self.view.dt,
            horizons_s=[round(float(k) / self.view.rate_hz, 9) for k in self.view.future_offsets()],
            errors={int(k): v for k, v in errors.items()},
        )
        if not predicted_ids:
            return result
        pred = self.model(batch.to(self.device))
        traj = pred.trajectories.double().cpu().numpy()  # (B, M, F, 5)
        probs = pred.mode_log_probs.double().exp().cpu().numpy()  # (B, M)
        position = (
            now.set_index("vehicle_id").loc[predicted_ids, ["x", "y"]].to_numpy(dtype=np.float64)
        )
        names = [mode_name(m, traj.shape[1]) for m in range(traj.shape[1])]
        for k, vid in enumerate(predicted_ids):
            result.vehicles.append(
                VehiclePrediction(
                    vehicle_id=int(vid),
                    position=position[k],
                    probabilities=probs[k],
                    means=traj[k, :, :, :2] + position[k],
                    sigmas=traj[k, :, :, 2:4],
                    rho=traj[k, :, :, 4],
                    mode_names=names,
                )
            )
        return result
