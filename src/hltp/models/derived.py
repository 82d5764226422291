"""Tensors computed from a module's parameters alone, kept between calls without autograd.

Several components compute something from their weights on every call, whatever the
batch: the SWA's window gate ``G = sum_w W_a[w] 1_w`` and its folded key and value maps
(:mod:`hltp.models.swa`), the student decoder's softmax mixing weights and maneuver
embeddings (:mod:`hltp.models.decoders`). In training these must be recomputed every step
(their gradients flow back to the weights). At inference (no autograd: ``torch.no_grad`` or
``torch.inference_mode``, validation, evaluation, a frozen teacher) they are the same
tensors from call to call until a weight changes, and at batch 1 recomputing them is a
noticeable share of the latency (each is a few small ops).

:class:`DerivedTensors` is a module mixin: ``self.derived(name, sources, compute)`` returns
``compute()``, cached while autograd is off and every tensor of ``sources`` is unchanged.
"Unchanged" is read off each tensor's storage address, dtype, device and version counter
(which every in-place update bumps: an optimiser step, ``load_state_dict``, ``copy_``), so a
cached value is never stale; ``Module.to`` / ``.float()`` / ``.cuda()`` also drop the cache.
Entries made under ``torch.inference_mode`` are served only there (inference tensors cannot
enter autograd elsewhere), and the autocast state is part of the key. Under tracing (ONNX
export, ``torch.jit.trace``, ``torch.compile``) nothing is cached: the graph computes the
value from the weights, as in training.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

import torch
from torch import nn

T = TypeVar("T")

StateKey = tuple[Any, ...]

_enabled = True


@contextmanager
def derived_cache_disabled() -> Iterator[None]:
    """Within the block every derived value is recomputed on every call, as in training
    (for benchmarks that compare with and without the cache, and for debugging)."""
    global _enabled
    previous, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = previous


def state_key(sources: Sequence[torch.Tensor | None]) -> StateKey | None:
    """What identifies the current values of ``sources`` and the modes they are read in.

    Returns:
        A hashable key, or None where it cannot be formed (a source is an inference tensor,
        which has no version counter): then nothing is cached.
    """
    try:
        tensors = tuple(
            None if t is None else (t.data_ptr(), t._version, t.dtype, t.device) for t in sources
        )
    except RuntimeError:  # inference tensors do not track versions
        return None
    modes = (
        torch.is_inference_mode_enabled(),
        torch.is_autocast_enabled("cpu"),
        torch.get_autocast_dtype("cpu"),
        torch.is_autocast_enabled("cuda"),
        torch.get_autocast_dtype("cuda"),
    )
    return tensors + modes


def _tracing() -> bool:
    """True while a graph is being recorded (``torch.jit.trace``, the TorchScript ONNX
    exporter, ``torch.compile``)."""
    jit_tracing: bool = torch.jit.is_tracing()  # type: ignore[attr-defined,no-untyped-call]
    return jit_tracing or torch.compiler.is_compiling()


class DerivedTensors(nn.Module):
    """An ``nn.Module`` that can keep tensors derived from its weights between inference calls
    (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__()
        self._derived_cache: dict[str, tuple[StateKey, Any]] = {}

    def derived(
        self, name: str, sources: Sequence[torch.Tensor | None], compute: Callable[[], T]
    ) -> T:
        """``compute()``, reused while autograd is off and ``sources`` are unchanged.

        Args:
            name: which derived value (one cache entry per name).
            sources: every tensor ``compute`` reads (parameters, buffers, other modules'
                weights); None entries are allowed (an absent bias).
            compute: builds the value from ``sources`` alone (never from a batch).
        """
        if not _enabled or torch.is_grad_enabled() or _tracing():
            return compute()
        key = state_key(sources)
        if key is None:
            return compute()
        hit = self._derived_cache.get(name)
        if hit is not None and hit[0] == key:
            value: T = hit[1]
            return value
        value = compute()
        self._derived_cache[name] = (key, value)
        return value

    def clear_derived(self) -> None:
        """Drop every cached value."""
        self._derived_cache.clear()

    def _apply(self, fn: Callable[[torch.Tensor], torch.Tensor], recurse: bool = True) -> Any:
        # .to() / .float() / .cuda() replace the weights: start afresh
        self.clear_derived()
        return super()._apply(fn, recurse)  # type: ignore[no-untyped-call]

    def __getstate__(self) -> dict[str, Any]:
        # pickling (checkpoints of whole modules, worker processes) carries no cache
        state = self.__dict__.copy()
        state["_derived_cache"] = {}
        return state
