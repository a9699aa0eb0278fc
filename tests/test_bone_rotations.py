"""Rotations fitted per bone (sst_core.rotation_transfer.bone_rotations) and the base they give."""

import numpy as np
import pytest

from sst_core.rotation_transfer import RotationTransfer, bone_rotations


def kabsch(covariance: np.ndarray) -> np.ndarray:
    """The rotation maximising trace(R C), by one SVD per matrix."""
    u, _, vt = np.linalg.svd(covariance)
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = vt.T @ u.T
    return r


def rotation(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t = np.radians(degrees)
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def test_bone_rotations_match_a_naive_loop():
    rng = np.random.default_rng(0)
    b, v, j = 2, 7, 4
    covariance = rng.normal(size=(b, v, 3, 3))
    weights = rng.uniform(size=(v, j)) * (rng.uniform(size=(v, j)) > 0.3)
    weights[:, -1] = 0.0  # a bone that moves nothing
    weights[np.arange(v), rng.integers(0, j - 1, v)] += 0.5
    weights /= weights.sum(axis=1, keepdims=True)
    want = np.zeros((b, v, 3, 3))
    for k in range(b):
        bones = [kabsch(sum(weights[i, n] * covariance[k, i] for i in range(v)))
                 for n in range(j - 1)]  # fmt: skip
        for i in range(v):
            blend = sum(weights[i, n] * bones[n] for n in range(j - 1))  # sum_j w_j R_j
            want[k, i] = kabsch(blend.T)  # the rotation nearest the blend
    got = bone_rotations(covariance, weights)
    np.testing.assert_allclose(got, want, atol=1e-9)
    eye = np.broadcast_to(np.eye(3), got.shape)
    np.testing.assert_allclose(got @ got.transpose(0, 1, 3, 2), eye, atol=1e-9)
    assert np.linalg.det(got) == pytest.approx(1.0)


def tube(rings: int = 24, around: int = 16, length: float = 1.0, radius: float = 0.1):
    """A closed tube along Z (capped with a vertex at each end), its vertices and faces."""
    z = np.linspace(0.0, length, rings)
    t = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    ring = np.stack([radius * np.cos(t), radius * np.sin(t)], axis=1)  # (A, 2)
    verts = np.concatenate([
        np.column_stack([np.tile(ring, (rings, 1)), np.repeat(z, around)]),
        [[0.0, 0.0, -radius / 2], [0.0, 0.0, length + radius / 2]],
    ])  # fmt: skip
    faces = []
    for r in range(rings - 1):
        for a in range(around):
            p, q = r * around + a, r * around + (a + 1) % around
            faces += [[p, q, q + around], [p, q + around, p + around]]
    bottom, top = len(verts) - 2, len(verts) - 1
    last = (rings - 1) * around
    for a in range(around):
        faces += [[bottom, (a + 1) % around, a], [top, last + a, last + (a + 1) % around]]
    return verts, np.array(faces)


def two_bones(verts: np.ndarray, joint: float = 0.5, width: float = 0.08) -> np.ndarray:
    """Skinning weights ``(V, 2)``: the lower bone below the joint, the upper above, a ramp."""
    upper = np.clip((verts[:, 2] - joint + width) / (2 * width), 0.0, 1.0)
    return np.column_stack([1.0 - upper, upper])


def skin(verts: np.ndarray, weights: np.ndarray, turn: np.ndarray, joint: float = 0.5):
    """Linear blend skinning: the upper bone turned by ``turn`` about the joint."""
    pivot = np.array([0.0, 0.0, joint])
    moved = (verts - pivot) @ turn.T + pivot
    return weights[:, :1] * verts + weights[:, 1:] * moved


def test_a_rigidly_turned_identity_comes_out_turned():
    verts, faces = tube()
    weights = two_bones(verts)
    turn = rotation([0.3, 1.0, 0.2], 70.0)
    pose = verts @ turn.T
    got = RotationTransfer(faces, len(verts))(verts[None], pose[None], bones=weights)[0]
    np.testing.assert_allclose(got - got.mean(0), pose - pose.mean(0), atol=1e-9)


def test_the_identity_s_build_stays_where_the_bones_turn_it():
    """A bump of the identity's that the moving body lacks comes through with bones.

    The moving body is a tube bent at its joint; the identity is the same tube, straight,
    with a bump on its upper half. The bump should come out turned with the upper bone: the
    base of the bumped identity less the base of the plain one is the bump, turned. A
    1-ring's rotation from the identity to the pose carries the bump's slope, so the base
    flattens it; a bone's rotation does not.
    """
    verts, faces = tube()
    weights = two_bones(verts)
    turn = rotation([1.0, 0.0, 0.0], 50.0)
    bump = np.exp(-(((verts[:, 2] - 0.75) / 0.08) ** 2)) * (verts[:, 0] > 0)  # (V,)
    identity = verts.copy()
    identity[:, 0] += 0.06 * bump
    pose = skin(verts, weights, turn)
    want = (0.06 * bump[:, None] * np.array([1.0, 0.0, 0.0])) @ turn.T  # (V, 3)
    transfer = RotationTransfer(faces, len(verts))

    def kept(**options) -> tuple:
        """The bump's height in the base, and the largest error of the bump's shape."""
        got = transfer(identity[None], pose[None], **options)[0]
        got = got - transfer(verts[None], pose[None], **options)[0]
        got += want.mean(0) - got.mean(0)
        return (got @ turn[:, 0]).max(), np.linalg.norm(got - want, axis=1).max()

    height, error = kept(bones=weights)
    assert height == pytest.approx(0.06, abs=0.002) and error < 0.002
    height, error = kept()  # per 1-ring: a third of the bump lost
    assert height < 0.045 and error > 0.02
    # the bump's vertices turn with the upper bone (within 2.5 degrees), not with their 1-rings
    on_bump = bump > 0.5

    def degrees_off(**options) -> float:
        _, rot = transfer(identity[None], pose[None], rotations=True, **options)
        cos = (np.einsum("vij,ij->v", rot[0, on_bump], turn) - 1) / 2
        return np.degrees(np.arccos(np.clip(cos, -1, 1))).max()

    assert degrees_off(bones=weights) < 2.5
    assert degrees_off() > 10.0


def test_the_stretch_of_the_pose_comes_across_where_rotations_drop_it():
    # the pose stretches the body as a whole: each 1-ring's map from the rest mesh is that
    # linear map, which rotations alone cannot give (the normal, held to the pose's, is
    # what keeps the stretched base from being the pose exactly)
    verts, faces = tube()
    stretch = rotation([0.3, 1.0, 0.2], 40.0) @ np.diag([1.25, 0.85, 1.1])
    pose = verts @ stretch.T
    transfer = RotationTransfer(faces, len(verts))

    def error(base):
        return np.abs((base - base.mean(0)) - (pose - pose.mean(0))).max()

    stretched = error(transfer(verts[None], pose[None], rest=verts[None], stretch=True)[0])
    turned = error(transfer(verts[None], pose[None], rest=verts[None])[0])
    assert stretched < 0.1 * turned and turned > 0.02
