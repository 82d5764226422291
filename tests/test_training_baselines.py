"""``hltp train cs-lstm|mha-lstm``: the baselines train with the teacher's loop on the tiny cache,
save a safe checkpoint that rebuilds them, and evaluate; cv / cv-kalman are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _training_cache import make_cache
from hltp.cli.main import main
from hltp.errors import ConfigError
from hltp.evaluation.evaluate import evaluate_on_cache
from hltp.models.registry import count_parameters
from hltp.training.checkpoint import load_model
from hltp.training.config import resolve_config
from hltp.training.module import model_kwargs
from hltp.training.trainer import train

QUICK = [
    "data.batch_size=16",
    "data.eval_batch_size=64",
    "trainer.limit_train_batches=3",
    "trainer.limit_val_batches=1",
    "trainer.epochs=2",
    "trainer.log_every_n_steps=1",
    "trainer.progress_bar=false",
    "trainer.accelerator=cpu",
    "loss.pretrain_epochs=1",
    "optim.restart_epochs=1",
]
SMALL = {
    "cs-lstm": ["model.overrides.encoder_size=16", "model.overrides.decoder_size=32"],
    "mha-lstm": ["model.overrides.encoder_size=16", "model.overrides.decoder_size=32"],
}


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("data"))


@pytest.mark.parametrize("kind", ["cs-lstm", "mha-lstm"])
def test_baseline_trains_saves_loads_and_evaluates(kind: str, cache: Path, tmp_path: Path) -> None:
    config = resolve_config(
        kind=kind, overrides=QUICK + SMALL[kind], flags={"data.cache": str(cache)}
    )
    result = train(config, tmp_path / kind)
    assert result.best.is_file() and result.last.is_file()
    assert np.isfinite(result.metrics["val/rmse"]) and result.metrics["val/rmse"] > 0
    loaded = load_model(result.best)
    assert loaded.kind == kind
    assert loaded.history_steps == 16  # the full 3 s history
    assert loaded.model.config.encoder_size == 16 and loaded.model.config.decoder_size == 32
    assert count_parameters(loaded.model) > 0
    evaluation = evaluate_on_cache(
        cache, checkpoint=result.best, split="test", modes=("most-likely", "oracle")
    )
    assert evaluation.model == kind and evaluation.num_modes == 9 and evaluation.samples > 0
    ml = evaluation.modes["most-likely"].rmse_m
    assert len(ml) == 5 and all(np.isfinite(v) and v > 0 for v in ml)
    # training changed the weights: a freshly built model of the same seed predicts differently
    from hltp.models.registry import build_model

    fresh = build_model(kind, seed=config.seed, **model_kwargs(config))
    trained = dict(loaded.model.state_dict())
    assert any(not (v == trained[k]).all() for k, v in fresh.state_dict().items())


@pytest.mark.parametrize(
    ("kind", "override", "message"),
    [
        ("cs-lstm", "model.overrides.hidden_size=8", "has no setting"),
        ("mha-lstm", "model.overrides.use_surround=false", "has no setting"),
    ],
)
def test_baseline_overrides_are_checked_against_its_own_config(
    kind: str, override: str, message: str, cache: Path
) -> None:
    config = resolve_config(kind=kind, overrides=[override], flags={"data.cache": str(cache)})
    with pytest.raises(ConfigError, match=message):
        model_kwargs(config)


def test_the_decoder_override_is_the_teachers_only(cache: Path) -> None:
    flags = {"data.cache": str(cache)}
    teacher = resolve_config(kind="teacher", overrides=["model.overrides.decoder=gru"], flags=flags)
    assert model_kwargs(teacher) == {"decoder": "gru"}
    student = resolve_config(kind="student", overrides=["model.overrides.decoder=gru"], flags=flags)
    with pytest.raises(ConfigError, match="student has no setting"):
        model_kwargs(student)


def test_baseline_refuses_ablations(cache: Path) -> None:
    with pytest.raises(ConfigError, match="ablation"):
        resolve_config(kind="cs-lstm", flags={"data.cache": str(cache), "ablation": "A"})


@pytest.mark.parametrize("kind", ["cv", "cv-kalman"])
def test_untrainable_baselines_are_refused(kind: str, cache: Path, tmp_path: Path, capsys) -> None:
    with pytest.raises(ConfigError, match="no parameters to train"):
        resolve_config(kind=kind, flags={"data.cache": str(cache)})
    code = main(["train", kind, "--data", str(cache), "--out", str(tmp_path / "run")])
    assert code == 2
    assert "no parameters to train" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_cli_trains_cs_lstm(cache: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cs"
    args = ["train", "cs-lstm", "--data", str(cache), "--out", str(out), "--no-progress"]
    for item in QUICK + SMALL["cs-lstm"]:
        args += ["--set", item]
    assert main(args) == 0
    assert "hltp train cs-lstm: done" in capsys.readouterr().out
    assert load_model(out).kind == "cs-lstm"
    code = main(
        [
            "train",
            "cs-lstm",
            "--data",
            str(cache),
            "--out",
            str(tmp_path / "x"),
            "--teacher",
            str(out / "best.safetensors"),
        ]
    )
    assert code == 2
