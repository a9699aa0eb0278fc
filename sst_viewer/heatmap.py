"""What the error panels show: per-vertex distances in mm on one shared colour range.

With ground truth the field is each method's error against it; without, its displacement
from the input pose (how much the transfer moved each vertex), labelled as such so the two
are never confused.

The colour range is shared by every method and every frame, so colours compare across
panels.  Its default (:func:`default_clim`) puts a typical frame across the bar: the 95th
percentile of the per-vertex distances over the frames computed so far (every method),
rounded up to a readable tick; larger values show in :data:`ABOVE_COLOR`.  ``--clim``
fixes it instead.
"""

from __future__ import annotations

import math

import numpy as np

from sst_viewer.frames.compute import HIST_STEP_MM

CMAP = "viridis"  # perceptually uniform; dark = small distance
ABOVE_COLOR = "#ff2d8a"  # pink, absent from viridis: values above the colour range
ERROR_LABEL = "error vs ground truth (mm)"
DISPLACEMENT_LABEL = "displacement from input (mm)"
CLIM_PERCENTILE = 95.0
CLIM_STEP_MM = 5.0


def label(against_gt: bool) -> str:
    """Colour-bar title, naming what is shown and its unit."""
    return ERROR_LABEL if against_gt else DISPLACEMENT_LABEL


def stats_text(stats) -> str:
    """One line of a frame's mean, max and RMSE in mm from ``(mean, max, rmse)``."""
    mean, top, rmse = stats
    return f"mean {mean:.1f}  max {top:.1f}  RMSE {rmse:.1f} mm"


def readable_top(value_mm: float) -> float:
    """``value_mm`` rounded up to a tick the colour bar's five intervals divide evenly.

    A multiple of 5 mm, and of 50 mm above 100 mm (15, 55, 400, ...); at least 5 mm.

    Examples
    --------
    >>> readable_top(12.0), readable_top(101.0), readable_top(0.0)
    (15.0, 150.0, 5.0)
    """
    if not value_mm > CLIM_STEP_MM:
        return CLIM_STEP_MM
    step = max(CLIM_STEP_MM, 10 ** math.floor(math.log10(value_mm)) / 2)
    return step * math.ceil(value_mm / step - 1e-9)


def percentile_of_histogram(counts: np.ndarray, q: float, step: float = HIST_STEP_MM) -> float:
    """The ``q``-th percentile of values binned by ``step`` (the upper edge of its bin).

    Examples
    --------
    >>> percentile_of_histogram(np.array([0, 10, 0, 10]), 50.0)
    2.0
    """
    total = counts.sum()
    if total == 0:
        return 0.0
    index = int(np.searchsorted(np.cumsum(counts), q / 100.0 * total, side="left"))
    return (index + 1) * step


def default_clim(histograms: list) -> float:
    """The shared colour range from the computed frames' histograms (any methods).

    Parameters
    ----------
    histograms : list of np.ndarray
        ``(k, HIST_BINS)`` per method, the frames computed so far.

    Returns
    -------
    float
        :data:`CLIM_PERCENTILE` of every value, rounded up by :func:`readable_top`.
    """
    counts = sum((h.sum(axis=0) for h in histograms if len(h)), np.zeros(1, np.int64))
    return readable_top(percentile_of_histogram(np.asarray(counts), CLIM_PERCENTILE))
