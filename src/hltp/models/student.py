"""The HLTP student (paper, "Student Model"): 1.5 s of history (T = 8 at 5 Hz),
vision-aware pooling, a lightweight encoder and a GRU decoder.

    S --vision-aware pooling--> S~ --GRU-ELU-Linear--> F~ (every vehicle, every step)
    SWA(Q = target F~, K = V-source = all F~)               -> O (B, T, E)
    maneuver heads(O_last); GRU decoder(O, maneuver)        -> 9 modes x F x 5

HLTP (s) is the same network with the GRU hidden size halved and fewer attention heads
(registry name ``student-s``). The student reads only S (no context matrices, no grid).
"""

from __future__ import annotations

import torch

from hltp.errors import ConfigError
from hltp.models.base import HLTPModel, single_mode_log_probs
from hltp.models.common import clean_inputs, mode_log_probs
from hltp.models.config import ModelConfig
from hltp.models.decoders import ManeuverHead
from hltp.samples.batch import SceneBatch


class HLTPStudent(HLTPModel):
    """The student network. ``forward(batch) -> Prediction`` with M = 9 (or 1) modes.

    Args:
        config: a ``kind="student"`` :class:`~hltp.models.config.ModelConfig`.
    """

    def __init__(self, config: ModelConfig) -> None:
        if config.kind != "student":
            raise ConfigError(f"HLTPStudent needs a student config, got kind={config.kind!r}")
        super().__init__(config)
        c = config
        width = c.embed_size
        self._build_front("gru", value_dim=width, value_hidden=None)
        self.maneuver_head = ManeuverHead(width, width) if c.multimodal else None
        self.decoder = self._gru_decoder()
        self._start_at_prior(self.decoder.output)

    def forward_tensors(
        self, visual: torch.Tensor, step_mask: torch.Tensor, vehicle_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """The student on plain tensors: visual (B, S, T', 4), step_mask (B, S, T') bool,
        vehicle_mask (B, S) bool, T' >= T (the last T steps are read).

        Returns:
            trajectories (B, M, F, 5) float32, mode_log_probs (B, M) float32, lat_logits
            (B, 3) and lon_logits (B, 3) float32 (None for a single-mode model).
        """
        x = clean_inputs(visual, step_mask, vehicle_mask, self.history_steps)
        s_tilde, _ = self.network_inputs(x)
        # F~ = Linear(ELU(GRU(S~))); the keys and values read F~ of every slot, computed
        # from the GRU states through the folded linear maps (same function, fewer FLOPs).
        states = self.embedding.states(self.feature_scale(s_tilde), x.vehicle_mask)
        target = self.embedding.linear(states[:, 0])  # (B, T, E)
        encoded = self.attention(target, states, states, x.step_mask, through=self.embedding.linear)
        trajectories = self.to_positions(self.decoder(encoded), x)
        if self.maneuver_head is None:
            return trajectories, single_mode_log_probs(trajectories), None, None
        lat, lon = self.maneuver_head(encoded[:, -1])
        return trajectories, mode_log_probs(lat, lon), lat, lon

    def predict_batch(
        self, batch: SceneBatch
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        return self.forward_tensors(batch.visual, batch.step_mask, batch.vehicle_mask)
