"""``hltp experiment robustness``: the input frame, the prior and training-time history noise,
in domain and on another road.

Four teacher-free students, every seed, each adding one change to the row above it
(docs/models.md section 1 and the prior; docs/training.md, history noise):

1. the default (the paper's road-frame inputs, the constant-velocity prior);
2. ``model.overrides.input_frame=moving``;
3. + ``model.overrides.prior=constant_speed``;
4. + history noise ``data.noise_*`` (:data:`~hltp.experiments.specs.ROBUSTNESS_NOISE`).

``cv`` and ``cv-speed`` are the references. Tables (``OUT/robustness.md``, ``.csv``,
``_2.csv``): RMSE per horizon of the most likely mode and of the best of 9, mean ± sd. With
``--transfer-data DIR`` (for example the US-101 CommonRoad windows, ``hltp prepare --split
0,0,1``) the same runs on that cache: ``OUT/robustness_transfer.md`` and ``.csv``.
"""

from __future__ import annotations

from pathlib import Path

from hltp.experiments.runner import Context, train_variants
from hltp.experiments.specs import EXPERIMENT_MODELS
from hltp.experiments.variant_tables import write_here_and_there


def robustness(ctx: Context) -> list[Path]:
    """The robustness tables, and the transfer tables when ``ctx.transfer`` is set."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["robustness"])
    notes = (
        "Every student is trained without a teacher (`distill.modulation: none`), with the "
        "same schedule and seeds; each row adds one change to the row above it "
        "(docs/models.md: `input_frame`, `prior`; docs/training.md: history noise). The "
        "constant-velocity baselines have nothing to train and are evaluated once."
    )
    return write_here_and_there(
        ctx,
        runs,
        EXPERIMENT_MODELS["robustness"],
        stem="robustness",
        transfer_stem="robustness_transfer",
        notes=notes,
        title="hltp experiment robustness: transfer to another cache",
    )
