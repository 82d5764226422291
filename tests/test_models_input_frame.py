"""The moving input frame (``input_frame="moving"``): hand-computed cases and the invariance
it exists for."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from _scenes import make_scenes
from hltp.errors import ConfigError
from hltp.models import build_model
from hltp.models.input_frame import to_moving_frame
from hltp.samples.batch import SceneBatch

STEP_S = 0.2


def _by_hand_scene() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One scene, 3 steps (t = -0.4, -0.2, 0 s): the target at (0.5, 10) m/s exactly; a
    neighbour 3.5 m to the left at 12 m/s, unobserved at its first step; an empty slot."""
    times = torch.tensor([-0.4, -0.2, 0.0])
    visual = torch.zeros(1, 3, 3, 4)
    visual[0, 0, :, 0] = 0.5 * times
    visual[0, 0, :, 1] = 10.0 * times
    visual[0, 0, :, 2] = torch.tensor([9.0, 9.5, 10.0])  # S2 of the target: its speed
    visual[0, 0, :, 3] = 2.5
    visual[0, 1, :, 0] = -3.5
    visual[0, 1, :, 1] = 6.0 + 12.0 * times
    visual[0, 1, :, 2] = 2.0  # relative speed
    visual[0, 1, :, 3] = -1.0
    step_mask = torch.tensor([[[True, True, True], [False, True, True], [False, False, False]]])
    visual[~step_mask] = 0.0
    context = torch.zeros(1, 3, 3, 2)
    context[..., 0] = visual[..., 2]
    context[0, 1, 1:, 1] = 0.05
    return visual, step_mask, context


def test_moving_frame_by_hand() -> None:
    visual, step_mask, context = _by_hand_scene()
    moved, moved_context = to_moving_frame(visual, step_mask, STEP_S, context)
    assert moved_context is not None
    # the target drives exactly at the prior's velocity (0.5, 10) m/s: its positions are 0
    assert torch.allclose(moved[0, 0, :, :2], torch.zeros(3, 2), atol=1e-6)
    # its speed relative to now; its acceleration unchanged
    assert torch.allclose(moved[0, 0, :, 2], torch.tensor([-1.0, -0.5, 0.0]))
    assert torch.equal(moved[0, 0, :, 3], visual[0, 0, :, 3])
    # the neighbour relative to the moving target: x + 0.5 * 0.2, y - 10 * 0.2 + 12 * ... at -0.2 s
    assert torch.allclose(moved[0, 1, 1], torch.tensor([-3.5 + 0.1, 6.0 - 2.4 + 2.0, 2.0, -1.0]))
    assert torch.allclose(moved[0, 1, 2], visual[0, 1, 2])  # now: unchanged
    # unobserved steps and the empty slot stay exactly zero
    assert torch.equal(moved[~step_mask], torch.zeros_like(moved[~step_mask]))
    assert torch.equal(moved_context[~step_mask], torch.zeros_like(moved_context[~step_mask]))
    # M: the target's speed channel as S2, the neighbour's and the headings unchanged
    assert torch.allclose(moved_context[0, 0, :, 0], torch.tensor([-1.0, -0.5, 0.0]))
    assert torch.equal(moved_context[0, 1], context[0, 1])


def _boosted(batch: SceneBatch, dv: float) -> SceneBatch:
    """The same scenes with ``dv`` (m/s, along the road) added to every vehicle's velocity:
    the history positions move by ``dv t`` (t <= 0 s from now), the target's speed (S2, M0)
    by ``dv``; relative speeds, accelerations and headings do not change."""
    steps = batch.visual.shape[2]
    times = torch.arange(1 - steps, 1, dtype=torch.float32) * STEP_S
    observed = batch.step_mask.float()
    visual = batch.visual.clone()
    visual[..., 1] += dv * times * observed
    visual[:, 0, :, 2] += dv * observed[:, 0]
    context = batch.context.clone()
    context[:, 0, :, 0] += dv * observed[:, 0]
    future_times = torch.arange(1, batch.future.shape[1] + 1, dtype=torch.float32) * STEP_S
    future = batch.future.clone()
    future[..., 1] += dv * future_times
    return dataclasses.replace(batch, visual=visual, context=context, future=future)


def _with_random_outputs(model: torch.nn.Module) -> torch.nn.Module:
    """Undo the zeroed mean rows of the output map, so the decoder's residual is not 0."""
    torch.manual_seed(0)
    with torch.no_grad():
        model.decoder.output.weight.normal_(0.0, 0.1)
    return model.eval()


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("student", {}),
        ("student", {"prior": "constant_speed"}),
        ("teacher", {"use_surround": True}),
    ],
)
def test_a_uniform_change_of_speed_moves_the_prediction_with_it(name, overrides) -> None:
    """In the moving frame the prediction relative to constant velocity does not depend on
    a speed that every vehicle shares; in the road frame it does (the control)."""
    batch = make_scenes(4, 4, history=16, seed=3, speed_range=(12.0, 14.0))
    dv = 6.0
    boosted = _boosted(batch, dv)
    shift = dv * torch.arange(1, 26, dtype=torch.float32) * STEP_S  # (F,) m along y
    gaps = {}
    for frame in ("moving", "road"):
        model = build_model(name, use_vision_pooling=False, input_frame=frame, **overrides)
        model = _with_random_outputs(model)
        with torch.no_grad():
            slow, fast = model(batch), model(boosted)
        moved_back = fast.trajectories.clone()
        moved_back[..., 1] -= shift
        gaps[frame] = (moved_back - slow.trajectories).abs().max().item()
        if frame == "moving":
            assert torch.allclose(fast.mode_log_probs, slow.mode_log_probs, atol=1e-5)
    assert gaps["moving"] < 1e-3
    assert gaps["road"] > 0.1


def test_the_visual_sector_still_reads_the_road_frame() -> None:
    """The pooling weights come from the real speed and positions: the moving frame changes
    what they multiply, not which neighbours are in the sector."""
    batch = make_scenes(4, 4, history=8, seed=1)
    road = build_model("student").eval()
    moving = build_model("student", input_frame="moving").eval()
    moving.load_state_dict(road.state_dict())
    from hltp.models.common import clean_batch

    x = clean_batch(batch, 8)
    pooled, _ = moving.network_inputs(x)
    framed, _ = to_moving_frame(x.visual, x.step_mask, STEP_S)
    weights = road.vision_pooling.weights(x.visual)[..., None]
    assert torch.allclose(pooled, framed * weights)


def test_the_default_is_the_papers_frame_and_others_are_refused() -> None:
    assert build_model("student").config.input_frame == "road"
    with pytest.raises(ConfigError, match="input_frame must be one of"):
        build_model("student", input_frame="ego")
