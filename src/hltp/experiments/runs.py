"""Train a variant once per (config, data): a fingerprinted run folder that later runs reuse.

``OUT/runs/<variant>/seed<k>-<fingerprint>/`` is an ordinary ``hltp train`` run directory
plus ``experiment-run.json`` (written when training finished). The fingerprint is a hash of
the resolved training config (with the data path replaced by the cache's summary and the
teacher's path by the teacher run's fingerprint), so:

* same config, same data -> the finished run is reused (no training);
* an interrupted run (no ``experiment-run.json``) continues from ``checkpoints/last.ckpt``,
  or starts again when it had not written one yet;
* only a higher ``trainer.epochs`` or a longer ``trainer.patience`` -> the finished run of the
  lower one is copied and continued (:mod:`hltp.experiments.extension`);
* anything else changed -> another folder, trained afresh.

A teacher trained elsewhere can stand in for the experiment's own (``--teacher CKPT``,
:func:`given_teacher`): it is not trained, every seed's students distil from it, and its
fingerprint is the hash of the checkpoint file, so the students of another teacher file are
other runs.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hltp.errors import ConfigError
from hltp.experiments.extension import find_continuation
from hltp.experiments.fingerprints import fingerprint
from hltp.experiments.run_lock import run_lock
from hltp.experiments.specs import TEACHER, Variant
from hltp.io import write_text
from hltp.training.run_dir import CONTINUED_NAME, PARTIAL_SUFFIX

DONE_NAME = "experiment-run.json"
QUICK_OVERRIDES: tuple[str, ...] = (
    "data.batch_size=16",
    "data.eval_batch_size=64",
    "trainer.limit_train_batches=3",
    "trainer.limit_val_batches=1",
    "trainer.epochs=2",
    "loss.pretrain_epochs=1",
    "optim.restart_epochs=1",
    "trainer.log_every_n_steps=1",
)
"""``--quick``: two epochs of three batches of 16 scenes (a smoke run, numbers meaningless)."""

QUICK_TEACHER_OVERRIDES: tuple[str, ...] = (
    "model.overrides.embed_size=32",
    "model.overrides.transformer_ff=64",
    "model.overrides.surround_channels=[8, 16]",
    "model.overrides.transformer_heads=2",
)
"""``--quick``: a small teacher (a smoke run only)."""


@dataclass(frozen=True)
class Schedule:
    """How long to train.

    Attributes:
        quick: the smoke-run settings (:data:`QUICK_OVERRIDES`).
        epochs: epochs of every trained model (None: the config's 16).
        teacher_epochs: epochs of the teachers (None: ``epochs``).
        teacher_fraction: share of each teacher epoch trained (``trainer.limit_train_batches``;
            None: all of it). Two half epochs give the teacher both phases (MSE, then NLL) for
            the cost of one epoch.
        accelerator: ``cpu``, ``gpu`` or ``auto``.
        settings: ``--set`` strings applied to every trained model (after the schedule's).
        teacher_settings: ``--set`` strings applied to the teachers only (after ``settings``).
    """

    quick: bool = False
    epochs: int | None = None
    teacher_epochs: int | None = None
    teacher_fraction: float | None = None
    accelerator: str = "auto"
    settings: tuple[str, ...] = ()
    teacher_settings: tuple[str, ...] = ()

    def overrides(self, kind: str) -> list[str]:
        """``--set`` strings for a model of ``kind``. With ``epochs`` N the MSE pre-training
        and the first cosine cycle last ``max(1, N // 4)`` epochs (4 of the default 16)."""
        out = list(QUICK_OVERRIDES) if self.quick else []
        if self.quick and kind == "teacher":
            out += QUICK_TEACHER_OVERRIDES
        epochs = self.teacher_epochs if kind == "teacher" and self.teacher_epochs else self.epochs
        if epochs is not None:
            phase = max(1, epochs // 4)
            out += [
                f"trainer.epochs={epochs}",
                f"loss.pretrain_epochs={phase}",
                f"optim.restart_epochs={phase}",
            ]
        if kind == "teacher" and self.teacher_fraction is not None and not self.quick:
            out.append(f"trainer.limit_train_batches={self.teacher_fraction}")
        out += [f"trainer.accelerator={self.accelerator}", "trainer.progress_bar=false"]
        out += self.settings
        if kind == "teacher":
            out += self.teacher_settings
        return out


@dataclass(frozen=True)
class TrainedRun:
    """A finished training run of a variant and seed.

    Attributes:
        variant: the variant. seed: its seed.
        run_dir: the run directory. checkpoint: its ``best.safetensors``.
        fingerprint: the hash of its config and data. reused: True when it was not trained now.
    """

    variant: Variant
    seed: int
    run_dir: Path
    checkpoint: Path
    fingerprint: str
    reused: bool


def train_or_reuse(
    variant: Variant,
    seed: int,
    *,
    cache_dir: Path,
    data_summary: dict[str, Any],
    runs_root: Path,
    schedule: Schedule,
    teacher: TrainedRun | None = None,
    report: Callable[[str], None] | None = None,
) -> TrainedRun:
    """The finished run of ``variant`` with ``seed``: reused, resumed or trained now.

    ``report`` gets one line saying which, before the work starts (e.g. for a log).

    Raises:
        ConfigError, CacheError, CheckpointError: from the training.
    """
    from hltp.training.config import resolve_config, to_dict
    from hltp.training.trainer import CKPT_DIR, LAST_CKPT, resume, train

    flags: dict[str, Any] = {
        "data.cache": str(cache_dir),
        "seed": seed,
        "ablation": variant.ablation,
    }
    if teacher is not None:
        flags["distill.teacher"] = str(teacher.checkpoint)
    config = resolve_config(
        kind=variant.kind,
        overrides=[*variant.overrides, *schedule.overrides(variant.kind)],
        flags=flags,
    )
    fp = fingerprint(to_dict(config), data_summary, teacher.fingerprint if teacher else None)
    run_dir = runs_root / variant.name / f"seed{seed}-{fp[:10]}"
    done = run_dir / DONE_NAME
    best = run_dir / "best.safetensors"
    say = report or (lambda line: None)
    what = f"{variant.name} seed {seed}"
    if done.is_file() and best.is_file():
        say(f"{what}: reused {run_dir}")
        return TrainedRun(variant, seed, run_dir, best, fp, reused=True)
    with run_lock(run_dir, on_wait=say):  # one process trains it; another may have finished it
        if done.is_file() and best.is_file():
            say(f"{what}: reused {run_dir}, trained meanwhile by another process")
            return TrainedRun(variant, seed, run_dir, best, fp, reused=True)
        record: dict[str, Any] = {"variant": variant.name, "seed": seed, "fingerprint": fp}
        if (run_dir / CKPT_DIR / LAST_CKPT).is_file():
            if (run_dir / CONTINUED_NAME).is_file():  # a continuation interrupted: still one
                record["continued_from"] = (run_dir / CONTINUED_NAME).read_text().strip()
            say(f"{what}: resuming the interrupted run {run_dir}")
            resume(run_dir)
        else:
            if run_dir.exists():  # an attempt that stopped before its first checkpoint
                shutil.rmtree(run_dir)
            teacher_fp = teacher.fingerprint if teacher else None
            earlier = find_continuation(
                runs_root / variant.name, seed, to_dict(config), data_summary, teacher_fp, DONE_NAME
            )
            if earlier is None:
                say(f"{what}: training {run_dir}")
                train(config, run_dir)
            else:
                record["continued_from"] = earlier.source.name
                source = f"{earlier.source} ({earlier.epochs_trained} epochs)"
                if earlier.finished:  # its marker goes in with the copy: nothing left to resume
                    say(f"{what}: copied from {source}, which stopped where these settings stop")
                    _copy_run(earlier.source, run_dir, config, done=record)
                    return TrainedRun(variant, seed, run_dir, best, fp, reused=False)
                say(f"{what}: continuing {source} with the new ceiling or patience")
                _copy_run(earlier.source, run_dir, config, done=None)
                resume(run_dir)
        write_text(done, json.dumps(record, indent=2) + "\n")
        return TrainedRun(variant, seed, run_dir, best, fp, reused=False)


def _copy_run(source: Path, run_dir: Path, config: Any, *, done: dict[str, Any] | None) -> None:
    """Copy the run ``source`` to ``run_dir`` with ``config`` as its saved config (and the
    finished marker ``done``), all at once: a copy interrupted half-way leaves nothing. A
    teacher's precomputed outputs are copied only with a finished run (a continued teacher
    gets another best checkpoint, which they do not belong to)."""
    from hltp.training.config import save_config
    from hltp.training.run_dir import CONFIG_NAME
    from hltp.training.teacher_outputs import OUTPUTS_DIR

    partial = run_dir.with_name(f".{run_dir.name}{PARTIAL_SUFFIX}")
    shutil.rmtree(partial, ignore_errors=True)
    skipped = (DONE_NAME,) if done is not None else (DONE_NAME, OUTPUTS_DIR)
    shutil.copytree(source, partial, ignore=shutil.ignore_patterns(*skipped))
    save_config(config, partial / CONFIG_NAME)
    write_text(partial / CONTINUED_NAME, source.name + "\n")
    if done is not None:
        write_text(partial / DONE_NAME, json.dumps(done, indent=2) + "\n")
    partial.rename(run_dir)


def given_teacher(path: str | Path) -> TrainedRun:
    """A trained teacher checkpoint (or run directory) as the experiment's teacher run.

    The run's seed is -1 (it stands for every seed) and ``reused`` is True; its fingerprint
    is the first 16 hex digits of the file's SHA-256.

    Raises:
        CheckpointError: not found, or not a readable hltp checkpoint.
        ConfigError: the checkpoint is not a teacher's.
    """
    from hltp.training.checkpoint import read_header, resolve_checkpoint_path

    checkpoint = resolve_checkpoint_path(path)
    kind = read_header(checkpoint).get("kind")
    if kind != TEACHER.kind:
        raise ConfigError(
            f"--teacher {path}: a {kind} checkpoint; the students distil from a teacher's "
            "(hltp train teacher ... writes one as RUN/best.safetensors)"
        )
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()[:16]
    return TrainedRun(TEACHER, -1, checkpoint.parent, checkpoint, digest, reused=True)
