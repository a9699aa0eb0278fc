"""Build motions from their keyframes: interpolate, then put the feet on the floor.

Joint rotations come from the keyframes alone.  The root's translation is then solved on
the reference body (all phenotypes 0.5), which is what :mod:`sst_core.body` scales per
identity:

- vertically, so that the lowest vertex touches ``z = 0`` on every grounded frame; over a
  flight the height follows a ballistic arc between take-off and landing;
- horizontally, so that the planted foot does not slide: the root moves by minus the
  planted foot's motion relative to it, smoothed a little where the planted foot changes.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d

from sst_core.motions import random_poses
from sst_core.motions.keyframes import CLIPS, Clip
from sst_core.motions.rig import pose_rotvecs
from sst_core.motions.spline import interpolate, unwrap_rotvecs

FPS = 30
GRAVITY = 9.81  # m/s^2
GROUNDING_TOPOLOGY = "notoes_collapse5pc"
SOLE_HEIGHT = 0.05  # m: rest-pose vertices below this belong to a sole


@dataclasses.dataclass(frozen=True)
class Motion:
    """A motion clip on anny's rig.

    Attributes
    ----------
    name : str
        Unique name.
    split : str
        ``"train"`` or ``"heldout"``.
    rotvecs : np.ndarray
        Per-bone ``local-ref`` rotation vectors, ``(T, J, 3)`` float32, bones in
        ``BodyModel.bone_labels`` order.
    translation : np.ndarray
        Root displacement in metres for the reference body, ``(T, 3)`` float32.
    fps : int
        Frames per second.
    tags : tuple of str
        ``"locomotion"``, ``"contact"`` (a hand touches the body), ``"airborne"`` (both
        feet leave the floor), ``"athletic"``, ``"gesture"``, ``"loop"``.
    """

    name: str
    split: str
    rotvecs: np.ndarray  # (T, J, 3)
    translation: np.ndarray  # (T, 3)
    fps: int = FPS
    tags: tuple = ()

    @property
    def n_frames(self) -> int:
        """Number of frames ``T``."""
        return int(self.rotvecs.shape[0])


@functools.lru_cache(maxsize=1)
def _grounding_body():
    from sst_core.body import Identity, get_body

    body = get_body(GROUNDING_TOPOLOGY)
    rest = body.rest_shape([Identity("reference", {})])
    neutral = body.pose(rest, *body.neutral_pose())[0]  # (V, 3)
    low = neutral[:, 2] < SOLE_HEIGHT
    soles = {"L": low & (neutral[:, 0] > 0), "R": low & (neutral[:, 0] < 0)}
    return body, rest, soles


def _dominant_bones(body) -> np.ndarray:
    weights = body.model.vertex_bone_weights  # (V, 9)
    indices = body.model.vertex_bone_indices  # (V, 9)
    return indices.gather(1, weights.argmax(1, keepdim=True))[:, 0].numpy()  # (V,)


REGIONS = ("hand.L", "hand.R", "hip.L", "hip.R", "head", "knee.L", "knee.R",
           "upperarm.L", "upperarm.R")


def region_mask(region: str) -> np.ndarray:
    """Vertices of a body region on the grounding body, ``(V,)`` bool.

    Regions are chosen by each vertex's most-weighted bone: ``hand.*`` (wrist, palm and
    fingers), ``hip.*`` (the side of the waist, where a hand rests on the hip),
    ``head``, ``knee.*`` (within 8 cm of the knee joint) and ``upperarm.*``.
    """
    if region not in REGIONS:
        raise KeyError(f"unknown region {region!r}; valid: {', '.join(REGIONS)}")
    body, rest, _ = _grounding_body()
    labels = np.array(body.bone_labels)[_dominant_bones(body)]  # (V,)
    neutral = pose_reference(np.zeros((1, body.n_bones, 3)))[0]  # (V, 3)
    part, _, side = region.partition(".")
    sign = 1.0 if side == "L" else -1.0
    if part == "hand":
        hand = np.array([b.startswith(("finger", "metacarpal", "wrist")) for b in labels])
        return hand & np.char.endswith(labels, f".{side}")
    if part == "hip":
        waist = np.isin(labels, ["spine05", "spine04", f"pelvis.{side}", f"upperleg01.{side}"])
        height = (neutral[:, 2] > 0.85) & (neutral[:, 2] < 1.05)
        return waist & height & (sign * neutral[:, 0] > 0.08)
    if part == "head":
        return labels == "head"
    if part == "knee":
        joint = body.bone_labels.index(f"lowerleg01.{side}")
        heads = rest.bone_poses[0, :, :3, 3].numpy() + np.array([0, 0, rest.floor_shift[0]])
        return np.linalg.norm(neutral - heads[joint], axis=1) < 0.08
    return np.isin(labels, [f"upperarm01.{side}", f"upperarm02.{side}"])


def contact_distance(verts: np.ndarray, hand: str, target: str) -> np.ndarray:
    """Closest distance between a hand and a body region, per frame.

    Parameters
    ----------
    verts : np.ndarray
        ``(T, V, 3)`` vertices of the grounding body.
    hand : str
        ``"L"`` or ``"R"``.
    target : str
        One of :data:`REGIONS`.

    Returns
    -------
    np.ndarray
        ``(T,)`` metres.
    """
    a = verts[:, region_mask(f"hand.{hand}")]  # (T, A, 3)
    b = verts[:, region_mask(target)]  # (T, B, 3)
    return np.linalg.norm(a[:, :, None] - b[:, None], axis=-1).min(axis=(1, 2))


def pose_reference(rotvecs: np.ndarray, translation: np.ndarray | None = None) -> np.ndarray:
    """Pose the reference body used for grounding.

    Parameters
    ----------
    rotvecs : np.ndarray
        ``(T, J, 3)`` rotation vectors.
    translation : np.ndarray, optional
        ``(T, 3)`` root translation; zero if left out.

    Returns
    -------
    np.ndarray
        ``(T, V, 3)`` float32 vertices.
    """
    body, rest, _ = _grounding_body()
    rv = torch.tensor(np.asarray(rotvecs, dtype=np.float32))
    tr = torch.zeros(len(rv), 3) if translation is None else torch.tensor(
        np.asarray(translation, dtype=np.float32)
    )
    return body.pose(rest, rv, tr).numpy()


def _step_function(keys, n_frames: int, period: int | None) -> list:
    """Piecewise-constant keys ``((frame, value), ...)`` sampled at every frame."""
    frames = np.arange(n_frames) % (period or n_frames)
    out = []
    for f in frames:
        current = keys[-1][1] if period else keys[0][1]
        for start, value in keys:
            if start <= f:
                current = value
        out.append(current)
    return out


def _flight_mask(clip: Clip, n_frames: int) -> np.ndarray:
    """Per frame, the (take-off, landing) window it lies in, or (-1, -1)."""
    windows = np.full((n_frames, 2), -1, dtype=np.int64)
    cycles = n_frames // clip.period if clip.period else 1
    for c in range(cycles):
        for start, end in clip.flights:
            s, e = start + c * (clip.period or 0), end + c * (clip.period or 0)
            windows[s : e + 1] = (s, e)  # a landing past the end wraps to frame 0
    return windows


def solve_translation(clip: Clip, rotvecs: np.ndarray) -> np.ndarray:
    """Root translation that grounds the feet and keeps the planted foot still.

    Parameters
    ----------
    clip : Clip
        Its plant, flight and travel keys are used.
    rotvecs : np.ndarray
        ``(T, J, 3)`` interpolated rotations.

    Returns
    -------
    np.ndarray
        ``(T, 3)`` float64 metres.
    """
    _, _, soles = _grounding_body()
    n = len(rotvecs)
    verts = pose_reference(rotvecs)  # (T, V, 3)
    out = np.zeros((n, 3))
    # horizontal: the planted sole's displacement relative to the root, undone
    sole = {side: verts[:, mask].mean(axis=1) for side, mask in soles.items()}  # (T, 3)
    plant = _step_function(clip.plant, n, clip.period)
    velocity = np.zeros((n, 2))
    for t in range(1, n):
        if plant[t] is not None:
            velocity[t] = -(sole[plant[t]][t, :2] - sole[plant[t]][t - 1, :2])
    velocity = gaussian_filter1d(velocity, 1.5, axis=0, mode="nearest")
    out[:, :2] = np.cumsum(velocity, axis=0)
    if clip.travel:
        times, xy = zip(*clip.travel)
        out[:, :2] += interpolate(times, np.array(xy), n)
    # vertical: lowest vertex on the floor, or a ballistic arc between contacts
    ground = -verts[..., 2].min(axis=1)  # (T,)
    out[:, 2] = ground
    for t, (start, end) in enumerate(_flight_mask(clip, n)):
        if start < 0:
            continue
        duration = (end - start) / FPS
        s = (t - start) / FPS
        base = ground[start] + (ground[end % n] - ground[start]) * (t - start) / (end - start)
        out[t, 2] = base + 0.5 * GRAVITY * s * (duration - s)
    return out


def build_random_motion(name: str) -> Motion:
    """A random clip (:mod:`.random_poses`), grounded: lowest vertex on the floor."""
    body, _, _ = _grounding_body()
    seed, _ = random_poses.parse_name(name)
    rotvecs = random_poses.random_rotvecs(name, body.bone_labels)
    translation = np.zeros((len(rotvecs), 3))
    translation[:, 2] = -pose_reference(rotvecs)[..., 2].min(axis=1)
    rotvecs = rotvecs.astype(np.float32)
    translation = translation.astype(np.float32)
    rotvecs.setflags(write=False)  # shared by the cache
    translation.setflags(write=False)
    split = random_poses.SPLIT_OF_SEED[seed]
    return Motion(name=name, split=split, rotvecs=rotvecs, translation=translation,
                  fps=FPS, tags=("random",))  # fmt: skip


def build_motion(name: str) -> Motion:
    """Build a motion from scratch (uncached; see :func:`get_motion`)."""
    if name.startswith("random_"):
        return build_random_motion(name)
    if name not in CLIPS:
        raise KeyError(f"unknown motion {name!r}; valid: {', '.join(motion_names())}")
    clip = CLIPS[name]
    if clip.source is not None:
        from sst_core.motions.walkcycle import load_walkcycle

        body, _, _ = _grounding_body()
        orientations = body.model.reference_bone_orientations.numpy().astype(np.float64)
        rotvecs = load_walkcycle(clip.source, clip.n_frames, body.bone_labels, orientations)
    else:
        body, _, _ = _grounding_body()
        times = [t for t, _ in clip.keys]
        keys = np.stack([pose_rotvecs(p, body.bone_labels) for _, p in clip.keys])  # (K, J, 3)
        rotvecs = interpolate(times, unwrap_rotvecs(keys), clip.n_frames, clip.period)
    translation = solve_translation(clip, rotvecs)
    rotvecs = rotvecs.astype(np.float32)
    translation = translation.astype(np.float32)
    rotvecs.setflags(write=False)  # shared by the cache
    translation.setflags(write=False)
    return Motion(
        name=name,
        split=clip.split,
        rotvecs=rotvecs,
        translation=translation,
        fps=FPS,
        tags=clip.tags,
    )


def motion_names(split: str | None = None) -> list:
    """Names of the motions, in a stable order, optionally of one split only.

    Parameters
    ----------
    split : str, optional
        ``"train"`` or ``"heldout"``; all motions if left out.
    """
    if split not in (None, "train", "heldout"):
        raise ValueError(f"unknown split {split!r}; valid: train, heldout")
    return [name for name, clip in CLIPS.items() if split is None or clip.split == split]


def all_motion_names() -> list:
    """The keyframed library's names, then the random clips' (every motion of a corpus)."""
    return motion_names() + random_poses.random_motion_names()


@functools.lru_cache(maxsize=None)
def get_motion(name: str) -> Motion:
    """A motion by name, built once and cached.

    Raises
    ------
    KeyError
        For an unknown name; the message lists the valid names.

    Examples
    --------
    >>> walk = get_motion("walk")
    >>> walk.rotvecs.shape[1:], walk.fps
    ((104, 3), 30)
    """
    return build_motion(name)
