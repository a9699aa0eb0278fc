"""A minimal benchmark harness: warm-up, median of N timed runs, rows printed with ratios.

Every row of one table is measured in the same process, one after the other, so the
ratios compare like with like even on a shared machine; the absolute times do not travel.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import time
from typing import Callable

import torch


@dataclasses.dataclass
class Row:
    """One measured variant: its name, the median seconds per call, and work per call."""

    name: str
    seconds: float
    units: float  # work done by one call, e.g. frames

    @property
    def rate(self) -> float:
        """Units per second."""
        return self.units / self.seconds


def measure(fn: Callable[[], object], warmup: int = 1, repeats: int = 5) -> float:
    """Median wall time of ``fn()`` in seconds after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def interleaved_times(fns: dict, warmup: int = 1, repeats: int = 5) -> dict:
    """Every timed run of each of ``fns`` ``{name: fn}``, round-robin: ``{name: [s, ...]}``.

    On a shared machine the load drifts; taking one run of every variant per round
    spreads that drift over all of them instead of penalising whichever ran last.
    """
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return times


def measure_interleaved(fns: dict, warmup: int = 1, repeats: int = 5) -> dict:
    """Median wall time of each of ``fns`` ``{name: fn}``, timed round-robin."""
    times = interleaved_times(fns, warmup, repeats)
    return {name: statistics.median(t) for name, t in times.items()}


def machine() -> str:
    """One line describing where the numbers were taken."""
    return (
        f"{platform.platform()}; {os.cpu_count()} CPUs, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads"
    )


def table(rows: list, baseline: str, unit: str = "frames") -> str:
    """Rows as text: median time, rate and the rate's ratio to the ``baseline`` row."""
    ref = next(r for r in rows if r.name == baseline)
    width = max(len(r.name) for r in rows)
    lines = [f"{'variant':<{width}}  {'median s':>9}  {unit + '/s':>10}  {'x ' + baseline}"]
    for r in rows:
        lines.append(
            f"{r.name:<{width}}  {r.seconds:>9.3f}  {r.rate:>10.2f}  {r.rate / ref.rate:.2f}x"
        )
    return "\n".join(lines)
