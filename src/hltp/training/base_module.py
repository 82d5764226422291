"""The LightningModule the teacher and the student share: model, optimiser, schedule,
validation.

Schedule: epochs ``< loss.pretrain_epochs`` are the MSE-only pre-training phase, the rest the
NLL + MSE multitask phase; Adam with CosineAnnealingWarmRestarts stepped per batch
(``T_0 = optim.restart_epochs`` epochs, ``eta_min = optim.lr_min``; with
``optim.restart_warmup_epochs > 0`` every cycle starts with a linear warm-up,
:mod:`hltp.training.schedule`), so with the default
``restart_epochs == pretrain_epochs`` the learning rate restarts at ``optim.lr`` exactly when
the NLL phase starts. The validation figures are those of :mod:`hltp.training.validation`.
"""

from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.utilities.types import OptimizerLRSchedulerConfig

from hltp.errors import ConfigError
from hltp.models.output import Prediction
from hltp.samples.augment import HistoryNoise
from hltp.samples.batch import SceneBatch
from hltp.training.config import TrainConfig, from_dict, to_dict
from hltp.training.losses import Phase, TrackLoss, TrackLossConfig
from hltp.training.model_setup import build_training_model, model_history_steps
from hltp.training.schedule import build_scheduler
from hltp.training.validation import ValidationMetrics


class HltpModule(pl.LightningModule):
    """What the teacher and the student share: model, optimiser, schedule, validation.

    Args:
        config: the resolved training config (a :class:`TrainConfig` or its plain dict, which
            is what Lightning stores as hyper-parameters).
    """

    def __init__(self, config: TrainConfig | dict[str, Any]) -> None:
        super().__init__()
        if isinstance(config, dict):
            config = from_dict(config)
        self.config = config
        self.save_hyperparameters({"config": to_dict(config)})
        self.model, self.model_kwargs = build_training_model(config)
        self.history_steps = model_history_steps(self.model)
        if config.data.window == "initial" and self.history_steps != config.data.history_steps:
            raise ConfigError(
                f"data.window: initial shows the model the data.history_steps="
                f"{config.data.history_steps} oldest steps; set it to the {self.history_steps} "
                f"steps the {config.kind} reads"
            )
        if self.history_steps > config.data.history_steps:
            raise ConfigError(
                f"data.history_steps={config.data.history_steps} is shorter than the "
                f"{self.history_steps} steps the {config.kind} reads"
            )
        loss = config.loss
        self.track_config = TrackLossConfig(
            mse_weight=loss.mse_weight,
            maneuver_weight=loss.maneuver_weight,
            sigma_min=loss.sigma_min,
            rho_max=loss.rho_max,
            nll=loss.nll,
            nll_beta=loss.nll_beta,
        )
        self.val_metrics = ValidationMetrics(
            config.data.future_steps, self.track_config, config.data.rate_hz
        )
        self.history_noise = HistoryNoise(
            config.data.noise_position_m,
            config.data.noise_speed_mps,
            config.data.noise_acceleration_mps2,
        )

    def training_batch(self, batch: SceneBatch) -> SceneBatch:
        """A training batch as the model sees it: with the configured history noise
        (``data.noise_*``; the batch itself when there is none). Only the training steps call
        it, so validation and test batches are never perturbed. The draws come from torch's
        global generator, which ``hltp train --seed`` seeds."""
        return self.history_noise(batch)

    # ------------------------------------------------------------------ shared pieces
    @property
    def phase(self) -> Phase:
        """``"mse"`` during the pre-training epochs, then ``"nll"``."""
        return "mse" if self.current_epoch < self.config.loss.pretrain_epochs else "nll"

    def forward(self, batch: SceneBatch) -> Prediction:
        return self.model(batch)

    def model_config_dict(self) -> dict[str, Any]:
        """The model's full config as plain data (what a checkpoint stores to rebuild it)."""
        model_config = getattr(self.model, "config", None)
        if model_config is not None and hasattr(model_config, "to_dict"):
            return model_config.to_dict()
        return dict(self.model_kwargs)

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        # The random state of each step (dropout) is a function of (seed, step, rank) only,
        # so a resumed run draws the same numbers as an uninterrupted one.
        seed = (
            self.config.seed * 1_000_003 + self.global_step * 7_919 + self.global_rank * 104_729
        ) % (2**63)
        torch.manual_seed(seed)

    def _log_track(self, prefix: str, loss: TrackLoss, batch_size: int) -> None:
        self.log(f"{prefix}/mse", loss.mse.detach(), batch_size=batch_size)
        self.log(f"{prefix}/nll", loss.nll.detach(), batch_size=batch_size)
        self.log(f"{prefix}/maneuver_ce", loss.maneuver.detach(), batch_size=batch_size)
        self.log(f"{prefix}/track_coordinate", loss.coordinate.detach(), batch_size=batch_size)

    def validation_step(self, batch: SceneBatch, batch_idx: int) -> None:
        self.val_metrics.update(self.model(batch), batch)

    def on_validation_epoch_end(self) -> None:
        for name, value in self.val_metrics.compute_and_reset().items():
            self.log(name, value, prog_bar=name == "val/rmse_horizons")

    def extra_parameter_groups(self) -> list[dict[str, Any]]:
        """Parameter groups besides the model's (the student's KDM)."""
        return []

    def configure_optimizers(self) -> OptimizerLRSchedulerConfig:
        optim = self.config.optim
        groups = [
            {"params": [p for p in self.model.parameters() if p.requires_grad], "name": "model"}
        ]
        groups += self.extra_parameter_groups()
        optimizer = torch.optim.Adam(
            groups,
            lr=optim.lr,
            betas=(optim.betas[0], optim.betas[1]),
            weight_decay=optim.weight_decay,
        )
        steps_per_epoch = self._steps_per_epoch()
        first_cycle_steps = max(1, optim.restart_epochs * steps_per_epoch)
        warmup_steps = 0
        if optim.restart_warmup_epochs > 0:
            warmup_steps = round(optim.restart_warmup_epochs * steps_per_epoch)
            warmup_steps = min(first_cycle_steps - 1, max(1, warmup_steps))
        scheduler = build_scheduler(
            optimizer,
            lr_min=optim.lr_min,
            first_cycle_steps=first_cycle_steps,
            cycle_mult=optim.restart_mult,
            warmup_steps=warmup_steps,
        )
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "step", "frequency": 1},
        }

    def _steps_per_epoch(self) -> int:
        """Optimiser steps per epoch, computed from the data module without touching the
        trainer's dataloaders (asking the trainer would set them up before a resumed run
        has restored their state)."""
        trainer = getattr(self, "_trainer", None)
        datamodule = getattr(trainer, "datamodule", None) if trainer is not None else None
        if (
            trainer is None
            or datamodule is None
            or not hasattr(datamodule, "train_batches_per_epoch")
        ):
            return 1
        batches = int(datamodule.train_batches_per_epoch())
        limit = trainer.limit_train_batches
        if isinstance(limit, int):
            batches = min(batches, limit)
        elif limit is not None:
            batches = int(batches * limit)
        return max(1, batches // max(1, int(trainer.accumulate_grad_batches)))

    def _log_lr(self) -> None:
        optimizer = self.optimizers(use_pl_optimizer=False)
        first = optimizer[0] if isinstance(optimizer, list) else optimizer
        self.log("lr", first.param_groups[0]["lr"], prog_bar=False)
