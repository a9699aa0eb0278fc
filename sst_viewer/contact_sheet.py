"""A contact sheet of the motion library: a few frames of every motion on one image.

Each row is one motion, posed on the reference body, shown from the front-left so that
both the arms and the direction the knees bend can be seen.  Each frame is centred on its
own root, so travelling motions stay in their cells; the floor is drawn as a disc.

Regenerate the committed image with::

    python -m sst_viewer.contact_sheet screenshots/motions_contact_sheet.png
"""

from __future__ import annotations

import argparse
import sys

import imageio.v3 as iio
import numpy as np

CELL = (160, 220)  # width, height in pixels
LABEL_WIDTH = 120


def _pyvista():
    from sst_viewer import backend

    backend.prepare(off_screen=True)  # EGL without a display, the same as the viewer's
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def render_rows(rows, faces: np.ndarray, path, cell=CELL) -> np.ndarray:
    """Render rows of posed meshes into one image and write it.

    Parameters
    ----------
    rows : list of (str, np.ndarray)
        A label and the frames to show, ``(K, V, 3)`` each; feet on ``z = 0``.
    faces : np.ndarray
        ``(F, 3)`` triangles.
    path : str or Path
        PNG to write.
    cell : tuple of int
        Width and height of one frame in pixels.

    Returns
    -------
    np.ndarray
        The image, ``(H, W, 3)`` uint8.
    """
    pv = _pyvista()
    n_cols = max(len(frames) for _, frames in rows)
    width, height = cell
    tri = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
    images = []
    for label, frames in rows:
        plotter = pv.Plotter(
            off_screen=True, shape=(1, n_cols), window_size=(width * n_cols, height), border=False
        )
        for col, verts in enumerate(frames):
            plotter.subplot(0, col)
            plotter.set_background("white")
            centre = verts.mean(axis=0)
            shifted = verts - np.array([centre[0], centre[1], 0.0])
            plotter.add_mesh(pv.PolyData(shifted, tri), color="#d9b38c", smooth_shading=True)
            plotter.add_mesh(pv.Disc(inner=0.0, outer=0.55, c_res=32), color="#b0b8c0")
            plotter.camera.focal_point = (0.0, 0.0, 0.85)
            plotter.camera.position = (-3.3, -4.4, 1.5)
            plotter.camera.up = (0.0, 0.0, 1.0)
            plotter.camera.view_angle = 21.0
        image = plotter.screenshot(return_img=True)[..., :3]
        plotter.close()
        strip = np.full((height, LABEL_WIDTH, 3), 255, np.uint8)
        images.append(np.hstack([_label(strip, label), image]))
    sheet = np.vstack(images)
    iio.imwrite(path, sheet)
    return sheet


def _label(strip: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    image = Image.fromarray(strip)
    ImageDraw.Draw(image).text((8, strip.shape[0] // 2 - 6), text, fill=(0, 0, 0))
    return np.asarray(image)


def render_contact_sheet(
    path, topology: str = "notoes_collapse10pc", frames_per_motion: int = 5, names=None
):
    """Render motions, a few evenly spaced frames each (every library motion by default).

    Parameters
    ----------
    path : str or Path
        PNG to write.
    topology : str
        Body topology to pose.
    frames_per_motion : int
        Frames shown per motion, first and last included.
    names : list of str, optional
        Motions to show (random clips included); the keyframed library by default.

    Returns
    -------
    np.ndarray
        The image, ``(H, W, 3)`` uint8.
    """
    import torch

    from sst_core.body import Identity, get_body
    from sst_core.motions import get_motion, motion_names

    body = get_body(topology)
    rest = body.rest_shape([Identity("reference", {})])
    rows = []
    for name in motion_names() if names is None else names:
        motion = get_motion(name)
        idx = np.linspace(0, motion.n_frames - 1, frames_per_motion).round().astype(int)
        verts = body.pose(
            rest, torch.tensor(motion.rotvecs[idx]), torch.tensor(motion.translation[idx])
        ).numpy()  # (K, V, 3)
        rows.append((f"{name}\n({motion.split})", verts))
    return render_rows(rows, body.faces, path)


def main(argv=None) -> int:
    """Command line: ``python -m sst_viewer.contact_sheet OUT.png``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="PNG to write")
    parser.add_argument("--topology", default="notoes_collapse10pc")
    parser.add_argument("--frames", type=int, default=5, help="frames per motion")
    parser.add_argument("--random", type=int, default=0, metavar="N",
                        help="show the first N random training clips instead of the library")
    args = parser.parse_args(argv)
    names = None
    if args.random:
        from sst_core.motions import random_motion_names

        names = random_motion_names("random")[: args.random]
    try:
        render_contact_sheet(args.path, args.topology, args.frames, names)
    except (OSError, ValueError) as err:
        print(f"sst: {err}", file=sys.stderr)
        return 2
    print(args.path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
