"""The student compiled ahead of time: ``torch.export`` and AOTInductor, for low latency.

:func:`compile_student` exports :class:`~hltp.models.export.StudentInference` with
``torch.export`` (dynamic B scenes and S slots; the history fixed at the student's T steps)
and compiles it with AOTInductor into a ``.pt2`` package: generated C++ with the weights
inside, run without the Python of the modules and with its elementwise operations fused. The
tensors that depend on the weights alone (the SWA gate, the folded key and value maps, the
decoder's mixing weights; :mod:`hltp.models.derived`) are computed in the graph on every call,
as under any export: Inductor's ``freezing``, which would fold them, fails on the embedding's
data-dependent gather of the present vehicles, and runtime constant folding measured no gain.
Its parallel loops take the thread count of the process that runs it
(``cpp.dynamic_threads``), not the compiling machine's. :func:`load_compiled` reads a package back as a
:class:`CompiledStudent`, which takes

* ``visual`` (B, S, T', 4) float32, S of every slot (T' >= T; the last T steps are read),
* ``step_mask`` (B, S, T') bool, ``vehicle_mask`` (B, S) bool, all on the CPU,

and returns ``{"trajectories": (B, M, F, 5), "mode_log_probs": (B, M)[, "lat_logits",
"lon_logits": (B, 3)]}``, the eager student's outputs up to float rounding. It checks the
shapes first: the compiled graph keeps no Python check of its own.

Compiling needs a C++ compiler (``$CXX``, else g++; clang++ on macOS) and takes one to two
minutes on 2 cores; running a package needs only PyTorch (or libtorch's
``AOTIModelPackageLoader`` in C++). The package is built for the CPU it is compiled on:
compile on the machine that runs it. Writing is atomic (:func:`hltp.io.atomic_path`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from hltp.errors import CheckpointError, ConfigError, ExportError
from hltp.io import atomic_path
from hltp.models.export import StudentInference, example_inputs
from hltp.models.output import Prediction
from hltp.models.student import HLTPStudent
from hltp.samples.batch import SceneBatch

META_KEY = "hltp.student"
"""The key of the package metadata (``aot_inductor.metadata``) that holds what
:class:`CompiledStudent` needs: the history length, the output names and the shape limits."""

DEFAULT_MAX_BATCH = 4096
DEFAULT_MAX_SLOTS = 64


@dataclass(frozen=True)
class CompiledStudent:
    """A student compiled by :func:`compile_student`, ready to run.

    Attributes:
        runner: the loaded AOTInductor model (``torch._inductor.aoti_load_package``).
        history_steps: T, the history steps the student reads.
        output_names: the names of the outputs, in order.
        max_batch: the most scenes per call the package accepts.
        max_slots: the most vehicle slots per scene (target included) it accepts.
        weights_sha256: :func:`weights_fingerprint` of the student it was compiled from.

    ``compiled(visual (B, S, T', 4), step_mask (B, S, T'), vehicle_mask (B, S)) ->
    {name: tensor}`` (see the module docstring).
    """

    runner: Any
    history_steps: int
    output_names: tuple[str, ...]
    max_batch: int
    max_slots: int
    weights_sha256: str

    def __call__(
        self, visual: torch.Tensor, step_mask: torch.Tensor, vehicle_mask: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Run the package on one batch.

        Raises:
            ConfigError: shapes that do not fit the student or the package's limits.
        """
        check_student_inputs(visual, step_mask, vehicle_mask, self.history_steps)
        devices = {t.device.type for t in (visual, step_mask, vehicle_mask)}
        if devices != {"cpu"}:
            raise ConfigError(
                f"the compiled student runs on the CPU; got inputs on {', '.join(sorted(devices))}"
            )
        batch, slots = visual.shape[:2]
        if not 1 <= batch <= self.max_batch or not 1 <= slots <= self.max_slots:
            raise ConfigError(
                f"the compiled student takes 1..{self.max_batch} scenes of 1..{self.max_slots} "
                f"slots; got {batch} scenes of {slots} slots (compile_student's max_batch / "
                "max_slots)"
            )
        start = visual.shape[2] - self.history_steps
        inputs = (
            visual[:, :, start:].float().contiguous(),
            step_mask[:, :, start:].bool().contiguous(),
            vehicle_mask.bool().contiguous(),
        )
        with torch.inference_mode():
            out = self.runner(*inputs)
        return dict(zip(self.output_names, out, strict=True))


class CompiledStudentModel(nn.Module):
    """A :class:`CompiledStudent` behind the models' ``forward(SceneBatch) -> Prediction``,
    for :class:`~hltp.inference.Predictor` and everything else that takes a model. It has no
    parameters; batches are moved to the CPU."""

    def __init__(self, compiled: CompiledStudent) -> None:
        super().__init__()
        self.compiled = compiled

    @property
    def history_steps(self) -> int:
        return self.compiled.history_steps

    def forward(self, batch: SceneBatch) -> Prediction:
        out = self.compiled(batch.visual.cpu(), batch.step_mask.cpu(), batch.vehicle_mask.cpu())
        return Prediction(
            out["trajectories"], out["mode_log_probs"], out.get("lat_logits"), out.get("lon_logits")
        )


def weights_fingerprint(model: nn.Module) -> str:
    """SHA-256 (hex) of ``model``'s state dict: every entry's name, dtype, shape and bytes, in
    name order. Equal for the same weights, whatever device or file they came from."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        value = tensor.detach().cpu().contiguous()
        digest.update(f"{name}:{value.dtype}:{tuple(value.shape)};".encode())
        digest.update(value.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def check_student_inputs(
    visual: torch.Tensor, step_mask: torch.Tensor, vehicle_mask: torch.Tensor, history_steps: int
) -> None:
    """Raise :class:`~hltp.errors.ConfigError` unless ``visual`` is (B, S, T', 4) with
    T' >= ``history_steps``, ``step_mask`` (B, S, T') and ``vehicle_mask`` (B, S)."""
    if visual.dim() != 4 or visual.shape[-1] != 4:
        raise ConfigError(f"visual must be (B, S, T', 4), got {tuple(visual.shape)}")
    if tuple(step_mask.shape) != tuple(visual.shape[:3]):
        raise ConfigError(
            f"step_mask must be {tuple(visual.shape[:3])} (visual's B, S, T'), "
            f"got {tuple(step_mask.shape)}"
        )
    if tuple(vehicle_mask.shape) != tuple(visual.shape[:2]):
        raise ConfigError(
            f"vehicle_mask must be {tuple(visual.shape[:2])} (visual's B, S), "
            f"got {tuple(vehicle_mask.shape)}"
        )
    if visual.shape[2] < history_steps:
        raise ConfigError(
            f"the model reads {history_steps} history steps but the inputs have "
            f"{visual.shape[2]}; prepare samples with a longer history"
        )


def cpp_compiler() -> str:
    """The C++ compiler AOTInductor will call: ``$CXX``, else ``g++`` (``clang++`` on macOS)."""
    return os.environ.get("CXX") or ("clang++" if sys.platform == "darwin" else "g++")


def first_line(exc: BaseException) -> str:
    """The first non-empty line of ``exc``'s message (torch's errors run to many lines)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def compile_student(
    student: HLTPStudent,
    path: str | Path,
    *,
    max_batch: int = DEFAULT_MAX_BATCH,
    max_slots: int = DEFAULT_MAX_SLOTS,
) -> Path:
    """Export ``student`` with ``torch.export`` and compile it with AOTInductor into the
    ``.pt2`` package ``path`` (atomically). The student is exported in eval mode and its
    mode restored.

    Args:
        student: a student (``student``, ``student-s`` or any student config).
        path: where the package goes; must end in ``.pt2``.
        max_batch: the most scenes per call (B is dynamic in 1..max_batch).
        max_slots: the most vehicle slots per scene (S is dynamic in 1..max_slots; the
            protocol's grid has 39).

    Returns:
        the path written.

    Raises:
        ConfigError: not a student, a path without ``.pt2`` or limits below 1.
        ExportError: no C++ compiler on PATH (checked before any work), or the export or
            the compilation failed.
    """
    path = Path(path)
    if path.suffix != ".pt2":
        raise ConfigError(f"{path}: an AOTInductor package must end in .pt2")
    if max_batch < 1 or max_slots < 1:
        raise ConfigError(f"max_batch and max_slots must be >= 1, got {max_batch}, {max_slots}")
    wrapper = StudentInference(student)
    compiler = cpp_compiler()
    if shutil.which(compiler) is None:
        raise ExportError(
            f"compiling the student needs a C++ compiler: '{compiler}' is not on PATH "
            "(install g++ or clang++, or set CXX)"
        )
    meta = {
        "history_steps": student.history_steps,
        "output_names": list(wrapper.output_names),
        "max_batch": int(max_batch),
        "max_slots": int(max_slots),
        "weights_sha256": weights_fingerprint(student),
    }
    batch = torch.export.Dim("batch", min=1, max=max_batch)
    slots = torch.export.Dim("slots", min=1, max=max_slots)
    dynamic = {name: {0: batch, 1: slots} for name in ("visual", "step_mask", "vehicle_mask")}
    configs = {
        "cpp.dynamic_threads": True,
        "aot_inductor.metadata": {META_KEY: json.dumps(meta)},
    }
    was_training = student.training
    student.eval()
    try:
        with torch.no_grad(), warnings.catch_warnings():
            # torch.export and Inductor warn about their own internals (deprecations, the
            # tracer's notes); hltp's warnings are not raised in here
            warnings.filterwarnings("ignore", module=r"torch(\.|$)")
            try:
                program = torch.export.export(
                    wrapper.eval(), example_inputs(student), dynamic_shapes=dynamic
                )
            except Exception as exc:  # torch.export raises many error types
                raise ExportError(f"torch.export of the student failed: {first_line(exc)}") from exc
            with atomic_path(path, suffix=".pt2") as tmp:
                try:
                    torch._inductor.aoti_compile_and_package(
                        program, package_path=str(tmp), inductor_configs=configs
                    )
                except OSError:
                    raise  # a full disk or a missing folder: the CLI names the path
                except Exception as exc:  # the C++ toolchain's errors come in many types
                    raise ExportError(
                        f"compiling the student with AOTInductor ({compiler}) failed: "
                        f"{first_line(exc)}"
                    ) from exc
    finally:
        student.train(was_training)
    return path


def load_compiled(path: str | Path) -> CompiledStudent:
    """A package written by :func:`compile_student`, on the CPU.

    Raises:
        CheckpointError: the file is missing, not an AOTInductor package, or has no
            ``hltp.student`` metadata (not written by :func:`compile_student`).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such compiled model")
    try:
        runner = torch._inductor.aoti_load_package(str(path))
    except Exception as exc:  # zip, loader and runtime errors
        raise CheckpointError(
            f"{path}: cannot load as an AOTInductor package: {first_line(exc)}"
        ) from None
    try:
        meta = json.loads(runner.get_metadata()[META_KEY])
        return CompiledStudent(
            runner,
            int(meta["history_steps"]),
            tuple(str(name) for name in meta["output_names"]),
            int(meta["max_batch"]),
            int(meta["max_slots"]),
            str(meta["weights_sha256"]),
        )
    except (KeyError, ValueError, TypeError):
        raise CheckpointError(
            f"{path}: no valid '{META_KEY}' metadata; compile it with "
            "hltp.models.compiled.compile_student"
        ) from None
