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
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sst_core.baselines import CopyInput
from sst_core.checkpoint import load_checkpoint, read_checkpoint
from sst_core.corpus import SPLITS, Corpus, Triplets
from sst_core.errors import InputError
from sst_core.io import atomic_path, atomic_write_bytes
from sst_core.metrics import hausdorff_batch, pmd, rmse
from sst_core.model import count_parameters
from sst_core.transfer import predict

COPY_FLOOR = "copy_input"
REPORT_FILES = ("report.md", "report.csv", "report.json", "report.png")
RATIO_SPLIT = "val_unseen_identity"
PAPER_RATIOS = {"rmse": 0.71, "hausdorff": 0.66}  # proposed / NPT on unseen data, Table 1


@dataclasses.dataclass
class Report:
    """What :func:`evaluate` measured.

    Attributes
    ----------
    methods : dict
        ``{method: {split: {"rmse_m", "hausdorff_m", "pmd_m2", "n_triplets"}}}``.
    ms_per_frame : dict
        ``{method: milliseconds of inference per frame}``.
    meta : dict
        Corpus digest, checkpoints (path, sha256, step, ...), date, machine.
    """

    methods: dict
    ms_per_frame: dict
    meta: dict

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
        return {
            "methods": self.methods,
            "ms_per_frame": self.ms_per_frame,
            "ratios_vs_npt": {RATIO_SPLIT: self.ratios()},
            "meta": self.meta,
        }


def parse_method(text: str) -> tuple:
    """``"NAME=CHECKPOINT"`` -> ``(name, Path)``; anything else is an :class:`InputError`."""
    name, sep, path = text.partition("=")
    if not sep or not name.strip() or not path.strip():
        raise InputError(None, f"--method {text!r}: expected NAME=CHECKPOINT")
    return name.strip(), Path(path.strip())


def check_targets(out, force: bool = False) -> list:
    """The report's paths in ``out``; any that exists is an :class:`InputError` without force."""
    paths = [Path(out) / name for name in REPORT_FILES]
    for path in paths:
        if path.is_dir() or (path.exists() and not force):
            raise InputError(path, "exists; pass --force to overwrite")
    return paths


def load_methods(corpus: Corpus, checkpoints: dict, copy_floor: bool, device) -> dict:
    """Load every checkpoint; returns ``{name: model}``.

    A checkpoint trained on another topology is accepted: every network here is per
    vertex and needs only identity and pose in correspondence, which the corpus's are.

    Raises
    ------
    InputError
        On a missing or unreadable checkpoint or a duplicate name.
    """
    if copy_floor and COPY_FLOOR in checkpoints:
        raise InputError(None, f"method name {COPY_FLOOR!r} is taken by --copy-floor")
    if not checkpoints and not copy_floor:
        raise InputError(None, "nothing to evaluate: give --method NAME=CHECKPOINT or --copy-floor")
    models = {}
    for name, path in checkpoints.items():
        models[name] = load_checkpoint(path, device=device)
    if copy_floor:
        models[COPY_FLOOR] = CopyInput().to(device)
    return models


def split_metrics(pred: torch.Tensor, gt: torch.Tensor) -> dict:
    """Means over triplets of ``pred, gt (K, V, 3)``: RMSE, Hausdorff (m), PMD (m²)."""
    return {
        "rmse_m": float(np.mean(rmse(pred, gt))),
        "hausdorff_m": float(np.mean(hausdorff_batch(pred, gt))),
        "pmd_m2": float(np.mean([pmd(p, g) for p, g in zip(pred, gt)])),
        "n_triplets": int(pred.shape[0]),
    }


def _checkpoint_meta(model, corpus: Corpus) -> dict:
    data = read_checkpoint(model.checkpoint_path)
    trained_on = data.get("corpus", {}).get("digest")
    return {
        "path": str(model.checkpoint_path),
        "sha256": model.fingerprint,
        "method": data.get("method", "sst"),
        "step": model.step,
        "topology": model.topology,
        "n_vertices": model.n_vertices,
        "model_config": data["model_config"],
        "discriminator": data.get("train_config", {}).get("discriminator"),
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
) -> Report:
    """Evaluate methods on a corpus's stored evaluation triplets.

    Parameters
    ----------
    corpus : path-like
        A corpus folder (:func:`sst_core.corpus.build_corpus`).
    checkpoints : dict
        ``{method name: checkpoint path}``, e.g. ``{"proposed_with_d": "runs/d/last.pt"}``.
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

    Returns
    -------
    Report
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    corpus = Corpus(corpus)
    device = torch.device(device)
    models = load_methods(corpus, {k: Path(v) for k, v in checkpoints.items()}, copy_floor, device)
    data = {split: corpus.eval_triplets(split) for split in splits}
    methods, ms_per_frame = {}, {}
    bar = tqdm(total=len(models) * len(splits), desc="sst-eval", disable=not progress)
    for name, model in models.items():
        methods[name], seconds, frames = {}, 0.0, 0
        for split, triplets in data.items():
            bar.set_postfix_str(f"{name}/{split}")
            pred, spent = predict(model, triplets, batch_size, device, corpus.faces)
            methods[name][split] = split_metrics(pred, triplets.gt)
            seconds, frames = seconds + spent, frames + pred.shape[0]
            bar.update(1)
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
            name: _checkpoint_meta(m, corpus) for name, m in models.items() if name != COPY_FLOOR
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
    return Report(methods=methods, ms_per_frame=ms_per_frame, meta=meta)


# -- rendering ------------------------------------------------------------------------------


def _splits_of(report: Report) -> list:
    return list(next(iter(report.methods.values()))) if report.methods else []


def render_markdown(report: Report) -> str:
    """``report.md``: the Table-1-style table (metres), ratios to NPT, provenance."""
    splits = _splits_of(report)
    head = ["method"] + [f"{s} {m}" for s in splits for m in ("HDFF", "RMSE")] + ["ms/frame"]
    lines = [
        "# Shape style transfer: Table 1 on the anny corpus",
        "",
        f"Corpus `{report.meta['corpus']['digest']}` ({report.meta['corpus']['topology']}, "
        f"{report.meta['corpus']['n_vertices']:,} vertices), evaluated {report.meta['date']}. "
        "Means over each split's stored evaluation triplets at full resolution; Hausdorff "
        "(HDFF) and RMSE in metres. Inference time measured in the same run on "
        f"`{report.meta['timing']['device']}` (batch {report.meta['timing']['batch_size']}, "
        f"{report.meta['timing']['torch_threads']} threads).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for name, by_split in report.methods.items():
        cells = [f"{by_split[s][k]:.4f}" for s in splits for k in ("hausdorff_m", "rmse_m")]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {report.ms_per_frame[name]:.1f} |")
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
    checkpoints = report.meta["checkpoints"]
    if checkpoints:
        lines += ["", "## Checkpoints", "", "| method | kind | step | parameters | sha256 |"]
        lines.append("|---|---|---|---|---|")
        for name, c in checkpoints.items():
            note = "" if c["same_corpus"] else " (trained on another corpus)"
            lines.append(
                f"| {name} | {c['method']}{note} | {c['step']} | {c['parameters']:,} "
                f"| `{c['sha256'][:16]}` |"
            )
    return "\n".join(lines) + "\n"


def render_csv(report: Report) -> str:
    """``report.csv``: one row per method and split."""
    buffer = io.StringIO()
    fields = ["method", "split", "rmse_m", "hausdorff_m", "pmd_m2", "n_triplets", "ms_per_frame"]
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for name, by_split in report.methods.items():
        for split, m in by_split.items():
            writer.writerow(
                {"method": name, "split": split, **m, "ms_per_frame": report.ms_per_frame[name]}
            )
    return buffer.getvalue()


def plot_report(report: Report, path, force: bool = False) -> Path:
    """``report.png``: grouped bars per split, RMSE and Hausdorff panels, millimetres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits, names = _splits_of(report), list(report.methods)
    x = np.arange(len(splits))
    width = 0.8 / max(len(names), 1)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    for ax, key, title in zip(axes, ("rmse_m", "hausdorff_m"), ("RMSE", "Hausdorff")):
        for i, name in enumerate(names):
            values = [1000 * report.methods[name][s][key] for s in splits]
            ax.bar(x + (i - (len(names) - 1) / 2) * width, values, width, label=name)
        ax.set_xticks(x, [s.replace("_", "\n", 1) for s in splits], fontsize=8)
        ax.set_ylabel(f"{title} (mm)")
        ax.set_title(f"{title} per split (mean over triplets)")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return Path(path)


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
    plot_report(report, png, force=force)
    return [md, csv_path, json_path, png]
