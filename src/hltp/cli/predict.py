"""``hltp predict``: the 9 modes of every vehicle of a scene, from raw tracks, as JSON."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from hltp.cli.output_checks import check_output_file
from hltp.errors import ConfigError, InputError
from hltp.tracks.schema import Tracks

if TYPE_CHECKING:
    from hltp.inference.predictor import Predictor


def _ids(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected vehicle ids like 12,15,20, got {text!r}"
        ) from None


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``predict`` subcommand."""
    p = subparsers.add_parser(
        "predict",
        help="predict the vehicles of a scene from canonical tracks (JSON out)",
        description=(
            "Read canonical tracks (hltp convert's .parquet, or a .csv with the canonical "
            "columns), "
            "build each vehicle's scene at --at FRAME and write every mode's probability and "
            "trajectory (means, sigmas, rho) in metres in the road frame. Vehicles whose track "
            "is too short or has a gap get an error of their own in the output."
        ),
    )
    p.add_argument(
        "--checkpoint",
        required=True,
        metavar="CKPT",
        help="a .safetensors checkpoint or run directory",
    )
    p.add_argument("--tracks", metavar="FILE", help="canonical tracks (.parquet or .csv)")
    p.add_argument(
        "--stream",
        metavar="FRAMES",
        help="instead of --tracks: tracker frames (CSV rows or JSON lines; '-' for stdin), "
        "one JSON line out per frame",
    )
    p.add_argument(
        "--lane-boundaries",
        metavar="X0,X1,...",
        help="--stream: lane markings (m) from the left edge, to derive lanes the frames lack",
    )
    p.add_argument(
        "--at", type=int, metavar="FRAME", help="frame to predict from (default: the last frame)"
    )
    p.add_argument(
        "--vehicles",
        type=_ids,
        metavar="ID,...",
        help="vehicles to predict (default: all at FRAME)",
    )
    p.add_argument("--recording", metavar="ID", help="recording to use if the file holds several")
    p.add_argument(
        "--frame-rate",
        type=float,
        metavar="HZ",
        help="frame rate of a .csv (default: from frame / time); of --stream frames (default 10)",
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="OUT.json",
        help="where to write the predictions ('-' for stdout with --stream)",
    )
    p.add_argument("--device", default="cpu", help="cpu (default), cuda, ...")
    p.add_argument(
        "--compiled",
        metavar="PKG.pt2",
        help="predict with this AOTInductor package of the checkpoint's student (hltp export), "
        "on the CPU, instead of the eager model",
    )
    p.set_defaults(func=run)


def read_scene_tracks(path: str | Path, frame_rate: float | None = None) -> Tracks:
    """Canonical tracks from a ``.parquet`` (hltp convert) or ``.csv`` (canonical columns)."""
    from hltp.inference.predictor import tracks_from_frame
    from hltp.tracks.store import read_tracks
    from hltp.tracks.validate import validate_tracks

    path = Path(path)
    if not path.exists():
        raise InputError("no such file", file=path)
    if path.suffix.lower() == ".csv" or path.name.lower().endswith(".csv.gz"):
        try:
            table = pd.read_csv(path)
        except (ValueError, OSError) as exc:
            raise InputError(f"not a readable CSV file ({exc})", file=path) from None
        try:
            return tracks_from_frame(table, frame_rate=frame_rate)
        except InputError as exc:
            raise InputError(exc.reason, file=path, row=exc.row, field=exc.field) from None
    if frame_rate is not None:
        raise ConfigError("--frame-rate is for .csv tracks; a .parquet file carries its own")
    tracks = read_tracks(path)
    validate_tracks(tracks, file=str(path))
    return tracks


def load_predictor(args: argparse.Namespace) -> Predictor:
    """The predictor of ``--checkpoint`` (and ``--compiled``) on ``--device``."""
    from hltp.cli.evaluate import resolve_device
    from hltp.inference.predictor import Predictor

    if args.compiled is not None and args.device != "cpu":
        raise ConfigError("--compiled runs on the CPU; leave out --device")
    return Predictor.load(
        args.checkpoint, device=resolve_device(args.device), compiled=args.compiled
    )


def run_stream(args: argparse.Namespace) -> int:
    """``--stream``: one JSON line per tracker frame, to a file (atomically) or stdout."""
    from hltp.inference.stream import StreamPredictor
    from hltp.inference.stream_input import read_frames, run_stream
    from hltp.io import atomic_path

    for flag in ("tracks", "at", "vehicles", "recording"):
        if getattr(args, flag) is not None:
            raise ConfigError(f"--{flag} is for a tracks file; --stream predicts every frame")
    boundaries = None
    if args.lane_boundaries:
        try:
            boundaries = [float(v) for v in args.lane_boundaries.split(",")]
        except ValueError:
            raise ConfigError(
                f"--lane-boundaries: expected numbers, got {args.lane_boundaries!r}"
            ) from None
    predictor = load_predictor(args)
    stream = StreamPredictor(
        predictor, frame_rate=args.frame_rate or 10.0, lane_boundaries=boundaries
    )
    name = "<stdin>" if args.stream == "-" else args.stream
    if args.stream != "-" and not Path(args.stream).is_file():
        raise InputError("no such file", file=args.stream)
    with contextlib.ExitStack() as stack:
        source = sys.stdin if args.stream == "-" else stack.enter_context(open(args.stream))
        if args.out == "-":
            sink = sys.stdout
        else:
            sink = stack.enter_context(open(stack.enter_context(atomic_path(args.out)), "w"))
        stats = run_stream(stream, read_frames(source, name), sink.write, name)
        sink.flush()
    print(
        f"hltp predict: {stats.frames} frame(s), median {stats.median_ms():.1f} ms per frame "
        f"({predictor.kind})",
        file=sys.stderr,
    )
    return 0


def run(args: argparse.Namespace) -> int:
    """Predict and write the JSON; report the vehicles left out on stderr."""
    if args.stream is not None:
        return run_stream(args)
    if args.tracks is None:
        raise ConfigError("give --tracks FILE (or --stream FRAMES)")
    check_output_file(args.out, inputs=[args.tracks, args.checkpoint])
    tracks = read_scene_tracks(args.tracks, args.frame_rate)
    predictor = load_predictor(args)
    result = predictor.predict(
        tracks, at_frame=args.at, vehicle_ids=args.vehicles, recording_id=args.recording
    )
    result.to_json(args.out)
    print(
        f"predicted {len(result.vehicles)} vehicle(s) of '{result.recording_id}' at frame "
        f"{result.frame} ({predictor.kind}, {len(result.horizons_s)} steps to "
        f"{result.horizons_s[-1]:g} s) -> {args.out}"
        + (f"; {len(result.errors)} skipped, listed below" if result.errors else "")
    )
    for vid, reason in sorted(result.errors.items()):
        print(f"hltp predict: vehicle {vid} not predicted: {reason}", file=sys.stderr)
    return 0
