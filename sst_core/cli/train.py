"""``sst-train``: train the generator (with or without the discriminator), resumable.

Every :class:`~sst_core.train.TrainConfig` field is an option; ``--resume`` continues
the run in ``--out`` from its last checkpoint. Multi-process::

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

from sst_core.checkpoint import export_checkpoint, read_checkpoint
from sst_core.cli.common import run
from sst_core.corpus import Corpus
from sst_core.model import PRESETS
from sst_core.residual import BASE_ROTATIONS
from sst_core.train import DEPOSE_FROM, LOSS_KINDS, TASKS, TrainConfig, cli_flag, train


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


def parser() -> argparse.ArgumentParser:
    """The command line, generated from :class:`TrainConfig` (its docstring is the help)."""
    p = argparse.ArgumentParser(
        prog="sst-train",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    defaults = TrainConfig()
    helps = field_help(TrainConfig)
    for field in dataclasses.fields(TrainConfig):
        if field.name in ("weights", "discriminator", "amp"):
            continue
        value = getattr(defaults, field.name)
        kwargs = {
            "preset": {"choices": list(PRESETS)},
            "loss": {"choices": list(LOSS_KINDS)},
            "base_rotations": {"choices": list(BASE_ROTATIONS)},
            "task": {"choices": list(TASKS)},
            "depose_from": {"choices": list(DEPOSE_FROM)},
        }
        kwargs = dict(kwargs.get(field.name, {}), help=helps.get(field.name, " ") or " ")
        flag = cli_flag(field.name)
        if isinstance(value, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=value, **kwargs)
        elif isinstance(value, tuple):
            p.add_argument(flag, type=float, nargs="*", metavar="M", default=value, **kwargs)
        else:
            p.add_argument(flag, type=type(value), default=value, **kwargs)
    p.add_argument("--no-discriminator", action="store_true", help="the paper's variant without D")
    p.add_argument("--no-amp", action="store_true", help="no bf16 autocast on CUDA")
    for name in ("adversarial", "reconstruction", "edge", "distance"):
        p.add_argument(f"--w-{name}", type=float, default=getattr(defaults.weights, name),
                       help=f"loss weight of the {name} term (the paper's by default)")  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument(
        "--export",
        metavar="PATH",
        help="do not train: write OUT/last.pt stripped for inference to PATH",
    )
    p.add_argument(
        "--average",
        metavar="CKPT",
        nargs="+",
        default=(),
        help="with --export: average the generator's weights with these checkpoints'",
    )
    p.add_argument(
        "--mirror-average",
        action="store_true",
        help="with --export: the model also runs its inputs' mirror images and averages",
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


def run_deposer(source: Path) -> str:
    """The de-poser a run trained with (its ``--deposer``), or empty."""
    return read_checkpoint(source).get("train_config", {}).get("deposer", "")


def _stop(signum, frame):
    raise KeyboardInterrupt  # a kill saves like Ctrl-C does


def _main(argv) -> int:
    signal.signal(signal.SIGTERM, _stop)
    args = parser().parse_args(argv)
    if args.export:
        source = Path(args.out) / "last.pt"
        deposer = args.deposer or run_deposer(source)
        path = export_checkpoint(
            source, args.export, average=args.average, deposer=deposer,
            mirror_average=args.mirror_average,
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
