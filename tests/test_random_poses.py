"""Random clips: deterministic, within joint limits, smooth, on the floor, split by seed."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sst_core.motions import all_motion_names, get_motion, motion_names, random_motion_names
from sst_core.motions.library import GROUNDING_TOPOLOGY, pose_reference
from sst_core.motions.random_poses import (
    CLIPS_PER_SEED,
    KEY_SPACING,
    TRAIN_SEED,
    VALIDATION_SEED,
    clamp_to_limits,
    key_times,
    parse_name,
    random_rotvecs,
)
from sst_core.motions.rig import bone_limit_deg

MAX_STEP_DEG = 30.0  # per frame and bone, as for the keyframed library


@pytest.fixture(scope="module")
def body():
    from sst_core.body import get_body

    return get_body(GROUNDING_TOPOLOGY)


@pytest.fixture(scope="module")
def clips():
    names = random_motion_names("random")[:4] + random_motion_names("random_val")[:2]
    return {name: get_motion(name) for name in names}


def test_names_and_splits():
    train, val = random_motion_names("random"), random_motion_names("random_val")
    assert len(train) == CLIPS_PER_SEED[TRAIN_SEED] and len(val) == CLIPS_PER_SEED[VALIDATION_SEED]
    assert {parse_name(n)[0] for n in train} == {TRAIN_SEED}
    assert {parse_name(n)[0] for n in val} == {VALIDATION_SEED}  # a seed training never draws
    assert all_motion_names() == motion_names() + train + val
    with pytest.raises(ValueError, match="valid"):
        random_motion_names("heldout")
    with pytest.raises(KeyError):
        parse_name("random_x_1")


def test_deterministic_and_distinct(body):
    a = random_rotvecs("random_1_003", body.bone_labels)
    b = random_rotvecs("random_1_003", body.bone_labels)
    c = random_rotvecs("random_1_004", body.bone_labels)
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_within_joint_limits_and_smooth(clips, body):
    limits = np.radians([bone_limit_deg(b) for b in body.bone_labels]) + 1e-4  # (J,)
    for name, m in clips.items():
        angle = np.linalg.norm(m.rotvecs, axis=-1)  # (T, J)
        assert (angle <= limits).all(), name
        # geodesic angle between frames: a rotation vector near half a turn may flip to
        # its other representative, which is the same rotation
        r = Rotation.from_rotvec(m.rotvecs.reshape(-1, 3).astype(np.float64))
        r = r.as_matrix().reshape(*m.rotvecs.shape[:2], 3, 3)  # (T, J, 3, 3)
        rel = np.einsum("tjab,tjac->tjbc", r[:-1], r[1:])  # (T-1, J, 3, 3)
        cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
        step = np.degrees(np.arccos(cos))
        assert step.max() < MAX_STEP_DEG, f"{name}: {step.max():.1f} deg in one frame"


def test_clamp_shortens_only_what_is_over(body):
    rotvecs = np.zeros((1, len(body.bone_labels), 3))
    knee = body.bone_labels.index("lowerleg01.L")
    rotvecs[0, knee] = [np.radians(170.0), 0.0, 0.0]
    rotvecs[0, 0] = [0.0, 0.0, 0.5]  # the root, well inside its limit
    out = clamp_to_limits(rotvecs, body.bone_labels)
    assert np.isclose(np.degrees(np.linalg.norm(out[0, knee])), bone_limit_deg("lowerleg01.L"))
    assert np.array_equal(out[0, 0], rotvecs[0, 0])


def test_on_the_floor_with_varied_headings(clips):
    headings = []
    for name, m in clips.items():
        low = pose_reference(m.rotvecs, m.translation)[..., 2].min(axis=1)  # (T,)
        assert np.abs(low).max() < 1e-4, f"{name} floats or sinks"
        headings.append(float(m.rotvecs[0, 0, 2]))
    assert np.ptp(headings) > 0.5  # headings differ from clip to clip


def test_key_times_span_the_clip():
    for seed in range(50):
        times = key_times(np.random.default_rng(seed), 60)
        assert times[0] == 0 and times[-1] == 59
        assert np.diff(times).min() >= KEY_SPACING[0]
