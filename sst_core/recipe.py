"""A recipe: the corpus, every training stage of a model and its export, in one TOML file.

``sst-train --recipe recipes/shipped.toml --out RUN`` builds the corpus (unless
``--corpus`` names one), trains the stages in order and exports the model. Each stage is
a :class:`~sst_core.train_config.TrainConfig` (the recipe's ``[defaults]``, then the
stage's own keys) run in ``RUN/<stage name>``. The first stage starts from scratch; a
later one may start only from an earlier stage's output: ``"stage:NAME"`` in ``init`` or
``deposer`` reads ``RUN/NAME/last.pt``. Rerun, a finished stage is skipped and an
interrupted one resumes from its own ``last.pt``. A run that has to go on on another
machine is carried by :func:`keep_state` (``--keep-state DIR``): every stage's ``last.pt``
and log, a finished stage's without its optimiser and discriminator (what later stages
read of it, 2 MB against 6.6), one that nothing reads any more as its step alone; copied
back into a run folder, the run goes on::

    corpus = {seed = 0, topology = "notoes"}
    [defaults]
    method = "sst_residual"
    [[stage]]
    name = "deposer"
    task = "depose"
    [[stage]]
    name = "generator"
    deposer = "stage:deposer"
    [export]
    stage = "generator"
    path = "model.pt"
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import sys
import tomllib
from pathlib import Path

import torch

from sst_core.atomic import atomic_path
from sst_core.checkpoint import export_checkpoint, read_checkpoint
from sst_core.corpus import CorpusConfig, build_corpus
from sst_core.errors import InputError
from sst_core.losses import LossWeights
from sst_core.train import train
from sst_core.train_config import TrainConfig

STAGE_PREFIX = "stage:"  # an init or deposer that names an earlier stage's output
FROM_STAGES = ("init", "deposer")  # the keys that may name one
FIXED = ("out", "corpus")  # what a stage may not set: the runner chooses them


@dataclasses.dataclass
class Recipe:
    """A parsed recipe file.

    Attributes
    ----------
    path : Path
        The file.
    corpus : CorpusConfig
        The corpus the stages train on (built in ``RUN/corpus`` unless one is given).
    stages : list of (str, dict)
        Each stage's name and its :class:`TrainConfig` keys (the defaults merged in).
    export_stage, export_path : str
        The stage whose ``last.pt`` is exported, and where, relative to the run folder.
    """

    path: Path
    corpus: CorpusConfig
    stages: list
    export_stage: str
    export_path: str


def read_recipe(path) -> Recipe:
    """Parse and check a recipe file.

    Raises
    ------
    InputError
        For a missing or malformed file, an unknown key, a stage that starts from a stage
        not before it, or an export of no stage.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such recipe file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise InputError(path, f"not TOML: {e}") from None
    unknown = set(data) - {"corpus", "defaults", "stage", "export"}
    if unknown:
        raise InputError(path, f"unknown table(s) {', '.join(sorted(unknown))}")
    try:
        corpus = CorpusConfig(**data.get("corpus", {}))
    except TypeError as e:
        raise InputError(path, f"[corpus]: {e}") from None
    fields = {f.name for f in dataclasses.fields(TrainConfig)} - set(FIXED)
    defaults = data.get("defaults", {})
    stages, names = [], []
    for index, stage in enumerate(data.get("stage", [])):
        stage = dict(stage)
        name = stage.pop("name", None)
        if not name or name in names:
            raise InputError(path, f"stage {index + 1} needs a name of its own")
        values = {**defaults, **stage}
        if bad := set(values) - fields:
            raise InputError(path, f"stage {name!r}: unknown key(s) {', '.join(sorted(bad))}")
        for key in FROM_STAGES:
            value = str(values.get(key, ""))
            earlier = value.startswith(STAGE_PREFIX) and value.removeprefix(STAGE_PREFIX) in names
            if value and not earlier:
                raise InputError(
                    path, f"stage {name!r}: {key} must name an earlier stage (stage:NAME)"
                )
        stages.append((name, values))
        names.append(name)
    if not stages:
        raise InputError(path, "no [[stage]]")
    export = data.get("export", {})
    if export.get("stage") not in names or not export.get("path"):
        raise InputError(path, "[export] needs the stage to export and a path")
    return Recipe(path, corpus, stages, export["stage"], export["path"])


def stage_config(values: dict, name: str, out: Path, corpus, scale: float = 1.0) -> TrainConfig:
    """One stage's :class:`TrainConfig` in the run folder ``out``.

    Parameters
    ----------
    values : dict
        The stage's keys (:attr:`Recipe.stages`), with any overrides applied.
    name : str
        The stage's name: its folder is ``out / name``.
    out : Path
        The run folder.
    corpus : path-like
        The corpus folder.
    scale : float
        Multiplies the stage's budget: its ``minutes`` and its ``steps`` (at least 1).
    """
    values = dict(values, out=str(out / name), corpus=str(corpus))
    for key in FROM_STAGES:
        if str(values.get(key, "")).startswith(STAGE_PREFIX):
            values[key] = str(out / values[key].removeprefix(STAGE_PREFIX) / "last.pt")
    values["weights"] = LossWeights(**values.get("weights", {}))
    values["steps"] = max(1, math.ceil(values.get("steps", TrainConfig.steps) * scale))
    values["minutes"] = values.get("minutes", TrainConfig.minutes) * scale
    return TrainConfig(**values)


def finished(config: TrainConfig) -> bool:
    """Whether a stage's ``last.pt`` has reached its steps or spent its minutes."""
    path = Path(config.out) / "last.pt"
    if not path.exists():
        return False
    data = read_checkpoint(path, weights=False)
    spent = config.minutes and data.get("elapsed_s", 0.0) >= 60.0 * config.minutes
    return int(data["step"]) >= config.steps or bool(spent)


def run_recipe(
    recipe: Recipe,
    out,
    corpus=None,
    overrides: dict | None = None,
    scale: float = 1.0,
    progress: bool = True,
) -> Path:
    """Build the corpus, train every stage not finished yet, then export; returns the model.

    Parameters
    ----------
    recipe : Recipe
        What :func:`read_recipe` returned.
    out : path-like
        The run folder: ``corpus/`` (unless ``corpus`` is given), one folder per stage,
        and the export.
    corpus : path-like, optional
        A corpus folder to train on instead of building the recipe's.
    overrides : dict, optional
        :class:`TrainConfig` keys set in every stage (``sst-train --recipe ... --threads
        1``), after the recipe's own.
    scale : float
        Multiplies every stage's budget (:func:`stage_config`).
    progress : bool
        Show progress bars.
    """
    out = Path(out)
    if corpus is None:
        corpus = out / "corpus"
        build_corpus(corpus, recipe.corpus, progress=progress)
    configs = {}
    for name, values in recipe.stages:
        config = stage_config({**values, **(overrides or {})}, name, out, corpus, scale)
        config.check()
        configs[name] = config
        if finished(config):
            continue
        print(f"sst-train: stage {name}", file=sys.stderr, flush=True)
        train(config, resume=True, progress=progress)
    # the de-poser of this run folder, not the one a kept state's configuration names
    deposer = configs[recipe.export_stage].deposer
    return export_run(out / recipe.export_stage / "last.pt", out / recipe.export_path, deposer)


def export_run(source, target, deposer="", average=(), mirror_average: bool = False) -> Path:
    """A run's ``last.pt`` stripped for inference, with the de-poser it trained with.

    Parameters
    ----------
    source, target : path-like
        The run's ``last.pt`` and the model file to write.
    deposer : path-like
        A de-posing run to embed instead of the run's own ``TrainConfig.deposer``.
    average, mirror_average
        As for :func:`sst_core.checkpoint.export_checkpoint`.
    """
    deposer = deposer or read_checkpoint(source).get("train_config", {}).get("deposer", "")
    return export_checkpoint(
        source, target, average=average, deposer=deposer, mirror_average=mirror_average
    )


TRAINING_ONLY = ("g_opt", "d_opt", "discriminator")  # what a finished stage's state drops
PROGRESS = ("method", "model_config", "train_config", "topology", "step", "elapsed_s")


def _read_later(recipe: Recipe, configs: dict) -> set:
    """The stages whose weights something still reads.

    The export, its de-poser, and every stage an unfinished stage starts from or
    de-poses with.
    """
    needed = {recipe.export_stage}
    for name, values in recipe.stages:
        for key in FROM_STAGES:
            value = str(values.get(key, ""))
            if value.startswith(STAGE_PREFIX) and (
                not finished(configs[name]) or (name == recipe.export_stage and key == "deposer")
            ):
                needed.add(value.removeprefix(STAGE_PREFIX))
    return needed


def keep_state(recipe: Recipe, out, dest, scale: float = 1.0) -> list:
    """Copy a run's resumable state, small, into ``dest``; returns the files written.

    Each stage's ``last.pt`` and ``log.jsonl`` go to ``dest/<stage>/``. A finished stage
    (:func:`finished`) keeps what later stages and :func:`finished` read (its weights,
    step, time and configuration), not the optimiser and discriminator states only its
    own further training would need; a finished stage that nothing reads any more (the
    generator once the fine-tune that starts from it has finished) keeps its step, time
    and configuration only. An unfinished one keeps everything, so that
    ``cp -r dest/* RUN/`` and the recipe's command go on exactly where it stopped.
    """
    out, dest = Path(out), Path(dest)
    configs = {
        name: stage_config(values, name, out, out / "corpus", scale)
        for name, values in recipe.stages
    }
    needed = _read_later(recipe, configs)
    written = []
    for name, _ in recipe.stages:
        source = out / name / "last.pt"
        if not source.exists():
            continue
        config = configs[name]
        target = dest / name / "last.pt"
        target.parent.mkdir(parents=True, exist_ok=True)
        if finished(config):
            data = read_checkpoint(source, weights=False)
            if name in needed:
                data = {k: v for k, v in data.items() if k not in TRAINING_ONLY}
            else:
                data = {k: data[k] for k in PROGRESS if k in data}
                data.update(generator={}, weights_kept=False)
            with atomic_path(target, force=True) as part:
                torch.save(data, part)
        else:
            with atomic_path(target, force=True) as part:
                shutil.copyfile(source, part)
        written.append(target)
        log = out / name / "log.jsonl"
        if log.exists():
            written.append(Path(shutil.copyfile(log, target.parent / log.name)))
    return written
