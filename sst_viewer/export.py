"""Off-screen outputs of an :class:`~sst_viewer.scene.Explorer`: figure, video, turntable.

All of them move the same playback state the window does and take the explorer's own
images, so a figure looks exactly like the window.  A turntable is a flag of the video
export: it orbits the shared camera around the current frame, then puts the camera back.
Files are written under a temporary name and renamed, never over an existing file unless
``force``, and each video is decoded again afterwards to check its frame count and size.
A video's frames are drawn without multisampling (:data:`VIDEO_MULTISAMPLES`): in the
software renderer of a machine without a GPU that is about 3.5 times faster a frame
(0.08 s against 0.28 s at 1600x400, four 12,000-vertex meshes), and the encoder softens
the edges it leaves; figures keep the window's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import imageio
import imageio.v3 as iio
import numpy as np
from tqdm import tqdm

from sst_core.atomic import atomic_path
from sst_core.errors import InputError
from sst_viewer import state as playback

VIDEO_SUFFIXES = (".mp4", ".gif")
TURNTABLE_FRAMES = 120
VIDEO_MULTISAMPLES = 0  # a video's frames: no multisampling (module docstring)


@dataclasses.dataclass(frozen=True)
class Written:
    """What an export wrote, as read back from the file.

    Attributes
    ----------
    path : Path
        The file.
    n_frames : int
        Frames decoded from it (1 for a figure).
    size : tuple of int
        ``(width, height)`` in pixels.
    """

    path: Path
    n_frames: int
    size: tuple


def _even(image: np.ndarray) -> np.ndarray:
    """Crop to even width and height, which H.264 (yuv420p) needs."""
    h, w = image.shape[:2]
    return image[: h - h % 2, : w - w % 2]


def check_target(path: Path, force: bool, suffixes: tuple = VIDEO_SUFFIXES) -> None:
    """Refuse an unsupported suffix, or an existing file without ``force`` (InputError)."""
    if path.suffix.lower() not in suffixes:
        raise InputError(path, f"unsupported output type; use {' or '.join(suffixes)}")
    if path.exists() and not force:
        raise InputError(path, "exists; pass --force to overwrite")


def parse_frames(text: str, n_frames: int) -> list:
    """``"0,30,60"`` to frame indices, each checked against the sequence length.

    Raises
    ------
    InputError
        A non-integer or out-of-range entry, or an empty list.
    """
    try:
        frames = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise InputError(None, f"--frames must be comma-separated integers, got {text!r}") from None
    if not frames:
        raise InputError(None, "--frames is empty")
    bad = [f for f in frames if not 0 <= f < n_frames]
    if bad:
        raise InputError(None, f"--frames {bad} outside the sequence's 0..{n_frames - 1}")
    return frames


def save_figure(explorer, frames: list, path, *, force: bool = False, progress: bool = True):
    """A comparison figure: one row per frame, the panels of each, the timeline once.

    With a timeline strip it is drawn under the last row only (cursor at its frame).

    Parameters
    ----------
    explorer : Explorer
        The scene; its state is restored afterwards.
    frames : list of int
        Frame indices, top to bottom.
    path : str or os.PathLike
        A ``.png`` file.
    force : bool
        Overwrite an existing file.
    progress : bool
        Show a progress bar.

    Returns
    -------
    Written
    """
    path = Path(path)
    check_target(path, force, (".png",))
    saved = explorer.state
    rows = []
    try:
        for frame in tqdm(frames, desc="figure", unit="frame", disable=not progress):
            explorer.set_state(playback.seek(saved, frame))
            rows.append(explorer.image())
    finally:
        explorer.set_state(saved)
    strip = explorer.strip_pixels()
    if strip:
        rows = [row[: row.shape[0] - strip] for row in rows[:-1]] + rows[-1:]
    figure = np.concatenate(rows, axis=0)  # (rows * H, W, 3)
    with atomic_path(path, force=force) as part:
        iio.imwrite(part, figure)
    read = iio.imread(path)
    if read.shape != figure.shape:
        raise RuntimeError(f"{path}: wrote {figure.shape}, read back {read.shape}")
    return Written(path, 1, (read.shape[1], read.shape[0]))


class _Writer:
    """Frames to an MP4 (ffmpeg, H.264) or a GIF (pillow), by suffix."""

    def __init__(self, path: Path, fps: int):
        self.gif = path.suffix.lower() == ".gif"
        self.fps = fps
        if self.gif:
            self._file = iio.imopen(path, "w", plugin="pillow")
        else:
            self._file = imageio.v2.get_writer(
                path, fps=fps, codec="libx264", macro_block_size=1, quality=7
            )

    def append(self, image: np.ndarray) -> None:
        if self.gif:
            self._file.write(image, duration=round(1000 / self.fps), loop=0)
        else:
            self._file.append_data(image)

    def close(self) -> None:
        self._file.close()


def read_video_info(path) -> Written:
    """Decode a video written here: its frame count and ``(width, height)``."""
    path = Path(path)
    if path.suffix.lower() == ".gif":
        n, h, w = iio.improps(path, plugin="pillow").shape[:3]
        return Written(path, n, (w, h))
    reader = imageio.v2.get_reader(path)
    try:
        return Written(path, reader.count_frames(), tuple(reader.get_meta_data()["size"]))
    finally:
        reader.close()


def export_video(
    explorer,
    path,
    *,
    turntable: bool = False,
    n_frames: int | None = None,
    fps: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> Written:
    """Render the playback, or a turntable of the current frame, to MP4 or GIF.

    Parameters
    ----------
    explorer : Explorer
        The scene; its state and camera are restored afterwards.
    path : str or os.PathLike
        ``.mp4`` or ``.gif``.
    turntable : bool
        Orbit the camera once around the current frame instead of playing the sequence.
    n_frames : int, optional
        Turntable frames (default :data:`TURNTABLE_FRAMES`); ignored for playback, which
        writes every frame of the sequence from the first.
    fps : int, optional
        Frame rate of the file; the playback rate when omitted.
    force : bool
        Overwrite an existing file.
    progress : bool
        Show a progress bar.

    Returns
    -------
    Written
        Read back from the file.

    Raises
    ------
    InputError
        Unsupported suffix, or the file exists and ``force`` is false.
    RuntimeError
        The file decodes to another frame count or size than was rendered.
    """
    path = Path(path)
    check_target(path, force, VIDEO_SUFFIXES)
    saved_state, saved_camera = explorer.state, explorer.plotter.camera_position
    window = explorer.plotter.render_window
    saved_samples = window.GetMultiSamples()
    fps = fps or saved_state.fps
    if turntable:
        count = TURNTABLE_FRAMES if n_frames is None else n_frames
        if count < 2:
            raise ValueError(f"a turntable needs at least 2 frames, got {count}")
    else:
        count = saved_state.n_frames
    size = None
    window.SetMultiSamples(VIDEO_MULTISAMPLES)
    try:
        with atomic_path(path, force=force) as part:
            writer = _Writer(part, fps)
            try:
                state = dataclasses.replace(saved_state, frame=0, playing=True, loop=False)
                for _ in tqdm(range(count), desc=path.name, unit="frame", disable=not progress):
                    if not turntable:
                        explorer.set_state(state)
                        state = playback.tick(state)
                    image = _even(explorer.image())
                    size = (image.shape[1], image.shape[0])
                    writer.append(image)
                    if turntable:
                        explorer.orbit(360.0 / count)
            finally:
                writer.close()
    finally:
        window.SetMultiSamples(saved_samples)
        explorer.set_camera(saved_camera)
        explorer.set_state(saved_state)
    written = read_video_info(path)
    if (written.n_frames, written.size) != (count, size):
        raise RuntimeError(
            f"{path}: rendered {count} frames of {size}, "
            f"decoded {written.n_frames} of {written.size}"
        )
    return written
