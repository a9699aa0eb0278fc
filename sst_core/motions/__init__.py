"""The motion library: keyframed clips on anny's rig, and anny's own walk cycle.

Every clip is built deterministically from keyframes in code (:mod:`.keyframes`),
interpolated smoothly (:mod:`.spline`) and grounded on the reference body
(:mod:`.library`).

Examples
--------
>>> from sst_core.motions import get_motion, motion_names
>>> len(motion_names("train"))
21
>>> get_motion("walk").rotvecs.shape[1:]
(104, 3)
"""

from sst_core.motions.library import FPS, Motion, build_motion, get_motion, motion_names

__all__ = ["FPS", "Motion", "build_motion", "get_motion", "motion_names"]
