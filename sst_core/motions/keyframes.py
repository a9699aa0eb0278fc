"""The keyframes of every clip: a table from name to :class:`Clip`.

Poses are dicts of anatomical joint angles in degrees (see :func:`rig.pose_rotvecs`);
keys are ``(frame, pose)``.  Each clip starts and ends in a relaxed stance, or loops.
"""

from __future__ import annotations

import dataclasses

from sst_core.motions.poses import (
    ARMS_CROSSED,
    CLAP_OPEN,
    CLAP_SHUT,
    DANCE_BOUNCE,
    DEEP_SIT,
    GUARD,
    HAND_ON_HEAD,
    HANDS_ON_HIPS,
    HANDS_ON_KNEES,
    HIGH_KNEE_ARMS,
    HIGH_KNEE_LEGS,
    RUN_ARMS,
    RUN_LEGS,
    RUN_PERIOD,
    RUN_PLANT,
    STAND,
    WALK_ARMS,
    WALK_LEGS,
    WALK_PERIOD,
    WALK_PLANT,
    WAVE_OUT,
    WAVE_UP,
    _arm_circle,
    _bend,
    _cycle,
    _dance,
    _gait,
    _jack,
    _jump_pose,
    _kick,
    _loop_keys,
    _lunge,
    _merge,
    _pick_up,
    _punch,
    _reach_up,
    _run_extra,
    _side_step,
    _squat,
    _step_turn,
    _throw,
    _twist,
    _walk_extra,
)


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
        put on the floor (``None``: no foot is planted and the root keeps the horizontal
        velocity it had, zero from the start).
    flights : tuple
        ``((take_off, landing), ...)`` frames of ballistic flight (within one period
        for a loop).
    travel : tuple
        ``((frame, (x, y)), ...)``: extra keyed horizontal root motion, metres.
    contacts : tuple
        ``((first, last, hand, target), ...)``: over frames ``first..last`` the hand
        (``"L"`` or ``"R"``) touches a body region (see ``library.REGIONS``).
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
    contacts: tuple = ()
    source: str | None = None


def _clip(split, n_frames, keys, **kw):
    return Clip(split, n_frames, tuple(keys), **kw)


def _hold(pose, first, last, n_frames, rise=20):
    """Stand, go to ``pose`` by ``first``, hold it to ``last``, stand again at the end."""
    return ((0, STAND), (first, pose), (last, pose), (min(last + rise, n_frames - 1), STAND),
            (n_frames - 1, STAND))


CLIPS = {
    # ---- train (21) ----
    "walk": Clip(
        "train", 3 * WALK_PERIOD, _cycle(_gait(8, WALK_LEGS, WALK_ARMS, _walk_extra), WALK_PERIOD),
        tags=("locomotion", "loop"), period=WALK_PERIOD, plant=WALK_PLANT,
    ),
    "run": Clip(
        "train", 5 * RUN_PERIOD, _cycle(_gait(8, RUN_LEGS, RUN_ARMS, _run_extra), RUN_PERIOD),
        tags=("locomotion", "airborne", "loop"), period=RUN_PERIOD, plant=RUN_PLANT,
        flights=((9, 12), (21, 24)),
    ),
    "squat": _clip(
        "train", 90, [(0, STAND), (30, _squat(80)), (45, _squat(80)), (75, STAND), (89, STAND)],
        tags=("athletic",),
    ),
    "lunge": _clip(
        "train", 90,
        [(0, STAND), (14, _merge(_lunge(0), {"hip.L": {"flex": 45.0}, "knee.L": {"flex": 60.0}})),
         (30, _lunge(90)), (48, _lunge(90)),
         (62, _merge(_lunge(20), {"hip.L": {"flex": 40.0}, "knee.L": {"flex": 55.0}})),
         (76, STAND), (89, STAND)],
        tags=("athletic",), plant=((0, "R"),),
    ),
    "side_step": _clip(
        "train", 120,
        [(0, STAND), (10, _side_step(18, 0, 8)), (20, _side_step(12, 10)),
         (30, _side_step(2, 12, 0, 8)), (40, STAND),
         (50, _side_step(18, 0, 8)), (60, _side_step(12, 10)),
         (70, _side_step(2, 12, 0, 8)), (80, STAND),
         (90, _side_step(0, 18, 0, 8)), (100, _side_step(10, 12)),
         (110, _side_step(12, 2, 8)), (119, STAND)],
        tags=("locomotion",),
        plant=((0, "R"), (20, "L"), (40, "R"), (60, "L"), (80, "L"), (100, "R")),
    ),
    "kick": _clip(
        "train", 75,
        [(0, STAND), (12, GUARD), (21, _kick(75, 110, 0)), (29, _kick(85, 10, -30)),
         (37, _kick(75, 110, 0)), (49, GUARD), (62, STAND), (74, STAND)],
        tags=("athletic",),
    ),
    "wave": _clip(
        "train", 90,
        [(0, STAND), (15, WAVE_UP), (27, WAVE_OUT), (39, WAVE_UP), (51, WAVE_OUT),
         (63, WAVE_UP), (78, STAND), (89, STAND)],
        tags=("gesture",),
    ),
    "arm_circles": _clip(
        "train", 120,
        [(0, STAND), *_loop_keys([_arm_circle(k) for k in range(4)], 16, 28, 3),
         (16 + 84, _arm_circle(0)), (119, STAND)],
        tags=("gesture",),
    ),
    "boxing": _clip(
        "train", 120,
        [(0, STAND), (15, GUARD), (22, _punch("L", 10)), (30, GUARD), (40, _punch("R", 30)),
         (50, GUARD), (58, _punch("L", 10)), (65, GUARD), (73, _punch("L", 10)),
         (80, GUARD), (90, _punch("R", 30)), (102, GUARD), (119, STAND)],
        tags=("athletic",),
    ),
    "reach_up": _clip("train", 90, _hold(_reach_up(1.0), 30, 50, 90, rise=25),
                      tags=("gesture",)),
    "bend_forward": _clip("train", 90, _hold(_bend(75.0), 35, 55, 90, rise=25),
                          tags=("athletic",)),
    "torso_twist": _clip(
        "train", 120,
        [(0, STAND), (15, _twist(0)), (35, _twist(45)), (60, _twist(-45)), (85, _twist(45)),
         (105, _twist(0)), (119, STAND)],
        tags=("athletic",),
    ),
    "sit_down_stand_up": _clip(
        "train", 120,
        [(0, STAND), (40, DEEP_SIT), (72, DEEP_SIT),
         (85, _squat(80)), (105, STAND), (119, STAND)],
        tags=("athletic",),
    ),
    "jump": _clip(
        "train", 75,
        [(0, STAND), (14, _jump_pose("crouch")), (24, _jump_pose("push")),
         (30, _jump_pose("air")), (36, _jump_pose("land")), (44, _jump_pose("crouch")),
         (62, STAND), (74, STAND)],
        tags=("athletic", "airborne"), flights=((24, 36),),
    ),
    "throw": _clip(
        "train", 90,
        [(0, STAND), (25, _throw("wind")), (35, _throw("wind")), (43, _throw("release")),
         (55, _throw("follow")), (75, STAND), (89, STAND)],
        tags=("athletic",), plant=((0, "R"),),
    ),
    "dance": _clip(
        "train", 120,
        [(0, STAND), *_loop_keys([_dance("L"), DANCE_BOUNCE, _dance("R"), DANCE_BOUNCE],
                                 12, 32, 3), (108, _dance("L")), (119, STAND)],
        tags=("gesture",), plant=((0, None),),
    ),
    "side_bend": _clip(
        "train", 90,
        [(0, STAND), (22, {"spine": {"lat": 30.0}, "shoulder.R": {"abd": 160.0},
                           "elbow.R": {"flex": 20.0}}),
         (34, {"spine": {"lat": 30.0}, "shoulder.R": {"abd": 160.0}, "elbow.R": {"flex": 20.0}}),
         (46, STAND),
         (66, {"spine": {"lat": -30.0}, "shoulder.L": {"abd": 160.0},
               "elbow.L": {"flex": 20.0}}),
         (78, STAND), (89, STAND)],
        tags=("gesture",),
    ),
    "hands_on_hips": _clip("train", 90, _hold(HANDS_ON_HIPS, 25, 65, 90),
                           tags=("contact",), contacts=((25, 65, "L", "hip.L"),
                                                        (25, 65, "R", "hip.R"))),
    "arms_crossed": _clip("train", 90, _hold(ARMS_CROSSED, 25, 65, 90),
                          tags=("contact",), contacts=((25, 65, "L", "upperarm.R"),
                                                       (25, 65, "R", "upperarm.L"))),
    "clap": _clip(
        "train", 90,
        [(0, STAND), (18, CLAP_OPEN), *[(24 + 8 * k, CLAP_SHUT if k % 2 == 0 else CLAP_OPEN)
                                       for k in range(7)], (89, STAND)],
        tags=("contact", "gesture"),
        contacts=tuple((24 + 16 * k, 24 + 16 * k, "L", "hand.R") for k in range(4)),
    ),
    "hand_on_head": _clip("train", 90, _hold(HAND_ON_HEAD, 25, 65, 90),
                          tags=("contact",), contacts=((25, 65, "R", "head"),)),
    # ---- heldout ----
    "turn_around": _clip(
        "heldout", 90,
        [(0, STAND), (10, _step_turn(30, "L")), (20, _step_turn(60)), (30, _step_turn(90, "R")),
         (40, _step_turn(120)), (50, _step_turn(150, "L")), (60, _step_turn(180)),
         (75, _merge(STAND, {"root": {"yaw": 180.0}})), (89, {"root": {"yaw": 180.0}})],
        tags=("locomotion",), plant=((0, "R"), (20, "L"), (40, "R"), (60, "L")),
    ),
    "star_jump": Clip(
        "heldout", 108,
        _cycle([_jack(0, 10, 10), _jack(0, 20, 30, 10), _jack(4, 60, 5, -25),
                _jack(20, 130, 5, -20), _jack(20, 165, 10, -15), _jack(20, 165, 30, 10),
                _jack(18, 160, 5, -25), _jack(8, 90, 5, -20), _jack(0, 20, 10, -15),
                _jack(0, 10, 20, 5)], 36),
        tags=("athletic", "airborne", "loop"), period=36, plant=((0, None),),
        flights=((8, 16), (24, 31)),
    ),
    "high_knees": Clip(
        "heldout", 100, _cycle(_gait(4, HIGH_KNEE_LEGS, HIGH_KNEE_ARMS), 20),
        tags=("athletic", "loop"), period=20, plant=((0, None),),
    ),
    "pick_up": _clip("heldout", 90, _hold(_pick_up(1.0), 35, 50, 90, rise=28),
                     tags=("athletic",)),
    "hands_on_knees": _clip("heldout", 90, _hold(HANDS_ON_KNEES, 30, 62, 90),
                            tags=("contact",), contacts=((30, 62, "L", "knee.L"),
                                                         (30, 62, "R", "knee.R"))),
    "mpfb_walkcycle": Clip(
        "heldout", 100, tags=("locomotion", "loop"), period=50, plant=((0, "L"), (25, "R")),
        source="mpfb2/walkcycles/crappy_experimental_female.json",
    ),
}
