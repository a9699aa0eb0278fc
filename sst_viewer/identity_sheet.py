"""A contact sheet of identities: each one in the A-pose, from the front, side and back.

Each row is one identity; the label lists its garments.  By default the rows are the
detail identities, so that each garment field can be checked to read as the garment it
is named for; ``--training K`` adds the first ``K`` training identities that wear
garments.

Regenerate the committed image with::

    python -m sst_viewer.identity_sheet screenshots/detail_identities.png
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from sst_viewer.contact_sheet import render_rows

# render_rows looks from the front-left, at azimuth atan2(-4.4, -3.3); turning the body
# (which faces -Y, azimuth -90 degrees) by these angles about Z shows it square on
_CAMERA_AZIMUTH = np.degrees(np.arctan2(-4.4, -3.3))
VIEWS = {
    "front": _CAMERA_AZIMUTH + 90.0,
    "side": _CAMERA_AZIMUTH + 180.0,
    "back": _CAMERA_AZIMUTH + 270.0,
}
CELL = (180, 260)  # width, height in pixels


def turned(verts: np.ndarray, degrees: float) -> np.ndarray:
    """Vertices turned about the vertical axis through the origin.

    Parameters
    ----------
    verts : np.ndarray
        ``(V, 3)`` vertices.
    degrees : float
        Counter-clockwise angle seen from above.

    Returns
    -------
    np.ndarray
        ``(V, 3)`` turned vertices.
    """
    a = np.radians(degrees)
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return verts @ rot.T


def label(identity) -> str:
    """Row label: the identity's name and its garments with their amounts in cm."""
    garments = ", ".join(f"{g.kind} {100 * g.amount:.0f}" for g in identity.garments)
    return f"{identity.name}\n{garments}" if garments else identity.name


def render_identity_sheet(path, identities, topology: str = "notoes") -> np.ndarray:
    """Render identities from the front, side and back, one row each, and write the PNG.

    Parameters
    ----------
    path : str or Path
        PNG to write.
    identities : sequence of Identity
        The rows.
    topology : str
        Body topology.

    Returns
    -------
    np.ndarray
        The image, ``(H, W, 3)`` uint8.
    """
    from sst_core.body import get_body

    body = get_body(topology)
    rows = []
    for identity in identities:
        verts = body.neutral_vertices([identity])[0].numpy()  # (V, 3)
        views = np.stack([turned(verts, angle) for angle in VIEWS.values()])  # (3, V, 3)
        rows.append((label(identity), views))
    return render_rows(rows, body.faces, path, cell=CELL)


def main(argv=None) -> int:
    """Command line: ``python -m sst_viewer.identity_sheet OUT.png``."""
    from sst_core.identities import DETAIL_IDENTITIES, training_identities

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="PNG to write")
    parser.add_argument("--topology", default="notoes")
    parser.add_argument(
        "--training", type=int, default=0, help="also show this many dressed training identities"
    )
    parser.add_argument("--only-training", action="store_true", help="leave out the detail ones")
    args = parser.parse_args(argv)
    dressed = [i for i in training_identities() if i.garments][: args.training]
    identities = dressed if args.only_training else [*DETAIL_IDENTITIES, *dressed]
    try:
        render_identity_sheet(args.path, identities, args.topology)
    except (OSError, ValueError) as err:
        print(f"sst: {err}", file=sys.stderr)
        return 2
    print(args.path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
