"""``sst-train``: train the generator (with or without the discriminator), resumable.

Every :class:`~sst_core.train_config.TrainConfig` field is an option; ``--resume``
continues the run in ``--out`` from its last checkpoint. ``--recipe FILE`` runs a recipe's
stages instead (:mod:`sst_core.recipe`), the options given beside it set in every stage::

    sst-train --recipe recipes/shipped.toml --out runs/shipped

Multi-process::

    torchrun --nproc_per_node 2 -m sst_core.cli.train --corpus corpus --out runs/ddp
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import signal
import sys
from pathlib import Path

from sst_core.cli.common import run
from sst_core.corpus import Corpus
from sst_core.errors import InputError
from sst_core.model import PRESETS
from sst_core.recipe import export_run, keep_state, read_recipe, run_recipe
from sst_core.residual import BASE_ROTATIONS
from sst_core.train import train
from sst_core.train_config import LOSS_KINDS, TASKS, TrainConfig, cli_flag


def field_help(cls) -> dict:
    """``{field name: its description}`` from a numpydoc ``Parameters`` section.

    A line ``a, b : type`` documents both fields; the indented lines under it are the
    description, joined into one line.
    """
    doc = inspect.cleandoc(cls.__doc__ or "")
    section = doc.split("Parameters\n----------\n", 1)[-1]
    helps, names = {}, []
    for line in section.splitlines():
        if not line.strip() or not line.startswith(" "):
            if " : " in line:
                names = [n.strip() for n in line.split(" : ")[0].split(",")]
                for n in names:
                    helps[n] = ""
            continue
        for n in names:
            helps[n] = (helps[n] + " " + line.strip()).strip()
    return helps


def parser(defaults: bool = True) -> argparse.ArgumentParser:
    """The command line, generated from :class:`TrainConfig` (its docstring is the help).

    Without ``defaults`` an option not given is absent from the parsed namespace: what
    a recipe's stages take from the command line.
    """
    p = argparse.ArgumentParser(
        prog="sst-train",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    config = TrainConfig()
    helps = field_help(TrainConfig)
    choices = {
        "preset": list(PRESETS),
        "loss": list(LOSS_KINDS),
        "base_rotations": list(BASE_ROTATIONS),
        "task": list(TASKS),
    }
    for field in dataclasses.fields(TrainConfig):
        if field.name in ("weights", "discriminator", "amp"):
            continue
        value = getattr(config, field.name)
        kwargs = {"help": helps[field.name], "default": value if defaults else argparse.SUPPRESS}
        if field.name in choices:
            kwargs["choices"] = choices[field.name]
        flag = cli_flag(field.name)
        if isinstance(value, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
        elif isinstance(value, tuple):
            p.add_argument(flag, type=float, nargs="*", metavar="M", **kwargs)
        else:
            p.add_argument(flag, type=type(value), **kwargs)
    given = {} if defaults else {"default": argparse.SUPPRESS}
    p.add_argument("--no-discriminator", action="store_true", help="the paper's variant without D",
                   **given)  # fmt: skip
    p.add_argument("--no-amp", action="store_true", help="no bf16 autocast on CUDA", **given)
    for name in ("adversarial", "reconstruction", "edge", "distance"):
        p.add_argument(f"--w-{name}", type=float,
                       help=f"loss weight of the {name} term (the paper's by default)",
                       **(given or {"default": getattr(config.weights, name)}))  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt", **given)
    p.add_argument(
        "--recipe",
        metavar="FILE",
        help="run a recipe's stages in OUT, resumably (recipes/shipped.toml: the shipped model)",
    )
    p.add_argument(
        "--keep-state",
        metavar="DIR",
        help="with --recipe: do not train; copy OUT's resumable state, small, into DIR "
        "(a finished stage without its optimiser; cp -r DIR/* OUT/ to go on)",
        **given,
    )
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="with --recipe: multiply every stage's budget (minutes and steps) by this",
    )
    p.add_argument(
        "--export",
        metavar="PATH",
        help="do not train: write OUT/last.pt stripped for inference to PATH",
        **given,
    )
    p.add_argument(
        "--average",
        metavar="CKPT",
        nargs="+",
        help="with --export: average the generator's weights with these checkpoints'",
        **(given or {"default": ()}),
    )
    p.add_argument(
        "--mirror-average",
        action="store_true",
        help="with --export: the model also runs its inputs' mirror images and averages",
        **given,
    )
    return p


def config_from_args(args) -> TrainConfig:
    """Build the config the parsed arguments describe."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
              if f.name not in ("weights", "discriminator", "amp")}  # fmt: skip
    config = TrainConfig(**values, discriminator=not args.no_discriminator, amp=not args.no_amp)
    for name in ("adversarial", "reconstruction", "edge", "distance"):
        setattr(config.weights, name, getattr(args, f"w_{name}"))
    return config


def _stop(signum, frame):
    raise KeyboardInterrupt  # a kill saves like Ctrl-C does


def _main(argv) -> int:
    signal.signal(signal.SIGTERM, _stop)
    args = parser().parse_args(argv)
    if args.recipe:
        given = vars(parser(defaults=False).parse_args(argv))
        fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"out", "corpus", "weights"}
        runner = {"out", "corpus", "recipe", "scale", "resume", "keep_state"}
        if other := sorted(set(given) - fields - runner):
            flag = "--" + other[0].replace("_", "-")
            raise InputError(args.recipe, f"{flag} is not a stage setting: set it in the recipe")
        if args.keep_state:
            files = keep_state(read_recipe(args.recipe), args.out, args.keep_state, args.scale)
            size = sum(f.stat().st_size for f in files) / 1e6
            print(f"wrote {len(files)} files to {args.keep_state} ({size:.1f} MB)")
            return 0
        overrides = {k: v for k, v in given.items() if k in fields}
        path = run_recipe(
            read_recipe(args.recipe), args.out, given.get("corpus"), overrides, args.scale
        )
        print(f"wrote {path}")
        return 0
    if args.export:
        path = export_run(
            Path(args.out) / "last.pt", args.export, args.deposer, args.average,
            args.mirror_average,
        )  # fmt: skip
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
        return 0
    config = config_from_args(args)
    config.check()  # a value no run can use fails here, in one line
    Corpus(config.corpus)  # a missing corpus fails here, in one line
    metrics = train(config, resume=args.resume)
    json.dump(metrics, sys.stdout, indent=1)
    print()
    return 0


def main(argv=None) -> int:
    """Entry point of ``sst-train``."""
    return run(_main, argv, prog="sst-train", catch=(KeyError, FileNotFoundError))


if __name__ == "__main__":
    sys.exit(main())
