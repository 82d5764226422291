"""Maneuver heads and multimodal Gaussian decoders (paper, "Teacher Multimodal Decoder",
eqs. 5-6, and "Student Model").

Every decoder emits, for each of M modes and F future steps, a bivariate Gaussian
``(mu_x, mu_y, sigma_x, sigma_y, rho)`` over the target's position relative to its
position now (m). Multimodal: M = 9 modes, mode ``lat * 3 + lon``, each decoded
**conditioned on its own maneuver one-hot** (as CS-LSTM does), so all 9 are always
produced and choosing one (most likely, oracle, best of 9) happens outside the model; the
ground-truth maneuver is never an input. Single-mode (ablation E): M = 1, no maneuver input.

Valid ranges (:func:`gaussian_params`, always computed in float32): ``sigma = output_scale
* softplus(raw) + sigma_floor > 0``, ``rho = rho_limit * tanh(raw)`` with
``rho_limit < 1``.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from hltp.models.common import NUM_LAT, NUM_LON, maneuver_onehots
from hltp.models.derived import DerivedTensors
from hltp.models.recurrent import run_recurrent
from hltp.models.transformer_layers import run_decoder


def gaussian_params(
    raw: torch.Tensor, output_scale: float, sigma_floor: float, rho_limit: float
) -> torch.Tensor:
    """Map raw decoder outputs (..., 5) to (mu_x, mu_y, sigma_x, sigma_y, rho), float32.

    ``mu = output_scale * raw`` (m), ``sigma = output_scale * softplus(raw) + sigma_floor``
    (m, > 0), ``rho = rho_limit * tanh(raw)`` (|rho| < 1).
    """
    raw = raw.float()
    mu = output_scale * raw[..., 0:2]
    sigma = output_scale * F.softplus(raw[..., 2:4]) + sigma_floor
    rho = rho_limit * torch.tanh(raw[..., 4:5])
    return torch.cat([mu, sigma, rho], dim=-1)


StepEmbeddingInit = Literal["sinusoidal", "normal"]
STEP_EMBEDDING_INITS: tuple[str, ...] = ("sinusoidal", "normal")


def sinusoidal_step_code(steps: int, width: int) -> torch.Tensor:
    """(steps, width) the sine-cosine position code (Vaswani et al. 2017, sec. 3.5):
    ``code[f, 2i] = sin(f / 10000^(2i / width))``, ``code[f, 2i + 1] = cos(...)``, values in
    [-1, 1]; consecutive steps differ in every pair of channels."""
    position = torch.arange(steps, dtype=torch.float32)[:, None]
    frequency = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(1e4) / width))
    code = torch.zeros(steps, width)
    code[:, 0::2] = torch.sin(position * frequency)
    code[:, 1::2] = torch.cos(position * frequency)[:, : width // 2]
    return code


def initial_step_embedding(steps: int, width: int, init: StepEmbeddingInit) -> torch.Tensor:
    """(steps, width) the starting value of a learned step embedding (see
    :class:`TransformerMultimodalDecoder`): the sine-cosine code, or N(0, 0.02^2) noise."""
    if init == "sinusoidal":
        return sinusoidal_step_code(steps, width)
    return torch.randn(steps, width) * 0.02


class ManeuverHead(nn.Module):
    """Lateral and longitudinal maneuver logits from a context vector: MLP (paper: "an MLP
    and softmax"; the softmax is left to the caller as log-softmax).

    ``forward(context (B, E)) -> (lat_logits (B, 3), lon_logits (B, 3))``.
    """

    def __init__(self, width: int, hidden: int) -> None:
        super().__init__()
        self.hidden = nn.Linear(width, hidden)
        self.activation = nn.ELU()
        self.logits = nn.Linear(hidden, NUM_LAT + NUM_LON)

    def forward(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.logits(self.activation(self.hidden(context))).float()
        return logits[:, :NUM_LAT], logits[:, NUM_LAT:]


class TransformerMultimodalDecoder(nn.Module):
    """The teacher's transformer-based decoder.

    One query token per (mode, future step): ``P_f + W_m c_m + W_c I_last`` (learned step
    embedding P, maneuver embedding of the mode's one-hot c_m, projection of the last
    hidden state); a transformer decoder (self-attention over the F tokens of a mode,
    cross-attention to the hidden states I) and ``Linear(E, 5)``.

    The paper does not say how P starts. Started as N(0, 0.02^2) noise it is a few percent of
    a token beside ``W_c I_last``, the F tokens of a mode are nearly alike and so are their
    outputs (measured on the demo's trained teacher: its corrections varied by 0.03 m/s
    across the 25 steps of a scene, the truth's by 0.53 m/s). The default starts P at the
    unit-amplitude sine-cosine code, so the steps are told apart from the first update on
    (docs/models.md, docs/results "The teacher's first second").

    Args:
        width: E; future_steps: F; multimodal: 9 modes or 1.
        layers, heads, ff, dropout: of the transformer decoder.
        output_scale, sigma_floor, rho_limit: see :func:`gaussian_params`.
        step_init: how P starts (:func:`initial_step_embedding`).

    ``forward(hidden (B, T, E)) -> (B, M, F, 5)``.
    """

    onehots: torch.Tensor

    def __init__(
        self,
        width: int,
        future_steps: int,
        multimodal: bool,
        layers: int,
        heads: int,
        ff: int,
        dropout: float,
        output_scale: float,
        sigma_floor: float,
        rho_limit: float,
        step_init: StepEmbeddingInit = "sinusoidal",
    ) -> None:
        super().__init__()
        self.multimodal = multimodal
        self.scales = (output_scale, sigma_floor, rho_limit)
        self.step_embedding = nn.Parameter(initial_step_embedding(future_steps, width, step_init))
        if multimodal:
            self.maneuver_embedding = nn.Linear(NUM_LAT + NUM_LON, width, bias=False)
            self.register_buffer("onehots", maneuver_onehots(), persistent=False)
        self.context = nn.Linear(width, width)
        layer = nn.TransformerDecoderLayer(
            width, heads, ff, dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerDecoder(layer, layers, norm=nn.LayerNorm(width))
        self.output = nn.Linear(width, 5)

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        b, _, e = hidden.shape
        tokens = self.step_embedding[None, None] + self.context(hidden[:, -1])[:, None, None]
        if self.multimodal:
            tokens = tokens + self.maneuver_embedding(self.onehots)[None, :, None, :]
        modes, steps = tokens.shape[1], tokens.shape[2]
        # each mode's tokens cross-attend to the same hidden states: read once per scene
        out = run_decoder(
            self.transformer, tokens.reshape(b * modes, steps, e), hidden, groups=modes
        )
        raw = self.output(out).reshape(b, modes, steps, 5)
        return gaussian_params(raw, *self.scales)


class GRUMultimodalDecoder(DerivedTensors):
    """The student's GRU decoder.

    The GRU runs over ``R = ceil(F / chunk)`` recurrent steps; each emits ``chunk``
    consecutive future steps (``chunk = 1``: one GRU step per 0.2 s output step, as CS-LSTM;
    ``chunk = 5``: one per second, each emitting its five 0.2 s positions through
    ``Linear(hidden, 5 * chunk)``). Decoder input of mode m at recurrent step r: a
    maneuver-conditioned softmax mixture of the encoder's T step features,
    ``sum_t a_m[r, t] O_t`` with logits ``A_lat[lat(m), r, t] + A_lon[lon(m), r, t]``
    (learned; a single table for the single-mode decoder), mapped to the GRU input width
    together with the mode's one-hot, then ELU, the GRU and the output map. (Linear maps
    commute with the mixture, so the features are projected before mixing: the same
    function, fewer operations. The mixing weights and the maneuver terms depend on the
    weights alone and are kept between calls while autograd is off,
    :mod:`hltp.models.derived`.)

    Args:
        width: E of the encoder features; history_steps: T; future_steps: F.
        multimodal: 9 modes or 1.
        input_size: GRU input width; hidden: GRU hidden size.
        output_scale, sigma_floor, rho_limit: see :func:`gaussian_params`.
        chunk: future steps emitted per GRU step.

    ``forward(features (B, T, E)) -> (B, M, F, 5)``.
    """

    onehots: torch.Tensor

    def __init__(
        self,
        width: int,
        history_steps: int,
        future_steps: int,
        multimodal: bool,
        input_size: int,
        hidden: int,
        output_scale: float,
        sigma_floor: float,
        rho_limit: float,
        chunk: int = 1,
    ) -> None:
        super().__init__()
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self.multimodal = multimodal
        self.hidden = hidden
        self.future_steps = future_steps
        self.chunk = chunk
        self.scales = (output_scale, sigma_floor, rho_limit)
        recurrent_steps = -(-future_steps // chunk)
        tables = NUM_LAT + NUM_LON if multimodal else 1
        self.mixing = nn.Parameter(torch.zeros(tables, recurrent_steps, history_steps))
        self.context = nn.Linear(width, input_size)
        if multimodal:
            self.maneuver = nn.Linear(NUM_LAT + NUM_LON, input_size, bias=False)
            self.register_buffer("onehots", maneuver_onehots(), persistent=False)
        self.activation = nn.ELU()
        self.gru = nn.GRU(input_size, hidden, batch_first=True)
        self.output = nn.Linear(hidden, 5 * chunk)

    def _mode_terms(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(M, R, T) the softmax mixing weights of every mode and (M, k) its maneuver term
        ``W_man c_m`` (None for the single-mode decoder)."""

        def compute() -> tuple[torch.Tensor, torch.Tensor | None]:
            steps = self.mixing.shape[1:]
            if not self.multimodal:
                return torch.softmax(self.mixing, dim=-1), None
            table = self.mixing.reshape(self.mixing.shape[0], -1)
            logits = (self.onehots @ table).reshape(-1, *steps)
            return torch.softmax(logits, dim=-1), self.maneuver(self.onehots)

        if not self.multimodal:
            return self.derived("mode_terms", (self.mixing,), compute)
        sources = (self.mixing, self.onehots, self.maneuver.weight)
        return self.derived("mode_terms", sources, compute)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        b = features.shape[0]
        weights, maneuver = self._mode_terms()  # (M, R, T), (M, k)
        projected = self.context(features)  # (B, T, k)
        inputs = torch.einsum("mrt,btk->bmrk", weights.to(projected.dtype), projected)
        if maneuver is not None:
            inputs = inputs + maneuver[None, :, None, :].to(inputs.dtype)
        modes, recurrent = inputs.shape[1], inputs.shape[2]
        flat = self.activation(inputs).reshape(b * modes, recurrent, -1)
        h0 = flat.new_zeros(1, b * modes, self.hidden)
        states, _ = run_recurrent(self.gru, flat, h0)
        raw = self.output(states).reshape(b, modes, recurrent * self.chunk, 5)
        return gaussian_params(raw[:, :, : self.future_steps], *self.scales)
