"""``hltp experiment parametrisation``: what the decoder's outputs are relative to, measured.

Three students of the same architecture, trained without a teacher (so the teacher's quality
does not enter), every seed: the paper's absolute offsets (``prior=none``), offsets from the
constant-velocity prior (``residual=position``) and integrated velocity corrections on the
prior (``residual=velocity``, the students' default; docs/models.md); constant velocity as the reference.
Tables (``OUT/parametrisation.md``, ``.csv``, ``_2.csv``): RMSE per horizon of the most likely
mode and of the best of 9 modes, mean ± sd over seeds.

With ``--transfer-data DIR`` the same trained models are also evaluated on another cache (for
example the US-101 CommonRoad windows, prepared with ``--split 0,0,1``):
``OUT/transfer.md`` and ``.csv``, with constant velocity beside them.
"""

from __future__ import annotations

from pathlib import Path

from hltp.experiments.runner import Context, train_variants
from hltp.experiments.specs import EXPERIMENT_MODELS
from hltp.experiments.variant_tables import write_here_and_there


def parametrisation(ctx: Context) -> list[Path]:
    """The parametrisation tables, and the transfer table when ``ctx.transfer`` is set."""
    runs = train_variants(ctx, EXPERIMENT_MODELS["parametrisation"])
    notes = (
        "Every student is trained without a teacher (`distill.modulation: none`), with the "
        "same schedule and seeds; only the output parametrisation differs (docs/models.md: "
        "`prior`, `residual`). Constant velocity has nothing to train and is evaluated once."
    )
    return write_here_and_there(
        ctx,
        runs,
        EXPERIMENT_MODELS["parametrisation"],
        stem="parametrisation",
        transfer_stem="transfer",
        notes=notes,
        title="hltp experiment parametrisation: transfer to another cache",
    )
