"""Smooth interpolation of keyframed rotation vectors and translations.

Keys are interpolated with a shape-preserving cubic Hermite spline (PCHIP): it is smooth
in velocity (C1), passes through every key, never overshoots a key (so joint limits that
hold at the keys hold in between) and comes to rest where a key is a turning point or a
hold, which is how keyframed motion eases in and out.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator


def unwrap_rotvecs(keys: np.ndarray) -> np.ndarray:
    """Pick, per key, the rotation-vector representative nearest the previous key.

    ``r`` and ``r (1 - 2 pi / |r|)`` are the same rotation; near half a turn the
    conversion may return either, which would make the interpolation spin the wrong way.

    Parameters
    ----------
    keys : np.ndarray
        ``(K, ..., 3)`` rotation vectors, keys first.

    Returns
    -------
    np.ndarray
        ``(K, ..., 3)``, the same rotations.
    """
    out = keys.copy()
    for k in range(1, len(out)):
        angle = np.linalg.norm(out[k], axis=-1, keepdims=True)
        other = out[k] * (1.0 - 2.0 * np.pi / np.maximum(angle, 1e-12))
        closer = np.linalg.norm(other - out[k - 1], axis=-1) < np.linalg.norm(
            out[k] - out[k - 1], axis=-1
        )
        out[k] = np.where(closer[..., None] & (angle > np.pi / 2), other, out[k])
    return out


def interpolate(times, values, n_frames: int, period: int | None = None) -> np.ndarray:
    """Sample keyed values at every frame.

    Parameters
    ----------
    times : array_like
        ``(K,)`` increasing key frames.  Without a period they must span
        ``[0, n_frames - 1]``; with one, ``[0, period)``.
    values : np.ndarray
        ``(K, ...)`` keyed values.
    n_frames : int
        Frames to sample.
    period : int, optional
        Loop length in frames: the keys repeat every ``period`` frames and the motion
        is smooth across the seam.  Without it the motion starts and ends at rest.

    Returns
    -------
    np.ndarray
        ``(n_frames, ...)`` float64.
    """
    times = np.asarray(times, dtype=np.float64)  # (K,)
    values = np.asarray(values, dtype=np.float64)  # (K, ...)
    frames = np.arange(n_frames, dtype=np.float64)
    if period is None:
        # a hold before the first key and after the last: zero velocity at both ends
        t = np.concatenate([[times[0] - 10.0], times, [times[-1] + 10.0]])
        v = np.concatenate([values[:1], values, values[-1:]])
        return PchipInterpolator(t, v, axis=0)(frames)
    # three copies of the cycle, so the middle one has true neighbours on both sides
    t = np.concatenate([times - period, times, times + period])
    v = np.concatenate([values, values, values])
    return PchipInterpolator(t, v, axis=0)(frames % period)
