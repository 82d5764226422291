"""The fingerprint of a training run: which config on which data (and which teacher).

Experiment runs are kept by it (:mod:`hltp.experiments.runs`) and an earlier run is matched by
it (:mod:`hltp.experiments.extension`). The data path is replaced by the cache's identity
(counts, splits, protocol, source files by name and sha256), the teacher's path by the
teacher run's fingerprint, and the progress-bar switch is left out: moving the data or the runs
does not change a fingerprint, any setting that changes the training does. A setting added
after runs were made is left out while it holds its neutral value (``NEUTRAL_SETTINGS``), so
those runs keep their fingerprints and are still found.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from hltp.samples.cache import data_identity

NEUTRAL_SETTINGS: dict[tuple[str, str], Any] = {
    ("optim", "restart_warmup_epochs"): 0.0,
}
"""(section, key) -> the value at which a later-added setting trains exactly as before it
existed; left out of the fingerprint while it holds that value."""


def fingerprint(
    config_dict: dict[str, Any], data_summary: dict[str, Any], teacher_fp: str | None
) -> str:
    """A 16-hex-digit hash of a training config on some data (see the module docstring)."""
    config = json.loads(json.dumps(config_dict, default=str))
    config["data"] = {**config["data"], "cache": None}
    config["distill"] = {**config["distill"], "teacher": teacher_fp}
    config["trainer"] = {**config["trainer"], "progress_bar": None}
    for (section, key), neutral in NEUTRAL_SETTINGS.items():
        if key in config.get(section, {}) and config[section][key] == neutral:
            config[section] = {k: v for k, v in config[section].items() if k != key}
    text = json.dumps(
        {"config": config, "data": data_identity(data_summary)}, sort_keys=True, default=str
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]
