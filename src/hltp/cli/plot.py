"""``hltp plot``: a PNG of scenes like the paper's qualitative figure."""

from __future__ import annotations

import argparse

from hltp.cli.output_checks import check_output_file
from hltp.errors import ConfigError
from hltp.samples.protocol import SPLITS


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``plot`` subcommand."""
    p = subparsers.add_parser(
        "plot",
        help="draw scenes (lanes, histories, truth, most likely trajectory, mixture heat map) "
        "or animate them",
        description=(
            "Draw one or several scenes of a split with a model's prediction: lanes, the target "
            "(red) and its neighbours (blue) with their histories, the ground truth, the most "
            "likely trajectory and the heat map of the predicted Gaussian mixture."
        ),
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--checkpoint", metavar="CKPT", help="a .safetensors checkpoint or run directory"
    )
    source.add_argument(
        "--baseline", metavar="NAME", help="plot a baseline instead: cv, cv-speed or cv-kalman"
    )
    p.add_argument("--data", metavar="DIR", help="the sample cache (hltp prepare --out)")
    p.add_argument("--split", choices=SPLITS, default="test", help="the split (default test)")
    chosen = p.add_mutually_exclusive_group()
    chosen.add_argument(
        "--index", type=int, nargs="+", metavar="I", help="sample indices in the split"
    )
    chosen.add_argument("--random", type=int, metavar="K", help="K scenes drawn at random")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of --random (default 0)")
    p.add_argument(
        "--columns", type=int, default=1, metavar="C", help="panels per row of the grid (default 1)"
    )
    p.add_argument(
        "--heatmap",
        choices=("mean", "max"),
        default="mean",
        help="mixture density averaged over the future steps (default) or their maximum",
    )
    p.add_argument("--dpi", type=int, default=100, metavar="D", help="resolution (default 100)")
    p.add_argument("--out", required=True, metavar="FIG.png", help="the PNG to write")
    anim = p.add_argument_group(
        "animation (--animate): every vehicle of a recording, frame by frame, as .gif or .mp4"
    )
    anim.add_argument("--animate", action="store_true", help="write an animation instead")
    anim.add_argument("--tracks", metavar="FILE", help="canonical tracks (hltp convert --out)")
    anim.add_argument("--from", dest="start_frame", type=int, metavar="FRAME", help="first frame")
    anim.add_argument(
        "--seconds", type=float, default=8.0, metavar="S", help="scene time (default 8 s)"
    )
    anim.add_argument(
        "--fps", type=float, default=5.0, help="pictures per second of scene time (default 5)"
    )
    p.set_defaults(func=run)


def run_animation(args: argparse.Namespace) -> int:
    """``--animate``: predict every frame of the tracks and write the GIF or MP4."""
    from hltp.cli.predict import read_scene_tracks
    from hltp.inference.predictor import Predictor
    from hltp.plotting.animate import animation_frames, write_animation

    if not args.checkpoint or not args.tracks or args.start_frame is None:
        raise ConfigError("--animate needs --checkpoint, --tracks and --from FRAME")
    if args.data or args.index or args.random:
        raise ConfigError("--animate draws --tracks; --data, --index and --random are for scenes")
    check_output_file(args.out, inputs=[args.tracks, args.checkpoint], suffixes=(".gif", ".mp4"))
    tracks = read_scene_tracks(args.tracks)
    if len(tracks.recordings) != 1:
        raise ConfigError(f"{args.tracks}: animate one recording, the file holds several")
    predictor = Predictor.load(args.checkpoint)
    frames = animation_frames(predictor, tracks, args.start_frame, args.seconds, args.fps)
    out = write_animation(frames, tracks, args.out, fps=args.fps, dpi=args.dpi)
    print(f"animated {len(frames)} frames ({args.seconds:g} s) with {args.checkpoint} -> {out}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Choose the scenes, run the model on them and write the figure."""
    from hltp.plotting.scenes import plot_from_cache

    if args.animate:
        return run_animation(args)
    if not args.data or not (args.index or args.random):
        raise ConfigError("give --data DIR and the scenes (--index I ... or --random K)")

    inputs = [args.data, *([args.checkpoint] if args.checkpoint else [])]
    check_output_file(args.out, inputs=inputs, suffixes=(".png",))
    out, indices = plot_from_cache(
        args.data,
        args.out,
        checkpoint=args.checkpoint,
        baseline=args.baseline,
        split=args.split,
        indices=args.index,
        count=args.random,
        seed=args.seed,
        ncols=args.columns,
        dpi=args.dpi,
        reduce=args.heatmap,
    )
    model = args.baseline or args.checkpoint
    print(
        f"plotted {len(indices)} scene(s) of the {args.split} split "
        f"({', '.join(map(str, indices))}) with {model} -> {out}"
    )
    return 0
