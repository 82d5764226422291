"""Model configuration: sizes, the visual sector, the SWA windows and the ablation switches.

One frozen dataclass, :class:`ModelConfig`, describes a teacher or a student completely;
the registry (:mod:`hltp.models.registry`) holds the paper's three configurations and
``build_model(name, **overrides)`` changes any field. Invalid combinations raise
:class:`~hltp.errors.ConfigError` when the config is created, so a model that builds is a
model that runs.

Ablation switches (paper, Ablation Studies, Table "ablation"):

* A ``use_vision_pooling=False``: no vision-aware pooling, every vehicle weighted 1;
* B ``use_surround=False``: no surround-aware encoder (teacher);
* C ``use_transformer=False``: no transformer over O_vis and O_sur (teacher);
* D ``attention="mha"``: classical multi-head attention instead of the SWA;
* E ``multimodal=False``: a single-mode decoder (no maneuver heads, M = 1).

F (no knowledge-distillation modulation) is a training option, not a model one.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any, Literal

from hltp.errors import ConfigError
from hltp.models.decoders import STEP_EMBEDDING_INITS, StepEmbeddingInit
from hltp.models.input_frame import INPUT_FRAMES, InputFrame
from hltp.models.prior import RESIDUALS, TRAJECTORY_PRIORS, Residual, TrajectoryPrior

ModelKind = Literal["teacher", "student"]
AttentionKind = Literal["swa", "mha"]
WindowTraversal = Literal["grid", "diagonal"]
GatVariant = Literal["gat", "gatv2"]
DecoderKind = Literal["transformer", "gru"]
DECODER_KINDS: tuple[str, ...] = ("transformer", "gru")

SPEED_THRESHOLDS_KMH: tuple[float, ...] = (0.0, 30.0, 60.0, 90.0)
"""The paper's speed thresholds (km/h): band k is ``[threshold_k, threshold_{k+1})``."""

SECTOR_ANGLES_DEG: tuple[float, ...] = (120.0, 100.0, 75.0, 42.0)
"""Full central angle (degrees) of the central visual field in each speed band."""

SECTOR_RADII_M: tuple[float, ...] = (17.0, 33.0, 50.0, 67.0)
"""Reach (metres) of the central visual field in each speed band: the distance covered in
2 s (the two-second rule) at the band's upper speed (30, 60, 90 km/h; 120 km/h for the top
band), rounded to the metre."""


@dataclass(frozen=True)
class ModelConfig:
    """Everything that defines one HLTP network.

    Shapes below use B scenes, S = N+1 vehicle slots, T history steps, F future steps.

    Attributes:
        kind: ``"teacher"`` or ``"student"``.
        history_steps: T the model reads (teacher 16 = 3 s, student 8 = 1.5 s at 5 Hz); a
            batch with more steps is cut to its most recent T.
        future_steps: F predicted steps (25 = 5 s at 5 Hz).
        use_vision_pooling: ablation A when False.
        use_surround: ablation B when False (teacher only).
        use_transformer: ablation C when False (teacher only).
        attention: ``"swa"`` (the paper) or ``"mha"`` (ablation D).
        multimodal: 9 maneuver modes (True) or one mode (ablation E).
        embed_size: E, width of the vehicle features, O_vis, O_sur and I.
        rnn_hidden: hidden size of the recurrent encoder (teacher LSTM, student GRU) and,
            for the student, of the GRU decoder.
        num_heads: H attention heads of the SWA / MHA.
        head_dim: D, query/key/value width per head.
        swa_window: (l, d) window size in rows x columns of the (L x D) = (T*H x D) query
            and key maps (see :mod:`hltp.models.swa`).
        swa_stride: (stride_x, stride_y) window strides in rows and columns.
        swa_traversal: ``"grid"``: every (m, n) window pair of the paper's double sum;
            ``"diagonal"``: windows advance in both directions together (m = n).
        speed_thresholds_kmh: lower speed limits of the visual-sector bands (km/h).
        sector_angles_deg: full central angle per band (degrees), narrowing with speed.
        sector_radii_m: reach per band (metres), growing with speed.
        w_central_init: initial w_c (weight inside the central field).
        w_peripheral_init: initial w_n (weight outside it).
        feature_scale: divisors applied to the 4 channels of S before the networks
            (m, m, m/s, m/s^2): keeps inputs near unit size; the library stays SI.
        output_scale: metres per unit of the raw mean / sigma outputs.
        sigma_floor: added to every sigma (m) so sigma > 0 in any precision.
        rho_limit: |rho| <= rho_limit < 1.
        surround_channels: (c1, c2) channels of the 1x1 and 3x3 convolutions.
        gat_variant: ``"gatv2"`` (as the released code) or ``"gat"``.
        gat_heads: heads of the first GAT layer (the second has one).
        transformer_layers: (encoder, decoder) layers of the teacher's transformer.
        transformer_heads: heads of every transformer attention.
        transformer_ff: feed-forward width of the transformer layers.
        decoder: which decoder the model has: ``None`` (default) its own, the teacher's
            transformer decoder or the student's GRU decoder; ``"gru"`` gives the teacher the
            student's GRU decoder (:class:`~hltp.models.decoders.GRUMultimodalDecoder`, sized
            by ``decoder_input``, ``rnn_hidden`` and ``decoder_chunk``) on its own encoder, an
            architectural control that is not in the paper; the student has only its GRU.
        decoder_layers: layers of the teacher's transformer decoder.
        step_embedding_init: how the teacher decoder's learned step embedding P starts:
            ``"sinusoidal"`` (default) the sine-cosine position code of Vaswani et al. at unit
            amplitude, ``"normal"`` N(0, 0.02^2) (this project's first initialisation; see
            :class:`~hltp.models.decoders.TransformerMultimodalDecoder`). Only the
            initialisation differs: P is learned either way.
        decoder_input: width of the student's GRU decoder input.
        decoder_chunk: future steps the student's GRU decoder emits per recurrent step
            (1: one GRU step per output step; 5: one per second).
        dropout: dropout probability in the teacher (surround, transformer, decoder).
        prior: what the decoders' means are relative to (:mod:`hltp.models.prior`):
            ``"constant_velocity"`` (default) the target's constant-velocity extrapolation,
            ``"none"`` the paper's absolute offsets from the target's position now.
        residual: what the decoders' mean outputs are: ``"velocity"`` (default; the registered
            teacher uses ``"mean_acceleration"``) velocities (m/s) integrated over the future
            steps, ``"mean_acceleration"`` each step's mean acceleration since now (m/s^2)
            times half its time squared, ``"mean_velocity"`` its mean velocity (m/s) times
            its time, ``"position"`` displacements (m)
            (:mod:`hltp.models.prior`).
        step_s: period of the history and future steps (s), 0.2 at the protocol's 5 Hz;
            used by the prior, the integration and the moving input frame.
        input_frame: the frame the networks read the history in
            (:mod:`hltp.models.input_frame`): ``"road"`` (default) the paper's S,
            ``"moving"`` S relative to the target's constant-velocity motion (positions
            minus the prior's velocity times the time, the target's speed minus its speed
            now), so that a uniform change of speed does not change what the networks read.
    """

    kind: ModelKind
    history_steps: int
    future_steps: int = 25
    use_vision_pooling: bool = True
    use_surround: bool = False
    use_transformer: bool = False
    attention: AttentionKind = "swa"
    multimodal: bool = True
    embed_size: int = 128
    rnn_hidden: int = 64
    num_heads: int = 4
    head_dim: int = 48
    swa_window: tuple[int, int] = (32, 24)
    swa_stride: tuple[int, int] = (8, 6)
    swa_traversal: WindowTraversal = "grid"
    speed_thresholds_kmh: tuple[float, ...] = SPEED_THRESHOLDS_KMH
    sector_angles_deg: tuple[float, ...] = SECTOR_ANGLES_DEG
    sector_radii_m: tuple[float, ...] = SECTOR_RADII_M
    w_central_init: float = 1.0
    w_peripheral_init: float = 0.2
    feature_scale: tuple[float, float, float, float] = (10.0, 10.0, 10.0, 1.0)
    output_scale: float = 10.0
    sigma_floor: float = 1e-3
    rho_limit: float = 0.999
    surround_channels: tuple[int, int] = (32, 64)
    gat_variant: GatVariant = "gatv2"
    gat_heads: int = 4
    transformer_layers: tuple[int, int] = (2, 2)
    transformer_heads: int = 4
    transformer_ff: int = 256
    decoder: DecoderKind | None = None
    decoder_layers: int = 2
    step_embedding_init: StepEmbeddingInit = "sinusoidal"
    decoder_input: int = 32
    decoder_chunk: int = 1
    dropout: float = 0.1
    prior: TrajectoryPrior = "constant_velocity"
    residual: Residual = "velocity"
    step_s: float = 0.2
    input_frame: InputFrame = "road"

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def surround_steps(self) -> int:
        """Steps of the context matrices M the surround-aware encoder reads: T/4."""
        return max(1, self.history_steps // 4)

    @property
    def swa_map_shape(self) -> tuple[int, int]:
        """(L, D) of the SWA's query and key maps: L = T * H rows, D = head_dim columns."""
        return self.history_steps * self.num_heads, self.head_dim

    @property
    def swa_window_counts(self) -> tuple[int, int]:
        """(z_x, z_y) = ((L - l)/stride_x + 1, (D - d)/stride_y + 1)."""
        (rows, cols), (l, d), (sx, sy) = self.swa_map_shape, self.swa_window, self.swa_stride
        return (rows - l) // sx + 1, (cols - d) // sy + 1

    @property
    def decoder_kind(self) -> DecoderKind:
        """The decoder this config builds: ``decoder``, or the kind's own where it is None
        (teacher ``"transformer"``, student ``"gru"``)."""
        if self.decoder is not None:
            return self.decoder
        return "transformer" if self.kind == "teacher" else "gru"

    @property
    def num_modes(self) -> int:
        """9 (3 lateral x 3 longitudinal) or 1."""
        return 9 if self.multimodal else 1

    def replace(self, **overrides: Any) -> ModelConfig:
        """A copy with ``overrides`` applied (validated); unknown names -> ConfigError."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(
                f"unknown model option(s) {', '.join(unknown)}; options: {', '.join(sorted(known))}"
            )
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (tuples become lists)."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys -> ConfigError. A config without
        ``prior`` was saved before the field existed, when the decoders emitted absolute
        offsets: it reads as ``prior="none"``; one without ``residual``, saved when the outputs
        were displacements, reads as ``residual="position"``."""
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(f"unknown model option(s) in config: {', '.join(unknown)}")
        values: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in data.items()
        }
        values.setdefault("prior", "none")
        values.setdefault("residual", "position")
        return cls(**values)


def _validate(c: ModelConfig) -> None:
    def need(ok: bool, message: str) -> None:
        if not ok:
            raise ConfigError(f"model config ({c.kind}): {message}")

    need(c.kind in ("teacher", "student"), f"kind must be 'teacher' or 'student', got {c.kind!r}")
    need(c.attention in ("swa", "mha"), f"attention must be 'swa' or 'mha', got {c.attention!r}")
    need(c.swa_traversal in ("grid", "diagonal"), "swa_traversal must be 'grid' or 'diagonal'")
    need(c.gat_variant in ("gat", "gatv2"), "gat_variant must be 'gat' or 'gatv2'")
    for name in (
        "history_steps",
        "future_steps",
        "embed_size",
        "rnn_hidden",
        "num_heads",
        "head_dim",
        "gat_heads",
        "transformer_heads",
        "transformer_ff",
        "decoder_input",
        "decoder_chunk",
    ):
        need(int(getattr(c, name)) >= 1, f"{name} must be >= 1, got {getattr(c, name)}")
    need(c.decoder_layers >= 1, "decoder_layers must be >= 1")
    need(
        c.decoder is None or c.decoder in DECODER_KINDS,
        f"decoder must be one of {DECODER_KINDS} or None (the model's own), got {c.decoder!r}",
    )
    need(
        all(n >= 0 for n in c.transformer_layers) and len(c.transformer_layers) == 2,
        f"transformer_layers must be two counts >= 0, got {c.transformer_layers}",
    )
    need(0.0 <= c.dropout < 1.0, f"dropout must be in [0, 1), got {c.dropout}")
    need(
        c.embed_size % c.transformer_heads == 0,
        f"embed_size {c.embed_size} must be divisible by transformer_heads {c.transformer_heads}",
    )
    need(
        len(c.feature_scale) == 4 and all(s > 0 for s in c.feature_scale),
        f"feature_scale needs 4 positive divisors, got {c.feature_scale}",
    )
    need(c.output_scale > 0 and c.sigma_floor > 0, "output_scale and sigma_floor must be > 0")
    need(c.prior in TRAJECTORY_PRIORS, f"prior must be one of {TRAJECTORY_PRIORS}, got {c.prior!r}")
    need(
        c.step_embedding_init in STEP_EMBEDDING_INITS,
        f"step_embedding_init must be one of {STEP_EMBEDDING_INITS}, got {c.step_embedding_init!r}",
    )
    need(c.residual in RESIDUALS, f"residual must be one of {RESIDUALS}, got {c.residual!r}")
    need(
        c.input_frame in INPUT_FRAMES,
        f"input_frame must be one of {INPUT_FRAMES}, got {c.input_frame!r}",
    )
    need(c.step_s > 0, f"step_s must be > 0 (s), got {c.step_s}")
    need(0.0 < c.rho_limit < 1.0, f"rho_limit must be in (0, 1), got {c.rho_limit}")
    need(
        len(c.surround_channels) == 2 and min(c.surround_channels) >= 1,
        f"surround_channels must be two positive counts, got {c.surround_channels}",
    )

    bands = len(c.speed_thresholds_kmh)
    need(
        bands >= 1 and c.speed_thresholds_kmh[0] == 0.0,
        f"speed_thresholds_kmh must start at 0, got {c.speed_thresholds_kmh}",
    )
    need(
        all(a < b for a, b in itertools.pairwise(c.speed_thresholds_kmh)),
        f"speed_thresholds_kmh must increase, got {c.speed_thresholds_kmh}",
    )
    need(
        len(c.sector_angles_deg) == bands and len(c.sector_radii_m) == bands,
        f"one sector angle and one radius per speed band ({bands}), got "
        f"{len(c.sector_angles_deg)} angles and {len(c.sector_radii_m)} radii",
    )
    need(
        all(0.0 < a <= 360.0 for a in c.sector_angles_deg),
        f"sector angles must be in (0, 360] degrees, got {c.sector_angles_deg}",
    )
    need(
        all(r > 0.0 for r in c.sector_radii_m),
        f"sector radii must be > 0 m, got {c.sector_radii_m}",
    )

    if c.kind == "student":
        need(not c.use_surround, "the student has no surround-aware encoder (use_surround=False)")
        need(not c.use_transformer, "the student has no transformer (use_transformer=False)")
        need(
            c.decoder_kind == "gru",
            f"the student has only its GRU decoder (decoder='gru' or None), got {c.decoder!r}",
        )

    if c.attention == "swa":
        rows, cols = c.swa_map_shape
        (l, d), (sx, sy) = c.swa_window, c.swa_stride
        need(
            min(l, d, sx, sy) >= 1,
            f"SWA window {c.swa_window} and strides {c.swa_stride} must be >= 1",
        )
        need(
            l <= rows and d <= cols,
            f"SWA window {l} x {d} does not fit the {rows} x {cols} query/key map "
            f"(L = history_steps {c.history_steps} x num_heads {c.num_heads}, D = head_dim)",
        )
        need(
            (rows - l) % sx == 0 and (cols - d) % sy == 0,
            f"SWA strides must tile the map exactly: (L - l) = {rows - l} by stride_x {sx}, "
            f"(D - d) = {cols - d} by stride_y {sy}",
        )
        zx, zy = c.swa_window_counts
        need(
            zx == zy,
            f"SWA needs z_x = z_y (paper): (L - l)/stride_x + 1 = {zx} but "
            f"(D - d)/stride_y + 1 = {zy} with L x D = {rows} x {cols}, window {l} x {d}, "
            f"strides {sx}/{sy}",
        )
