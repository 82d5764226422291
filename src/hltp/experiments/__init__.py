"""The paper's experiments as commands (``hltp experiment NAME``): see :mod:`.runner`.

:data:`EXPERIMENTS` is :data:`.runner.EXPERIMENTS` with the experiments of their own modules
added here (they import the runner, so the runner cannot import them):
``distillation`` (:mod:`.distillation`), ``parametrisation`` (:mod:`.parametrisation`) and
``robustness`` (:mod:`.robustness`).
"""

from hltp.experiments.distillation import distillation
from hltp.experiments.parametrisation import parametrisation
from hltp.experiments.robustness import robustness
from hltp.experiments.runner import EXPERIMENTS, run_experiment
from hltp.experiments.runs import Schedule

EXPERIMENTS.setdefault("distillation", distillation)
EXPERIMENTS.setdefault("parametrisation", parametrisation)
EXPERIMENTS.setdefault("robustness", robustness)

__all__ = ["EXPERIMENTS", "Schedule", "run_experiment"]
