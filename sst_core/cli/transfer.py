"""``sst-transfer IDENTITY SEQ_DIR -o OUT_DIR``: give a posed sequence an identity's shape."""

from __future__ import annotations

import argparse
import sys

from sst_core import upaxis
from sst_core.cli.common import exit_now, run
from sst_core.io import decide_files_up
from sst_core.sequence import transfer_files
from sst_core.upaxis import given_up


def parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="sst-transfer", description=__doc__)
    p.add_argument("identity", help="identity mesh (PLY, OBJ, OFF, STL, GLB)")
    p.add_argument("seq_dir", help="folder of posed frames, one mesh file each")
    p.add_argument("-o", "--out", required=True, help="output folder (one mesh per frame)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: shipped)")
    p.add_argument("--batch", type=int, default=8, help="frames per forward pass")
    p.add_argument("--device", default=None, choices=["cpu", "cuda"])
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    upaxis.add_arguments(p)
    p.add_argument(
        "--mirror",
        action="store_true",
        help="average each frame's answer with its mirror image's (2x the time)",
    )
    p.add_argument(
        "--no-fit",
        action="store_true",
        help="de-pose a posed identity (and, for a model whose base reads fitted poses, "
        "each pose) with the learnt de-poser instead of fitting anny to it (milliseconds "
        "instead of seconds; less accurate)",
    )
    p.add_argument(
        "--per-frame",
        action="store_true",
        help="the frames are of different bodies: de-pose each frame on its own (seconds a "
        "frame) instead of the sequence's one moving body once",
    )
    p.add_argument(
        "--via-anny",
        action="store_true",
        help="meshes of a template that is not anny's: register anny to it once (minutes, "
        "cached per template; the identity must stand in an A or T pose), transfer on anny's "
        "topology and map back",
    )
    p.add_argument(
        "--no-register",
        action="store_true",
        help="meshes of a template that is not anny's: do not register anny to the identity "
        "for the weights that read their canonical frames as anny's sampling would (a minute "
        "or three once per template, cached); every vertex then counts once, and a template "
        "sampled unlike anny may be read facing the wrong way",
    )
    return p


def _main(argv) -> int:
    args = parser().parse_args(argv)
    if args.batch < 1:
        parser().error("--batch must be at least 1")
    up = decide_files_up(args.identity, args.seq_dir, given_up(args.y_up, args.z_up))
    if up.note(args.identity):
        print(f"sst-transfer: {up.note(args.identity)}", file=sys.stderr)
    written = transfer_files(
        args.identity, args.seq_dir, args.out, checkpoint=args.checkpoint,
        batch_size=args.batch, device=args.device, force=args.force, up=up.axis,
        mirror=args.mirror, fit=not args.no_fit, per_frame=args.per_frame,
        via_anny=args.via_anny, register=not args.no_register,
    )  # fmt: skip
    print(f"wrote {len(written)} frames to {args.out}")
    return 0


def main(argv=None) -> int:
    """Entry point of ``sst-transfer``."""
    return run(_main, argv, prog="sst-transfer")


def console() -> None:
    """The ``sst-transfer`` console script: :func:`main`, then exit without teardown."""
    exit_now(main())


if __name__ == "__main__":
    console()
