"""``sst-eval --corpus DIR --method NAME=CKPT ... [--copy-floor] --out DIR``: the Table-1 report.

Writes ``report.md``, ``report.csv``, ``report.json`` and ``report.png`` into ``--out``;
existing ones are replaced only with ``--force``. The external checks
(:mod:`sst_core.external`) land in ``report.json`` under ``external``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sst_core import upaxis
from sst_core.cli.common import run
from sst_core.corpus import SPLITS
from sst_core.errors import InputError
from sst_core.evaluate import check_targets, evaluate, parse_method, write_report
from sst_core.external import default_root, missing, notes
from sst_core.heldout import BUILD_SPLIT, FOREIGN_FROM, FOREIGN_SPLIT
from sst_core.upaxis import given_up


def parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="sst-eval", description=__doc__.split("\n")[0])
    p.add_argument("--corpus", required=True, help="corpus folder (sst-data build)")
    p.add_argument(
        "--method",
        action="append",
        default=[],
        metavar="NAME=CKPT[,CKPT...]",
        help="a method to evaluate, e.g. proposed_with_d=runs/d_s0/last.pt,runs/d_s1/last.pt "
        "(one checkpoint per seed; repeatable); ratios are taken to the one named npt",
    )
    p.add_argument("--copy-floor", action="store_true", help="add the copy-the-input floor")
    p.add_argument("--arap", action="store_true",
                   help="add the training-free as-rigid-as-possible fit as method arap")
    p.add_argument("--schedule", metavar="DIR",
                   help="add every method of a Table-1 schedule folder (python -m "
                   "sst_core.schedule), seeds averaged, and record its budget")  # fmt: skip
    p.add_argument("--out", required=True, help="folder for report.{md,csv,json,png}")
    p.add_argument("--splits", nargs="+", default=list(SPLITS), choices=list(SPLITS))
    p.add_argument("--external", type=Path, default=None, metavar="DIR",
                   help="folder of the external meshes (TOSCA, SMPL demo) checked for every "
                   "method, ARAP and copying the source (default: $SST_EXTERNAL, else "
                   "shared/external beside the repository; skipped with a note if absent)")
    p.add_argument("--no-external", action="store_true", help="skip the external checks, "
                   f"and {FOREIGN_SPLIT} ({FOREIGN_FROM} resampled onto the held-out "
                   f"meshing of sst_core.meshing) and {BUILD_SPLIT} (its identities given "
                   "held-out builds, sst_core.builds), which run with them")
    upaxis.add_arguments(p)
    p.add_argument("--batch", type=int, default=4, help="triplets per forward pass")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--force", action="store_true", help="overwrite an existing report")
    p.add_argument(
        "--mirror",
        action="store_true",
        help="average each network's answer with its mirror image's (2x the time)",
    )
    p.add_argument(
        "--no-fit",
        action="store_true",
        help="de-pose a posed identity (and, for a model whose base reads fitted poses, "
        "each pose) with the learnt de-poser instead of fitting anny to it (milliseconds "
        "instead of seconds; less accurate)",
    )
    p.add_argument(
        "--no-register",
        action="store_true",
        help=f"run the networks on the external meshes and on {FOREIGN_SPLIT} with every "
        "vertex counted once in their canonical frames, instead of the weights of a "
        "registration of anny to each template (a minute or three once per template, cached)",
    )
    return p


def _main(argv) -> int:
    args = parser().parse_args(argv)
    if args.batch < 1:
        parser().error("--batch must be at least 1")
    checkpoints = {}
    for text in args.method:
        name, path = parse_method(text)
        if name in checkpoints:
            raise InputError(None, f"--method {name!r} given twice")
        checkpoints[name] = path
    budget = None
    if args.schedule:
        from sst_core.schedule import finished_runs

        budget, runs = finished_runs(args.schedule)
        for name, paths in runs.items():
            if name in checkpoints:
                raise InputError(None, f"--method {name!r} is also in --schedule")
            checkpoints[name] = paths
    check_targets(args.out, force=args.force)  # fail before the long part
    external = None
    if not args.no_external:
        external = args.external if args.external is not None else default_root()
    report = evaluate(
        args.corpus, checkpoints, copy_floor=args.copy_floor, splits=args.splits,
        batch_size=args.batch, device=args.device, arap=args.arap, budget=budget,
        mirror=args.mirror, fit=not args.no_fit, external=external,
        up=given_up(args.y_up, args.z_up), register=not args.no_register,
    )  # fmt: skip
    for note in notes(report.external or {}):
        print(f"sst-eval: {note}", file=sys.stderr)
    if external is not None and missing(external):
        print(f"sst-eval: {missing(external)}; TOSCA and SMPL-demo checks skipped",
              file=sys.stderr)  # fmt: skip
    for path in write_report(report, args.out, force=args.force):
        print(f"wrote {path}")
    return 0


def main(argv=None) -> int:
    """Entry point of ``sst-eval``."""
    return run(_main, argv, prog="sst-eval", catch=(KeyError,))


if __name__ == "__main__":
    sys.exit(main())
