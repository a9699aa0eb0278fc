"""The keyframes of every clip: a table from name to :class:`Clip`.

Poses are dicts of anatomical joint angles in degrees (see :func:`rig.pose_rotvecs`);
keys are ``(frame, pose)``.  Each clip starts and ends in a relaxed stance, or loops.
"""

from __future__ import annotations

import dataclasses

STAND = {}  # relaxed: arms by the sides, elbows slightly bent (rig defaults)


@dataclasses.dataclass(frozen=True)
class Clip:
    """How to build one motion.

    Attributes
    ----------
    split : str
        ``"train"`` or ``"heldout"``.
    n_frames : int
        Length at 30 fps.
    keys : tuple
        ``((frame, pose), ...)``; frames span ``[0, n_frames - 1]``, or ``[0, period)``
        for a loop.
    tags : tuple of str
        See :class:`~sst_core.motions.library.Motion`.
    period : int or None
        Loop length in frames; ``n_frames`` is a whole number of periods.
    plant : tuple
        ``((frame, "L" | "R" | None), ...)``: from that frame on, the foot that stays
        put on the floor (``None``: the root does not travel on its own).
    flights : tuple
        ``((take_off, landing), ...)`` frames of ballistic flight (within one period
        for a loop).
    travel : tuple
        ``((frame, (x, y)), ...)``: extra keyed horizontal root motion, metres.
    source : str or None
        A shipped anny animation to load instead of keys.
    """

    split: str
    n_frames: int
    keys: tuple = ()
    tags: tuple = ()
    period: int | None = None
    plant: tuple = ((0, "L"),)
    flights: tuple = ()
    travel: tuple = ()
    source: str | None = None


def _gait(n_keys, legs, arms, extra=None):
    """Keys of a symmetric gait cycle: the right side runs half a cycle behind.

    ``legs`` and ``arms`` are per-phase tables of the left side's angles at ``n_keys``
    evenly spaced phases; ``extra(k)`` adds whole-body angles at phase ``k``.
    """
    half = n_keys // 2
    poses = []
    for k in range(n_keys):
        r = (k + half) % n_keys
        hip, knee, ankle = legs[k]
        hip_r, knee_r, ankle_r = legs[r]
        pose = {
            "hip.L": {"flex": hip},
            "knee.L": {"flex": knee},
            "ankle.L": {"dorsi": ankle},
            "hip.R": {"flex": hip_r},
            "knee.R": {"flex": knee_r},
            "ankle.R": {"dorsi": ankle_r},
            "shoulder.L": {"flex": arms[k][0], "abd": 8.0},
            "elbow.L": {"flex": arms[k][1]},
            "shoulder.R": {"flex": arms[r][0], "abd": 8.0},
            "elbow.R": {"flex": arms[r][1]},
        }
        pose.update(extra(k) if extra else {})
        poses.append(pose)
    return poses


def _cycle(poses, period):
    """Spread poses evenly over a period: ``((frame, pose), ...)``."""
    return tuple((period * k / len(poses), p) for k, p in enumerate(poses))


# Walking, after Winter's normal gait (hip flexion, knee flexion, ankle dorsiflexion) at
# heel strike (phase 0), loading, mid stance, terminal stance, pre-swing (other heel
# strikes), toe off, mid swing and terminal swing.
WALK_LEGS = [
    (25, 5, 0), (20, 18, -5), (8, 10, 5), (-3, 5, 10),
    (-12, 15, 5), (-5, 45, -15), (18, 62, -5), (28, 30, 0),
]
WALK_ARMS = [(-14, 18), (-10, 18), (-2, 20), (8, 25), (14, 30), (10, 28), (2, 24), (-8, 20)]
WALK_PERIOD = 34  # frames per stride (two steps), 1.13 s
WALK_PLANT = ((0, "L"), (17, "R"))

RUN_LEGS = [
    (40, 20, 0), (25, 40, 10), (5, 25, 5), (-15, 20, -20),
    (-5, 75, -15), (30, 110, 0), (55, 90, 5), (50, 40, 5),
]
RUN_ARMS = [(-30, 85), (-20, 90), (0, 90), (25, 90), (40, 85), (25, 85), (0, 85), (-20, 85)]
RUN_PERIOD = 22  # 0.73 s per stride
RUN_PLANT = ((0, "L"), (8, None), (11, "R"), (19, None))


def _walk_extra(k):
    phase = k / 8.0
    import math

    turn = 4.0 * math.cos(2 * math.pi * phase)
    return {"root": {"yaw": -turn, "pitch": 3.0}, "spine": {"twist": 1.5 * turn}}


def _run_extra(k):
    import math

    turn = 8.0 * math.cos(2 * math.pi * k / 8.0)
    return {"root": {"yaw": -turn, "pitch": 10.0}, "spine": {"twist": 1.5 * turn, "flex": 3.0}}


def _squat(depth):
    """A squat with flat feet: thigh angle ``depth`` from vertical, trunk leaning in."""
    lean = 0.45 * depth
    hip = depth + lean
    knee = depth + 0.4 * depth
    return {
        "root": {"pitch": lean},
        "hip": {"flex": hip, "abd": 10.0},
        "knee": {"flex": knee},
        "ankle": {"dorsi": knee - depth},
        "shoulder": {"flex": 90.0 - lean, "abd": 5.0},
        "elbow": {"flex": 10.0},
    }


def _wave(side, twist):
    return {
        f"shoulder.{side}": {"abd": 110.0, "ext": twist},
        f"elbow.{side}": {"flex": 95.0},
        "neck": {"lat": 5.0 if side == "L" else -5.0},
    }


CLIPS = {
    "walk": Clip(
        "train", 3 * WALK_PERIOD, _cycle(_gait(8, WALK_LEGS, WALK_ARMS, _walk_extra), WALK_PERIOD),
        tags=("locomotion", "loop"), period=WALK_PERIOD, plant=WALK_PLANT,
    ),
    "run": Clip(
        "train", 5 * RUN_PERIOD, _cycle(_gait(8, RUN_LEGS, RUN_ARMS, _run_extra), RUN_PERIOD),
        tags=("locomotion", "airborne", "loop"), period=RUN_PERIOD, plant=RUN_PLANT,
        flights=((8, 11), (19, 22)),
    ),
    "squat": Clip(
        "train", 90,
        ((0, STAND), (30, _squat(80)), (45, _squat(80)), (75, STAND), (89, STAND)),
        tags=("athletic",),
    ),
    "wave": Clip(
        "train", 90,
        (
            (0, STAND), (15, _wave("R", 60)), (27, _wave("R", 110)), (39, _wave("R", 60)),
            (51, _wave("R", 110)), (63, _wave("R", 60)), (78, STAND), (89, STAND),
        ),
        tags=("gesture",),
    ),
}
