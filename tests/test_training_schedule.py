"""The learning-rate schedule: cosine cycles with warm restarts and an optional warm-up."""

from __future__ import annotations

import math

import pytest
import torch

from hltp.experiments.fingerprints import fingerprint
from hltp.training.config import resolve_config, to_dict
from hltp.training.schedule import build_scheduler, cycle_position, warm_restart_rate


@pytest.mark.parametrize(
    ("step", "first", "mult", "expected"),
    [
        (0, 4, 1, (0, 4)),
        (3, 4, 1, (3, 4)),
        (4, 4, 1, (0, 4)),
        (9, 4, 1, (1, 4)),
        (3, 4, 2, (3, 4)),
        (4, 4, 2, (0, 8)),  # cycles of 4, 8, 16 steps start at 0, 4, 12
        (11, 4, 2, (7, 8)),
        (12, 4, 2, (0, 16)),
        (27, 4, 2, (15, 16)),
        (28, 4, 2, (0, 32)),
        (11, 3, 3, (8, 9)),  # cycles of 3, 9, 27 start at 0, 3, 12
        (13, 3, 3, (1, 27)),
    ],
)
def test_cycle_position_by_hand(
    step: int, first: int, mult: int, expected: tuple[int, int]
) -> None:
    assert cycle_position(step, first, mult) == expected


@pytest.mark.parametrize(
    ("step", "expected"),
    [
        (0, 0.0),  # every cycle starts at lr_min
        (1, 0.5),
        (2, 1.0),  # the ramp reaches lr after W steps
        (6, 0.5),  # half-way down the cosine: (6 - 2) / (10 - 2)
        (9, (1 + math.cos(math.pi * 7 / 8)) / 2),
        (10, 0.0),  # restart
        (11, 0.5),
        (12, 1.0),
    ],
)
def test_warm_up_then_cosine_by_hand(step: int, expected: float) -> None:
    rate = warm_restart_rate(step, lr=1.0, lr_min=0.0, first_cycle_steps=10, warmup_steps=2)
    assert rate == pytest.approx(expected, abs=1e-12)


def test_the_ramp_starts_at_lr_min() -> None:
    kwargs = {"lr": 1e-3, "lr_min": 1e-5, "first_cycle_steps": 8, "warmup_steps": 4}
    assert warm_restart_rate(0, **kwargs) == pytest.approx(1e-5)
    assert warm_restart_rate(2, **kwargs) == pytest.approx(1e-5 + (1e-3 - 1e-5) / 2)
    assert warm_restart_rate(4, **kwargs) == pytest.approx(1e-3)


@pytest.mark.parametrize("mult", [1, 2])
def test_without_warm_up_it_is_pytorchs_cosine_annealing_warm_restarts(mult: int) -> None:
    optimizer = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    reference = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(
        optimizer, T_0=5, T_mult=mult, eta_min=1e-5
    )
    for step in range(40):
        ours = warm_restart_rate(step, lr=1e-3, lr_min=1e-5, first_cycle_steps=5, cycle_mult=mult)
        assert ours == pytest.approx(optimizer.param_groups[0]["lr"], rel=1e-9), step
        optimizer.step()
        reference.step()


def test_no_warm_up_keeps_pytorchs_own_scheduler() -> None:
    optimizer = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    scheduler = build_scheduler(
        optimizer, lr_min=1e-5, first_cycle_steps=6, cycle_mult=1, warmup_steps=0
    )
    assert type(scheduler) is torch.optim.lr_scheduler.CosineAnnealingWarmRestarts


def _two_groups() -> torch.optim.Optimizer:
    return torch.optim.Adam(
        [
            {"params": [torch.nn.Parameter(torch.zeros(2))], "lr": 1e-3},
            {"params": [torch.nn.Parameter(torch.zeros(1))], "lr": 1e-2},
        ]
    )


def test_each_group_warms_up_to_its_own_rate() -> None:
    optimizer = _two_groups()
    scheduler = build_scheduler(
        optimizer, lr_min=1e-5, first_cycle_steps=6, cycle_mult=2, warmup_steps=2
    )
    for step in range(30):
        for group, peak in zip(optimizer.param_groups, (1e-3, 1e-2), strict=True):
            expected = warm_restart_rate(
                step, lr=peak, lr_min=1e-5, first_cycle_steps=6, cycle_mult=2, warmup_steps=2
            )
            assert group["lr"] == pytest.approx(expected, rel=1e-9), (step, peak)
        optimizer.step()
        scheduler.step()


def test_a_restored_scheduler_continues_where_it_stopped() -> None:
    kwargs = {"lr_min": 1e-5, "first_cycle_steps": 6, "cycle_mult": 1, "warmup_steps": 3}
    optimizer = _two_groups()
    scheduler = build_scheduler(optimizer, **kwargs)
    for _ in range(8):
        optimizer.step()
        scheduler.step()
    optimizer_state, scheduler_state = optimizer.state_dict(), scheduler.state_dict()
    expected = [group["lr"] for group in optimizer.param_groups]

    restored_optimizer = _two_groups()
    restored = build_scheduler(restored_optimizer, **kwargs)
    restored_optimizer.load_state_dict(optimizer_state)
    restored.load_state_dict(scheduler_state)
    assert [group["lr"] for group in restored_optimizer.param_groups] == pytest.approx(expected)
    optimizer.step()
    scheduler.step()
    restored_optimizer.step()
    restored.step()
    assert [g["lr"] for g in restored_optimizer.param_groups] == pytest.approx(
        [g["lr"] for g in optimizer.param_groups]
    )
    assert expected[0] == pytest.approx(1e-5 + (1e-3 - 1e-5) * 2 / 3)  # step 8: t = 2 of W = 3


@pytest.mark.parametrize("bad", [-1, 6, 7])
def test_a_warm_up_outside_the_first_cycle_is_refused(bad: int) -> None:
    with pytest.raises(ValueError, match=r"warmup_steps must be in \[0, 6\)"):
        warm_restart_rate(0, lr=1e-3, lr_min=1e-5, first_cycle_steps=6, warmup_steps=bad)


def test_the_neutral_warm_up_leaves_fingerprints_as_before_it_existed() -> None:
    summary = {"samples": {"train": 10, "val": 2, "test": 2}}
    config = to_dict(resolve_config(kind="student"))
    assert config["optim"]["restart_warmup_epochs"] == 0.0
    before = {
        **config,
        "optim": {k: v for k, v in config["optim"].items() if k != "restart_warmup_epochs"},
    }
    warmed = {**config, "optim": {**config["optim"], "restart_warmup_epochs": 0.5}}
    assert fingerprint(config, summary, None) == fingerprint(before, summary, None)
    assert fingerprint(warmed, summary, None) != fingerprint(config, summary, None)
