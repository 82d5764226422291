"""Training-time history noise (:class:`hltp.samples.augment.HistoryNoise`)."""

from __future__ import annotations

import pytest
import torch

from _scenes import make_scenes
from hltp.samples.augment import HistoryNoise


def test_noise_goes_to_each_vehicles_own_state_and_the_origin_stays_exact() -> None:
    batch = make_scenes(64, 5, history=16, seed=0)
    noise = HistoryNoise(position_m=0.3, speed_mps=0.5, acceleration_mps2=0.7)
    noisy = noise(batch, torch.Generator().manual_seed(1))
    added = noisy.visual - batch.visual  # (B, S, T, 4)
    observed = batch.step_mask
    # masked entries stay exactly zero; the target now (the origin) is exact
    assert torch.equal(noisy.visual[~observed], torch.zeros_like(noisy.visual[~observed]))
    assert torch.equal(added[:, 0, -1, :2], torch.zeros_like(added[:, 0, -1, :2]))
    # positions: independent noise of sd 0.3 m per axis on every other observed entry
    positions = added[..., :2][observed]
    assert positions.std().item() == pytest.approx(0.3, rel=0.05)
    # speeds: the target's own; a neighbour's relative channel gets its own minus the target's
    target_speed = added[:, 0, :, 2][observed[:, 0]]
    assert target_speed.std().item() == pytest.approx(0.5, rel=0.1)
    both = observed[:, 1:] & observed[:, :1]
    neighbour_speed = added[:, 1:, :, 2][both]
    assert neighbour_speed.std().item() == pytest.approx(0.5 * 2**0.5, rel=0.1)
    neighbour_accel = added[:, 1:, :, 3][both]
    assert neighbour_accel.std().item() == pytest.approx(0.7 * 2**0.5, rel=0.1)
    # M0 follows S2; headings, masks, the future and the labels do not change
    assert torch.equal(noisy.context[..., 0], noisy.visual[..., 2])
    assert torch.equal(noisy.context[..., 1], batch.context[..., 1])
    assert torch.equal(noisy.future, batch.future) and torch.equal(noisy.step_mask, observed)
    assert torch.equal(noisy.lon_onehot, batch.lon_onehot)


def test_no_noise_is_the_batch_itself_and_the_draws_are_seeded() -> None:
    batch = make_scenes(4, 3, history=8, seed=2)
    assert HistoryNoise()(batch) is batch
    noise = HistoryNoise(position_m=0.1)
    first = noise(batch, torch.Generator().manual_seed(5)).visual
    again = noise(batch, torch.Generator().manual_seed(5)).visual
    other = noise(batch, torch.Generator().manual_seed(6)).visual
    assert torch.equal(first, again) and not torch.equal(first, other)
    assert torch.equal(first[..., 2:], batch.visual[..., 2:])  # speeds untouched at sd 0


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_an_invalid_sd_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="must be a finite sd >= 0"):
        HistoryNoise(speed_mps=bad)


def test_only_training_batches_are_perturbed() -> None:
    from hltp.errors import ConfigError
    from hltp.training.config import resolve_config
    from hltp.training.module import module_for

    config = resolve_config(
        kind="student",
        overrides=["data.noise_position_m=0.2", "distill.modulation=none"],
    )
    module = module_for(config)
    batch = make_scenes(4, 3, history=16, seed=3)
    assert not torch.equal(module.training_batch(batch).visual, batch.visual)
    # the training step perturbs; validation runs the model on the batch as it is
    module.log = lambda *args, **kwargs: None  # type: ignore[method-assign]  # no Trainer here
    module._log_lr = lambda: None  # type: ignore[method-assign]
    seen = []
    module.model.register_forward_pre_hook(lambda _m, args: seen.append(args[0].visual))
    module.training_step(batch, 0)
    assert not torch.equal(seen[-1], batch.visual)
    module.validation_step(batch, 0)
    assert torch.equal(seen[-1], batch.visual)
    plain = module_for(resolve_config(kind="student", overrides=["distill.modulation=none"]))
    assert plain.training_batch(batch) is batch
    with pytest.raises(ConfigError, match=r"data\.noise_speed_mps: must be >= 0"):
        resolve_config(kind="student", overrides=["data.noise_speed_mps=-1"])
