"""``sst-data``: list identities and motions, export examples, the demo, build the corpus."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

from sst_core.body import DEFAULT_TOPOLOGY, TOPOLOGIES
from sst_core.cli.common import run
from sst_core.corpus import CorpusConfig, build_corpus
from sst_core.demo import DEMO, catalog, export_example


def parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="sst-data", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    ls = sub.add_parser("list", help="identities and motions with their splits")
    ls.add_argument("--json", action="store_true", help="machine-readable output")
    ex = sub.add_parser("export", help="write identity.ply, seq/ and gt/ for one example")
    ex.add_argument("--source", required=True,
                    help="the moving body: its motion is the input sequence seq/")  # fmt: skip
    ex.add_argument("--motion", required=True)
    ex.add_argument("--target", required=True,
                    help="the identity: the shape to transfer, written as identity.ply")
    ex.add_argument("--out", required=True)
    ex.add_argument("--frames", type=int, default=None, help="keep the first N frames")
    demo = sub.add_parser("demo", help="write the embedded default example")
    demo.add_argument("--out", required=True)
    build = sub.add_parser("build", help="build (or resume) the training corpus")
    build.add_argument("--out", default="corpus")
    build.add_argument("--seed", type=int, default=CorpusConfig.seed)
    build.add_argument("--train-identities", type=int, default=CorpusConfig.n_train_identities)
    build.add_argument("--eval-triplets", type=int, default=CorpusConfig.eval_triplets)
    for command in (ex, demo, build):
        command.add_argument("--topology", default=DEFAULT_TOPOLOGY, choices=list(TOPOLOGIES))
    for command in (ex, demo):
        command.add_argument("--force", action="store_true", help="replace an existing folder")
    return p


def _list(args) -> None:
    table = catalog()
    if args.json:
        json.dump(table, sys.stdout, indent=1)
        print()
        return
    print(f"{len(table['identities'])} identities:")
    for ident in table["identities"]:
        print(f"  {ident['name']:<26} {ident['split']}")
    print(f"{len(table['motions'])} motions:")
    for m in table["motions"]:
        print(f"  {m['name']:<26} {m['split']:<8} {m['frames']:>4} frames")


def _main(argv) -> int:
    args = parser().parse_args(argv)
    if args.command == "list":
        _list(args)
    elif args.command == "export":
        paths = export_example(
            args.out, args.source, args.motion, args.target, args.topology,
            frames=args.frames, force=args.force,
        )  # fmt: skip
        print(f"wrote {paths.root}")
    elif args.command == "demo":
        paths = export_example(
            args.out, DEMO["source"], DEMO["motion"], DEMO["target"], args.topology,
            frames=DEMO["frames"], force=args.force,
        )  # fmt: skip
        what = f"{DEMO['source']} doing {DEMO['motion']}, target {DEMO['target']}"
        print(f"wrote {paths.root} ({what})")
    elif args.command == "build":
        config = CorpusConfig(
            seed=args.seed, topology=args.topology,
            n_train_identities=args.train_identities, eval_triplets=args.eval_triplets,
        )  # fmt: skip
        start = time.perf_counter()
        manifest = build_corpus(args.out, config)
        size = sum(f.stat().st_size for f in manifest.parent.rglob("*") if f.is_file())
        print(
            f"corpus {manifest.parent}: {size / 1e6:.1f} MB in {time.perf_counter() - start:.1f} s "
            f"({json.dumps(dataclasses.asdict(config))})"
        )
    return 0


def main(argv=None) -> int:
    """Entry point of ``sst-data``."""
    return run(_main, argv, prog="sst-data", catch=(KeyError,))


if __name__ == "__main__":
    sys.exit(main())
