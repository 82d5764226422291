"""The HLTP teacher (paper, "Teacher Model"): 3 s of history (T = 16 at 5 Hz).

    S --vision-aware pooling--> S~ --LSTM-ELU-Linear--> F~ (every vehicle, every step)
    SWA(Q = target F~, K = all F~, V = MLP(S~))                     -> O_vis (B, T, E)
    M (last T/4 steps) --conv 1x1, 3x3, BN, dropout, GAT x2 + ELU--> O_sur (B, S, E)
    transformer(O_vis, O_sur)                                       -> I     (B, T, E)
    maneuver heads(I_last); transformer decoder(I, maneuver)        -> 9 modes x F x 5

``decoder="gru"`` (a control, not in the paper) swaps the transformer decoder for the
student's GRU decoder on the same encoder.

Each ablation switch of :class:`~hltp.models.config.ModelConfig` removes its module, so
no parameter of an ablated component exists.
"""

from __future__ import annotations

import torch

from hltp.errors import ConfigError
from hltp.models.base import HLTPModel, single_mode_log_probs
from hltp.models.common import clean_inputs, mode_log_probs
from hltp.models.config import ModelConfig
from hltp.models.decoders import (
    GRUMultimodalDecoder,
    ManeuverHead,
    TransformerMultimodalDecoder,
)
from hltp.models.fusion import AdditiveFusion, SceneTransformer
from hltp.models.surround import SurroundAwareEncoder
from hltp.samples.batch import SceneBatch


class HLTPTeacher(HLTPModel):
    """The teacher network. ``forward(batch) -> Prediction`` with M = 9 (or 1) modes.

    Args:
        config: a ``kind="teacher"`` :class:`~hltp.models.config.ModelConfig`.
    """

    def __init__(self, config: ModelConfig) -> None:
        if config.kind != "teacher":
            raise ConfigError(f"HLTPTeacher needs a teacher config, got kind={config.kind!r}")
        super().__init__(config)
        c = config
        width = c.embed_size
        self._build_front("lstm", value_dim=4, value_hidden=width)
        self.surround = (
            SurroundAwareEncoder(
                c.surround_steps,
                c.surround_channels,
                width,
                c.gat_heads,
                c.gat_variant,
                context_scale=(c.feature_scale[2], 1.0),
                dropout=c.dropout,
            )
            if c.use_surround
            else None
        )
        self.fusion: SceneTransformer | AdditiveFusion | None
        if c.use_transformer:
            self.fusion = SceneTransformer(
                width,
                c.transformer_heads,
                c.transformer_ff,
                c.transformer_layers,
                with_surround=c.use_surround,
                dropout=c.dropout,
            )
        elif c.use_surround:
            self.fusion = AdditiveFusion(width)
        else:
            self.fusion = None
        self.maneuver_head = ManeuverHead(width, width) if c.multimodal else None
        self.decoder: TransformerMultimodalDecoder | GRUMultimodalDecoder
        if c.decoder_kind == "gru":
            self.decoder = self._gru_decoder()
        else:
            self.decoder = TransformerMultimodalDecoder(
                width,
                c.future_steps,
                c.multimodal,
                c.decoder_layers,
                c.transformer_heads,
                c.transformer_ff,
                c.dropout,
                c.output_scale,
                c.sigma_floor,
                c.rho_limit,
                c.step_embedding_init,
            )
        self._start_at_prior(self.decoder.output)

    def forward_tensors(
        self,
        visual: torch.Tensor,
        context: torch.Tensor,
        step_mask: torch.Tensor,
        vehicle_mask: torch.Tensor,
        grid_cell: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """The teacher on plain tensors (shapes of :class:`~hltp.samples.batch.SceneBatch`).

        Returns:
            trajectories (B, M, F, 5) float32, mode_log_probs (B, M) float32, lat_logits
            (B, 3) and lon_logits (B, 3) float32 (None for a single-mode model).
        """
        x = clean_inputs(visual, step_mask, vehicle_mask, self.history_steps, context, grid_cell)
        s_tilde, framed_context = self.network_inputs(x, with_context=self.surround is not None)
        scaled = self.feature_scale(s_tilde)
        features = self.embedding(scaled, x.vehicle_mask)  # (B, S, T, E)
        o_vis = self.attention(features[:, 0], features, scaled, x.step_mask)
        slot = torch.arange(x.vehicle_mask.shape[1], device=visual.device)
        node_mask = (x.vehicle_mask & x.step_mask.any(dim=-1)) | (slot == 0)[None, :]
        o_sur = None
        if self.surround is not None and framed_context is not None:
            o_sur = self.surround(framed_context, x.grid_cell, node_mask)
        if isinstance(self.fusion, SceneTransformer):
            hidden = self.fusion(o_vis, o_sur, node_mask)
        elif isinstance(self.fusion, AdditiveFusion):
            hidden = self.fusion(o_vis, o_sur)
        else:
            hidden = o_vis
        trajectories = self.to_positions(self.decoder(hidden), x)
        if self.maneuver_head is None:
            return trajectories, single_mode_log_probs(trajectories), None, None
        lat, lon = self.maneuver_head(hidden[:, -1])
        return trajectories, mode_log_probs(lat, lon), lat, lon

    def predict_batch(
        self, batch: SceneBatch
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        return self.forward_tensors(
            batch.visual, batch.context, batch.step_mask, batch.vehicle_mask, batch.grid_cell
        )
