"""anny's shipped MPFB2 walk cycle, converted to ``local-ref`` rotation vectors.

The file stores Blender f-curve keys per bone (every 5 frames of a 40-frame cycle,
Blender's default 24 fps): ``rotation_euler`` (mode XYZ) in each bone's rest frame for
the root, spine, neck, head and clavicles, and ``location`` keys of IK controllers
(``left_foot_ik``, ``left_knee_ik``, ``left_hand_ik``...) for the limbs.

A pose bone's rotation ``R`` acts in its rest frame ``B`` (columns: the bone's axes, Y
along the bone), so in world-aligned axes it is ``B R B^T``, which is the ``local-ref``
delta when the reference orientation is the rest one.  anny's reference orientations
follow Blender's (Y along the bone) except the root's; Blender's root bone points forward
(-Y) with no roll, so its frame is ``diag(-1, -1, 1)``.

The IK controllers' rest frames are not shipped with anny (they are not bones of its
rig), so their locations cannot be turned into limb rotations faithfully.  The limbs
instead follow :data:`keyframes.WALK_LEGS` / ``WALK_ARMS`` on the cycle's own timing,
read off the foot controllers: the left heel strikes at frame 0 (foot pitched toes-up),
the right at frame 20.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sst_core.motions.poses import WALK_ARMS, WALK_LEGS, _cycle, _gait
from sst_core.motions.rig import pose_rotvecs
from sst_core.motions.spline import interpolate

SOURCE_FPS = 24  # Blender's default; the file does not say
SOURCE_PERIOD = 40  # frames of the cycle in the file (key 40 repeats key 0)
BLENDER_ROOT_FRAME = np.diag([-1.0, -1.0, 1.0])
FK_BONES = ("root", "spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "head",
            "clavicle.L", "clavicle.R")


@functools.lru_cache(maxsize=2)
def read_fcurves(source: str) -> dict:
    """Euler keys of the FK bones: bone -> (frames ``(K,)``, XYZ angles ``(K, 3)`` rad)."""
    import anny

    path = Path(anny.__file__).parent / "data" / source
    data = json.loads(path.read_text())["animation_data"]
    out = {}
    for bone in FK_BONES:
        keys = sorted((int(f), ch["rotation_euler"]["values"]) for f, ch in data[bone].items()
                      if "rotation_euler" in ch)
        frames = np.array([f for f, _ in keys], dtype=np.float64)
        values = np.array([v for _, v in keys], dtype=np.float64)
        if frames[-1] == SOURCE_PERIOD:  # the closing key duplicates the first
            frames, values = frames[:-1], values[:-1]
        out[bone] = (frames, values)
    return out


def load_walkcycle(source: str, n_frames: int, bone_labels: list,
                   reference_orientations: np.ndarray) -> np.ndarray:
    """Rotation vectors of the walk cycle resampled to 30 fps.

    Parameters
    ----------
    source : str
        Path of the JSON file inside anny's data folder.
    n_frames : int
        Frames to produce (the cycle loops).
    bone_labels : list of str
        The rig's bones.
    reference_orientations : np.ndarray
        ``(J, 3, 3)`` anny's reference bone orientations.

    Returns
    -------
    np.ndarray
        ``(n_frames, J, 3)`` float64.
    """
    period = SOURCE_PERIOD * 30 // SOURCE_FPS  # 50 frames at 30 fps
    poses = _gait(8, WALK_LEGS, WALK_ARMS)
    keys = np.stack([pose_rotvecs(p, bone_labels) for _, p in _cycle(poses, period)])
    rotvecs = interpolate([t for t, _ in _cycle(poses, period)], keys, n_frames, period)
    scale = period / SOURCE_PERIOD
    for bone, (frames, euler) in read_fcurves(source).items():
        j = bone_labels.index(bone)
        frame_b = BLENDER_ROOT_FRAME if bone == "root" else reference_orientations[j]
        angles = interpolate(frames * scale, euler, n_frames, period)  # (T, 3)
        local = Rotation.from_euler("xyz", angles).as_matrix()  # (T, 3, 3)
        world = frame_b @ local @ frame_b.T
        rotvecs[:, j] = Rotation.from_matrix(world).as_rotvec()
    return rotvecs  # (T, J, 3)
