"""The Lightning callbacks and checkpoint IO of a run: training checkpoints written atomically,
and every best / last checkpoint also exported as the run's ``*.safetensors`` model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO

from hltp.io import atomic_path
from hltp.training.checkpoint import BEST_NAME, LAST_NAME, save_checkpoint
from hltp.training.config import MONITOR, TrainConfig, to_dict
from hltp.training.run_dir import CKPT_DIR, LAST_CKPT


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoints written to a temporary file and renamed into place."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: Any, storage_options: Any = None
    ) -> None:
        with atomic_path(Path(path), suffix=".ckpt") as tmp:
            torch.save(checkpoint, tmp)


class _ExportingCheckpoint(ModelCheckpoint):
    """A ModelCheckpoint whose every save also exports the model as ``*.safetensors``."""

    export_name: str = ""

    def __init__(self, run_dir: Path, data_summary: dict[str, Any], **kwargs: Any) -> None:
        super().__init__(
            dirpath=run_dir / CKPT_DIR,
            save_top_k=1,
            save_last=False,
            enable_version_counter=False,
            auto_insert_metric_name=False,
            **kwargs,
        )
        self.run_dir = run_dir
        self.data_summary = data_summary

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the saved state, also when the run directory was moved or copied.

        Lightning restores ``best_model_score`` only when the checkpoint's ``dirpath`` equals
        this one; otherwise it warns and forgets the score, so the first validation of a
        resumed copy would count as an improvement and overwrite ``best.safetensors`` with a
        worse model. A run's checkpoints always lie in ``<run dir>/checkpoints`` under fixed
        names, so the saved paths are moved to this run's folder instead.
        """
        saved_dir = state_dict.get("dirpath")
        if saved_dir is not None and self.dirpath is not None and saved_dir != self.dirpath:
            here = Path(self.dirpath)

            def moved(path: Any) -> Any:
                return str(here / Path(path).name) if path else path

            state_dict = {
                **state_dict,
                "dirpath": self.dirpath,
                "best_model_path": moved(state_dict.get("best_model_path")),
                "kth_best_model_path": moved(state_dict.get("kth_best_model_path")),
                "last_model_path": moved(state_dict.get("last_model_path")),
                "best_k_models": {
                    moved(path): score
                    for path, score in (state_dict.get("best_k_models") or {}).items()
                },
            }
        super().load_state_dict(state_dict)

    def _save_checkpoint(self, trainer: pl.Trainer, filepath: str) -> None:
        super()._save_checkpoint(trainer, filepath)
        if trainer.is_global_zero:
            export_model(
                trainer,
                trainer.lightning_module,
                self.run_dir / self.export_name,
                self.data_summary,
            )


class BestCheckpoint(_ExportingCheckpoint):
    """``checkpoints/best.ckpt`` + ``best.safetensors`` whenever ``val/rmse_horizons`` improves."""

    export_name = BEST_NAME

    def __init__(self, run_dir: Path, data_summary: dict[str, Any]) -> None:
        super().__init__(run_dir, data_summary, filename="best", monitor=MONITOR, mode="min")


class LastCheckpoint(_ExportingCheckpoint):
    """``checkpoints/last.ckpt`` + ``last.safetensors`` after every validation and every
    ``every_n_steps`` optimiser steps (0: epoch ends only). When training stops between
    those (``max_steps``), ``last.safetensors`` is still refreshed at the end, and the
    end-of-epoch save inherited from ``ModelCheckpoint`` writes ``last.ckpt`` there; a resume
    continues the cut epoch at its next batch.

    No step checkpoint is taken on an epoch's last batch: the save after that epoch's
    validation would then be skipped as the same step, and the checkpoint would stand for
    the epoch's end while taken before its validation and its end-of-epoch bookkeeping. A
    resume from it skipped that validation and left Lightning's epoch counters one behind,
    so the next resume trained the last epoch again (measured on a 30-minute SUMO teacher,
    100 batches an epoch and a step checkpoint every 1,000)."""

    export_name = LAST_NAME

    def __init__(self, run_dir: Path, data_summary: dict[str, Any], every_n_steps: int = 0) -> None:
        super().__init__(run_dir, data_summary, filename="last", monitor=None)
        self.every_n_steps = every_n_steps

    @property
    def state_key(self) -> str:
        return "LastCheckpoint"

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, *args: Any
    ) -> None:
        super().on_train_batch_end(trainer, pl_module, *args)
        step = trainer.global_step
        if (
            self.every_n_steps > 0
            and step % self.every_n_steps == 0
            and not trainer.fit_loop.epoch_loop.batch_progress.is_last_batch
            and self.dirpath is not None
            and not self._should_skip_saving_checkpoint(trainer)
        ):
            self._save_checkpoint(trainer, str(Path(self.dirpath) / LAST_CKPT))

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        super().on_train_end(trainer, pl_module)
        if self._last_global_step_saved != trainer.global_step and trainer.is_global_zero:
            export_model(trainer, pl_module, self.run_dir / LAST_NAME, self.data_summary)


class FinalPhaseEarlyStopping(EarlyStopping):
    """Early stopping that counts only in the final training phase.

    The loss changes at ``start_epoch`` (the MSE pre-training ends and the NLL + MSE phase
    begins), and the validation RMSE typically rises for an epoch or two after the switch.
    Counted from the first epoch, that rise alone stops a run whose best epoch was in the
    MSE phase: measured on the SUMO demo cache, a teacher stopped two epochs after the switch
    with its validation RMSE still at its pre-switch level. So validations before
    ``start_epoch`` are not checked, and the first one after it starts the count afresh (its
    own best, patience from zero). The best checkpoint (:class:`BestCheckpoint`) still
    compares every validation of the run.
    """

    def __init__(self, *args: Any, start_epoch: int = 0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.start_epoch = int(start_epoch)
        self.counting = False

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.current_epoch < self.start_epoch:
            return
        if not self.counting:
            self.counting = True
            self.wait_count = 0
            self.best_score = torch.tensor(torch.inf if self.mode == "min" else -torch.inf)
        super().on_validation_end(trainer, pl_module)

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "counting": self.counting}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore the count, the best score and the phase; keep the configured patience.

        Lightning's own state carries the patience of the run that saved it, which would
        silently undo a longer ``trainer.patience`` given on resume (a run stopped by
        patience continued with more of it). The config is the source of truth.
        """
        patience = self.patience
        self.counting = bool(state_dict.get("counting", False))
        super().load_state_dict({k: v for k, v in state_dict.items() if k != "counting"})
        self.patience = patience


def plain_metric(value: Any) -> Any:
    """A logged metric as a plain number (tensors unwrapped)."""
    return value.item() if isinstance(value, torch.Tensor) else value


def export_model(
    trainer: pl.Trainer, module: Any, path: Path, data_summary: dict[str, Any]
) -> None:
    """Write the module's model as a safe checkpoint with the training information."""
    config: TrainConfig = module.config
    metrics = {
        k: plain_metric(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")
    }
    meta = {
        "data": data_summary,
        "training": {
            "epoch": trainer.current_epoch,
            "global_step": trainer.global_step,
            "metrics": metrics,
            "ablation": config.ablation,
            "seed": config.seed,
            "teacher": config.distill.teacher if config.is_student else None,
            "config": to_dict(config),
        },
    }
    save_checkpoint(
        path,
        module.model,
        kind=config.kind,
        config=module.model_config_dict(),
        history_steps=module.history_steps,
        meta=meta,
    )
