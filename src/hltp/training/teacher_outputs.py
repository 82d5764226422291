"""Precomputed teacher outputs for distillation (``distill.teacher_outputs: precomputed``).

The student distils from a teacher that is frozen, in eval mode (no dropout, batch norm on its
running statistics) and run under ``no_grad`` on batches that are not augmented, so the
teacher's :class:`~hltp.models.output.Prediction` of a scene is the same number at every epoch.
Running the teacher on every batch (``online``) recomputes it each epoch, and the teacher's
forward is several times the cost of the student's whole training step. ``precomputed``
runs it once over the training split and looks the predictions up by
``SceneBatch.sample_index``: the same distillation targets for a fraction of the cost, and
the student's batches may then show it any view (the observation ablation trains a student on
the *initial* steps of the history while the teacher reads its recent 16).

The outputs are kept as ``<teacher checkpoint folder>/teacher-outputs/<split>-<key>/``, one
``.npy`` file per field, written into a temporary folder while the teacher runs and renamed into
place when complete (a read-only folder only costs the reuse). ``key`` hashes the teacher file's
bytes, the data's identity (:func:`~hltp.samples.cache.data_identity`), the split and the
teacher's view, so a retrained teacher, other data or another view never reuse stale numbers.
The files are memory-mapped, not loaded: ``N * M * F * 5`` float32 (9 modes, 25 steps: 4.5 kB
per scene, 180 MB for the I-80 piece's 40,000 training scenes, about 27 GB for all of NGSIM)
stay on disk and in the page cache, and each batch reads its own rows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hltp.models.output import Prediction

OUTPUTS_DIR = "teacher-outputs"


FIELDS: tuple[str, ...] = ("trajectories", "mode_log_probs", "lat_logits", "lon_logits")
"""The Prediction fields kept (the logits are absent for a single-mode teacher)."""


@dataclass
class TeacherOutputs:
    """The teacher's predictions of every scene of one split, indexed by sample index.

    Attributes (NumPy arrays, in memory or memory-mapped files):
        trajectories: (N, M, F, 5) float32, mu_x, mu_y (m), sigma_x, sigma_y (m), rho.
        mode_log_probs: (N, M) float32.
        lat_logits, lon_logits: (N, 3) float32, or None for a single-mode teacher.
    """

    trajectories: np.ndarray
    mode_log_probs: np.ndarray
    lat_logits: np.ndarray | None = None
    lon_logits: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.trajectories.shape[0])

    def lookup(self, sample_index: torch.Tensor | None, device: torch.device | str) -> Prediction:
        """The teacher's prediction of the scenes ``sample_index`` (B,), on ``device``.

        Raises:
            ValueError: no sample index (the batch does not come from a cache split) or an
                index out of range.
        """
        if sample_index is None:
            raise ValueError("precomputed teacher outputs need batches with sample_index")
        idx = sample_index.detach().cpu().numpy().astype(np.int64)
        if len(idx) and (int(idx.min()) < 0 or int(idx.max()) >= len(self)):
            raise ValueError(
                f"sample index out of range 0..{len(self) - 1} of the precomputed teacher outputs"
            )

        def take(array: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(array[idx])).to(device)

        return Prediction(
            trajectories=take(self.trajectories),
            mode_log_probs=take(self.mode_log_probs),
            lat_logits=None if self.lat_logits is None else take(self.lat_logits),
            lon_logits=None if self.lon_logits is None else take(self.lon_logits),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """The fields that are present, by name."""
        return {name: getattr(self, name) for name in FIELDS if getattr(self, name) is not None}


def compute_teacher_outputs(
    model: nn.Module,
    dataset: Any,
    *,
    batch_size: int = 512,
    progress: bool = False,
    out_dir: Path | None = None,
) -> TeacherOutputs:
    """Run ``model`` (in eval mode, no_grad, on its own device) over every scene of ``dataset``
    in order.

    Args:
        model: the teacher.
        dataset: a split seen through the teacher's view (``len`` and ``batch(indices)``).
        batch_size: scenes per forward pass.
        progress: show a progress bar (on a terminal only: redrawn bars would fill a log).
        out_dir: write the arrays as ``<field>.npy`` files there (memory-mapped) instead of
            keeping them in memory.

    Raises:
        ValueError: an empty dataset.
    """
    if len(dataset) == 0:
        raise ValueError("no scenes to compute teacher outputs for")
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    arrays: dict[str, np.ndarray] = {}
    starts: Iterable[int] = range(0, len(dataset), batch_size)
    if progress and sys.stderr.isatty():
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="teacher outputs", unit="batch")
    try:
        with torch.no_grad():
            for start in starts:
                stop = min(start + batch_size, len(dataset))
                out = model(dataset.batch(np.arange(start, stop, dtype=np.int64)).to(device))
                for name in FIELDS:
                    value = getattr(out, name)
                    if value is None:
                        continue
                    value = value.detach().to("cpu", torch.float32).numpy()
                    if name not in arrays:
                        shape = (len(dataset), *value.shape[1:])
                        arrays[name] = (
                            np.lib.format.open_memmap(
                                out_dir / f"{name}.npy", mode="w+", dtype=np.float32, shape=shape
                            )
                            if out_dir is not None
                            else np.empty(shape, np.float32)
                        )
                    arrays[name][start:stop] = value
    finally:
        model.train(was_training)
    for array in arrays.values():
        if isinstance(array, np.memmap):
            array.flush()
    return TeacherOutputs(**arrays)


def outputs_key(teacher_file: Path, data_summary: dict[str, Any], split: str, view: Any) -> str:
    """A 16-hex-digit hash of the teacher file's bytes, the data, the split and the view."""
    from hltp.samples.cache import data_identity

    digest = hashlib.sha256(Path(teacher_file).read_bytes())
    described = {
        "data": data_identity(data_summary),
        "split": split,
        "view": dataclasses.asdict(view),
    }
    digest.update(json.dumps(described, sort_keys=True, default=str).encode())
    return digest.hexdigest()[:16]


def read_outputs(folder: Path, expected: int) -> TeacherOutputs | None:
    """The outputs stored in ``folder`` (memory-mapped) if complete and of ``expected`` scenes,
    else None."""
    try:
        arrays = {
            name: np.load(folder / f"{name}.npy", mmap_mode="r")
            for name in FIELDS
            if (folder / f"{name}.npy").is_file()
        }
        outputs = TeacherOutputs(**arrays)
    except (OSError, ValueError, TypeError):
        return None
    consistent = all(len(a) == expected for a in arrays.values())
    return outputs if consistent and len(outputs) == expected else None


def load_or_compute(
    model: nn.Module,
    teacher_file: Path | None,
    dataset: Any,
    *,
    data_summary: dict[str, Any],
    split: str,
    view: Any,
    batch_size: int = 512,
    progress: bool = False,
) -> TeacherOutputs:
    """The teacher's outputs on ``dataset``: read from beside ``teacher_file`` when a matching
    folder is there, else computed into a temporary folder there and renamed into place for the
    next student (in memory when there is no teacher file or its folder is read-only).

    Args:
        model: the frozen teacher. teacher_file: its checkpoint (None: compute, keep in memory).
        dataset: the split through the teacher's view. data_summary: the cache's summary.
        split: the split's name. view: the teacher's :class:`~hltp.samples.views.HistoryView`.
    """
    if teacher_file is None or not Path(teacher_file).is_file():
        return compute_teacher_outputs(model, dataset, batch_size=batch_size, progress=progress)
    teacher_file = Path(teacher_file)
    dest = (
        teacher_file.parent
        / OUTPUTS_DIR
        / f"{split}-{outputs_key(teacher_file, data_summary, split, view)}"
    )
    stored = read_outputs(dest, len(dataset)) if dest.is_dir() else None
    if stored is not None:
        return stored
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    except OSError as exc:  # a read-only teacher folder: train on, just without the reuse
        warnings.warn(
            f"could not keep the teacher outputs beside {teacher_file}: {exc}", stacklevel=2
        )
        return compute_teacher_outputs(model, dataset, batch_size=batch_size, progress=progress)
    try:
        compute_teacher_outputs(
            model, dataset, batch_size=batch_size, progress=progress, out_dir=tmp
        )
        if dest.exists():  # an incomplete leftover, or another process was quicker
            finished = read_outputs(dest, len(dataset))
            if finished is not None:
                return finished
            shutil.rmtree(dest)
        os.replace(tmp, dest)
    finally:  # whatever happened, no temporary folder stays behind (after the rename: none)
        shutil.rmtree(tmp, ignore_errors=True)
    outputs = read_outputs(dest, len(dataset))
    if outputs is None:
        raise OSError(f"{dest}: the teacher outputs just written cannot be read back")
    return outputs
