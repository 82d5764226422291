"""An experiment re-run with a higher ceiling or a longer patience continues its finished runs:
the rule by hand, and on a real run that the continued run equals the run trained afresh with
the new settings (same weights, bitwise)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from safetensors.torch import load_file

from _training_cache import make_cache
from hltp.experiments.extension import continuation_kind, effective_patience
from hltp.experiments.runs import DONE_NAME, Schedule, train_or_reuse
from hltp.experiments.specs import VARIANTS
from hltp.samples.cache import SampleCache
from hltp.training.run_dir import training_progress


def trainer(epochs: int, patience: int, limit_val_batches: float | int = 1.0) -> dict:
    return {"epochs": epochs, "patience": patience, "limit_val_batches": limit_val_batches}


@pytest.mark.parametrize(
    ("old", "new", "trained", "wait", "expected"),
    [
        # at its ceiling, still improving: more epochs to train
        (trainer(40, 8), trainer(60, 8), 40, 3, "resume"),
        # stopped by patience 8: the same patience with a higher ceiling stops there too
        (trainer(40, 8), trainer(60, 8), 34, 8, "finished"),
        # ... a longer patience continues it
        (trainer(40, 8), trainer(60, 16), 34, 8, "resume"),
        # ... and one that used up the longer patience too is finished
        (trainer(60, 16), trainer(100, 12 + 4), 42, 16, "finished"),
        # a shorter patience could have stopped the new run sooner
        (trainer(40, 8), trainer(60, 4), 34, 8, None),
        # more epochs trained than the new ceiling allows
        (trainer(40, 8), trainer(30, 8), 34, 8, None),
        # the new ceiling is where it stopped: nothing left to train
        (trainer(40, 8), trainer(34, 8), 34, 8, "finished"),
        # stopped by neither (max_steps or max_time): the new run would stop there as well
        (trainer(40, 8), trainer(60, 8), 20, 3, None),
        # early stopping off before: a run with it on could have stopped sooner
        (trainer(40, 0), trainer(60, 8), 40, 0, None),
        # ... off in both: only the ceiling counts
        (trainer(40, 0), trainer(60, 0), 40, 0, "resume"),
        # switching early stopping off is an infinite patience
        (trainer(40, 8), trainer(60, 0), 34, 8, "resume"),
        # no validation: no early stopping, whatever the patience says
        (trainer(4, 8, 0), trainer(6, 8, 0), 4, 0, "resume"),
    ],
)
def test_continuation_kind_by_hand(
    old: dict, new: dict, trained: int, wait: int, expected: str | None
) -> None:
    assert continuation_kind(old, new, trained, wait) == expected


def test_effective_patience() -> None:
    assert effective_patience(trainer(4, 3)) == 3
    assert effective_patience(trainer(4, 0)) == math.inf
    assert effective_patience(trainer(4, 3, 0)) == math.inf


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_cache(tmp_path_factory.mktemp("extension"))


def _schedule(*settings: str, patience: int = 0) -> Schedule:
    return Schedule(
        quick=True, accelerator="cpu", settings=(f"trainer.patience={patience}", *settings)
    )


def _train(cache: Path, root: Path, schedule: Schedule, seed: int = 0, log: list | None = None):
    summary = SampleCache.open(cache).summary
    return train_or_reuse(
        VARIANTS["cs-lstm"],
        seed,
        cache_dir=cache,
        data_summary=summary,
        runs_root=root,
        schedule=schedule,
        report=None if log is None else log.append,
    )


def _weights(path: Path) -> dict:
    return load_file(str(path))


@pytest.mark.parametrize("patience", [0, 3], ids=["no early stopping", "patience 3"])
def test_a_higher_ceiling_continues_the_finished_run_and_equals_a_fresh_run(
    cache: Path, tmp_path: Path, patience: int
) -> None:
    # the quick schedule: 2 epochs (one MSE, one NLL); patience 3 is not used up in them
    short = _train(cache, tmp_path / "runs", _schedule(patience=patience))
    source_best = short.checkpoint.read_bytes()
    longer = _schedule("trainer.epochs=3", patience=patience)
    log: list[str] = []
    continued = _train(cache, tmp_path / "runs", longer, log=log)
    assert log == [
        f"cs-lstm seed 0: continuing {short.run_dir} (2 epochs) with the new ceiling or patience"
    ]
    assert continued.run_dir != short.run_dir and not continued.reused
    done = json.loads((continued.run_dir / DONE_NAME).read_text())
    assert done["continued_from"] == short.run_dir.name
    assert training_progress(continued.run_dir / "checkpoints" / "last.ckpt")[0] == 3
    assert short.checkpoint.read_bytes() == source_best  # the earlier run is left as it was
    assert not list((tmp_path / "runs" / "cs-lstm").glob(".*partial"))
    # the same settings trained from the start, elsewhere
    fresh = _train(cache, tmp_path / "fresh", longer)
    assert "continued_from" not in json.loads((fresh.run_dir / DONE_NAME).read_text())
    assert fresh.fingerprint == continued.fingerprint
    for name in ("best.safetensors", "last.safetensors"):
        a, b = _weights(continued.run_dir / name), _weights(fresh.run_dir / name)
        assert a.keys() == b.keys()
        assert all((a[k] == b[k]).all() for k in a), name
    # a second call reuses the continued run
    again = _train(cache, tmp_path / "runs", longer)
    assert again.reused and again.run_dir == continued.run_dir
    # interrupted before its marker: resumed, and still recorded as a continuation
    (continued.run_dir / DONE_NAME).unlink()
    resumed = _train(cache, tmp_path / "runs", longer)
    assert not resumed.reused and resumed.run_dir == continued.run_dir
    done = json.loads((continued.run_dir / DONE_NAME).read_text())
    assert done["continued_from"] == short.run_dir.name


def test_a_run_is_not_continued_from_another_seed_or_other_settings(
    cache: Path, tmp_path: Path
) -> None:
    root = tmp_path / "runs"
    _train(cache, root, _schedule(), seed=1)
    other = _train(cache, root, _schedule("trainer.epochs=3"), seed=0)
    assert "continued_from" not in json.loads((other.run_dir / DONE_NAME).read_text())
    changed = _train(cache, root, _schedule("trainer.epochs=4", "optim.lr=5e-4"), seed=0)
    assert "continued_from" not in json.loads((changed.run_dir / DONE_NAME).read_text())


def test_a_run_stopped_where_the_new_settings_stop_is_copied_not_trained(
    cache: Path, tmp_path: Path
) -> None:
    import torch

    root = tmp_path / "runs"
    earlier = _train(cache, root, _schedule(patience=2))
    # a run stopped by its patience: the early stopper's count set to the patience used up
    last = earlier.run_dir / "checkpoints" / "last.ckpt"
    state = torch.load(last, map_location="cpu", weights_only=True)
    (key,) = [k for k in state["callbacks"] if k.startswith("FinalPhaseEarlyStopping")]
    state["callbacks"][key]["wait_count"] = 2
    torch.save(state, last)
    assert training_progress(last) == (2, 2)
    sessions = (earlier.run_dir / "sessions.jsonl").read_text()
    higher = _schedule("trainer.epochs=5", patience=2)
    log: list[str] = []
    copied = _train(cache, root, higher, log=log)
    assert log == [
        f"cs-lstm seed 0: copied from {earlier.run_dir} (2 epochs), which stopped where these "
        "settings stop"
    ]
    done = json.loads((copied.run_dir / DONE_NAME).read_text())
    assert done["continued_from"] == earlier.run_dir.name
    assert (copied.run_dir / "sessions.jsonl").read_text() == sessions  # nothing trained
    assert copied.checkpoint.read_bytes() == earlier.checkpoint.read_bytes()
    assert "epochs: 5" in (copied.run_dir / "config.yaml").read_text()
    # a longer patience than the one used up continues it
    longer = _schedule("trainer.epochs=3", patience=3)
    continued = _train(cache, root, longer)
    assert json.loads((continued.run_dir / DONE_NAME).read_text())["continued_from"] in {
        earlier.run_dir.name,
        copied.run_dir.name,
    }
    assert training_progress(continued.run_dir / "checkpoints" / "last.ckpt")[0] == 3
    # a shorter one is trained afresh
    shorter = _schedule("trainer.epochs=5", patience=1)
    afresh = _train(cache, root, shorter)
    assert "continued_from" not in json.loads((afresh.run_dir / DONE_NAME).read_text())
