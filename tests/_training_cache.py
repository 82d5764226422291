"""A tiny synthetic highway, its sample cache, and random scene batches for the training tests
(no SUMO needed).

Three 3.5 m lanes, 10 Hz, 36 s; vehicles at spread-out speeds, some braking or accelerating,
some changing lane with a 3 s lateral ramp. Everything follows from the seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hltp.samples import ProtocolConfig, prepare_samples
from hltp.samples.batch import SceneBatch
from hltp.tracks.schema import RecordingMeta, Tracks, make_table
from hltp.tracks.store import write_tracks

LANE_WIDTH = 3.5
FRAME_RATE = 10.0

QUICK_TRAIN_FLAGS = [
    "--batch-size",
    "16",
    "--epochs",
    "1",
    "--no-progress",
    "--accelerator",
    "cpu",
    "--set",
    "trainer.limit_train_batches=2",
    "--set",
    "trainer.limit_val_batches=1",
    "--set",
    "data.eval_batch_size=32",
    "--set",
    "loss.pretrain_epochs=0",
]
"""``hltp train`` flags for a seconds-long run: one epoch of two batches of 16, NLL from the start."""
TINY_TEACHER_FLAGS = [
    "--set",
    "model.overrides.embed_size=32",
    "--set",
    "model.overrides.transformer_ff=64",
    "--set",
    "model.overrides.surround_channels=[8, 16]",
    "--set",
    "model.overrides.transformer_heads=2",
]
"""``hltp train teacher`` overrides for a small teacher (a smoke run only)."""


def quick_experiment_args(
    name: str, cache: Path, out: Path, *extra: str, seeds: str = "0"
) -> list[str]:
    """``hltp experiment NAME`` arguments for a smoke run (``--quick``) on the CPU."""
    return [
        "experiment",
        name,
        "--data",
        str(cache),
        "--out",
        str(out),
        "--quick",
        "--seeds",
        seeds,
        "--accelerator",
        "cpu",
        *extra,
    ]


def synthetic_tracks(seed: int = 0, vehicles: int = 45, seconds: float = 36.0) -> Tracks:
    """A small 3-lane recording with lane changes, braking and accelerating vehicles."""
    rng = np.random.default_rng(seed)
    frames = np.arange(int(seconds * FRAME_RATE))
    t = frames / FRAME_RATE
    columns: dict[str, list[np.ndarray]] = {
        k: [] for k in ("vehicle_id", "frame", "time", "x", "y", "speed", "acceleration", "lane")
    }
    for vid in range(1, vehicles + 1):
        lane0 = int(rng.integers(1, 4))
        v0 = rng.uniform(18.0, 30.0)
        accel = rng.choice([0.0, 0.0, -0.8, 0.6])
        speed = np.clip(v0 + accel * t, 5.0, 40.0)
        y = rng.uniform(0.0, 150.0) + np.concatenate([[0.0], np.cumsum(speed[:-1]) / FRAME_RATE])
        lane = np.full(len(t), lane0, dtype=np.int16)
        x = (lane0 - 0.5) * LANE_WIDTH + rng.normal(0.0, 0.05, len(t))
        if rng.random() < 0.5:  # a lane change at a random time, 3 s ramp
            target = lane0 + (1 if lane0 < 3 and (lane0 == 1 or rng.random() < 0.5) else -1)
            t_mid = rng.uniform(10.0, 26.0)
            ramp = np.clip((t - (t_mid - 1.5)) / 3.0, 0.0, 1.0)
            x = x + ramp * (target - lane0) * LANE_WIDTH
            lane = np.where(t >= t_mid, target, lane0).astype(np.int16)
        columns["vehicle_id"].append(np.full(len(t), vid))
        columns["frame"].append(frames)
        columns["time"].append(t)
        columns["x"].append(x)
        columns["y"].append(y)
        columns["speed"].append(speed)
        columns["acceleration"].append(np.gradient(speed, 1.0 / FRAME_RATE))
        columns["lane"].append(lane)
    data = {k: np.concatenate(v) for k, v in columns.items()}
    data["recording_id"] = "synthetic"
    data["vehicle_class"] = np.full(len(data["frame"]), "car", dtype=object)
    meta = RecordingMeta(
        recording_id="synthetic",
        source="synthetic",
        frame_rate=FRAME_RATE,
        lane_count=3,
        lane_width=LANE_WIDTH,
        lane_boundaries=[0.0, LANE_WIDTH, 2 * LANE_WIDTH, 3 * LANE_WIDTH],
    )
    return Tracks(make_table(data), {"synthetic": meta})


def make_cache(root: Path, *, seed: int = 0, stride: int = 10, vehicles: int = 45) -> Path:
    """Write the synthetic tracks and prepare a cache under ``root``; returns the cache dir."""
    root.mkdir(parents=True, exist_ok=True)
    tracks_path = write_tracks(synthetic_tracks(seed, vehicles), root / "tracks.parquet")
    cache = root / "cache"
    prepare_samples([tracks_path], cache, ProtocolConfig(stride=stride, split_seed=seed))
    return cache


def random_batch(batch: int = 3, neighbours: int = 4, steps: int = 16, seed: int = 0) -> SceneBatch:
    """A SceneBatch of random features (what a model and the losses need), seeded."""
    g = torch.Generator().manual_seed(seed)
    slots = neighbours + 1
    vehicle_mask = torch.ones(batch, slots, dtype=torch.bool)
    vehicle_mask[0, -1] = False  # one padding slot
    cells = torch.stack([torch.randperm(19, generator=g)[:neighbours] for _ in range(batch)])
    grid_cell = torch.cat([torch.full((batch, 1), 19), cells], dim=1)
    grid_cell[0, -1] = -1
    return SceneBatch(
        visual=torch.randn(batch, slots, steps, 4, generator=g),
        context=torch.randn(batch, slots, steps, 2, generator=g) * 0.1,
        step_mask=torch.ones(batch, slots, steps, dtype=torch.bool),
        vehicle_mask=vehicle_mask,
        grid_cell=grid_cell,
        target_speed=torch.full((batch,), 15.0),
        lat_onehot=torch.eye(3)[torch.arange(batch) % 3],
        lon_onehot=torch.eye(3)[(torch.arange(batch) + 1) % 3],
        future=torch.randn(batch, 25, 2, generator=g),
        future_mask=torch.ones(batch, 25, dtype=torch.bool),
    )
