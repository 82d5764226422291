"""Build the Lightning Trainer of a run: callbacks, loggers, strategy and limits from the config.

Several devices use DDP (``devices > 1`` or ``num_nodes > 1``): NCCL on GPUs, gloo on CPUs.
Every process sees its own share of each epoch (:mod:`hltp.training.datamodule`).
"""

from __future__ import annotations

import importlib.util
from datetime import timedelta
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.loggers import CSVLogger, Logger

from hltp.training.callbacks import (
    AtomicCheckpointIO,
    BestCheckpoint,
    FinalPhaseEarlyStopping,
    LastCheckpoint,
)
from hltp.training.config import MONITOR, TrainConfig
from hltp.training.progress import progress_bar_for


def _loggers(run_dir: Path) -> list[Logger]:
    loggers: list[Logger] = [CSVLogger(save_dir=str(run_dir), name="logs", version="")]
    if importlib.util.find_spec("tensorboard") or importlib.util.find_spec("tensorboardX"):
        from lightning.pytorch.loggers import TensorBoardLogger

        loggers.append(TensorBoardLogger(save_dir=str(run_dir), name="logs", version="tensorboard"))
    return loggers


def _strategy(config: TrainConfig) -> Any:
    trainer = config.trainer
    if trainer.devices == 1 and trainer.num_nodes == 1:
        return "auto"
    from lightning.pytorch.strategies import DDPStrategy

    on_cpu = trainer.accelerator == "cpu" or (
        trainer.accelerator == "auto" and not torch.cuda.is_available()
    )
    return DDPStrategy(process_group_backend="gloo" if on_cpu else "nccl")


def build_trainer(config: TrainConfig, run_dir: Path, data_summary: dict[str, Any]) -> pl.Trainer:
    """The Lightning Trainer of a run (see the module docstring)."""
    t = config.trainer
    callbacks: list[Any] = [
        BestCheckpoint(run_dir, data_summary),
        LastCheckpoint(run_dir, data_summary, every_n_steps=t.checkpoint_every_n_steps),
    ]
    if t.progress_bar:
        callbacks.append(progress_bar_for())  # a bar on a terminal, else lines
    if t.early_stopping:
        # validation decides the epochs; trainer.epochs is the ceiling
        # checked after each validation only; a run that ends before its first validation
        # (max_steps under an epoch) has nothing to stop on and is not an error
        # counted only once the final (NLL + MSE) phase has begun
        callbacks.append(
            FinalPhaseEarlyStopping(
                MONITOR,
                patience=t.patience,
                mode="min",
                check_finite=True,
                strict=False,
                check_on_train_epoch_end=False,
                start_epoch=config.loss.pretrain_epochs,
            )
        )
    return pl.Trainer(
        accelerator=t.accelerator,
        devices=t.devices,
        num_nodes=t.num_nodes,
        strategy=_strategy(config),
        precision=t.precision,
        max_epochs=t.epochs,
        max_steps=t.max_steps,
        max_time=_max_time(t.max_time_min),
        limit_train_batches=t.limit_train_batches,
        limit_val_batches=t.limit_val_batches,
        log_every_n_steps=t.log_every_n_steps,
        gradient_clip_val=config.optim.grad_clip or None,
        gradient_clip_algorithm="norm",
        deterministic=t.deterministic,
        default_root_dir=str(run_dir),
        logger=_loggers(run_dir),
        callbacks=callbacks,
        plugins=[AtomicCheckpointIO()],
        enable_progress_bar=t.progress_bar,
        enable_model_summary=t.progress_bar,
        use_distributed_sampler=False,
        num_sanity_val_steps=0,
    )


def _max_time(budget: float | None) -> timedelta | None:
    """Lightning's ``max_time`` for a wall-clock budget in minutes (None: no budget)."""
    return None if budget is None else timedelta(minutes=float(budget))
