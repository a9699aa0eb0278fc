"""``sst-view``: parse the command line and call :mod:`sst_viewer.app`.

Bad input (a missing or malformed mesh, mismatched vertex counts, an up axis that cannot
be told, an existing output without ``--force``, no display for a window) is one line on
stderr and exit status 2. Y-up meshes (``--y-up``, or decided once from the standing
identity) are shown upright.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path

from sst_core import upaxis
from sst_core.body import PHENOTYPE_KEYS
from sst_core.cli.common import exit_now, run
from sst_core.demo import DEMO
from sst_core.io import decide_files_up
from sst_core.upaxis import given_up
from sst_viewer import app, explore
from sst_viewer.backend import NoDisplayError
from sst_viewer.config import ViewerConfig
from sst_viewer.explore import GARMENT_CHOICES
from sst_viewer.export import TURNTABLE_FRAMES
from sst_viewer.keys import EXPLORE_BINDINGS, help_text
from sst_viewer.methods import DEFAULT_NAME, MethodSpec
from sst_viewer.sweep import Sweep

PROG = "sst-view"


def _size(text: str) -> tuple:
    match = re.fullmatch(r"(\d+)x(\d+)", text)
    if not match or min(int(match[1]), int(match[2])) < 16:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT of at least 16, got {text!r}")
    return int(match[1]), int(match[2])


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return value

    return parse


def parser() -> argparse.ArgumentParser:
    """The argument parser (also documents the keys)."""
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Explore a shape-style transfer: identity | input pose | ground truth | "
        "each method's output and per-vertex error, side by side, with playback and an "
        "error timeline.",
        epilog=f"keys in the window (the {len(EXPLORE_BINDINGS)} after h with --explore):\n"
        + help_text(extra=EXPLORE_BINDINGS),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("identity", nargs="?", type=Path, help="identity mesh file")
    p.add_argument("seq_dir", nargs="?", type=Path, help="folder of posed frames, one mesh each")
    p.add_argument("--gt", type=Path, help="folder of ground-truth frames (heatmap = error)")
    p.add_argument("--checkpoint", type=Path, help="model checkpoint (default: the shipped "
                   "one); the same as --method sst=CHECKPOINT")
    p.add_argument("--method", action="append", default=[], metavar="NAME=CHECKPOINT",
                   help="a model to compare (repeatable); each gets an output and an error "
                   "panel")
    p.add_argument("--output", action="append", default=[], metavar="NAME=DIR",
                   help="meshes another tool produced, same file names as SEQ_DIR "
                   "(repeatable)")
    p.add_argument("--clim", type=_positive(float), help="colour range top in mm, shared by "
                   "every method (default: 95th percentile of the per-vertex error over the "
                   "computed frames, rounded up to a multiple of 5 mm, 50 above 100)")
    p.add_argument("--fps", type=_positive(int), default=30, help="playback rate (default 30)")
    p.add_argument("--demo", action="store_true", help="the embedded example, built once")
    p.add_argument("--offscreen", action="store_true", help="render the files through EGL "
                   "without touching the display, even where DISPLAY is set (needs --out, "
                   "--turntable or --video; those alone already open no window)")
    p.add_argument("--out", type=Path, help="comparison figure (.png); rows are --frames")
    p.add_argument("--frames", help="figure frames, e.g. 0,30,60 (default first,middle,last)")
    p.add_argument("--turntable", type=Path, help="orbit of --frame to .mp4 or .gif")
    p.add_argument("--turntable-frames", type=_positive(int), default=TURNTABLE_FRAMES)
    p.add_argument("--frame", type=int, help="current frame for --turntable (default middle)")
    p.add_argument("--timeline", action="store_true", help="add the error timeline to the "
                   "figure and videos (the window always has it)")
    p.add_argument("--video", type=Path, help="the whole playback to .mp4 or .gif")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--size", type=_size, help="WIDTHxHEIGHT of the whole grid (default "
                   "320x400 per panel, plus 140 rows for the timeline)")
    p.add_argument("--no-follow", action="store_true", help="keep world coordinates "
                   "(default: every body centred in its panel)")
    p.add_argument("--screenshot-dir", default=".", help="where the g key saves images")
    p.add_argument("--cache-dir", type=Path, help="model-output cache, one file per frame "
                   "(default $SST_CACHE/viewer, else ~/.cache/sst/viewer)")
    p.add_argument("--batch-size", type=_positive(int), default=8)
    upaxis.add_arguments(p)
    p.add_argument("--mirror", action="store_true", help="models average each answer with "
                   "their mirror image's (twice the time; not with --explore)")
    p.add_argument("--no-register", action="store_true", help="meshes of a template that "
                   "is not anny's: do not register anny to the identity for the weights that "
                   "read their canonical frames as anny's sampling would (a minute or three "
                   "once per template, cached); every vertex then counts once")
    p.add_argument("--no-fit", action="store_true", help="models de-pose a posed identity "
                   "(and, where their base reads fitted poses, each frame) with their learnt "
                   "de-poser instead of fitting anny to it (milliseconds instead of seconds, "
                   "less accurate)")
    g = p.add_argument_group("live shape exploration (--explore; each option below implies it)")
    g.add_argument("--explore", action="store_true", help="the identity is an anny body: a "
                   "slider per phenotype parameter, garment, source body and motion keys; "
                   "ground truth follows (default source and motion: the demo's)")
    g.add_argument("--phenotype", metavar="KEY=V,...", help="start phenotype, values in [0, 1], "
                   f"keys {', '.join(PHENOTYPE_KEYS)} (default: the demo target's)")
    g.add_argument("--garment", help=f"start garment: {', '.join(GARMENT_CHOICES)}")
    g.add_argument("--source", help=f"source body, a corpus identity (default {DEMO['source']})")
    g.add_argument("--motion", help=f"motion of the library (default {DEMO['motion']})")
    g.add_argument("--sweep", metavar="KEY=V1,V2,...", help="with --out FIGURE.png: one row per "
                   "value of one parameter at --frames F (one frame, default the middle), "
                   "shared colour range; RMSE printed and written to FIGURE.csv")
    return p


def _explore(p, args, config: ViewerConfig, outputs: app.Outputs) -> None:
    if (args.identity or args.seq_dir or args.gt or args.method or args.output or args.mirror
            or args.y_up or args.z_up):
        p.error("--explore builds its own identity and frames: no IDENTITY, SEQ_DIR, --gt, "
                "--method, --output, --mirror, --y-up or --z-up")
    if args.sweep and (args.out is None or args.turntable or args.video):
        p.error("--sweep writes a figure: add --out FIGURE.png (no --turntable or --video)")
    if args.frames and args.out is None:
        p.error("--frames is for the figure: add --out FIGURE.png")
    phenotype = explore.parse_phenotype(args.phenotype) if args.phenotype else None
    shape = explore.Shape.start(phenotype, args.garment or explore.NO_GARMENT)
    spec = explore.ExploreSpec(args.source or DEMO["source"], args.motion or DEMO["motion"],
                               shape)
    sweep = Sweep.parse(args.sweep) if args.sweep else None
    app.open_explorer(spec, checkpoint=args.checkpoint, sweep=sweep, config=config,
                      outputs=outputs, batch_size=args.batch_size,
                      force_offscreen=args.offscreen)


def _main(argv) -> int:
    p = parser()
    args = p.parse_args(argv)
    outputs = app.Outputs(
        figure=args.out,
        frames=args.frames,
        turntable=args.turntable,
        turntable_frames=args.turntable_frames,
        video=args.video,
        frame=args.frame,
        force=args.force,
    )
    config = ViewerConfig(
        window_size=args.size,
        clim=args.clim,
        fps=args.fps,
        follow=not args.no_follow,
        screenshot_dir=args.screenshot_dir,
        timeline=args.timeline,
    )
    if args.explore or any((args.phenotype, args.garment, args.source, args.motion, args.sweep)):
        _explore(p, args, config, outputs)
        return 0
    if args.demo:
        if any((args.identity, args.seq_dir, outputs.any, args.method, args.output, args.mirror,
                args.y_up, args.z_up)):
            p.error("--demo takes no inputs, methods or outputs of its own")
        app.run_demo(config=config, force=args.force, cache_dir=args.cache_dir)
        return 0
    if args.identity is None or args.seq_dir is None:
        p.error("IDENTITY and SEQ_DIR are required (or --demo)")
    if args.offscreen and not outputs.any:
        p.error("--offscreen needs --out, --turntable or --video")
    if args.frames and args.out is None:
        p.error("--frames is for the figure: add --out FIGURE.png")
    methods = [MethodSpec(DEFAULT_NAME, checkpoint=args.checkpoint)] if args.checkpoint else []
    methods += [MethodSpec.parse(m, "checkpoint") for m in args.method]
    if not methods:
        methods = [MethodSpec(DEFAULT_NAME)]  # the shipped model
    if args.mirror:
        methods = [dataclasses.replace(m, mirror=True) for m in methods]
    if args.no_fit:
        methods = [dataclasses.replace(m, fit=False) for m in methods]
    if args.no_register:
        methods = [dataclasses.replace(m, register=False) for m in methods]
    methods += [MethodSpec.parse(m, "folder") for m in args.output]
    up = decide_files_up(args.identity, args.seq_dir, given_up(args.y_up, args.z_up))
    if up.note(args.identity):
        print(f"{PROG}: {up.note(args.identity)}", file=sys.stderr)
    app.open_viewer(
        args.identity,
        args.seq_dir,
        args.gt,
        methods=methods,
        force_offscreen=args.offscreen,
        config=config,
        outputs=outputs,
        cache_dir=args.cache_dir,
        batch_size=args.batch_size,
        up=up.axis,
    )
    return 0


def main(argv=None) -> int:
    """Console entry point; returns the exit status."""
    return run(_main, argv, prog=PROG, catch=(NoDisplayError,))


def console() -> None:
    """The ``sst-view`` console script: :func:`main`, then exit without teardown."""
    exit_now(main())
