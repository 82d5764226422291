"""Training config: packaged defaults = the dataclass defaults, resolution order, clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from hltp.errors import ConfigError
from hltp.training.config import (
    TrainConfig,
    default_config_text,
    load_config,
    parse_override,
    resolve_config,
    save_config,
    schedule_warnings,
    to_dict,
)


def test_packaged_yaml_equals_the_dataclass_defaults() -> None:
    assert yaml.safe_load(default_config_text()) == to_dict(TrainConfig())


def test_paper_defaults() -> None:
    c = TrainConfig()
    assert (c.optim.lr, c.optim.lr_min, c.data.batch_size) == (1e-3, 1e-5, 128)
    assert c.optim.grad_clip > 0 and c.loss.pretrain_epochs > 0
    assert (c.data.history_steps, c.data.future_steps, c.data.rate_hz) == (16, 25, 5.0)
    assert c.distill.modulation == "kdm"


def test_resolution_order_yaml_then_set_then_flags(tmp_path: Path) -> None:
    user = tmp_path / "user.yaml"
    user.write_text("optim:\n  lr: 5e-4\n  grad_clip: 5\ntrainer:\n  epochs: 7\n")
    config = resolve_config(
        kind="student",
        user_files=[user],
        overrides=["optim.lr=2e-4", "model.overrides.rnn_hidden=32", "distill.temperature=2"],
        flags={"trainer.epochs": 3, "trainer.devices": None, "data.cache": "cache"},
    )
    assert config.kind == "student"
    assert config.optim.lr == pytest.approx(2e-4)  # --set beats the file
    assert config.optim.grad_clip == 5.0  # from the file, int -> float
    assert config.trainer.epochs == 3  # the flag beats the file
    assert config.trainer.devices == 1  # None flags are skipped
    assert config.model.overrides == {"rnn_hidden": 32}
    assert config.distill.temperature == 2.0
    assert config.data.cache == "cache"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("optim.learning_rate=1", "unknown config key 'learning_rate'"),
        ("optimizer.lr=1", "unknown config key 'optimizer'"),
        ("optim.lr=fast", "optim.lr: expected a number, got 'fast'"),
        ("trainer.epochs=2.5", "trainer.epochs: expected an integer"),
        ("trainer.progress_bar=maybe", "trainer.progress_bar: expected true or false"),
        ("loss.nll=joint", "loss.nll: expected one of 'gt-mode', 'mixture'"),
        ("optim=3", "'optim' is a section"),
        ("trainer.epochs=0", "trainer.epochs: must be > 0"),
        ("optim.lr_min=0.1", "optim.lr_min: must be in"),
        ("loss.rho_max=1.0", "loss.rho_max: must be in (0, 1)"),
        ("loss.nll_beta=1.5", "loss.nll_beta: must be in [0, 1]"),
        ("loss.nll_beta=-0.1", "loss.nll_beta: must be in [0, 1]"),
        ("optim.betas=[0.9]", "optim.betas"),
        ("trainer.checkpoint_every_n_steps=-1", "trainer.checkpoint_every_n_steps: must be >= 0"),
        (
            "optim.restart_warmup_epochs=4",
            "optim.restart_warmup_epochs: must be in [0, optim.restart_epochs=4)",
        ),
        ("optim.restart_warmup_epochs=-0.5", "optim.restart_warmup_epochs: must be in"),
        ("optim.restart_warmup_epochs=.nan", "optim.restart_warmup_epochs: must be in"),
    ],
)
def test_bad_overrides_name_the_key(override: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        resolve_config(kind="teacher", overrides=[override])
    assert message in str(info.value)


def test_beta_nll_is_refused_with_the_mixture_nll() -> None:
    assert resolve_config(kind="student", overrides=["loss.nll_beta=0.5"]).loss.nll_beta == 0.5
    with pytest.raises(ConfigError, match=r"does not apply to loss\.nll: mixture"):
        resolve_config(kind="student", overrides=["loss.nll_beta=1", "loss.nll=mixture"])


@pytest.mark.parametrize("text", ["lr", "=3", "optim..lr=1"])
def test_malformed_set(text: str) -> None:
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_override(text)


def test_values_parse_as_yaml() -> None:
    assert parse_override("a.b=[1, 2]") == {"a": {"b": [1, 2]}}
    assert parse_override("a=null") == {"a": None}
    assert parse_override("a=true") == {"a": True}


def test_ablation_f_fixes_the_weights_and_unknown_ablation_fails() -> None:
    assert resolve_config(kind="student", flags={"ablation": "F"}).distill.modulation == "fixed"
    with pytest.raises(ConfigError, match="ablation: expected one of A, B, C, D, E, F"):
        resolve_config(kind="student", flags={"ablation": "G"})
    with pytest.raises(ConfigError, match="kind: expected one of"):
        resolve_config(kind="professor")


def test_bad_yaml_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="config file not found"):
        resolve_config(kind="teacher", user_files=[tmp_path / "missing.yaml"])
    broken = tmp_path / "broken.yaml"
    broken.write_text("optim: [unclosed\n")
    with pytest.raises(ConfigError, match="not a valid YAML file"):
        resolve_config(kind="teacher", user_files=[broken])
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        resolve_config(kind="teacher", user_files=[listing])


def test_saved_config_round_trips_as_plain_yaml(tmp_path: Path) -> None:
    config = resolve_config(
        kind="student-s",
        overrides=["optim.lr=3e-4", "model.overrides.dropout=0.2"],
        flags={"ablation": "D", "data.cache": "somewhere"},
    )
    path = tmp_path / "config.yaml"
    save_config(config, path)
    assert yaml.safe_load(path.read_text())["optim"]["lr"] == pytest.approx(3e-4)
    assert load_config(path) == config


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a: [unclosed\n", "not a valid YAML file"),
        ("- one\n- two\n", "expected a mapping of config settings at the top level, got list"),
        (b"\xff\xfe", "cannot read the config file"),
    ],
)
def test_a_bad_yaml_file_is_one_line_naming_it(
    tmp_path: Path, text: str | bytes, message: str
) -> None:
    from hltp.config_files import read_yaml_mapping

    path = tmp_path / "bad.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ConfigError, match=message) as info:
        read_yaml_mapping(path, "config")
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)
    (tmp_path / "empty.yaml").write_text("")
    assert read_yaml_mapping(tmp_path / "empty.yaml", "config") == {}


@pytest.mark.parametrize(
    ("patience", "restart_epochs", "epochs", "limit_val", "warns"),
    [
        (2, 3, 12, 1.0, True),  # the SUMO distillation runs: stopped right after a restart
        (3, 3, 12, 1.0, False),  # patience = the cycle
        (5, 3, 12, 1.0, False),
        (0, 3, 12, 1.0, False),  # no early stopping
        (2, 3, 12, 0, False),  # no validation, nothing to stop on
        (2, 12, 12, 1.0, False),  # no restart within the run
        (1, 4, 16, 1.0, True),
    ],
)
def test_schedule_warns_when_patience_is_shorter_than_the_cosine_cycle(
    patience: int, restart_epochs: int, epochs: int, limit_val: float, warns: bool
) -> None:
    config = resolve_config(
        kind="teacher",
        overrides=[
            f"trainer.patience={patience}",
            f"optim.restart_epochs={restart_epochs}",
            f"trainer.epochs={epochs}",
            f"trainer.limit_val_batches={limit_val}",
            "loss.pretrain_epochs=3",
        ],
    )
    messages = schedule_warnings(config)
    assert len(messages) == int(warns)
    if warns:
        assert f"trainer.patience={patience}" in messages[0]
        assert f"optim.restart_epochs={restart_epochs}" in messages[0]


def test_the_packaged_defaults_raise_no_schedule_warning() -> None:
    assert schedule_warnings(TrainConfig()) == []
