"""The motion library: keyframed clips on anny's rig, anny's own walk cycle, random clips.

Every clip is built deterministically from keyframes in code (:mod:`.keyframes`),
interpolated smoothly (:mod:`.spline`) and grounded on the reference body
(:mod:`.library`). Random clips (:mod:`.random_poses`) widen the pose distribution.

Examples
--------
>>> from sst_core.motions import get_motion, motion_names
>>> len(motion_names("train"))
21
>>> get_motion("walk").rotvecs.shape[1:]
(104, 3)
"""

from sst_core.motions.library import (
    FPS,
    Motion,
    all_motion_names,
    build_motion,
    get_motion,
    motion_names,
)
from sst_core.motions.random_poses import random_motion_names

__all__ = [
    "FPS",
    "Motion",
    "all_motion_names",
    "build_motion",
    "get_motion",
    "motion_names",
    "random_motion_names",
]
