"""Figures of training runs and of Table 1, written as PNGs atomically.

One run's curves and a recipe study at equal wall time read ``log.jsonl`` files
(:meth:`sst_core.train.Trainer.log`); Table 1's bars read a report's methods
(:func:`plot_splits`). matplotlib is imported only when a figure is made.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sst_core.atomic import atomic_path


def read_log(log_path) -> list:
    """The records of a run's ``log.jsonl``, in order."""
    return [json.loads(ln) for ln in Path(log_path).read_text().splitlines() if ln]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(log_path, png_path) -> None:
    """Loss and validation-RMSE curves from a run's ``log.jsonl``, as a PNG."""
    plt = _pyplot()
    records = read_log(log_path)
    train = [r for r in records if "rec" in r]
    val = [r for r in records if "val" in r]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    if train:
        steps = [r["step"] for r in train]
        for key in ("rec", "dist", "edge", "adv", "disc"):
            if key in train[0]:
                ax1.plot(steps, [r[key] for r in train], label=key, lw=0.8)
        ax1.set_yscale("log")
        ax1.set_xlabel("step")
        ax1.set_title("training losses (rec, dist in cm²)")
        ax1.legend()
    if val:
        steps = [r["step"] for r in val]
        for split in val[0]["val"]:
            ax2.plot(
                steps, [1000 * r["val"][split]["rmse_m"] for r in val], marker=".", label=split
            )
        # the floor: copying the input on unseen identities; for the de-posing task (one
        # split), the rotation-transfer de-posing it corrects
        if "val_unseen_identity" in val[0]["val"]:
            floor, label = "val_unseen_identity", "copy input (val_unseen_identity)"
        else:
            floor, label = split, f"rotation-transfer de-posing ({split})"
        floors = [1000 * r["val"][floor]["copy_rmse_m"] for r in val]
        ax2.plot(steps, floors, "k--", label=label)
        ax2.set_xlabel("step")
        ax2.set_ylabel("RMSE (mm)")
        ax2.set_title("validation RMSE at full resolution")
        ax2.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(png_path, force=True) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def plot_study(runs: dict, png_path, splits=("val_unseen_identity", "val_random_pose",
               "val_posed_identity"), minutes: float = 0.0, smooth: int = 10) -> None:  # fmt: skip
    """Validation RMSE against training wall time for several runs, one panel per split.

    Parameters
    ----------
    runs : dict
        ``{label: log.jsonl path}``.
    png_path : path-like
        PNG to write.
    splits : tuple of str
        Splits to plot.
    minutes : float
        With a value, a first panel shows each run's training reconstruction error (the
        root of its ``rec`` loss, mm, a moving mean over ``smooth`` log lines) up to
        this wall time, and every panel stops there.
    smooth : int
        Log lines per moving mean.
    """
    plt = _pyplot()
    panels = len(splits) + bool(minutes)
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 3.6), sharey=False)
    val_axes = axes[1:] if minutes else axes
    for label, log_path in runs.items():
        records = read_log(log_path)
        if minutes:
            records = [r for r in records if r["time_s"] <= 60.0 * minutes]
            train = [r for r in records if "rec" in r]
            rec = [r["rec"] for r in train]
            windows = [rec[max(0, i - smooth + 1) : i + 1] for i in range(len(rec))]
            mean = [sum(w) / len(w) for w in windows]
            axes[0].plot([r["time_s"] / 60.0 for r in train], [10.0 * m**0.5 for m in mean],
                         lw=0.9, label=label)  # fmt: skip
        val = [r for r in records if "val" in r]
        for ax, split in zip(val_axes, splits):
            rmse_mm = [1000 * r["val"][split]["rmse_m"] for r in val]
            ax.plot([r["time_s"] / 60.0 for r in val], rmse_mm, marker="o", label=label)
    if minutes:
        axes[0].set_title(f"training RMSE (root of rec, mean of {smooth} lines)", fontsize=9)
        axes[0].set_xlabel("training wall time (min)")
        axes[0].set_ylabel("RMSE (mm)")
        axes[0].grid(alpha=0.3)
    for ax, split in zip(val_axes, splits):
        ax.set_title(split, fontsize=9)
        ax.set_xlabel("training wall time (min)")
        ax.set_ylabel("RMSE (mm)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(png_path, force=True) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def plot_splits(methods: dict, splits: list, png_path, force: bool = False) -> Path:
    """Table 1's ``report.png``: grouped bars per split, RMSE and Hausdorff, millimetres.

    ``methods``: ``{method: {split: {"rmse_m", "hausdorff_m", ...}}}``
    (:attr:`sst_core.evaluate.Report.methods`), drawn for ``splits`` in that order.
    """
    plt = _pyplot()
    names = list(methods)
    x = np.arange(len(splits))
    width = 0.8 / max(len(names), 1)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    for ax, key, title in zip(axes, ("rmse_m", "hausdorff_m"), ("RMSE", "Hausdorff")):
        for i, name in enumerate(names):
            values = [1000 * methods[name][s][key] for s in splits]
            ax.bar(x + (i - (len(names) - 1) / 2) * width, values, width, label=name)
        ax.set_xticks(x, [s.replace("_", "\n", 1) for s in splits], fontsize=8)
        ax.set_ylabel(f"{title} (mm)")
        ax.set_title(f"{title} per split (mean over triplets)")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(png_path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return Path(png_path)

