"""The figures of docs/results, "Transfer to US-101": how two sample caches differ, and why a
student trained on one picks the wrong longitudinal maneuver on the other.

Usage::

    python docs/results/transfer_diagnostics.py --source i80c --target us101c \\
        [--checkpoint RUN/best.safetensors ...]

Prints, for the source cache's train split and the target cache's test split (the target at
its last history step): the speed percentiles and the share above 10 m/s, the lateral
position steps, the position steps against the speed channel, the accelerations and the
longitudinal labels. Then, per checkpoint, on the target's test split: the confusion of the
predicted longitudinal maneuver, the most likely mode's 5 s offset along the road from
``cv-speed`` (mean and sd), and the 5 s RMSE and predicted keep-speed share with the inputs as
they are and with every acceleration of S set to 0 (a diagnostic intervention, not a method),
the latter also on the source's test split.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable

import numpy as np
import torch

from hltp.inference.predictor import view_for_model
from hltp.samples.batch import SceneBatch
from hltp.samples.cache import SampleCache
from hltp.samples.dataset import SampleDataset
from hltp.training.checkpoint import load_model

CHUNK = 512


def quantiles(values: np.ndarray, qs: tuple[float, ...]) -> str:
    return " / ".join(f"{v:.2f}" for v in np.quantile(values, qs))


def input_statistics(cache_dir: str, split: str) -> None:
    ds = SampleDataset.from_cache(SampleCache.open(cache_dir), split)
    b = ds.batch(np.arange(len(ds)))
    step_s = b.dt
    target = b.visual[:, 0].numpy()  # (B, T, 4)
    seen = b.step_mask[:, 0].numpy()
    pairs = seen[:, 1:] & seen[:, :-1]
    lateral_steps = np.abs(np.diff(target[..., 0], axis=1))[pairs]
    step_speed = np.diff(target[..., 1], axis=1) / step_s
    speed_gap = np.abs(step_speed - target[:, 1:, 2])[pairs]
    lon = np.bincount(b.lon_onehot.argmax(1).numpy(), minlength=3) / len(ds)
    print(f"{cache_dir} / {split}: {len(ds)} samples")
    print(f"  speed now, 5/50/95 %: {quantiles(target[:, -1, 2], (0.05, 0.5, 0.95))} m/s")
    print(f"  share above 10 m/s: {100 * (target[:, -1, 2] > 10).mean():.1f} %")
    print(
        f"  lateral steps, 50/90/99 %: {quantiles(lateral_steps, (0.5, 0.9, 0.99))} m "
        f"({100 * (lateral_steps == 0).mean():.1f} % exactly 0)"
    )
    print(
        f"  position step / {step_s:g} s - speed, 50/90/99 %: "
        f"{quantiles(speed_gap, (0.5, 0.9, 0.99))} m/s"
    )
    accel = np.abs(target[..., 3][seen])
    print(f"  |acceleration|, 50/90/99 %: {quantiles(accel, (0.5, 0.9, 0.99))} m/s^2")
    print(
        f"  longitudinal labels keep / brake / accelerate: {' / '.join(f'{100 * x:.0f}' for x in lon)} %"
    )


def zero_accelerations(batch: SceneBatch) -> SceneBatch:
    visual = batch.visual.clone()
    visual[..., 3] = 0.0
    return dataclasses.replace(batch, visual=visual)


def run_model(
    model: torch.nn.Module, ds: SampleDataset, edit: Callable[[SceneBatch], SceneBatch]
) -> dict[str, np.ndarray]:
    out: dict[str, list[torch.Tensor]] = {k: [] for k in ("err5", "lon", "lon_true", "offset")}
    with torch.inference_mode():
        for start in range(0, len(ds), CHUNK):
            batch = edit(ds.batch(np.arange(start, min(start + CHUNK, len(ds)))))
            prediction = model(batch)
            means = prediction.most_likely()[..., :2]
            out["err5"].append(((means - batch.future) ** 2).sum(-1)[:, -1])
            out["lon"].append(prediction.lon_logits.argmax(1))
            out["lon_true"].append(batch.lon_onehot.argmax(1))
            speed_now = batch.visual[:, 0, -1, 2]
            out["offset"].append(means[:, -1, 1] - speed_now * batch.dt * means.shape[1])
    return {k: torch.cat(v).numpy() for k, v in out.items()}


def model_diagnostics(checkpoint: str, source: str, target: str) -> None:
    loaded = load_model(checkpoint)
    model = loaded.model.eval()
    view = view_for_model(loaded.history_steps, loaded.meta)
    print(f"\n{checkpoint}")
    for cache_dir in (target, source):
        ds = SampleDataset.from_cache(SampleCache.open(cache_dir), "test", view)
        plain = run_model(model, ds, lambda b: b)
        zeroed = run_model(model, ds, zero_accelerations)
        if cache_dir == target:
            confusion = np.zeros((3, 3), dtype=int)
            np.add.at(confusion, (plain["lon_true"], plain["lon"]), 1)
            print(f"  {cache_dir}: longitudinal confusion (rows truth keep/brake/accelerate):")
            for row in confusion:
                print("    " + " ".join(f"{n:6d}" for n in row))
            offset = plain["offset"]
            print(
                f"  5 s offset along the road from cv-speed: mean {offset.mean():.2f} m, sd {offset.std():.2f} m"
            )
        for name, r in (("as is", plain), ("accelerations 0", zeroed)):
            print(
                f"  {cache_dir} test, {name}: RMSE 5 s {np.sqrt(r['err5'].mean()):.2f} m, "
                f"predicted keep-speed {100 * (r['lon'] == 0).mean():.1f} %"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", required=True, help="the cache the models were trained on")
    parser.add_argument("--target", required=True, help="the cache they are tested on")
    parser.add_argument("--checkpoint", action="append", default=[])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    input_statistics(args.source, "train")
    input_statistics(args.target, "test")
    for checkpoint in args.checkpoint:
        model_diagnostics(checkpoint, args.source, args.target)


if __name__ == "__main__":
    main()
