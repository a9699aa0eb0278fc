"""The pose vocabulary of the keyframed clips: gaits, stances and the poses between.

Poses are dicts of anatomical joint angles in degrees (see :func:`rig.pose_rotvecs`);
:mod:`sst_core.motions.keyframes` strings them into clips.
"""

from __future__ import annotations

import math

STAND = {}  # relaxed: arms by the sides, elbows slightly bent (rig defaults)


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
    (40, 20, 0), (25, 40, 10), (5, 30, 5), (-15, 35, -20),
    (-5, 70, -15), (30, 105, 0), (55, 85, 5), (50, 40, 5),
]
RUN_ARMS = [(-30, 85), (-20, 90), (0, 90), (25, 90), (40, 85), (25, 85), (0, 85), (-20, 85)]
RUN_PERIOD = 24  # 0.8 s per stride
RUN_PLANT = ((0, "L"), (9, None), (12, "R"), (21, None))


def _walk_extra(k):
    turn = 4.0 * math.cos(2 * math.pi * k / 8.0)
    return {"root": {"yaw": -turn, "pitch": 3.0}, "spine": {"twist": 1.5 * turn}}


def _run_extra(k):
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



def _merge(*poses):
    """Union of poses; later ones win per joint."""
    out = {}
    for p in poses:
        out.update(p)
    return out


def _loop_keys(poses, start, period, cycles):
    """``((frame, pose), ...)`` repeating ``poses`` evenly ``cycles`` times from ``start``."""
    step = period / len(poses)
    return tuple(
        (start + c * period + k * step, p) for c in range(cycles) for k, p in enumerate(poses)
    )


SOFT_KNEES = {"hip": {"flex": 8.0}, "knee": {"flex": 15.0}, "ankle": {"dorsi": 7.0}}
GUARD = _merge(SOFT_KNEES, {
    "shoulder": {"flex": 45.0, "abd": 15.0, "hadd": 25.0, "ext": -20.0},
    "elbow": {"flex": 125.0},
    "neck": {"flex": 8.0},
})


def _arm_circle(k):
    a = 2 * math.pi * k / 4
    return {"shoulder": {"abd": 85.0 + 15.0 * math.sin(a), "flex": 15.0 * math.cos(a)},
            "elbow": {"flex": 8.0}}


def _lunge(depth):
    return {
        "hip.L": {"flex": 0.95 * depth}, "knee.L": {"flex": depth},
        "ankle.L": {"dorsi": 0.1 * depth},
        "hip.R": {"flex": -0.25 * depth}, "knee.R": {"flex": 0.9 * depth},
        "ankle.R": {"dorsi": -0.3 * depth},
        "shoulder": {"abd": 10.0, "flex": 10.0},
    }


def _side_step(out_l, out_r, lift_l=0.0, lift_r=0.0):
    return {
        "hip.L": {"abd": out_l, "flex": lift_l}, "knee.L": {"flex": 2 * lift_l},
        "hip.R": {"abd": out_r, "flex": lift_r}, "knee.R": {"flex": 2 * lift_r},
        "ankle.L": {"inv": out_l}, "ankle.R": {"inv": out_r},
        "shoulder": {"abd": 12.0},
    }


def _kick(hip, knee, ankle):
    return _merge(GUARD, {
        "hip.L": {"flex": 5.0}, "knee.L": {"flex": 12.0}, "ankle.L": {"dorsi": 5.0},
        "hip.R": {"flex": hip}, "knee.R": {"flex": knee}, "ankle.R": {"dorsi": ankle},
        "root": {"pitch": -0.15 * hip},
    })


def _punch(side, twist, reach=1.0):
    other = "R" if side == "L" else "L"
    return _merge(GUARD, {
        f"shoulder.{side}": {"flex": 60.0 + 25.0 * reach, "abd": 12.0, "hadd": 20.0, "ext": -20.0},
        f"elbow.{side}": {"flex": 125.0 - 115.0 * reach},
        f"clavicle.{side}": {"protract": 15.0 * reach},
        f"shoulder.{other}": GUARD["shoulder"],
        "spine": {"twist": twist},
    })


def _reach_up(up):
    return {
        "shoulder": {"flex": 170.0 * up, "abd": 10.0},
        "elbow": {"flex": 15.0 * (1 - up)},
        "clavicle": {"elev": 15.0 * up},
        "spine": {"flex": -8.0 * up},
        "neck": {"flex": -15.0 * up},
        "ankle": {"dorsi": -25.0 * up},
    }


def _bend(depth):
    return {
        "root": {"pitch": depth},
        "hip": {"flex": depth},
        "knee": {"flex": 5.0},
        "spine": {"flex": 0.35 * depth},
        "neck": {"flex": -0.1 * depth},
        "shoulder": {"flex": 1.1 * depth, "abd": 6.0},
        "elbow": {"flex": 10.0},
    }


def _twist(angle):
    return _merge(SOFT_KNEES, {
        "shoulder": {"abd": 75.0},
        "elbow": {"flex": 60.0},
        "spine": {"twist": angle},
        "neck": {"twist": 0.3 * angle},
        "root": {"yaw": 0.15 * angle},
    })


def _step_turn(yaw, lift=None):
    lifted = {} if lift is None else {
        f"hip.{lift}": {"flex": 30.0}, f"knee.{lift}": {"flex": 50.0},
        f"ankle.{lift}": {"dorsi": -10.0},
    }
    return _merge(SOFT_KNEES, {"root": {"yaw": yaw}, "shoulder": {"abd": 10.0}}, lifted)


def _jump_pose(kind):
    if kind == "crouch":
        arms_back = {"shoulder": {"flex": -45.0, "abd": 8.0}, "elbow": {"flex": 15.0}}
        return _merge(_squat(55), arms_back)
    if kind == "push":
        return {"ankle": {"dorsi": -35.0}, "shoulder": {"flex": 130.0, "abd": 10.0},
                "spine": {"flex": -5.0}}
    if kind == "air":
        return {"hip": {"flex": 35.0}, "knee": {"flex": 55.0}, "ankle": {"dorsi": -20.0},
                "shoulder": {"flex": 110.0, "abd": 15.0}, "elbow": {"flex": 20.0}}
    return {"ankle": {"dorsi": -25.0}, "knee": {"flex": 10.0}, "shoulder": {"flex": 60.0}}


def _jack(spread, arms, knees=10.0, toes=0.0):
    return {
        "hip": {"abd": spread, "flex": 0.6 * knees},
        "knee": {"flex": knees},
        "ankle": {"dorsi": 0.5 * knees + toes, "inv": -0.5 * spread},
        "shoulder": {"abd": arms},
        "elbow": {"flex": 10.0},
    }


def _throw(phase):
    if phase == "wind":
        return {
            "shoulder.R": {"abd": 95.0, "ext": 80.0, "flex": -10.0}, "elbow.R": {"flex": 95.0},
            "shoulder.L": {"flex": 80.0, "hadd": 15.0}, "elbow.L": {"flex": 20.0},
            "spine": {"twist": -35.0, "flex": -8.0, "lat": 8.0},
            "hip.L": {"flex": 25.0}, "knee.L": {"flex": 20.0}, "hip.R": {"flex": -10.0},
            "knee.R": {"flex": 15.0}, "ankle.L": {"dorsi": 5.0},
        }
    if phase == "release":
        return {
            "shoulder.R": {"flex": 130.0, "abd": 40.0, "ext": 20.0}, "elbow.R": {"flex": 20.0},
            "shoulder.L": {"flex": 20.0, "abd": 20.0}, "elbow.L": {"flex": 60.0},
            "spine": {"twist": 25.0, "flex": 10.0},
            "hip.L": {"flex": 25.0}, "knee.L": {"flex": 25.0}, "ankle.L": {"dorsi": 10.0},
            "hip.R": {"flex": -10.0}, "knee.R": {"flex": 20.0}, "ankle.R": {"dorsi": -15.0},
        }
    return {
        "shoulder.R": {"flex": 55.0, "hadd": 55.0, "abd": 10.0}, "elbow.R": {"flex": 30.0},
        "shoulder.L": {"abd": 25.0, "flex": -15.0}, "elbow.L": {"flex": 70.0},
        "spine": {"twist": 35.0, "flex": 25.0},
        "hip.L": {"flex": 35.0}, "knee.L": {"flex": 35.0}, "ankle.L": {"dorsi": 15.0},
        "hip.R": {"flex": -5.0}, "knee.R": {"flex": 25.0}, "ankle.R": {"dorsi": -25.0},
    }


def _dance(side):
    up = side
    down = "R" if side == "L" else "L"
    sign = 1.0 if side == "L" else -1.0
    return {
        f"hip.{down}": {"flex": 25.0, "abd": 5.0}, f"knee.{down}": {"flex": 40.0},
        f"ankle.{down}": {"dorsi": -15.0},
        f"hip.{up}": {"flex": 5.0, "abd": 8.0}, f"knee.{up}": {"flex": 10.0},
        f"shoulder.{up}": {"flex": 150.0, "abd": 25.0}, f"elbow.{up}": {"flex": 40.0},
        f"shoulder.{down}": {"flex": 30.0, "abd": 25.0}, f"elbow.{down}": {"flex": 100.0},
        "spine": {"lat": 10.0 * sign, "twist": 10.0 * sign},
        "root": {"roll": -5.0 * sign},
        "neck": {"lat": -6.0 * sign},
    }


DANCE_BOUNCE = _merge({"hip": {"flex": 15.0}, "knee": {"flex": 30.0}, "ankle": {"dorsi": 15.0}},
                      {"shoulder": {"flex": 70.0, "abd": 30.0}, "elbow": {"flex": 90.0}})

HIGH_KNEE_LEGS = [(85, 100, 0), (35, 50, -5), (2, 10, -15), (35, 50, -5)]
HIGH_KNEE_ARMS = [(-35, 90), (0, 90), (45, 90), (0, 90)]


def _pick_up(reach):
    return {
        "root": {"pitch": 55.0 * reach},
        "hip": {"flex": 110.0 * reach, "abd": 10.0 * reach},
        "knee": {"flex": 95.0 * reach},
        "ankle": {"dorsi": 40.0 * reach},
        "spine": {"flex": 25.0 * reach},
        "shoulder.R": {"flex": 8.0 + 75.0 * reach, "abd": 8.0},
        "elbow.R": {"flex": 15.0 - 10.0 * reach},
        "shoulder.L": {"flex": 45.0 * reach, "abd": 8.0 + 10.0 * reach},
        "elbow.L": {"flex": 15.0 + 45.0 * reach},
    }


def _arms(flex, abd, hadd, ext, elbow, side=None, wrist=0.0):
    """Shoulder and elbow angles for one side, or both mirrored."""
    sfx = f".{side}" if side else ""
    return {
        f"shoulder{sfx}": {"flex": flex, "abd": abd, "hadd": hadd, "ext": ext},
        f"elbow{sfx}": {"flex": elbow},
        f"wrist{sfx}": {"flex": wrist},
    }


# Contact poses: shoulder and elbow angles found by minimising the hand-to-target distance
# on the reference body (library.contact_distance), then rounded.
HANDS_ON_HIPS = _arms(-10, 45, 0, -80, 100)
ARMS_CROSSED = _merge(_arms(60, 10, 40, -60, 110, "L"), _arms(55, 10, 35, -60, 117, "R"))
CLAP_OPEN = _arms(55, 15, 5, -27, 36)
CLAP_SHUT = _arms(55, 15, 22, -27, 36)
HAND_ON_HEAD = _arms(56, 62, 0, 0, 138, "R")
HANDS_ON_KNEES = _merge(
    {"root": {"pitch": 40.0}, "hip": {"flex": 55.0}, "knee": {"flex": 30.0},
     "ankle": {"dorsi": 15.0}, "spine": {"flex": 10.0}, "neck": {"flex": -20.0}},
    _arms(40, 4, 0, 0, 0),
)

DEEP_SIT = _merge(_squat(95), {"shoulder": {"flex": 30.0}, "elbow": {"flex": 60.0}})
WAVE_UP = {"shoulder.R": {"abd": 110.0, "ext": 60.0}, "elbow.R": {"flex": 95.0},
           "neck": {"lat": -5.0}}
WAVE_OUT = _merge(WAVE_UP, {"shoulder.R": {"abd": 110.0, "ext": 110.0}})
