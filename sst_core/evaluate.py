"""The paper's Table 1 on a corpus: every method on every split's evaluation triplets.

Each method (a checkpoint of the paper's network or of a baseline, and the copy-the-input
floor) runs on the corpus's fixed evaluation triplets at full resolution. Per split the
report gives the mean over triplets of the Hausdorff distance, RMSE and PMD (metres,
metres, square metres) and, per method, the inference time per frame measured in the same
run on the same machine. :func:`write_report` writes ``report.md``, ``report.csv``,
``report.json`` and ``report.png``, each atomically.

Examples
--------
>>> report = evaluate("corpus", {"npt": "runs/npt/last.pt"}, copy_floor=True)  # doctest: +SKIP
>>> write_report(report, "docs/eval")                                          # doctest: +SKIP
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import io
import json
import os
import platform
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sst_core.atomic import atomic_write_bytes, check_target
from sst_core.baselines import CopyInput
from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import SPLITS, Corpus, Triplets
from sst_core.errors import InputError
from sst_core.external import for_faces, run_external
from sst_core.external import render_markdown as render_external
from sst_core.foreign import foreign_template
from sst_core.heldout import (
    BUILD_SPLIT,
    FOREIGN_SPLIT,
    RATIO_SPLIT,
    build_summary,
    build_triplets,
    foreign_summary,
    foreign_triplets,
)
from sst_core.metrics import hausdorff_batch, masked_rmse, pmd, rmse, rmse_centred
from sst_core.model import count_parameters
from sst_core.plots import plot_splits
from sst_core.predict import predict

COPY_FLOOR = "copy_input"
ARAP = "arap"
DETAIL_MM = 5.0  # garment offsets above this count as detail
REPORT_FILES = ("report.md", "report.csv", "report.json", "report.png")
PAPER_RATIOS = {"rmse": 0.71, "hausdorff": 0.66}  # proposed / NPT on unseen data, Table 1


@dataclasses.dataclass
class Report:
    """What :func:`evaluate` measured.

    Attributes
    ----------
    methods : dict
        ``{method: {split: {"rmse_m", "rmse_centred_m", "hausdorff_m", "rmse_m_std",
        "pmd_m2", "n_triplets", "n_seeds"}}}``; the ``detail`` split also has
        ``detail_rmse_m`` and ``per_identity``.
    ms_per_frame : dict
        ``{method: milliseconds of inference per frame}``.
    meta : dict
        Corpus digest, checkpoints (path, sha256, step, ... per seed), date, machine.
    budget : dict or None
        ``{"steps", "batch", "vertices", "seeds"}`` the trained methods share.
    external : dict or None
        The checks on meshes of other origins and on the held-out meshing
        (:mod:`sst_core.external`), where they ran.
    """

    methods: dict
    ms_per_frame: dict
    meta: dict
    budget: dict | None = None
    external: dict | None = None

    def ratios(self, reference: str = "npt", split: str = RATIO_SPLIT) -> dict:
        """``{method: {"rmse", "hausdorff"}}``: each method's means over ``reference``'s."""
        if reference not in self.methods or split not in self.methods[reference]:
            return {}
        ref = self.methods[reference][split]
        return {
            name: {
                "rmse": by_split[split]["rmse_m"] / ref["rmse_m"],
                "hausdorff": by_split[split]["hausdorff_m"] / ref["hausdorff_m"],
            }
            for name, by_split in self.methods.items()
            if name != reference and split in by_split
        }

    def to_dict(self) -> dict:
        """JSON-ready form (the structure of ``report.json``)."""
        out = {
            "methods": self.methods,
            "budget": self.budget,
            "ms_per_frame": self.ms_per_frame,
            "ratios_vs_npt": {RATIO_SPLIT: self.ratios()},
            "meta": self.meta,
        }
        if self.external is not None:
            out["external"] = self.external
        return out


def parse_method(text: str) -> tuple:
    """``"NAME=CKPT[,CKPT...]"`` -> ``(name, [Path, ...])`` (one checkpoint per seed).

    Anything else is an :class:`InputError`.
    """
    name, sep, paths = text.partition("=")
    parts = [p.strip() for p in paths.split(",")]
    if not sep or not name.strip() or not all(parts):
        raise InputError(None, f"--method {text!r}: expected NAME=CHECKPOINT[,CHECKPOINT...]")
    return name.strip(), [Path(p) for p in parts]


def check_targets(out, force: bool = False) -> list:
    """The report's paths in ``out``; any that exists is an :class:`InputError` without force."""
    paths = [Path(out) / name for name in REPORT_FILES]
    for path in paths:
        check_target(path, force)
    return paths


def load_methods(
    corpus: Corpus, checkpoints: dict, copy_floor: bool, device, arap: bool = False
) -> dict:
    """Load every checkpoint; returns ``{name: [model per seed]}``.

    A checkpoint trained on another topology is accepted: every network here is per
    vertex and needs only identity and pose in correspondence, which the corpus's are.

    Raises
    ------
    InputError
        On a missing or unreadable checkpoint or a duplicate name.
    """
    if copy_floor and COPY_FLOOR in checkpoints:
        raise InputError(None, f"method name {COPY_FLOOR!r} is taken by --copy-floor")
    if not checkpoints and not copy_floor and not arap:
        raise InputError(
            None, "nothing to evaluate: give --method NAME=CHECKPOINT, --arap or --copy-floor"
        )
    models = {}
    for name, paths in checkpoints.items():
        paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
        models[name] = [load_checkpoint(p, device=device) for p in paths]
    if copy_floor:
        models[COPY_FLOOR] = [CopyInput().to(device)]
    return models


def split_metrics(pred: torch.Tensor, gt: torch.Tensor) -> dict:
    """Means over triplets of ``pred, gt (K, V, 3)``.

    RMSE, RMSE with each mesh centred on its own centroid (shape without placement),
    Hausdorff (metres) and PMD (square metres).
    """
    return {
        "rmse_m": float(np.mean(rmse(pred, gt))),
        "rmse_centred_m": float(np.mean(rmse_centred(pred, gt))),
        "hausdorff_m": float(np.mean(hausdorff_batch(pred, gt))),
        "pmd_m2": float(np.mean([pmd(p, g) for p, g in zip(pred, gt)])),
        "n_triplets": int(pred.shape[0]),
    }


def detail_metrics(pred, triplets: Triplets, corpus: Corpus) -> dict:
    """``detail_rmse_m``: RMSE over vertices whose garment offset exceeds :data:`DETAIL_MM`.

    Returns the split's mean and, per target identity, its whole-body and detail RMSE.
    """
    mask = corpus.garment_offsets(triplets.target) > DETAIL_MM / 1000.0  # (K, V)
    detail = masked_rmse(pred, triplets.gt, mask)  # (K,)
    whole = rmse(pred, triplets.gt)  # (K,)
    per_identity = {}
    for index in sorted(set(int(i) for i in triplets.target)):
        rows = triplets.target == index
        per_identity[corpus.identities[index].name] = {
            "rmse_m": float(np.mean(whole[rows])),
            "detail_rmse_m": float(np.nanmean(detail[rows])),
            "n_triplets": int(rows.sum()),
        }
    return {"detail_rmse_m": float(np.nanmean(detail)), "per_identity": per_identity}


def mean_over_seeds(runs: list) -> dict:
    """One split's metrics per seed -> their mean, with ``rmse_m_std`` across seeds.

    ``rmse_m_std`` is ``None`` for a single seed; nested records (``per_identity``) are
    averaged the same way.
    """
    first = runs[0]
    out = {}
    for key, value in first.items():
        if isinstance(value, dict):
            out[key] = mean_over_seeds([r[key] for r in runs])
        elif key == "n_triplets" or isinstance(value, int):
            out[key] = value
        else:
            out[key] = float(np.mean([r[key] for r in runs]))
    if "rmse_m" in first:
        values = [r["rmse_m"] for r in runs]
        out["rmse_m_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
        out["n_seeds"] = len(runs)
    return out


def _checkpoint_meta(model, corpus: Corpus) -> dict:
    info = model.checkpoint
    trained_on = info.corpus.get("digest")
    return {
        "path": str(info.path),
        "sha256": info.sha256,
        "method": info.method,
        "step": info.step,
        "topology": info.topology,
        "n_vertices": info.n_vertices,
        "model_config": info.model_config,
        "discriminator": info.train_config.get("discriminator"),
        "parameters": count_parameters(model),
        "corpus_digest": trained_on,
        "same_corpus": trained_on == corpus.manifest["digest"],
    }


def evaluate(
    corpus,
    checkpoints: dict,
    copy_floor: bool = True,
    splits=SPLITS,
    batch_size: int = 4,
    device: str | torch.device = "cpu",
    progress: bool = True,
    arap: bool = False,
    budget: dict | None = None,
    mirror: bool = False,
    fit: bool = True,
    external=None,
    up: str | None = None,
    register: bool = False,
) -> Report:
    """Evaluate methods on a corpus's stored evaluation triplets.

    Parameters
    ----------
    corpus : path-like
        A corpus folder (:func:`sst_core.corpus.build_corpus`).
    checkpoints : dict
        ``{method name: checkpoint path, or a list of them (one per seed)}``, e.g.
        ``{"proposed_with_d": ["runs/d_s0/last.pt", "runs/d_s1/last.pt"]}``; a method of
        several seeds is reported as their mean with ``rmse_m_std`` across them.
    copy_floor : bool
        Add the copy-the-posed-input floor as method ``copy_input``.
    splits : sequence of str
        Splits to evaluate (default: all of :data:`sst_core.corpus.SPLITS`).
    batch_size : int
        Triplets per forward pass.
    device : str or torch.device
        Where the models run.
    progress : bool
        Show a progress bar.
    arap : bool
        Add the training-free as-rigid-as-possible fit (:mod:`sst_core.arap`) as ``arap``.
    budget : dict, optional
        The training budget the checkpoints share (:class:`sst_core.schedule.Budget`),
        recorded in the report.
    mirror : bool
        Run every network on the mirror images too and average the two answers
        (:mod:`sst_core.symmetry`; twice the time), whatever its checkpoint says.
    fit : bool
        Models that de-pose identities fit anny to posed identities of its topology, and
        to each source body once where their base reads fitted poses (the triplets of one
        source body are frames of one moving character:
        :func:`sst_core.predict.predict`'s ``sequences``); False: the learnt de-poser.
    external : path-like, optional
        Run the checks of :mod:`sst_core.external` into :attr:`Report.external`: the
        ``val_foreign_template`` split (:func:`sst_core.heldout.foreign_triplets`, also
        reported as a split), and TOSCA and the SMPL demo from this folder, for every
        method and the ARAP and copy baselines (an absent folder is recorded as skipped).
    up : str, optional
        Up axis of the external files, ``"y"`` or ``"z"``; ``None``: decided per file.
    register : bool
        Networks read the meshes of a template that is not anny's (the external files,
        ``val_foreign_template``) in canonical frames weighted by a registration of anny
        to the template (:func:`sst_core.foreign.foreign_template`, once per template,
        cached), as ``sst-transfer`` does; False: every vertex counts once.

    Returns
    -------
    Report
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    corpus = Corpus(corpus)
    device = torch.device(device)
    models = load_methods(corpus, checkpoints, copy_floor, device, arap)
    if arap:
        from sst_core.arap import ArapMethod

        models[ARAP] = [ArapMethod(corpus.faces)]
    data = {split: corpus.eval_triplets(split) for split in splits}
    faces = {split: corpus.faces for split in splits}
    meshing = None
    if external is not None:
        data[FOREIGN_SPLIT], meshing = foreign_triplets(corpus)
        faces[FOREIGN_SPLIT] = meshing.faces
        data[BUILD_SPLIT], faces[BUILD_SPLIT] = build_triplets(corpus), corpus.faces
    templates = {}  # split -> anny registered to its template, on first use
    methods, ms_per_frame = {}, {}
    runs = sum(len(v) for v in models.values())
    bar = tqdm(total=runs * len(data), desc="sst-eval", disable=not progress)
    for name, seeds in models.items():
        per_seed, seconds, frames = [], 0.0, 0
        for model in seeds:
            by_split = {}
            for split, triplets in data.items():
                bar.set_postfix_str(f"{name}/{split}")
                method = for_faces(model, faces[split])
                if register and isinstance(method, torch.nn.Module) and split not in templates:
                    templates[split] = foreign_template(triplets.identity[0].numpy(), faces[split])
                pred, spent = predict(method, triplets, batch_size, device, faces[split],
                                      sequences=True, fit=fit, mirror=True if mirror else None,
                                      template=templates.get(split))  # fmt: skip
                by_split[split] = split_metrics(pred, triplets.gt)
                if split == "detail":
                    by_split[split].update(detail_metrics(pred, triplets, corpus))
                seconds, frames = seconds + spent, frames + pred.shape[0]
                bar.update(1)
            per_seed.append(by_split)
        methods[name] = {s: mean_over_seeds([r[s] for r in per_seed]) for s in data}
        ms_per_frame[name] = 1000.0 * seconds / max(frames, 1)
    bar.close()
    meta = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "corpus": {
            "path": str(corpus.path),
            "digest": corpus.manifest["digest"],
            "seed": corpus.config.seed,
            "topology": corpus.config.topology,
            "n_vertices": corpus.n_vertices,
        },
        "checkpoints": {
            name: [_checkpoint_meta(m, corpus) for m in seeds]
            for name, seeds in models.items()
            if name not in (COPY_FLOOR, ARAP)
        },
        "timing": {
            "device": str(device),
            "batch_size": batch_size,
            "torch_threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(),
            "machine": platform.platform(),
            "torch": torch.__version__,
        },
    }
    report = Report(methods=methods, ms_per_frame=ms_per_frame, meta=meta, budget=budget)
    if external is not None:
        networks = {name: seeds[0] for name, seeds in models.items()}
        report.external = run_external(networks, external, up, register=register)
        report.external[FOREIGN_SPLIT] = foreign_summary(methods, meshing)
        report.external[BUILD_SPLIT] = build_summary(methods)
    return report


# -- rendering ------------------------------------------------------------------------------


def _splits_of(report: Report) -> list:
    return list(next(iter(report.methods.values()))) if report.methods else []


def _mm(m: dict, key: str) -> str:
    value = f"{1000 * m[key]:.1f}"
    if key == "rmse_m" and m.get("rmse_m_std") is not None:
        value += f" ± {1000 * m['rmse_m_std']:.1f}"
    return value


def render_markdown(report: Report) -> str:
    """``report.md``: RMSE (± std over seeds), centred RMSE and Hausdorff per split, in mm."""
    splits = _splits_of(report)
    timing = report.meta["timing"]
    lines = [
        "# Shape style transfer: Table 1 on the anny corpus",
        "",
        f"Corpus `{report.meta['corpus']['digest']}` ({report.meta['corpus']['topology']}, "
        f"{report.meta['corpus']['n_vertices']:,} vertices), evaluated {report.meta['date']}. "
        "Means over each split's stored evaluation triplets at full resolution, in "
        "millimetres: RMSE (± standard deviation across seeds where there are several), "
        "centred RMSE (output and ground truth each on its own centroid: shape without "
        "placement) and Hausdorff. Inference time measured in the same run on "
        f"`{timing['device']}` (batch {timing['batch_size']}, {timing['torch_threads']} "
        "threads).",
    ]
    if report.budget:
        b = report.budget
        lines += ["", f"Budget of every trained method: {b['steps']:,} steps of {b['batch']} "
                      f"triplets, {b['vertices']} vertices per triplet, seeds {b['seeds']}."]
    for split in splits:
        lines += ["", f"## {split}", "", "| method | RMSE | centred RMSE | Hausdorff | seeds |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for name, by_split in report.methods.items():
            m = by_split[split]
            lines.append(f"| {name} | {_mm(m, 'rmse_m')} | {_mm(m, 'rmse_centred_m')} | "
                         f"{_mm(m, 'hausdorff_m')} | {m.get('n_seeds', 1)} |")  # fmt: skip
    if "detail" in splits:
        lines += ["", "## detail: error on the garments", "",
                  f"`detail_rmse_m` is the RMSE over vertices whose garment offset exceeds "
                  f"{DETAIL_MM:g} mm.", "", "| method | identity | RMSE | detail RMSE |",
                  "|---|---|---|---|"]  # fmt: skip
        for name, by_split in report.methods.items():
            detail = by_split["detail"]
            lines.append(f"| {name} | all | {_mm(detail, 'rmse_m')} | "
                         f"{_mm(detail, 'detail_rmse_m')} |")  # fmt: skip
            for ident, m in detail["per_identity"].items():
                lines.append(f"| {name} | {ident} | {_mm(m, 'rmse_m')} | "
                             f"{_mm(m, 'detail_rmse_m')} |")  # fmt: skip
    lines += ["", "## Inference time", "", "| method | ms/frame |", "|---|---|"]
    lines += [f"| {n} | {t:.1f} |" for n, t in report.ms_per_frame.items()]
    ratios = report.ratios()
    if ratios:
        lines += [
            "",
            f"## Ratios to NPT on {RATIO_SPLIT}",
            "",
            f"The paper reports {PAPER_RATIOS['rmse']}× (RMSE) and "
            f"{PAPER_RATIOS['hausdorff']}× (Hausdorff) for the proposed method over NPT.",
            "",
            "| method | RMSE / NPT | HDFF / NPT |",
            "|---|---|---|",
        ]
        lines += [f"| {n} | {r['rmse']:.2f} | {r['hausdorff']:.2f} |" for n, r in ratios.items()]
    if report.external is not None:
        lines += render_external(report.external).rstrip("\n").split("\n")
    checkpoints = report.meta["checkpoints"]
    if checkpoints:
        lines += ["", "## Checkpoints", "", "| method | kind | step | parameters | sha256 |"]
        lines.append("|---|---|---|---|---|")
        for name, seeds in checkpoints.items():
            for c in seeds:
                note = "" if c["same_corpus"] else " (trained on another corpus)"
                lines.append(
                    f"| {name} | {c['method']}{note} | {c['step']} | {c['parameters']:,} "
                    f"| `{c['sha256'][:16]}` |"
                )
    return "\n".join(lines) + "\n"


def render_csv(report: Report) -> str:
    """``report.csv``: one row per method and split."""
    buffer = io.StringIO()
    fields = ["method", "split", "rmse_m", "rmse_m_std", "rmse_centred_m", "hausdorff_m",
              "pmd_m2", "detail_rmse_m", "n_triplets", "n_seeds", "ms_per_frame"]  # fmt: skip
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for name, by_split in report.methods.items():
        for split, m in by_split.items():
            writer.writerow(
                {"method": name, "split": split, **m, "ms_per_frame": report.ms_per_frame[name]}
            )
    return buffer.getvalue()


def write_report(report: Report, out, force: bool = False) -> list:
    """Write ``report.md``, ``.csv``, ``.json`` and ``.png`` into ``out``; returns the paths.

    Raises
    ------
    InputError
        If one of them exists and ``force`` is false (then nothing is written).
    """
    md, csv_path, json_path, png = check_targets(out, force)
    atomic_write_bytes(md, render_markdown(report).encode(), force=force)
    atomic_write_bytes(csv_path, render_csv(report).encode(), force=force)
    text = json.dumps(report.to_dict(), indent=1, sort_keys=False) + "\n"
    atomic_write_bytes(json_path, text.encode(), force=force)
    plot_splits(report.methods, _splits_of(report), png, force=force)
    return [md, csv_path, json_path, png]
