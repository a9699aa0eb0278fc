"""The README's picture of the SMPL demo: identity | source | the model's output | ARAP's.

Two rows: one pair of the demo (``--pair``, default 13>29) and the model's worst pair by
volume error over :data:`sst_core.external.SMPL_PAIRS`, the model run as ``sst-transfer``
runs it (its frames weighted by anny registered to the template, cached). Each label
gives the enclosed volume of the identity and the source, and each output's volume error
against the identity. Rendered off-screen with the contact sheet's renderer (front-left
view, feet on the floor, every body at the same scale, :data:`SCALE`). Needs
``shared/external/smpl_demo.npz``.

Run::

    python bench/external_figure.py screenshots/external_smpl.png [--checkpoint CKPT]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sst_core import external
from sst_core.arap import ArapMethod
from sst_viewer.contact_sheet import LABEL_WIDTH, render_rows

CELL = (200, 300)
SCALE = 0.88  # the contact sheet's camera frames anny's 1.6-1.7 m; SMPL bodies are taller
COLUMNS = ("identity", "source (pose)", "sst (the model)", "ARAP")


def on_floor(verts: np.ndarray) -> np.ndarray:
    """``(V, 3)`` moved so that its lowest vertex is on ``z = 0``, drawn at :data:`SCALE`."""
    return SCALE * (verts - np.array([0.0, 0.0, verts[:, 2].min()], dtype=verts.dtype))


def with_header(sheet: np.ndarray, path) -> None:
    """Write ``sheet`` with the column titles above it."""
    import imageio.v3 as iio
    from PIL import Image, ImageDraw

    header = Image.new("RGB", (sheet.shape[1], 24), "white")
    draw = ImageDraw.Draw(header)
    for k, title in enumerate(COLUMNS):
        draw.text((LABEL_WIDTH + k * CELL[0] + CELL[0] // 2 - 3 * len(title), 6), title,
                  fill=(0, 0, 0))  # fmt: skip
    iio.imwrite(path, np.vstack([np.asarray(header), sheet]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", help="PNG to write")
    p.add_argument("--checkpoint", help="model checkpoint (default: the shipped one)")
    p.add_argument("--pair", default="13>29", help="the first row's pair, IDENTITY>SOURCE")
    p.add_argument("--external", default=None, help="the external folder")
    args = p.parse_args(argv)
    from sst_core.checkpoint import load_checkpoint
    from sst_core.transfer import load_pretrained

    root = external.default_root() if args.external is None else args.external
    if external.missing(root):
        print(f"external_figure: {external.missing(root)}", file=sys.stderr)
        return 2
    model = load_checkpoint(args.checkpoint) if args.checkpoint else load_pretrained()
    vertices, faces, names, _ = external.load_npz(Path(root) / "smpl_demo.npz", None)
    mesh = {person: vertices[names.index(n)] for person, n in external.SMPL_PEOPLE.items()}
    arap = ArapMethod(faces)

    def run(i, j):
        out = {"sst": external.transfer_with(model, mesh[i], mesh[j][None], faces,
                                             register=True)[0],
               "ARAP": external.transfer_with(arap, mesh[i], mesh[j][None], faces)[0]}  # fmt: skip
        errors = {k: float(external.volume_error_pct(v, mesh[i], faces)) for k, v in out.items()}
        return out, errors

    results = {f"{i}>{j}": run(i, j) for i, j in external.SMPL_PAIRS}
    worst = max(results, key=lambda k: abs(results[k][1]["sst"]))
    rows = []
    for pair in dict.fromkeys([args.pair, worst]):
        i, j = pair.split(">")
        out, errors = results[pair] if pair in results else run(i, j)
        volume = {k: 1000 * float(external.enclosed_volume(mesh[k], faces)) for k in (i, j)}
        label = (f"{pair}{' (worst)' if pair == worst else ''}\n"
                 f"identity {i}: {volume[i]:.0f} L\nsource {j}: {volume[j]:.0f} L\n"
                 f"sst {errors['sst']:+.1f} %\nARAP {errors['ARAP']:+.1f} %")  # fmt: skip
        meshes = [mesh[i], mesh[j], out["sst"], out["ARAP"]]
        rows.append((label, np.stack([on_floor(m) for m in meshes])))
        print(f"{pair}: identity {volume[i]:.1f} L, source {volume[j]:.1f} L, "
              f"sst {errors['sst']:+.2f} %, ARAP {errors['ARAP']:+.2f} %")  # fmt: skip
    with_header(render_rows(rows, faces, args.out, cell=CELL), args.out)
    print(f"wrote {args.out} (columns: identity, source, sst, ARAP)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
