"""A phenotype sweep: one figure row per value of one parameter, and their RMSE as CSV.

``sst-view --sweep weight=0,0.25,0.5,0.75,1 --frames 30 --out sweep.png`` draws, for each
value, the explorer's panels at that frame (identity | input | output | ground truth |
error) with one colour range shared by every row, so the rows compare; the RMSE of each
row (:func:`sst_core.metrics.rmse`, output against ground truth) is printed and written
to ``sweep.csv`` beside the figure.  Both files are written atomically, and checked
before any work.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from sst_core.atomic import atomic_path, atomic_write_bytes
from sst_core.errors import InputError
from sst_core.metrics import rmse
from sst_viewer import heatmap
from sst_viewer import state as playback
from sst_viewer.config import ViewerConfig
from sst_viewer.explore import ExploreSession, ExploreSpec, check_value
from sst_viewer.export import check_target
from sst_viewer.scene import Explorer

CSV_COLUMNS = ("parameter", "value", "frame", "rmse_mm")


@dataclasses.dataclass(frozen=True)
class Sweep:
    """One phenotype parameter and the values it takes, one figure row each.

    Attributes
    ----------
    key : str
        A phenotype parameter.
    values : tuple of float
        In [0, 1], top to bottom.
    """

    key: str
    values: tuple

    @staticmethod
    def parse(text: str) -> "Sweep":
        """``"weight=0,0.5,1"`` (checked: a phenotype parameter, values in [0, 1]).

        Examples
        --------
        >>> Sweep.parse("weight=0,0.5,1")
        Sweep(key='weight', values=(0.0, 0.5, 1.0))
        """
        key, sep, values = text.partition("=")
        parts = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not parts:
            raise InputError(None, f"--sweep expects KEY=V1,V2,... (values in [0, 1]), "
                                   f"got {text!r}")
        key = key.strip()
        return Sweep(key, tuple(check_value("--sweep", key, v) for v in parts))


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What a sweep wrote.

    Attributes
    ----------
    figure, table : Path
        The PNG and the CSV beside it.
    rmse_mm : tuple of float
        RMSE of each value's output against its ground truth, mm, in ``values`` order.
    size : tuple of int
        ``(width, height)`` of the figure.
    """

    figure: Path
    table: Path
    rmse_mm: tuple
    size: tuple


def table_path(figure) -> Path:
    """The CSV beside ``figure``: same name, ``.csv``."""
    return Path(figure).with_suffix(".csv")


def check_outputs(figure, force: bool) -> None:
    """Refuse a figure that is not ``.png``, or an existing figure or CSV without ``force``."""
    check_target(Path(figure), force, (".png",))
    check_target(table_path(figure), force, (".csv",))


def run_sweep(
    session: ExploreSession,
    spec: ExploreSpec,
    sweep: Sweep,
    frame: int,
    figure,
    *,
    config: ViewerConfig = ViewerConfig(),
    force: bool = False,
) -> SweepResult:
    """Draw ``spec`` at ``frame`` once per value of ``sweep``; write the figure and CSV.

    Parameters
    ----------
    session : ExploreSession
        Body and model.
    spec : ExploreSpec
        Source, motion and the shape whose ``sweep.key`` is varied.
    sweep : Sweep
        Parameter and values, one row each.
    frame : int
        The frame every row shows.
    figure : str or os.PathLike
        A ``.png``; the CSV goes beside it (:func:`table_path`).
    config : ViewerConfig
        Size and, with ``clim``, the colour range (default: shared rule over every row).
    force : bool
        Overwrite existing files.

    Returns
    -------
    SweepResult
    """
    figure = Path(figure)
    check_outputs(figure, force)
    specs = [dataclasses.replace(spec, shape=spec.shape.with_value(sweep.key, v))
             for v in sweep.values]
    datas = [session.data(s) for s in specs]
    if not 0 <= frame < datas[0].n_frames:
        raise InputError(None, f"--frames {frame} outside the sequence's "
                               f"0..{datas[0].n_frames - 1}")
    for data in datas:
        data.ensure([frame])
    errors = [rmse(d.methods[0].verts.data[frame], d.inputs.gt.data[frame]) * 1000.0
              for d in datas]
    clim = config.clim or heatmap.default_clim([d.methods[0].hist.data[[frame]] for d in datas])
    explorer = Explorer(datas[0], dataclasses.replace(config, clim=clim), off_screen=True)
    rows = []
    try:
        explorer.apply(lambda s: playback.seek(s, frame))
        for s, data, err in zip(specs, datas, errors):
            explorer.set_data(data)
            value = s.shape.phenotype[sweep.key]
            explorer.set_caption(f"{sweep.key} = {value:g}: RMSE {err:.1f} mm")
            rows.append(explorer.image())
    finally:
        explorer.close()
    image = np.concatenate(rows, axis=0)  # (rows * H, W, 3)
    with atomic_path(figure, force=force) as part:
        iio.imwrite(part, image)
    table = table_path(figure)
    atomic_write_bytes(table, _csv(sweep, frame, errors).encode(), force=force)
    for value, err in zip(sweep.values, errors):
        print(f"{sweep.key}={value:g}  rmse {err:.2f} mm")
    print(f"sst-view: wrote {figure} ({len(rows)} rows, {image.shape[1]}x{image.shape[0]}) "
          f"and {table}", file=sys.stderr)
    return SweepResult(figure, table, tuple(errors), (image.shape[1], image.shape[0]))


def _csv(sweep: Sweep, frame: int, errors: list) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for value, err in zip(sweep.values, errors):
        writer.writerow([sweep.key, f"{value:g}", frame, f"{err:.6f}"])
    return out.getvalue()
