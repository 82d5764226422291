"""A finished run continued under a higher ceiling or a longer patience, not trained afresh.

``trainer.epochs`` (the ceiling) and ``trainer.patience`` are part of a run's fingerprint
(:mod:`hltp.experiments.runs`), so an experiment re-run with ``--set trainer.epochs=100`` would
otherwise train every model from the start. Neither setting changes anything before the run
stops: the cosine cycles (``optim.restart_epochs``), the loss phases
(``loss.pretrain_epochs``), the data order and the random state do not depend on them. So the
run of the new settings *is* the earlier run up to the epoch where that one stopped, and then
more epochs: it is obtained by copying the earlier run and continuing it from its last
checkpoint (``hltp train --resume``), which restores the optimiser, the schedule, the
early-stopping count and the best score (docs/training.md, section 6).

The earlier run qualifies when it is finished, of the same variant and seed, and its config,
data and teacher are the new run's except for those two settings, and when

* its patience is not longer than the new one (else the new run could have stopped sooner);
* it trained no more epochs than the new ceiling;
* it stopped at its ceiling or by its patience (not by ``trainer.max_steps`` or
  ``trainer.max_time_min``, which the new run shares).

It is then continued (:attr:`Continuation.finished` False), or, where the new settings would
have stopped it where it stopped (the same patience used up, or the new ceiling reached),
copied as it is.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hltp.training.run_status import effective_patience, stop_rule

EXTENDED_FIELDS = ("epochs", "patience")
"""The ``trainer`` fields an earlier run may differ in."""


@dataclass(frozen=True)
class Continuation:
    """An earlier run that gives the new one.

    Attributes:
        source: the earlier run's directory.
        epochs_trained: the epochs it trained.
        finished: True when the new settings stop where it stopped (copy, nothing to train).
    """

    source: Path
    epochs_trained: int
    finished: bool


def continuation_kind(
    old: dict[str, Any], new: dict[str, Any], epochs_trained: int, epochs_without_improvement: int
) -> str | None:
    """How an earlier run with ``trainer`` settings ``old`` gives the run of ``new``.

    Args:
        old, new: the two runs' ``trainer`` sections (``epochs``, ``patience``, ...).
        epochs_trained: epochs the earlier run trained.
        epochs_without_improvement: its early-stopping count when it stopped.

    Returns:
        ``"resume"`` (continue it), ``"finished"`` (it is the new run as it is) or None (it
        does not give the new run).
    """
    old_patience, new_patience = effective_patience(old), effective_patience(new)
    if new_patience < old_patience or epochs_trained > int(new["epochs"]):
        return None
    if stop_rule(old, epochs_trained, epochs_without_improvement) is None:
        return None  # max_steps or max_time stopped it; the new run would stop there too
    if epochs_trained >= int(new["epochs"]) or epochs_without_improvement >= new_patience:
        return "finished"
    return "resume"


def _without_extended(config_dict: dict[str, Any]) -> dict[str, Any]:
    trainer = {k: v for k, v in config_dict["trainer"].items() if k not in EXTENDED_FIELDS}
    return {**config_dict, "trainer": trainer}


def find_continuation(
    variant_dir: Path,
    seed: int,
    config_dict: dict[str, Any],
    data_summary: dict[str, Any],
    teacher_fp: str | None,
    done_name: str,
) -> Continuation | None:
    """The finished run under ``variant_dir`` that gives the run of ``config_dict``, if any
    (the one that trained the most epochs where several do).

    A candidate's own fingerprint, recomputed with this data and this teacher, must equal the
    one it recorded when it finished: that proves it saw the same data and the same teacher.
    Unreadable candidates are skipped.
    """
    from hltp.errors import CheckpointError, ConfigError
    from hltp.experiments.fingerprints import fingerprint
    from hltp.training.config import load_config, to_dict
    from hltp.training.run_dir import CKPT_DIR, CONFIG_NAME, LAST_CKPT, training_progress

    wanted = fingerprint(_without_extended(config_dict), data_summary, teacher_fp)
    best: Continuation | None = None
    for run_dir in sorted(variant_dir.glob(f"seed{seed}-*")):
        try:
            recorded = json.loads((run_dir / done_name).read_text())["fingerprint"]
            earlier = to_dict(load_config(run_dir / CONFIG_NAME))
            progress = training_progress(run_dir / CKPT_DIR / LAST_CKPT)
        except (OSError, ValueError, KeyError, TypeError, ConfigError, CheckpointError):
            continue
        if fingerprint(earlier, data_summary, teacher_fp) != recorded:
            continue  # other data, another teacher, or a config edited since
        if fingerprint(_without_extended(earlier), data_summary, teacher_fp) != wanted:
            continue
        kind = continuation_kind(earlier["trainer"], config_dict["trainer"], *progress)
        if kind is None or (best is not None and best.epochs_trained >= progress[0]):
            continue
        best = Continuation(run_dir, progress[0], finished=kind == "finished")
    return best
