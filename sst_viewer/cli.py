"""``sst-view``: parse the command line and call :mod:`sst_viewer.app`.

Bad input (a missing or malformed mesh, mismatched vertex counts, an existing output
without ``--force``, no display for a window) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from sst_core.cli.common import run
from sst_viewer import app
from sst_viewer.backend import NoDisplayError
from sst_viewer.config import ViewerConfig
from sst_viewer.export import TURNTABLE_FRAMES
from sst_viewer.keys import help_text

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
        description="Explore a shape-style transfer: identity | input pose | output | "
        "ground truth | per-vertex error, side by side, with playback.",
        epilog="keys in the window:\n" + help_text(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("identity", nargs="?", type=Path, help="identity mesh file")
    p.add_argument("seq_dir", nargs="?", type=Path, help="folder of posed frames, one mesh each")
    p.add_argument("--gt", type=Path, help="folder of ground-truth frames (heatmap = error)")
    p.add_argument("--checkpoint", type=Path, help="model checkpoint (default: the shipped one)")
    p.add_argument("--clim", type=_positive(float), help="heatmap range top in mm "
                   "(default: 99th percentile over the sequence, rounded up)")
    p.add_argument("--fps", type=_positive(int), default=30, help="playback rate (default 30)")
    p.add_argument("--demo", action="store_true", help="the embedded example, built once")
    p.add_argument("--offscreen", action="store_true", help="write files instead of a window")
    p.add_argument("--out", type=Path, help="comparison figure (.png); rows are --frames")
    p.add_argument("--frames", help="figure frames, e.g. 0,30,60 (default first,middle,last)")
    p.add_argument("--turntable", type=Path, help="orbit of --frame to .mp4 or .gif")
    p.add_argument("--turntable-frames", type=_positive(int), default=TURNTABLE_FRAMES)
    p.add_argument("--frame", type=int, help="current frame for --turntable (default middle)")
    p.add_argument("--video", type=Path, help="the whole playback to .mp4 or .gif")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--size", type=_size, default=(1600, 400), help="WIDTHxHEIGHT (1600x400)")
    p.add_argument("--no-follow", action="store_true", help="keep world coordinates "
                   "(default: every body centred in its panel)")
    p.add_argument("--screenshot-dir", default=".", help="where the g key saves images")
    p.add_argument("--cache-dir", type=Path, help="model-output cache (default ~/.cache/sst)")
    p.add_argument("--batch-size", type=_positive(int), default=8)
    return p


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
    )
    if args.demo:
        if args.identity or args.seq_dir or outputs.any:
            p.error("--demo takes no inputs or outputs of its own")
        app.run_demo(config=config, force=args.force, cache_dir=args.cache_dir)
        return 0
    if args.identity is None or args.seq_dir is None:
        p.error("IDENTITY and SEQ_DIR are required (or --demo)")
    if args.offscreen and not outputs.any:
        p.error("--offscreen needs --out, --turntable or --video")
    if args.frames and args.out is None:
        p.error("--frames is for the figure: add --out FIGURE.png")
    app.open_viewer(
        args.identity,
        args.seq_dir,
        args.gt,
        checkpoint=args.checkpoint,
        config=config,
        outputs=outputs,
        cache_dir=args.cache_dir,
        batch_size=args.batch_size,
    )
    return 0


def main(argv=None) -> int:
    """Console entry point; returns the exit status."""
    return run(_main, argv, prog=PROG, catch=(NoDisplayError,))
