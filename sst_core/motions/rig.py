"""Anatomical joint angles on anny's rig, turned into per-bone rotation vectors.

anny's ``local-ref`` rotation vectors are expressed in world-aligned axes of the
reference pose (an A-pose, body facing -Y, Z up, the body's left on +X), each applied in
the frame its parents have already moved.  So an axis measured on the reference pose is
the right axis for a bone whatever its parents do.  Measured on the reference body:

- legs hang straight down: hip flexion (thigh forward) is a rotation about -X, knee
  flexion (shin backward) about +X, ankle dorsiflexion (toes up) about -X;
- the spine points up: forward flexion is about +X, a bend to the left about +Y, a
  twist to the left about +Z;
- the upper arm hangs 42 degrees out from vertical and the elbow is already flexed by
  42 degrees, with its hinge axis ``ELBOW_HINGE``.

Angles are given for the left side in degrees; the right side mirrors them through the
body's sagittal plane, which maps a rotation vector ``(x, y, z)`` to ``(x, -y, -z)``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

ARM_DOWN_DEG = 42.0  # A-pose upper arm, degrees out from hanging straight down
ELBOW_REST_FLEX_DEG = 42.0  # A-pose elbow flexion
ELBOW_HINGE = np.array([-0.7433, -0.0468, -0.6674])  # left elbow, reference pose
SPINE_BONES = ("spine04", "spine03", "spine02", "spine01")  # share torso bends equally
NECK_BONES = ("neck01", "neck02", "head")  # share neck bends equally
MIRROR = np.array([1.0, -1.0, -1.0])

# Largest rotation (degrees, magnitude of the bone's rotation vector) allowed per bone;
# bones not listed must stay at zero.  Measured from the reference A-pose, so the arm's
# values include the 42-degree offsets above.
JOINT_LIMITS_DEG = {
    "root": 190.0,  # the whole body: turning around
    "upperleg01": 140.0,  # hip: flexion to a deep squat, knees bent
    "lowerleg01": 150.0,  # knee flexion
    "foot": 45.0,  # ankle
    "spine05": 30.0,
    "spine04": 30.0,
    "spine03": 30.0,
    "spine02": 30.0,
    "spine01": 30.0,
    "neck01": 25.0,
    "neck02": 25.0,
    "head": 25.0,
    "clavicle": 30.0,
    "upperarm01": 180.0,  # shoulder, including the arm-down offset
    "lowerarm01": 110.0,  # elbow: -42 (straight) to 145 - 42 degrees
    "wrist": 70.0,
}


def bone_limit_deg(bone: str) -> float:
    """Largest rotation angle allowed for ``bone`` (0 for bones kept at rest)."""
    return JOINT_LIMITS_DEG.get(bone.removesuffix(".L").removesuffix(".R"), 0.0)


def _euler(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Rotation:
    """Rotation about world X, then Y, then Z (extrinsic), in degrees."""
    return Rotation.from_euler("xyz", [x, y, z], degrees=True)


def hip(flex=0.0, abd=0.0, rot=0.0) -> np.ndarray:
    """Left hip: flexion (thigh forward), abduction (outward), external rotation."""
    return _euler(-flex, -abd, rot).as_rotvec()


def knee(flex=0.0) -> np.ndarray:
    """Left knee flexion (shin backward)."""
    return _euler(flex).as_rotvec()


def ankle(dorsi=0.0, inv=0.0) -> np.ndarray:
    """Left ankle: dorsiflexion (toes up), inversion (sole inward)."""
    return _euler(-dorsi, -inv).as_rotvec()


def torso(flex=0.0, lat=0.0, twist=0.0) -> np.ndarray:
    """Forward bend, bend to the left, twist to the left."""
    return _euler(flex, lat, twist).as_rotvec()


def clavicle(elev=0.0, protract=0.0) -> np.ndarray:
    """Left clavicle: shoulder shrug up, shoulder forward."""
    return _euler(0.0, -elev, -protract).as_rotvec()


def shoulder(flex=0.0, abd=0.0, hadd=0.0, ext=0.0) -> np.ndarray:
    """Left shoulder, from the arm hanging straight down.

    Parameters
    ----------
    flex : float
        Forward raise (90: arm points forward, 180: straight up).
    abd : float
        Sideways raise (90: T-pose arm).
    hadd : float
        Horizontal adduction: swings a raised arm toward the body's midline.
    ext : float
        External rotation about the arm's own axis (turns a bent forearm outward).
    """
    down = _euler(0.0, ARM_DOWN_DEG)
    user = _euler(0.0, 0.0, -hadd) * _euler(0.0, -abd) * _euler(-flex) * _euler(0.0, 0.0, ext)
    return (user * down).as_rotvec()


def elbow(flex=0.0) -> np.ndarray:
    """Left elbow flexion from a straight arm (0) to fully bent (about 145)."""
    return np.radians(flex - ELBOW_REST_FLEX_DEG) * ELBOW_HINGE / np.linalg.norm(ELBOW_HINGE)


def wrist(flex=0.0, dev=0.0) -> np.ndarray:
    """Left wrist: flexion (palm side) and ulnar deviation, small angles."""
    return _euler(flex, 0.0, dev).as_rotvec()


def root(pitch=0.0, roll=0.0, yaw=0.0) -> np.ndarray:
    """The whole body about the pelvis: lean forward, lean left, turn left."""
    return _euler(pitch, roll, yaw).as_rotvec()


# joint name -> (bones it drives, function of its keyword angles -> one rotation vector);
# sided joints (SIDED) are mirrored for the right side by pose_rotvecs
JOINTS = {
    "root": (("root",), root),
    "spine": (SPINE_BONES, torso),
    "neck": (NECK_BONES, torso),
    "hip": (("upperleg01",), hip),
    "knee": (("lowerleg01",), knee),
    "ankle": (("foot",), ankle),
    "clavicle": (("clavicle",), clavicle),
    "shoulder": (("upperarm01",), shoulder),
    "elbow": (("lowerarm01",), elbow),
    "wrist": (("wrist",), wrist),
}
RELAXED = {"shoulder": {"abd": 8.0}, "elbow": {"flex": 15.0}}  # arms hanging by the sides
SIDED = {"hip", "knee", "ankle", "clavicle", "shoulder", "elbow", "wrist"}


def pose_rotvecs(pose: dict, bone_labels: list) -> np.ndarray:
    """Per-bone rotation vectors for one keyframe pose.

    Parameters
    ----------
    pose : dict
        Joint name to keyword angles in degrees: ``"hip.L": {"flex": 30}``, with
        ``.L``/``.R`` for sided joints.  A sided joint given without a side applies to
        both, mirrored.  Chains (``spine``, ``neck``) share their angles equally among
        their bones.  Joints left out stay at their reference rotation, except the
        shoulders and elbows, which default to arms hanging by the sides.
    bone_labels : list of str
        The rig's bones, in order.

    Returns
    -------
    np.ndarray
        ``(J, 3)`` float64 rotation vectors.
    """
    full = {f"{j}.{s}": dict(a) for j, a in RELAXED.items() for s in "LR"}
    for key, angles in pose.items():
        joint, _, side = key.partition(".")
        if joint not in JOINTS:
            raise KeyError(f"unknown joint {key!r}; valid: {', '.join(JOINTS)}")
        sides = ([side] if side else ["L", "R"]) if joint in SIDED else [""]
        for s in sides:
            full[f"{joint}.{s}" if s else joint] = angles
    out = np.zeros((len(bone_labels), 3))
    for key, angles in full.items():
        joint, _, side = key.partition(".")
        bones, fn = JOINTS[joint]
        rotvec = fn(**angles)
        if joint in ("spine", "neck"):
            rotvec = rotvec / len(bones)
        if side == "R":
            rotvec = rotvec * MIRROR
        for bone in bones:
            out[bone_labels.index(f"{bone}.{side}" if side else bone)] = rotvec
    return out  # (J, 3)
