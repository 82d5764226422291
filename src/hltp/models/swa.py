"""The shift-window attention block (SWA, paper "Teacher Encoder", eqs. 2-4) and the
classical multi-head attention that replaces it in ablation D.

Both attend, at every history step t, from the **target** (query) to every vehicle slot of
the scene (keys and values; the target's own slot included, so a scene without neighbours
still has one valid key). Shapes: B scenes, S = N+1 slots, T steps, H heads, D = head_dim.

How the SWA equations are read here (docs/models.md has the long version):

* eq. 2: ``Q = W^Q F~_tar`` (B, T, H*D), ``K = W^K F~`` (B, S, T, H*D), ``V = W^V(S~ or F~)``
  (B, S, T, H*D), split into H heads of D columns.
* **The maps.** ``Q^i`` and ``K^i`` of the paper are the ``L x D`` matrices whose rows are
  the (step, head) pairs in time-major order, ``row r = t * H + h`` (so L = T * H), and whose
  columns are the D features of that head. ``K^i`` is one such map per key slot j, row
  ``t * H + h`` holding slot j's key at step t, head h. (Teacher: T = 16, H = 4, D = 48 ->
  L x D = 64 x 48.)
* **The windows.** Windows A (on Q^i) and B (on K^i) have size ``l x d`` and sit at the same
  offset ``(m * stride_x, n * stride_y)`` on both maps; ``m = 0..z_x-1``, ``n = 0..z_y-1``
  with ``z_x = (L - l)/stride_x + 1 = (D - d)/stride_y + 1 = z_y`` (the paper's condition;
  the strides must tile the map exactly). With 64 x 48, window 32 x 24, strides 8 / 6:
  z = 5, 25 windows; a row window of 32 = 8 steps x 4 heads slides by 2 steps.
* **eq. 4.** ``q_mn (.) k_mn`` is the element-wise product inside the window; summing it
  over the window's d columns gives the window's local attention map (a partial dot product
  for each of its l rows and each key slot). ``phi_shift`` adds the windows' maps, each
  scaled by its entry of the learnable ``W_a`` (one weight per window), into the L rows
  they cover. Equivalently ``phi_shift[r, j] = sum_f G[r, f] Q[r, f] K_j[r, f]`` with the
  gate ``G = sum_w W_a[w] 1_w``; that is how it is computed (one einsum), and
  :func:`shift_window_scores_reference` is the literal window loop it is tested against.
  ``W_a`` starts at ``L*D / (Z*l*d)`` so that G averages 1 and SWA starts as plain
  dot-product attention.
* **eq. 3.** ``head^h = softmax_j(phi_shift / sqrt(D)) (.) tanh(V^h)``: the weights of the
  S key slots multiply their tanh'd values, summed over the slots; ``O = sum_h head^h``
  (B, T, D), then a linear map to the output width and the skip connection
  ``LayerNorm(F~_tar + W_o O)``.

Masked (absent) slots get weight exactly 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from hltp.models.common import masked_softmax, tanh_
from hltp.models.derived import DerivedTensors


def window_offsets(
    map_shape: tuple[int, int],
    window: tuple[int, int],
    stride: tuple[int, int],
    traversal: str = "grid",
) -> list[tuple[int, int]]:
    """Top-left corners (row, column) of the shift windows on an L x D map.

    ``"grid"``: all z_x * z_y pairs (m * stride_x, n * stride_y), m-major;
    ``"diagonal"``: the z pairs with m = n (windows move in both directions together).
    """
    (rows, cols), (l, d), (sx, sy) = map_shape, window, stride
    row_starts = list(range(0, rows - l + 1, sx))
    col_starts = list(range(0, cols - d + 1, sy))
    if traversal == "diagonal":
        return list(zip(row_starts, col_starts, strict=False))
    return [(r, c) for r in row_starts for c in col_starts]


def window_indicator(
    map_shape: tuple[int, int],
    window: tuple[int, int],
    stride: tuple[int, int],
    traversal: str = "grid",
) -> torch.Tensor:
    """(Z, L, D) float32: 1 inside window w, 0 outside, windows of :func:`window_offsets`."""
    offsets = window_offsets(map_shape, window, stride, traversal)
    out = torch.zeros(len(offsets), *map_shape)
    l, d = window
    for w, (r, c) in enumerate(offsets):
        out[w, r : r + l, c : c + d] = 1.0
    return out


def shift_window_scores(
    query: torch.Tensor, key: torch.Tensor, window_weights: torch.Tensor, indicator: torch.Tensor
) -> torch.Tensor:
    """``phi_shift(Q, K)`` for every step, head and key slot (paper eq. 4), vectorised.

    Args:
        query: (B, T, H, D) target queries.
        key: (B, S, T, H, D) keys of every slot.
        window_weights: (Z,) W_a, one weight per window.
        indicator: (Z, L, D) window masks on the map, L = T * H (row t * H + h).

    Returns:
        (B, T, H, S) un-normalised scores (not yet divided by sqrt(D)).
    """
    steps, heads, dim = query.shape[1:]
    gate = torch.einsum("w,wld->ld", window_weights, indicator).reshape(steps, heads, dim)
    return torch.einsum("bthd,bsthd->bths", query * gate.to(query.dtype), key)


def shift_window_scores_reference(
    query: torch.Tensor,
    key: torch.Tensor,
    window_weights: Sequence[float] | torch.Tensor,
    window: tuple[int, int],
    stride: tuple[int, int],
    traversal: str = "grid",
) -> torch.Tensor:
    """The literal window loop of eq. 4 (slow; for tests): cut windows A, B at every offset
    from the L x D maps Q^i, K^i, multiply element-wise, sum each window's columns, weight
    by W_a and add into the rows the window covers.

    Same arguments and result as :func:`shift_window_scores`, but windows given by size and
    stride.
    """
    batch, steps, heads, dim = query.shape
    slots = key.shape[1]
    rows = steps * heads
    offsets = window_offsets((rows, dim), window, stride, traversal)
    l, d = window
    out = torch.zeros(batch, rows, slots, dtype=query.dtype)
    for b in range(batch):
        q_map = query[b].reshape(rows, dim)  # row t * H + h
        for j in range(slots):
            k_map = key[b, j].reshape(rows, dim)
            for w, (r, c) in enumerate(offsets):
                q_mn = q_map[r : r + l, c : c + d]
                k_mn = k_map[r : r + l, c : c + d]
                out[b, r : r + l, j] += float(window_weights[w]) * (q_mn * k_mn).sum(dim=1)
    return out.reshape(batch, steps, heads, slots)


class _TargetToSceneAttention(DerivedTensors):
    """Shared projections and skip connection of the SWA and the classical MHA.

    Args:
        query_dim: width of the target features F~_tar (= output width, for the skip).
        key_dim: width of the key features.
        value_dim: width of the value input (4 for S~, or a feature width).
        num_heads: H; head_dim: D.
        value_hidden: if given, V is an MLP ``Linear(value_dim, value_hidden) - ELU -
            Linear(value_hidden, H*D)`` (used on the 4 raw channels of S~); else one Linear.
        dropout: on the output projection.

    The tensors computed from the weights alone (the SWA gate, the folded maps of
    ``through``) are kept between calls while autograd is off (:mod:`hltp.models.derived`).
    """

    output: nn.Linear  # W_o, defined by each subclass

    def __init__(
        self,
        query_dim: int,
        key_dim: int,
        value_dim: int,
        num_heads: int,
        head_dim: int,
        value_hidden: int | None = None,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        width = num_heads * head_dim
        self.num_heads = num_heads
        self.head_dim = head_dim
        self.query = nn.Linear(query_dim, width)
        self.key = nn.Linear(key_dim, width)
        if value_hidden is None:
            self.value: nn.Module = nn.Linear(value_dim, width)
        else:
            self.value = nn.Sequential(
                nn.Linear(value_dim, value_hidden), nn.ELU(), nn.Linear(value_hidden, width)
            )
        self.dropout = nn.Dropout(dropout)
        self.norm = nn.LayerNorm(query_dim)

    def _gate(self) -> torch.Tensor | None:
        """(T, H, D) multiplier of the queries inside the scores (None: plain dot product)."""
        return None

    def _folded(
        self, through: nn.Linear
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The key and value maps composed with ``through`` (P): ``W^K P_w`` as (H, D, C),
        ``W^K P_b + b^K`` as (H, D), ``W^V P_w`` (H*D, C) and ``W^V P_b + b^V`` (H*D,)."""
        if not isinstance(self.value, nn.Linear):
            raise TypeError("a folded projection needs a linear value map")
        value = self.value
        h, d = self.num_heads, self.head_dim

        def fold() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
            w_key = (self.key.weight @ through.weight).reshape(h, d, -1)
            b_key = (self.key.weight @ through.bias + self.key.bias).reshape(h, d)
            w_value = value.weight @ through.weight
            b_value = value.weight @ through.bias + value.bias
            return w_key, b_key, w_value, b_value

        sources = (
            self.key.weight,
            self.key.bias,
            value.weight,
            value.bias,
            through.weight,
            through.bias,
        )
        return self.derived("folded", sources, fold)

    def _combine(self, weights: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """(B, T, H, S) weights, (B, T, S, H, D) values -> (B, T, C_out) before W_o."""
        raise NotImplementedError

    def forward(
        self,
        query_in: torch.Tensor,
        key_in: torch.Tensor,
        value_in: torch.Tensor,
        mask: torch.Tensor,
        through: nn.Linear | None = None,
    ) -> torch.Tensor:
        """Attend from the target to every slot at every step.

        Args:
            query_in: (B, T, Cq) target features F~_tar.
            key_in: (B, S, T, Ck) key features of every slot.
            value_in: (B, S, T, Cv) value inputs of every slot.
            mask: (B, S, T) bool, valid (slot, step) pairs.
            through: optional linear map P applied to ``key_in`` and ``value_in`` first
                (``K = W^K P(key_in)``, ``V = W^V P(value_in)``); computed without forming
                P's output: the scores as ``(W^K P_w)^T (G q) . x`` plus the constant
                ``(G q) . (W^K P_b + b^K)``, the values with the folded matrix
                ``W^V P_w``. The same function as projecting first, fewer operations.

        Returns:
            (B, T, Cq) ``LayerNorm(query_in + W_o(heads))``.
        """
        b, s, t = key_in.shape[:3]
        h, d = self.num_heads, self.head_dim
        q = self.query(query_in).reshape(b, t, h, d)
        gate = self._gate()
        if gate is not None:
            q = q * gate.to(q.dtype)
        if through is None:
            k = self.key(key_in).reshape(b, s, t, h, d)
            scores = torch.einsum("bthd,bsthd->bths", q, k)
            v = self.value(value_in.transpose(1, 2).contiguous())  # (B, T, S, H*D)
        else:
            w_key, b_key, w_value, b_value = self._folded(through)
            q_in = torch.einsum("bthd,hdc->bthc", q, w_key.to(q.dtype))
            values_t = value_in.transpose(1, 2).contiguous()  # (B, T, S, C)
            keys_t = values_t if key_in is value_in else key_in.transpose(1, 2)
            scores = torch.matmul(q_in, keys_t.to(q_in.dtype).transpose(2, 3))  # (B, T, H, S)
            scores = scores + (q * b_key.to(q.dtype)).sum(dim=-1, keepdim=True)
            v = F.linear(values_t, w_value, b_value)
        scores = scores / math.sqrt(d)
        weights = masked_softmax(scores, mask.permute(0, 2, 1)[:, :, None, :], dim=-1)
        out = self.output(self._combine(weights, v.reshape(b, t, s, h, d)))
        return self.norm(query_in + self.dropout(out))


class ShiftWindowAttention(_TargetToSceneAttention):
    """The SWA block (paper eqs. 2-4): windowed scores, tanh values, heads summed, skip.

    Args:
        history_steps: T (the map has L = T * H rows).
        window: (l, d); stride: (stride_x, stride_y); traversal: ``"grid"``/``"diagonal"``.
        Others: see :class:`_TargetToSceneAttention`.

    ``forward(query_in (B, T, Cq), key_in (B, S, T, Ck), value_in (B, S, T, Cv), mask
    (B, S, T) bool, through=None) -> (B, T, Cq)``; the scores are those of
    :func:`shift_window_scores` (the gate G applied to Q).
    """

    window_indicator: torch.Tensor

    def __init__(
        self,
        query_dim: int,
        key_dim: int,
        value_dim: int,
        num_heads: int,
        head_dim: int,
        history_steps: int,
        window: tuple[int, int],
        stride: tuple[int, int],
        traversal: str = "grid",
        value_hidden: int | None = None,
        dropout: float = 0.0,
    ) -> None:
        super().__init__(query_dim, key_dim, value_dim, num_heads, head_dim, value_hidden, dropout)
        self.history_steps = history_steps
        map_shape = (history_steps * num_heads, head_dim)
        indicator = window_indicator(map_shape, window, stride, traversal)
        self.register_buffer("window_indicator", indicator, persistent=False)
        count, (l, d) = indicator.shape[0], window
        init = map_shape[0] * map_shape[1] / (count * l * d)
        self.window_weights = nn.Parameter(torch.full((count,), init))  # W_a
        self.output = nn.Linear(head_dim, query_dim)

    def _gate(self) -> torch.Tensor:
        """G = sum_w W_a[w] 1_w as (T, H, D)."""

        def gate() -> torch.Tensor:
            g = torch.einsum("w,wld->ld", self.window_weights, self.window_indicator)
            return g.reshape(self.history_steps, self.num_heads, self.head_dim)

        return self.derived("gate", (self.window_weights, self.window_indicator), gate)

    def _combine(self, weights: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        # sum over heads and slots of weight * tanh(V) as one batched (1 x S*H) @ (S*H x D)
        # product; ``values`` is a fresh projection, so tanh may run in place
        b, t, s, h, d = values.shape
        tanh_v = tanh_(values).reshape(b * t, s * h, d)
        w = weights.permute(0, 1, 3, 2).reshape(b * t, 1, s * h).to(tanh_v.dtype)
        return torch.bmm(w, tanh_v).reshape(b, t, d)


class MultiHeadAttention(_TargetToSceneAttention):
    """Classical multi-head attention (ablation D): ``softmax(Q K^T / sqrt(D)) V`` per head,
    heads concatenated, ``W_o``, the same skip connection as the SWA.

    ``forward(query_in (B, T, Cq), key_in (B, S, T, Ck), value_in (B, S, T, Cv), mask
    (B, S, T) bool, through=None) -> (B, T, Cq)``.
    """

    def __init__(
        self,
        query_dim: int,
        key_dim: int,
        value_dim: int,
        num_heads: int,
        head_dim: int,
        value_hidden: int | None = None,
        dropout: float = 0.0,
    ) -> None:
        super().__init__(query_dim, key_dim, value_dim, num_heads, head_dim, value_hidden, dropout)
        self.output = nn.Linear(num_heads * head_dim, query_dim)

    def _combine(self, weights: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        weighted = values * weights.permute(0, 1, 3, 2)[..., None].to(values.dtype)
        return weighted.sum(dim=2).flatten(2)


def build_scene_attention(
    attention: str,
    *,
    query_dim: int,
    key_dim: int,
    value_dim: int,
    num_heads: int,
    head_dim: int,
    history_steps: int,
    window: tuple[int, int],
    stride: tuple[int, int],
    traversal: str = "grid",
    value_hidden: int | None = None,
    dropout: float = 0.0,
) -> nn.Module:
    """The SWA (``attention="swa"``) or the classical MHA (``"mha"``, ablation D)."""
    if attention == "swa":
        return ShiftWindowAttention(
            query_dim,
            key_dim,
            value_dim,
            num_heads,
            head_dim,
            history_steps,
            window,
            stride,
            traversal,
            value_hidden,
            dropout,
        )
    return MultiHeadAttention(
        query_dim, key_dim, value_dim, num_heads, head_dim, value_hidden, dropout
    )
