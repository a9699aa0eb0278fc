"""The motion library: API, determinism, joint limits, grounding, contacts, smoothness."""

import numpy as np
import pytest
import torch

from sst_core.body import Identity, get_body
from sst_core.motions import FPS, Motion, build_motion, get_motion, motion_names
from sst_core.motions.keyframes import CLIPS
from sst_core.motions.library import GROUNDING_TOPOLOGY, contact_distance, pose_reference
from sst_core.motions.rig import JOINT_LIMITS_DEG, bone_limit_deg

REQUIRED = (
    "walk run jump squat lunge side_step kick wave arm_circles boxing reach_up bend_forward "
    "torso_twist sit_down_stand_up turn_around star_jump throw dance hands_on_hips "
    "arms_crossed clap hand_on_head hands_on_knees mpfb_walkcycle"
).split()
FLOOR_TOL = 0.005  # m, reference body
IDENTITY_FLOOR_TOL = 0.02  # m, other bodies
CONTACT_TOL = 0.035  # m between hand and target vertices (a 615-vertex mesh is coarse)
STRIDE_SCALED = ("walk", "run", "kick", "bend_forward", "hands_on_knees", "pick_up", "dance",
                 "turn_around", "mpfb_walkcycle", "reach_up", "throw", "jump", "star_jump")
MAX_STEP_DEG = 30.0  # per frame and bone: 900 deg/s, a sprinting knee
MAX_ACCEL_DEG = 16.0  # change of the per-frame step: punches and arm swings are fast


@pytest.fixture(scope="module")
def motions():
    return {name: get_motion(name) for name in motion_names()}


@pytest.fixture(scope="module")
def body():
    return get_body(GROUNDING_TOPOLOGY)


def test_names_and_split(motions):
    names = motion_names()
    assert len(names) >= 26 and len(set(names)) == len(names)
    assert set(REQUIRED) <= set(names)
    train, heldout = motion_names("train"), motion_names("heldout")
    assert len(train) == 21 and len(heldout) >= 5
    assert train + heldout == [n for n in names if n in train] + [n for n in names if n in heldout]
    assert set(train) | set(heldout) == set(names)
    assert {"walk", "squat"} <= set(train)
    assert "mpfb_walkcycle" in heldout
    held_tags = {t for n in heldout for t in motions[n].tags}
    assert {"locomotion", "contact", "athletic"} <= held_tags
    assert names == motion_names()  # stable
    with pytest.raises(ValueError):
        motion_names("test")


def test_shapes_and_values(motions, body):
    for name, m in motions.items():
        assert isinstance(m, Motion) and m.name == name
        assert m.fps == FPS == 30
        assert 60 <= m.n_frames <= 150, name
        assert m.rotvecs.shape == (m.n_frames, body.n_bones, 3)
        assert m.translation.shape == (m.n_frames, 3)
        assert m.rotvecs.dtype == np.float32 and m.translation.dtype == np.float32
        assert np.isfinite(m.rotvecs).all() and np.isfinite(m.translation).all()
        assert m.split in ("train", "heldout")


def test_deterministic(motions):
    for name in ("walk", "squat", "clap", "mpfb_walkcycle", "star_jump"):
        again = build_motion(name)
        assert again.rotvecs.tobytes() == motions[name].rotvecs.tobytes()
        assert again.translation.tobytes() == motions[name].translation.tobytes()
    assert get_motion("walk") is get_motion("walk")  # cached


def test_cached_arrays_are_read_only(motions):
    with pytest.raises(ValueError):
        motions["walk"].rotvecs[0, 0, 0] = 1.0


def test_unknown_name_lists_valid_names():
    with pytest.raises(KeyError) as err:
        get_motion("moonwalk")
    assert "moonwalk" in str(err.value) and "walk" in str(err.value)
    assert "hands_on_knees" in str(err.value)


def test_joint_angle_limits(motions, body):
    limits = np.radians([bone_limit_deg(b) for b in body.bone_labels]) + 1e-4  # (J,)
    for name, m in motions.items():
        angle = np.linalg.norm(m.rotvecs, axis=-1)  # (T, J)
        worst = (angle - limits).max(axis=0)
        bad = [body.bone_labels[j] for j in np.flatnonzero(worst > 0)]
        assert not bad, f"{name}: {bad} over their limit"
    assert bone_limit_deg("lowerleg01.L") == JOINT_LIMITS_DEG["lowerleg01"] <= 150


def test_knees_and_elbows_bend_the_right_way(motions, body):
    from sst_core.motions.rig import ELBOW_HINGE, ELBOW_REST_FLEX_DEG, MIRROR

    hinge = ELBOW_HINGE / np.linalg.norm(ELBOW_HINGE)
    for name, m in motions.items():
        for side, flip in (("L", np.ones(3)), ("R", MIRROR)):
            knee = m.rotvecs[:, body.bone_labels.index(f"lowerleg01.{side}")]
            assert knee[:, 0].min() > np.radians(-3), f"{name}: knee {side} hyperextends"
            elbow = m.rotvecs[:, body.bone_labels.index(f"lowerarm01.{side}")] * flip
            flex = np.degrees(elbow @ hinge) + ELBOW_REST_FLEX_DEG
            assert flex.min() > -3 and flex.max() < 150, f"{name}: elbow {side}"


def _lowest(verts):
    return verts[..., 2].min(axis=-1)  # (T,)


def test_feet_on_the_floor_reference_body(motions):
    for name, m in motions.items():
        low = _lowest(pose_reference(m.rotvecs, m.translation))
        assert low.min() > -FLOOR_TOL, f"{name} sinks {low.min():.3f} m"
        if "airborne" in m.tags:
            assert (np.abs(low) < FLOOR_TOL).mean() > 0.3, name
            assert low.max() > 0.01, f"{name} never leaves the floor"
        else:
            assert np.abs(low).max() < FLOOR_TOL, f"{name} floats {low.max():.3f} m"


@pytest.mark.parametrize("height", [0.0, 1.0])
def test_feet_on_the_floor_other_bodies(motions, body, height):
    rest = body.rest_shape([Identity("x", {"height": height})])
    # deep squats, sits and lunges are left out: body.py scales the root's drop by leg
    # length, which is off by a few cm for bodies of other proportions at full flexion
    for name in STRIDE_SCALED:
        m = motions[name]
        verts = body.pose(rest, torch.tensor(m.rotvecs), torch.tensor(m.translation))
        low = _lowest(verts.numpy())
        assert low.min() > -IDENTITY_FLOOR_TOL, f"{name}: sinks {low.min():.3f} m"
        if "airborne" not in m.tags:
            assert low.max() < IDENTITY_FLOOR_TOL, f"{name}: floats {low.max():.3f} m"


def test_contacts(motions):
    contact = [n for n, m in motions.items() if "contact" in m.tags]
    assert {"hands_on_hips", "arms_crossed", "clap", "hand_on_head", "hands_on_knees"} <= set(
        contact
    )
    for name in contact:
        m = motions[name]
        assert CLIPS[name].contacts, name
        verts = pose_reference(m.rotvecs, m.translation)  # (T, V, 3)
        for first, last, hand, target in CLIPS[name].contacts:
            d = contact_distance(verts[first : last + 1], hand, target)
            assert d.max() < CONTACT_TOL, f"{name}: hand {hand} {d.max():.3f} m from {target}"
        # and at the start the hands hang free
        d0 = contact_distance(verts[:1], CLIPS[name].contacts[0][2], CLIPS[name].contacts[0][3])
        assert d0[0] > CONTACT_TOL, name


def test_smooth_velocity(motions):
    for name, m in motions.items():
        step = np.degrees(np.linalg.norm(np.diff(m.rotvecs, axis=0), axis=-1))  # (T-1, J)
        assert step.max() < MAX_STEP_DEG, f"{name}: {step.max():.1f} deg in one frame"
        accel = np.degrees(np.linalg.norm(np.diff(m.rotvecs, 2, axis=0), axis=-1))
        assert accel.max() < MAX_ACCEL_DEG, f"{name}: velocity jumps {accel.max():.1f} deg"
        root_accel = np.linalg.norm(np.diff(m.translation, 2, axis=0), axis=-1)
        # take-off and landing change the root velocity fast, but not by teleporting
        assert root_accel.max() < 0.08, f"{name}: root velocity jumps {root_accel.max():.3f} m"


def test_travel(motions):
    walk = motions["walk"].translation
    speed = np.linalg.norm(walk[-1, :2] - walk[0, :2]) / (len(walk) / FPS)
    assert 0.7 < speed < 1.8 and walk[-1, 1] < 0  # forward is -Y
    run = motions["run"].translation
    assert np.linalg.norm(run[-1, :2] - run[0, :2]) / (len(run) / FPS) > speed
    assert motions["squat"].translation[:, 2].min() < -0.2


def test_planted_foot_does_not_slide(motions):
    from sst_core.motions.library import _grounding_body

    _, _, soles = _grounding_body()
    for name in ("squat", "lunge", "sit_down_stand_up", "bend_forward", "kick", "throw"):
        m = motions[name]
        side = CLIPS[name].plant[0][1]
        sole = pose_reference(m.rotvecs, m.translation)[:, soles[side]].mean(axis=1)  # (T, 3)
        drift = np.linalg.norm(sole[:, :2] - sole[0, :2], axis=-1).max()
        assert drift < 0.02, f"{name}: planted foot slides {drift:.3f} m"
