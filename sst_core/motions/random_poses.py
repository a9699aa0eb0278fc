"""Random motions on anny's rig: smooth trajectories of every joint within its limits.

The keyframed library has 21 training clips; a network trained on them alone learns
those poses and fails on others. A random clip draws, for every joint, anatomical angles
(:mod:`.rig`'s hip flexion, shoulder abduction, ...) uniformly inside :data:`RANGES` at
keys a few tenths of a second apart and interpolates them with the library's
shape-preserving spline (no overshoot, so the ranges hold between keys too). The whole
body gets a random heading that drifts slowly, and the root height puts the reference
body's lowest vertex on the floor in every frame (the body stands, kneels or squats on
the ground rather than floating).

Clips are named ``random_<seed>_<index>``; the seed decides the split: the training
corpus uses :data:`TRAIN_SEED`, the ``val_random_pose`` split :data:`VALIDATION_SEED`.

Examples
--------
>>> clip = build_random_motion("random_1_000")                           # doctest: +SKIP
>>> clip.rotvecs.shape                                                  # doctest: +SKIP
(60, 104, 3)
"""

from __future__ import annotations

import numpy as np

from sst_core.motions.rig import bone_limit_deg, pose_rotvecs
from sst_core.motions.spline import interpolate

TRAIN_SEED = 1
VALIDATION_SEED = 9001  # never drawn in training
CLIPS_PER_SEED = {TRAIN_SEED: 48, VALIDATION_SEED: 8}
SPLIT_OF_SEED = {TRAIN_SEED: "random", VALIDATION_SEED: "random_val"}
FRAMES = 60
KEY_SPACING = (15, 25)  # frames between keys: no joint faster than a sprinting knee

# joint -> angle -> (low, high) degrees; sided joints are drawn per side independently
RANGES = {
    "spine": {"flex": (-20.0, 50.0), "lat": (-25.0, 25.0), "twist": (-35.0, 35.0)},
    "neck": {"flex": (-30.0, 40.0), "lat": (-25.0, 25.0), "twist": (-50.0, 50.0)},
    "hip": {"flex": (-20.0, 110.0), "abd": (-10.0, 45.0), "rot": (-30.0, 30.0)},
    "knee": {"flex": (0.0, 130.0)},
    "ankle": {"dorsi": (-30.0, 25.0), "inv": (-15.0, 15.0)},
    "clavicle": {"elev": (-10.0, 25.0), "protract": (-15.0, 20.0)},
    "shoulder": {
        "flex": (-40.0, 170.0),
        "abd": (0.0, 150.0),
        "hadd": (-30.0, 60.0),
        "ext": (-60.0, 60.0),
    },
    "elbow": {"flex": (0.0, 140.0)},
    "wrist": {"flex": (-45.0, 45.0), "dev": (-20.0, 20.0)},
}
ROOT_TILT = {"pitch": (-15.0, 35.0), "roll": (-12.0, 12.0)}
YAW_DRIFT_DEG = 90.0  # largest turn away from the clip's heading within a clip
SIDED = ("hip", "knee", "ankle", "clavicle", "shoulder", "elbow", "wrist")


def random_motion_names(split: str | None = None) -> list:
    """Names of the random clips, optionally of one split (``random`` or ``random_val``)."""
    if split not in (None, *SPLIT_OF_SEED.values()):
        valid = ", ".join(SPLIT_OF_SEED.values())
        raise ValueError(f"unknown split {split!r}; valid: {valid}")
    return [
        f"random_{seed}_{i:03d}"
        for seed, n in CLIPS_PER_SEED.items()
        if split is None or SPLIT_OF_SEED[seed] == split
        for i in range(n)
    ]


def parse_name(name: str) -> tuple:
    """``"random_<seed>_<index>"`` -> ``(seed, index)``; KeyError for anything else."""
    parts = name.split("_")
    if len(parts) != 3 or parts[0] != "random" or not (parts[1] + parts[2]).isdigit():
        raise KeyError(f"not a random clip name: {name!r}")
    return int(parts[1]), int(parts[2])


def key_times(rng: np.random.Generator, n_frames: int = FRAMES) -> np.ndarray:
    """Increasing key frames from 0 to ``n_frames - 1``, at least ``KEY_SPACING[0]`` apart.

    Spacings are drawn from :data:`KEY_SPACING`; a last gap shorter than the smallest
    spacing is merged into the one before, so no joint swings between keys a frame apart.
    """
    times = [0]
    while times[-1] < n_frames - 1:
        times.append(min(n_frames - 1, times[-1] + int(rng.integers(*KEY_SPACING))))
    if len(times) > 2 and times[-1] - times[-2] < KEY_SPACING[0]:
        del times[-2]
    return np.array(times)


def _draw_joint(rng: np.random.Generator, ranges: dict, n_keys: int) -> dict:
    return {a: rng.uniform(lo, hi, n_keys) for a, (lo, hi) in ranges.items()}


def random_angles(rng: np.random.Generator, n_frames: int = FRAMES) -> list:
    """Per-frame joint angles of one clip: a list of :func:`~.rig.pose_rotvecs` poses."""
    times = key_times(rng, n_frames)
    keys = {}
    for joint, ranges in RANGES.items():
        for side in ("L", "R") if joint in SIDED else ("",):
            keys[f"{joint}.{side}" if side else joint] = _draw_joint(rng, ranges, len(times))
    root = _draw_joint(rng, ROOT_TILT, len(times))
    heading = rng.uniform(-180.0, 180.0)
    root["yaw"] = heading + rng.uniform(-0.5, 0.5, len(times)) * YAW_DRIFT_DEG
    keys["root"] = root
    curves = {
        joint: {a: interpolate(times, v, n_frames) for a, v in angles.items()}
        for joint, angles in keys.items()
    }
    return [
        {joint: {a: float(c[t]) for a, c in angles.items()} for joint, angles in curves.items()}
        for t in range(n_frames)
    ]


def clamp_to_limits(rotvecs: np.ndarray, bone_labels: list) -> np.ndarray:
    """Shorten any bone's rotation vector past its limit (:func:`~.rig.bone_limit_deg`)."""
    limits = np.radians([bone_limit_deg(b) for b in bone_labels])  # (J,)
    angle = np.linalg.norm(rotvecs, axis=-1)  # (T, J)
    scale = np.where(angle > limits, limits / np.maximum(angle, 1e-12), 1.0)
    return rotvecs * scale[..., None]


def random_rotvecs(name: str, bone_labels: list) -> np.ndarray:
    """The ``(T, J, 3)`` rotations of a random clip, deterministic from its name."""
    seed, index = parse_name(name)
    if seed not in CLIPS_PER_SEED or index >= CLIPS_PER_SEED[seed]:
        raise KeyError(f"unknown random clip {name!r}")
    rng = np.random.default_rng([seed, index])
    poses = random_angles(rng)
    rotvecs = np.stack([pose_rotvecs(p, bone_labels) for p in poses])  # (T, J, 3)
    return clamp_to_limits(rotvecs, bone_labels)
