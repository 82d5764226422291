"""Reference predictors beside HLTP; each follows the model contract ``forward(batch) -> Prediction``.

* ``cv`` (:mod:`.constant_velocity`): constant velocity from the last two history steps;
  ``cv-speed`` the same from the target's speed now, straight along the road;
* ``cv-kalman``, ``cs-lstm``, ``mha-lstm`` (:mod:`.registry`): a Kalman-filtered constant
  velocity and two learned baselines.

``cv``, ``cv-speed`` and ``cv-kalman`` have nothing to train: :func:`build_baseline` makes them for
``hltp evaluate --baseline`` / ``hltp plot --baseline``. :func:`register_baselines` (called
by the model registry when it loads its plugins) adds all of them to
:data:`hltp.models.registry.MODELS`, so ``build_model("cv")`` works too.
"""

from __future__ import annotations

import functools

from torch import nn

from hltp.errors import ConfigError
from hltp.models.baselines.constant_velocity import ConstantVelocity

BASELINES: dict[str, str] = {
    "cv": "constant velocity from the last two history steps (fixed 1 m sigma)",
    "cv-speed": "constant velocity from the speed now, straight along the road (fixed 1 m sigma)",
    "cv-kalman": "constant velocity with a Kalman filter over the history (no trained parameters)",
}
"""Baselines that are evaluated as built (``--baseline NAME``) -> one line each."""


def build_baseline(name: str, *, history_steps: int = 16, future_steps: int = 25) -> nn.Module:
    """A baseline of :data:`BASELINES` for a view of ``history_steps`` and ``future_steps``.

    Raises:
        ConfigError: an unknown name.
    """
    if name == "cv":
        return ConstantVelocity(future_steps=future_steps)
    if name == "cv-speed":
        return ConstantVelocity(future_steps=future_steps, velocity="speed")
    if name == "cv-kalman":
        from hltp.models.baselines.kalman import build_kalman

        return build_kalman(history_steps=history_steps, future_steps=future_steps)
    raise ConfigError(f"unknown baseline '{name}'; baselines: {', '.join(BASELINES)}")


def register_baselines() -> list[str]:
    """Add ``cv``, ``cv-speed`` and the baselines of :mod:`.registry` to the model registry (names already
    there are left alone). Returns the names added."""
    from hltp.models.baselines.registry import register_baselines as register_others
    from hltp.models.registry import MODELS, register_model

    added = []
    if "cv" not in MODELS:
        register_model("cv", ConstantVelocity, BASELINES["cv"])
        added.append("cv")
    if "cv-speed" not in MODELS:
        register_model(
            "cv-speed",
            functools.partial(ConstantVelocity, velocity="speed"),
            BASELINES["cv-speed"],
        )
        added.append("cv-speed")
    return added + register_others()


__all__ = ["BASELINES", "ConstantVelocity", "build_baseline", "register_baselines"]
