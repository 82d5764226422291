"""LightningModules: :class:`TeacherModule` and :class:`StudentModule` (paper, Training section).

Both compose a model of :func:`hltp.models.build_model` (built as :mod:`hltp.training.model_setup`
says) with the losses of :mod:`hltp.training.losses`, on the shared base
:class:`~hltp.training.base_module.HltpModule` (optimiser, schedule, validation); the student
adds a frozen teacher (:class:`~hltp.training.frozen_teacher.FrozenTeacher`), the
distillation terms of :mod:`hltp.training.distillation` and the loss modulation of
:mod:`hltp.training.kdm`.

The schedule is that of :mod:`hltp.training.base_module`, the validation figures those of
:mod:`hltp.training.validation`.
"""

from __future__ import annotations

from typing import Any

import torch

from hltp.errors import ConfigError
from hltp.models.output import Prediction
from hltp.samples.batch import SceneBatch
from hltp.training.base_module import HltpModule
from hltp.training.checkpoint import LoadedModel, load_model
from hltp.training.config import TrainConfig
from hltp.training.distillation import DistillationConfig, distillation_loss
from hltp.training.frozen_teacher import FrozenTeacher
from hltp.training.kdm import StudentLossLeaves, build_modulation
from hltp.training.losses import track_loss
from hltp.training.model_setup import (
    ABLATION_MODEL_OVERRIDES,
    ablation_applies_to,
    build_training_model,
    model_config_fields,
    model_history_steps,
    model_kwargs,
)
from hltp.training.teacher_outputs import TeacherOutputs, load_or_compute

__all__ = [
    "ABLATION_MODEL_OVERRIDES",
    "FrozenTeacher",
    "HltpModule",
    "StudentModule",
    "TeacherModule",
    "ablation_applies_to",
    "build_training_model",
    "model_config_fields",
    "model_history_steps",
    "model_kwargs",
    "module_for",
]


class TeacherModule(HltpModule):
    """Trains the teacher, or a baseline trained from the data alone (``cs-lstm``,
    ``mha-lstm``): ``L^tea`` = track loss on the ground-truth maneuver's mode (MSE phase, then
    NLL + MSE) + maneuver CE."""

    def training_step(self, batch: SceneBatch, batch_idx: int) -> torch.Tensor:
        batch = self.training_batch(batch)
        prediction = self.model(batch)
        loss = track_loss(prediction, batch, phase=self.phase, config=self.track_config)
        total = loss.total
        self.log("train/loss", total.detach(), prog_bar=True, batch_size=batch.batch_size)
        self._log_track("train", loss, batch.batch_size)
        self._log_lr()
        return total


class StudentModule(HltpModule):
    """Trains a student against a frozen teacher with distillation and KDM.

    ``L^stu = KDM(L^tra_man, L^tra_coor, L^dis_man, L^dis_coor)`` (or the plain sum, ablation
    F). The teacher checkpoint ``config.distill.teacher`` is loaded once, when the module is
    built.

    Args:
        config: the resolved config (``kind`` student or student-s).
        teacher: an already loaded teacher (tests); default: load ``config.distill.teacher``.
    """

    def __init__(
        self, config: TrainConfig | dict[str, Any], teacher: LoadedModel | None = None
    ) -> None:
        super().__init__(config)
        cfg = self.config
        if not cfg.is_student:
            raise ConfigError(f"StudentModule trains a student, not a {cfg.kind!r}")
        if teacher is None:
            if not cfg.distill.teacher:
                raise ConfigError(
                    "a student needs a teacher checkpoint: --teacher CKPT (distill.teacher), "
                    "or --set distill.modulation=none to train it without one"
                )
            teacher = load_model(cfg.distill.teacher)
        if teacher.kind != "teacher":
            raise ConfigError(
                f"{teacher.path}: expected a teacher checkpoint, got a {teacher.kind!r}"
            )
        if (
            cfg.distill.teacher_outputs == "online"
            and teacher.history_steps > cfg.data.history_steps
        ):
            raise ConfigError(
                f"the teacher reads {teacher.history_steps} history steps but data.history_steps "
                f"is {cfg.data.history_steps}"
            )
        self._check_teacher_ablation(teacher)
        self.teacher = FrozenTeacher(teacher)
        self.teacher_outputs: TeacherOutputs | None = None
        self.distill_config = DistillationConfig(
            temperature=cfg.distill.temperature,
            alpha=cfg.distill.alpha,
            sigma_min=cfg.loss.sigma_min,
            rho_max=cfg.loss.rho_max,
        )
        multimodal = bool(getattr(getattr(self.model, "config", None), "multimodal", True))
        self.modulation = build_modulation(
            cfg.distill.modulation,
            use_maneuver=multimodal,
            init_log_sigma=cfg.distill.init_log_sigma,
        )

    def _check_teacher_ablation(self, teacher: LoadedModel) -> None:
        """An ablation of a teacher-only component (B, C) needs a teacher trained with it."""
        ablation = self.config.ablation
        if ablation is None or ablation == "F" or ablation_applies_to(self.config.kind, ablation):
            return
        teacher_ablation = teacher.meta.get("training", {}).get("ablation")
        if teacher_ablation != ablation:
            raise ConfigError(
                f"ablation {ablation} removes a teacher component: train the teacher with "
                f"--ablation {ablation} and pass it with --teacher (this teacher has ablation "
                f"{teacher_ablation})"
            )

    def setup(self, stage: str) -> None:
        """Before fitting, with ``distill.teacher_outputs: precomputed``: the teacher's
        predictions of the training split, read from beside its checkpoint or computed now."""
        cfg = self.config
        if (
            stage != "fit"
            or cfg.distill.teacher_outputs != "precomputed"
            or self.teacher_outputs is not None
        ):
            return
        from hltp.samples.views import HistoryView

        datamodule = getattr(self.trainer, "datamodule", None)  # attached by Lightning's fit
        if datamodule is None:
            raise ConfigError("precomputed teacher outputs need the trainer's data module")
        view = HistoryView(
            steps=self.teacher.history_steps,
            rate_hz=cfg.data.rate_hz,
            future_steps=cfg.data.future_steps,
        )
        self.teacher.to(self.trainer.strategy.root_device)  # the pass runs where training will
        self.teacher_outputs = load_or_compute(
            self.teacher.model,
            self.teacher.path,
            datamodule.split_dataset(cfg.data.train_split, view),
            data_summary=datamodule.summary,
            split=cfg.data.train_split,
            view=view,
            batch_size=cfg.data.eval_batch_size,
            progress=cfg.trainer.progress_bar,
        )

    def teacher_prediction(self, batch: SceneBatch) -> Prediction:
        """The frozen teacher's prediction of ``batch``: looked up when precomputed, else run now."""
        if self.teacher_outputs is not None:
            return self.teacher_outputs.lookup(batch.sample_index, batch.future.device)
        return self.teacher(batch)

    def extra_parameter_groups(self) -> list[dict[str, Any]]:
        params = [p for p in self.modulation.parameters() if p.requires_grad]
        return [{"params": params, "name": "kdm"}] if params else []

    def training_step(self, batch: SceneBatch, batch_idx: int) -> torch.Tensor:
        batch = self.training_batch(batch)
        prediction = self.model(batch)
        teacher_prediction = self.teacher_prediction(batch)
        track = track_loss(prediction, batch, phase=self.phase, config=self.track_config)
        distill = distillation_loss(teacher_prediction, prediction, self.distill_config)
        leaves = StudentLossLeaves(
            track_maneuver=track.maneuver,
            track_coordinate=track.coordinate_nonnegative,
            distill_maneuver=distill.maneuver,
            distill_coordinate=distill.coordinate,
        )
        total = self.modulation(leaves)
        b = batch.batch_size
        self.log("train/loss", total.detach(), prog_bar=True, batch_size=b)
        self._log_track("train", track, b)
        self.log("train/distill_maneuver", distill.maneuver.detach(), batch_size=b)
        self.log("train/distill_coordinate", distill.coordinate.detach(), batch_size=b)
        for name, value in self.modulation.sigmas().items():
            self.log(f"kdm/{name}", value, batch_size=b)
        self._log_lr()
        return total


def module_for(config: TrainConfig, teacher: LoadedModel | None = None) -> HltpModule:
    """The LightningModule of ``config.kind`` (the baselines, and a student with
    ``distill.modulation: none``, train like the teacher: trajectory losses only)."""
    if config.is_student and config.distill.modulation != "none":
        return StudentModule(config, teacher=teacher)
    return TeacherModule(config)
