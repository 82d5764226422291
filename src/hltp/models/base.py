"""What the HLTP teacher and student share: the config, ``history_steps`` and
``forward(batch) -> Prediction`` on top of a plain-tensor ``forward_tensors``."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from hltp.models.common import SceneTensors
from hltp.models.config import ModelConfig
from hltp.models.decoders import GRUMultimodalDecoder
from hltp.models.encoders import FeatureScale, RecurrentEmbedding
from hltp.models.input_frame import to_moving_frame
from hltp.models.output import Prediction
from hltp.models.prior import add_prior, constant_velocity_prior
from hltp.models.swa import build_scene_attention
from hltp.models.vision_pooling import vision_pooling_from_config
from hltp.samples.batch import SceneBatch


class ConfiguredModel(nn.Module):
    """A model whose ``config`` (any dataclass with ``history_steps`` and ``future_steps``)
    tells how much history it reads and how far it predicts; HLTP and the baselines share it."""

    config: Any

    @property
    def history_steps(self) -> int:
        """T: history steps read (the most recent ones of the batch)."""
        return self.config.history_steps

    @property
    def future_steps(self) -> int:
        return self.config.future_steps


class HLTPModel(ConfiguredModel):
    """Base of :class:`~hltp.models.teacher.HLTPTeacher` and
    :class:`~hltp.models.student.HLTPStudent`.

    Subclasses implement :meth:`predict_batch`, returning ``(trajectories (B, M, F, 5),
    mode_log_probs (B, M), lat_logits (B, 3) | None, lon_logits (B, 3) | None)``.
    The ground-truth maneuvers and the future of the batch are never read.
    """

    config: ModelConfig

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config

    @property
    def num_modes(self) -> int:
        return self.config.num_modes

    def predict_batch(
        self, batch: SceneBatch
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        raise NotImplementedError

    def _build_front(self, cell: str, value_dim: int, value_hidden: int | None) -> None:
        """The modules the teacher and the student share, built from ``self.config`` in this
        order (the seeded initialisation depends on it): vision-aware pooling, the feature
        scale, the recurrent embedding (``cell``: ``"lstm"`` or ``"gru"``) and the scene
        attention (SWA or MHA) whose values come from ``value_dim`` channels (through a hidden
        layer of ``value_hidden`` where given)."""
        c = self.config
        width = c.embed_size
        self.vision_pooling = vision_pooling_from_config(c)
        self.feature_scale = FeatureScale(c.feature_scale)
        self.embedding = RecurrentEmbedding(cell, 4, c.rnn_hidden, width)
        self.attention = build_scene_attention(
            c.attention,
            query_dim=width,
            key_dim=width,
            value_dim=value_dim,
            value_hidden=value_hidden,
            num_heads=c.num_heads,
            head_dim=c.head_dim,
            history_steps=c.history_steps,
            window=c.swa_window,
            stride=c.swa_stride,
            traversal=c.swa_traversal,
            dropout=c.dropout,
        )

    def _gru_decoder(self) -> GRUMultimodalDecoder:
        """The student's GRU decoder sized by ``self.config`` (``decoder_input``, ``rnn_hidden``,
        ``decoder_chunk``), reading its ``history_steps`` encoder steps; the student's own
        and the teacher's with ``decoder="gru"``."""
        c = self.config
        return GRUMultimodalDecoder(
            c.embed_size,
            c.history_steps,
            c.future_steps,
            c.multimodal,
            c.decoder_input,
            c.rnn_hidden,
            c.output_scale,
            c.sigma_floor,
            c.rho_limit,
            chunk=c.decoder_chunk,
        )

    def _start_at_prior(self, output: nn.Linear) -> None:
        """With a kinematic prior, zero the rows of the decoder's output map that give the
        means (every ``5 k`` and ``5 k + 1`` of its outputs): the untrained model predicts the
        prior itself (constant velocity) rather than the prior plus a random offset of up to
        ``output_scale`` metres, and training only learns the departures from it. The sigma
        and rho rows keep their initialisation. No effect with ``prior="none"``."""
        if self.config.prior == "none":
            return
        rows = torch.arange(output.out_features) % 5 < 2
        with torch.no_grad():
            output.weight[rows] = 0.0
            if output.bias is not None:
                output.bias[rows] = 0.0

    def network_inputs(
        self, inputs: SceneTensors, with_context: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What the networks read: S~ (B, S, T, 4), the vision-aware pooling of S in the
        configured input frame (``config.input_frame``; :mod:`hltp.models.input_frame`; the
        visual sector always reads the road frame), and, with ``with_context``, M (B, S, T,
        2) in the same frame (else None)."""
        visual, context = inputs.visual, inputs.context if with_context else None
        if self.config.input_frame == "moving":
            visual, context = to_moving_frame(
                inputs.visual, inputs.step_mask, self.config.step_s, context, self.config.prior
            )
        if self.vision_pooling is not None:
            visual = self.vision_pooling(inputs.visual, values=visual)
        return visual, context

    def prior(self, inputs: SceneTensors) -> torch.Tensor | None:
        """(B, F, 2) the kinematic prior added to every mode's means (m), or None for the
        paper's absolute parametrisation (``config.prior``; :mod:`hltp.models.prior`)."""
        if self.config.prior == "none":
            return None
        c = self.config
        return constant_velocity_prior(
            inputs.visual, inputs.step_mask, c.future_steps, c.step_s, c.prior
        )

    def to_positions(self, decoded: torch.Tensor, inputs: SceneTensors) -> torch.Tensor:
        """(B, M, F, 5) the decoder's outputs with means as positions relative to now (m): the
        residual (``config.residual``) integrated where it is a velocity, plus the prior."""
        c = self.config
        return add_prior(decoded, self.prior(inputs), c.residual, c.step_s)

    def forward(self, batch: SceneBatch) -> Prediction:
        """All M modes for every scene of ``batch`` (see :class:`~hltp.models.output.Prediction`)."""
        trajectories, log_probs, lat, lon = self.predict_batch(batch)
        return Prediction(trajectories, log_probs, lat, lon)


def single_mode_log_probs(reference: torch.Tensor) -> torch.Tensor:
    """(B, 1) zeros (log 1) on ``reference``'s device, float32."""
    return torch.zeros(reference.shape[0], 1, device=reference.device, dtype=torch.float32)
