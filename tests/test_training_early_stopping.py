"""Early stopping counted in the final training phase only (FinalPhaseEarlyStopping)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch.trainer.states import TrainerFn

from hltp.training.callbacks import FinalPhaseEarlyStopping
from hltp.training.config import MONITOR


class _Strategy:
    def reduce_boolean_decision(self, decision: bool, all: bool = True) -> bool:
        return decision


def _validate(
    stopper: FinalPhaseEarlyStopping, curve: list[float], first_epoch: int = 0
) -> int | None:
    """Feed one validation value per epoch from ``first_epoch`` on (later: a resumed run);
    returns the epoch the run stops after (or None)."""
    trainer = SimpleNamespace(
        state=SimpleNamespace(fn=TrainerFn.FITTING),
        sanity_checking=False,
        fast_dev_run=False,
        should_stop=False,
        callback_metrics={},
        strategy=_Strategy(),
        current_epoch=0,
    )
    for epoch, value in enumerate(curve):
        if epoch < first_epoch:
            continue
        trainer.current_epoch = epoch
        trainer.callback_metrics = {MONITOR: torch.tensor(value)}
        stopper.on_validation_end(trainer, None)  # type: ignore[arg-type]
        if trainer.should_stop:
            return epoch
    return None


# MSE phase improving to 2.0, then the switch to NLL raises the RMSE before it falls again
SWITCH_CURVE = [2.3, 2.1, 2.0, 2.2, 2.15, 2.05, 1.95, 1.96, 1.97, 1.98]


def test_the_rise_after_the_switch_does_not_stop_the_run() -> None:
    plain = FinalPhaseEarlyStopping(MONITOR, patience=2, mode="min", start_epoch=0)
    assert _validate(plain, SWITCH_CURVE) == 4  # counted from the start: stops in the rise
    phased = FinalPhaseEarlyStopping(MONITOR, patience=2, mode="min", start_epoch=3)
    # the NLL phase's own best is 1.95 at epoch 6; two validations without improvement -> 8
    assert _validate(phased, SWITCH_CURVE) == 8


@pytest.mark.parametrize(("start", "stop"), [(0, 2), (3, 5)])
def test_a_flat_phase_stops_after_patience(start: int, stop: int) -> None:
    """Flat at 2.0 for three epochs, then flat at 1.0: counted from the start the first
    plateau stops the run; counted from epoch 3 the second one does."""
    stopper = FinalPhaseEarlyStopping(MONITOR, patience=2, mode="min", start_epoch=start)
    assert _validate(stopper, [2.0] * 3 + [1.0] * 4) == stop


def test_the_phase_state_survives_a_resume() -> None:
    stopper = FinalPhaseEarlyStopping(MONITOR, patience=2, mode="min", start_epoch=1)
    _validate(stopper, [2.0, 1.5, 1.6])
    restored = FinalPhaseEarlyStopping(MONITOR, patience=2, mode="min", start_epoch=1)
    restored.load_state_dict(stopper.state_dict())
    assert restored.counting and restored.wait_count == stopper.wait_count == 1
    assert float(restored.best_score) == pytest.approx(1.5)


def test_a_resume_keeps_the_configured_patience() -> None:
    """The checkpoint's patience (2, spent) does not override a longer configured one (4)."""
    stopper = FinalPhaseEarlyStopping(MONITOR, patience=2, mode="min", start_epoch=0)
    assert _validate(stopper, [1.0, 1.1, 1.2]) == 2
    longer = FinalPhaseEarlyStopping(MONITOR, patience=4, mode="min", start_epoch=0)
    longer.load_state_dict(stopper.state_dict())
    assert longer.patience == 4 and longer.wait_count == 2 and longer.counting
    # two more validations without improvement reach the new patience, not the first one
    assert _validate(longer, [1.0, 1.1, 1.2, 1.3, 1.4], first_epoch=3) == 4
