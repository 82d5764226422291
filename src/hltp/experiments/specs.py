"""What each experiment trains and evaluates: :class:`Variant` (one model to train or build)
and the variant lists of the paper's tables.

A variant is a model kind plus ``--set`` overrides, an ablation, and the name of the teacher
variant a student distils from. Two experiments that name the same variant (same kind,
overrides, ablation, teacher) share its trained runs.
"""

from __future__ import annotations

from dataclasses import dataclass

UNTRAINED: frozenset[str] = frozenset({"cv", "cv-speed", "cv-kalman"})
"""Kinds evaluated as built (nothing to train)."""

STUDENTS: frozenset[str] = frozenset({"student", "student-s"})

MISSING_SETS: tuple[tuple[int, int], ...] = ((3, 10), (4, 11), (5, 12), (6, 13), (7, 14))
"""The paper's missing-data test sets: steps a..b (1-based, of the 16-step 3 s history)
removed and refilled by linear interpolation."""


@dataclass(frozen=True)
class Variant:
    """One model of an experiment.

    Attributes:
        name: unique name within the experiments (also the run folder's name).
        kind: a model kind (``teacher``, ``student``, ``student-s``, ``cs-lstm``,
            ``mha-lstm``, ``cv``, ``cv-kalman``).
        label: the row label in the tables.
        overrides: ``--set`` strings of its training config (``model.overrides.x=...``).
        ablation: the paper's ablation A-F, or None.
        teacher: the name of the teacher variant a student distils from (students only).
    """

    name: str
    kind: str
    label: str
    overrides: tuple[str, ...] = ()
    ablation: str | None = None
    teacher: str | None = None

    @property
    def trainable(self) -> bool:
        return self.kind not in UNTRAINED


MOVING_FRAME: tuple[str, ...] = ("model.overrides.input_frame=moving",)
CONSTANT_SPEED: tuple[str, ...] = ("model.overrides.prior=constant_speed",)
ROBUSTNESS_NOISE: dict[str, float] = {
    "noise_position_m": 0.1,
    "noise_speed_mps": 0.2,
    "noise_acceleration_mps2": 1.0,
}
"""The history noise of the robustness experiment's last student (sds: m per axis, m/s,
m/s^2): about the excess of raw NGSIM's (US-101) position, speed and acceleration noise over
the re-extracted I-80 piece's (docs/results, "Transfer to US-101")."""

TEACHER = Variant("teacher", "teacher", "HLTP teacher")
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("cv", "cv", "Constant velocity"),
        Variant("cv-speed", "cv-speed", "Constant velocity from the speed"),
        Variant("cv-kalman", "cv-kalman", "CV + Kalman filter"),
        Variant("cs-lstm", "cs-lstm", "CS-LSTM"),
        Variant("mha-lstm", "mha-lstm", "MHA-LSTM (re-impl.)"),
        TEACHER,
        Variant("student", "student", "HLTP (student)", teacher="teacher"),
        Variant("student-s", "student-s", "HLTP (s)", teacher="teacher"),
        # ablations (Table IV a/b): A, D, E change the student; B, C the teacher it learns
        # from; F the loss modulation
        Variant("teacher-B", "teacher", "teacher, ablation B", ablation="B"),
        Variant("teacher-C", "teacher", "teacher, ablation C", ablation="C"),
        Variant("student-A", "student", "A: w/o vision pooling", ablation="A", teacher="teacher"),
        Variant(
            "student-B",
            "student",
            "B: w/o surround-aware encoder",
            ablation="B",
            teacher="teacher-B",
        ),
        Variant(
            "student-C", "student", "C: w/o teacher transformer", ablation="C", teacher="teacher-C"
        ),
        Variant("student-D", "student", "D: MHA instead of SWA", ablation="D", teacher="teacher"),
        Variant("student-E", "student", "E: single-modal", ablation="E", teacher="teacher"),
        Variant(
            "student-F",
            "student",
            "F: fixed loss weights (no KDM)",
            ablation="F",
            teacher="teacher",
        ),
        # the control of the distillation experiment: no teacher, no distillation terms
        Variant(
            "student-none",
            "student",
            "student without teacher",
            overrides=("distill.modulation=none",),
        ),
        # the output parametrisations (docs/models.md), each without a teacher
        Variant(
            "student-none-paper",
            "student",
            "paper: absolute offsets, no prior",
            overrides=(
                "distill.modulation=none",
                "model.overrides.prior=none",
                "model.overrides.residual=position",
            ),
        ),
        Variant(
            "student-none-position",
            "student",
            "constant-velocity prior + displacements",
            overrides=("distill.modulation=none", "model.overrides.residual=position"),
        ),
        Variant(
            "student-none-velocity",
            "student",
            "constant-velocity prior + integrated velocities (default)",
            overrides=("distill.modulation=none", "model.overrides.residual=velocity"),
        ),
        # the robustness experiment: each row adds one change to the one above it
        Variant(
            "student-none-moving",
            "student",
            "moving input frame",
            overrides=("distill.modulation=none", *MOVING_FRAME),
        ),
        Variant(
            "student-none-moving-speed",
            "student",
            "moving frame + constant-speed prior",
            overrides=("distill.modulation=none", *MOVING_FRAME, *CONSTANT_SPEED),
        ),
        Variant(
            "student-none-moving-speed-noise",
            "student",
            "moving frame + constant-speed prior + history noise",
            overrides=(
                "distill.modulation=none",
                *MOVING_FRAME,
                *CONSTANT_SPEED,
                *(f"data.{key}={value:g}" for key, value in ROBUSTNESS_NOISE.items()),
            ),
        ),
    )
}
"""Every variant an experiment may name, by name."""

OBSERVATION_STEPS: tuple[int, ...] = (4, 6, 8, 10, 12, 16)
"""T_obs of the observation experiment (the paper's 4, 6, 10, 12, 16 and the student's own 8)."""

STUDENT_HISTORY_STEPS = 8
TEACHER_HISTORY_STEPS = 16
STUDENT_SWA_MAP = (32, 48)
"""(L, D) of the student's SWA maps: 8 steps x 4 heads rows, head_dim 48 columns."""
STUDENT_SWA = ((16, 24), (4, 6))
"""The student's default SWA window (l, d) and strides (stride_x, stride_y)."""

SWA_STRIDES: tuple[tuple[int, int], ...] = ((4, 4), (4, 6), (4, 8), (4, 12), (8, 12))
"""Strides of Table V (a) on the student's map: the paper's (8|16, 4..12) with stride_x halved
(its x values refer to the teacher's 64-row map, the student's has 32 rows)."""
SWA_WINDOW_WIDTHS: tuple[int, ...] = (12, 18, 24, 30, 36)
"""Window widths d of Table V (b) (the paper's y = 12 .. 36), strides (4, 6)."""


def swa_window_rows(
    stride: tuple[int, int], width: int, map_shape: tuple[int, int] = STUDENT_SWA_MAP
) -> int:
    """The window height l that makes z_x = z_y for ``stride`` and window width ``width``:
    ``z = (D - d) / stride_y + 1`` and ``l = L - stride_x (z - 1)``.

    Raises:
        ValueError: no such window (the strides do not tile the map, or l < 1).
    """
    rows, cols = map_shape
    sx, sy = stride
    if (cols - width) % sy:
        raise ValueError(f"stride_y {sy} does not tile D - d = {cols - width}")
    z = (cols - width) // sy + 1
    height = rows - sx * (z - 1)
    if height < 1:
        raise ValueError(f"no window fits: l = {height} for strides {stride}, width {width}")
    return height


def observation_variant(steps: int, window: str = "recent") -> Variant:
    """The student reading ``steps`` history steps, its SWA scaled with them (window 2T x 24,
    strides T/2 x 6: z_x = z_y = 5 as in the default 8-step student).

    ``window="recent"``: the steps ending now; ``"initial"``: the oldest ``steps`` of the 3 s
    window (trained and tested on them; the teacher it distils from still reads its recent 16,
    through precomputed outputs). All 16 steps are the same window either way."""
    if steps == TEACHER_HISTORY_STEPS:
        window = "recent"
    if steps == STUDENT_HISTORY_STEPS and window == "recent":
        return VARIANTS["student"]
    overrides: tuple[str, ...] = (
        f"model.overrides.history_steps={steps}",
        f"model.overrides.swa_window=[{2 * steps}, 24]",
        f"model.overrides.swa_stride=[{max(1, steps // 2)}, 6]",
    )
    if window == "initial":
        overrides += ("data.window=initial", f"data.history_steps={steps}")
    suffix = "" if window == "recent" else "-initial"
    return Variant(
        f"student-T{steps}{suffix}",
        "student",
        f"HLTP, T_obs = {steps} ({window})",
        teacher="teacher",
        overrides=overrides,
    )


def swa_variant(window: tuple[int, int], stride: tuple[int, int]) -> Variant:
    """The student with SWA window (l, d) and strides (stride_x, stride_y)."""
    if (window, stride) == STUDENT_SWA:
        return VARIANTS["student"]
    (l, d), (sx, sy) = window, stride
    return Variant(
        f"student-swa-w{l}x{d}-s{sx}x{sy}",
        "student",
        f"HLTP, window {l} x {d}, strides {sx} / {sy}",
        teacher="teacher",
        overrides=(
            f"model.overrides.swa_window=[{l}, {d}]",
            f"model.overrides.swa_stride=[{sx}, {sy}]",
        ),
    )


def swa_stride_variants() -> list[Variant]:
    """Table V (a): the strides, each with the window height that keeps z_x = z_y (d = 24)."""
    return [swa_variant((swa_window_rows(s, 24), 24), s) for s in SWA_STRIDES]


def swa_size_variants() -> list[Variant]:
    """Table V (b): the window widths, strides (4, 6), window height keeping z_x = z_y."""
    return [swa_variant((swa_window_rows((4, 6), d), d), (4, 6)) for d in SWA_WINDOW_WIDTHS]


def register(variants: list[Variant]) -> tuple[str, ...]:
    """Add generated variants to :data:`VARIANTS`; returns their names."""
    for variant in variants:
        VARIANTS.setdefault(variant.name, variant)
    return tuple(v.name for v in variants)


OVERALL = ("cv", "cv-kalman", "cs-lstm", "mha-lstm", "teacher", "student", "student-s")
COMPONENTS = (
    "student",
    "student-A",
    "student-B",
    "student-C",
    "student-D",
    "student-E",
    "student-F",
)
MISSING_MODELS = OVERALL
DISTILLATION = ("cv", "teacher", "student-none", "student-F", "student")
"""The distillation experiment: a student without teacher, with fixed weights (F), with KDM."""
PARAMETRISATION = ("cv", "student-none-paper", "student-none-position", "student-none-velocity")
"""The parametrisation experiment: the student's output forms, without a teacher."""
ROBUSTNESS = (
    "cv",
    "cv-speed",
    "student-none",
    "student-none-moving",
    "student-none-moving-speed",
    "student-none-moving-speed-noise",
)
"""The robustness experiment: the input frame, the prior and history noise, without a teacher."""
OBSERVATION = register([observation_variant(t) for t in OBSERVATION_STEPS])
OBSERVATION_INITIAL = register([observation_variant(t, "initial") for t in OBSERVATION_STEPS])
SWA_STRIDE_NAMES = register(swa_stride_variants())
SWA_SIZE_NAMES = register(swa_size_variants())

EXPERIMENT_MODELS: dict[str, tuple[str, ...]] = {
    "overall": OVERALL,
    "components": COMPONENTS,
    "observation": OBSERVATION + OBSERVATION_INITIAL,
    "missing": MISSING_MODELS,
    "swa": SWA_STRIDE_NAMES + SWA_SIZE_NAMES,
    "protocols": OVERALL,
    "distillation": DISTILLATION,
    "parametrisation": PARAMETRISATION,
    "robustness": ROBUSTNESS,
}
"""The variants each experiment trains and evaluates (the teachers they need come with them:
:func:`with_teachers`)."""


def with_teachers(names: tuple[str, ...]) -> list[Variant]:
    """The variants ``names`` preceded by the teachers they need, each once, teachers first."""
    out: list[Variant] = []
    for name in names:
        variant = VARIANTS[name]
        if variant.teacher is not None:
            teacher = VARIANTS[variant.teacher]
            if teacher not in out:
                out.insert(sum(v.kind == "teacher" for v in out), teacher)
        if variant not in out:
            out.append(variant)
    return out
