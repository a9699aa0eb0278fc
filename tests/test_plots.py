"""Training figures (sst_core.plots) from real log records."""

import json

import imageio.v3 as iio
import pytest

from sst_core.plots import plot_curves, plot_study, read_log


def _log(path, scale: float) -> None:
    lines = []
    for step in range(1, 41):
        lines.append({"step": step, "time_s": 15.0 * step, "rec": scale * 100.0 / step,
                      "edge": 0.1, "dist": 1.0})  # fmt: skip
        if step % 20 == 0:
            split = {"rmse_m": scale * 0.05 / step, "hausdorff_m": 0.1, "copy_rmse_m": 0.2}
            lines.append({"step": step, "time_s": 15.0 * step,
                          "val": {s: split for s in ("val_unseen_identity", "val_random_pose",
                                                     "val_posed_identity")}})  # fmt: skip
    path.write_text("".join(json.dumps(r) + "\n" for r in lines))


@pytest.mark.parametrize("minutes", [0.0, 5.0])
def test_study_figure_has_a_panel_per_split_and_the_loss_panel(tmp_path, minutes):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    _log(a, 1.0)
    _log(b, 2.0)
    png = tmp_path / "study.png"
    plot_study({"a": a, "b": b}, png, minutes=minutes)
    image = iio.imread(png)
    panels = 4 if minutes else 3
    assert image.shape[1] == pytest.approx(4.2 * panels * 90, abs=2)  # width per panel
    assert image[..., :3].std() > 10  # curves drawn, not a blank canvas


def test_curves_figure_and_read_log(tmp_path):
    log = tmp_path / "log.jsonl"
    _log(log, 1.0)
    assert len(read_log(log)) == 42
    plot_curves(log, tmp_path / "curves.png")
    assert iio.imread(tmp_path / "curves.png").shape[:2] == (360, 990)
