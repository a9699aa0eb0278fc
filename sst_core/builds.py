"""Builds past anny's phenotype space: smooth local shape added to the rest shape before skinning.

anny's phenotype reaches heavy and thin bodies, but not a belly that hangs over the
groin, very thin limbs on a wide trunk or a chest and hips of their own. Users' meshes
(SMPL bodies of extreme shape coefficients, scans) have them. A :class:`Build` is a set of
signed amounts, one per region (belly, chest, hips, thighs, arms, and the whole trunk and
limbs), each a smooth weight over the rest-pose body times its normal. Like a garment
(:mod:`sst_core.garments`) it is added to the rest vertices before skinning, so the body
posed by any motion keeps an exact ground truth, and its neutral mesh is the rest shape
posed in the neutral pose.

Training draws builds from :func:`random_build` with the batch's own generator
(:meth:`sst_core.corpus.Corpus.sample`'s ``build_share``); validation's
(:func:`eval_builds`) come from :data:`EVAL_SEED` and are put on the validation
identities, which training never sees, so no held-out body is a training one.

Examples
--------
>>> build = random_build(np.random.default_rng(1))                      # doctest: +SKIP
>>> offsets = build_offsets(rest, normals, build, height)              # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import scipy.sparse as sp
import torch

from sst_core.garments import _smoothstep, _window
from sst_core.geometry import vertex_normals

REGIONS = ("belly", "chest", "hips", "thighs", "arms", "overall")
# the largest amount drawn per region, metres along the normal: (thinner, heavier)
RANGES = {
    "belly": (-0.03, 0.13),
    "chest": (-0.02, 0.07),
    "hips": (-0.02, 0.08),
    "thighs": (-0.015, 0.05),
    "arms": (-0.012, 0.03),
    "overall": (-0.012, 0.04),
}
REGION_CHANCE = 0.6  # each region of a drawn build is changed with this probability
EVAL_SEED = 40_0001  # validation's builds (eval_builds); training draws from each batch's generator
# the field is then averaged over 1-rings about (SMOOTHING_M / mean edge)^2 times (23 on
# anny's 12,272-vertex mesh), so that creases (the navel, the crotch, the armpits) do not fold
SMOOTHING_M = 0.05


@dataclasses.dataclass(frozen=True)
class Build:
    """Signed amounts in metres along the rest-pose normal, one per region of :data:`REGIONS`.

    Positive makes that part heavier, negative thinner; 0 leaves it as anny made it.
    """

    belly: float = 0.0
    chest: float = 0.0
    hips: float = 0.0
    thighs: float = 0.0
    arms: float = 0.0
    overall: float = 0.0

    def __post_init__(self):
        for name in REGIONS:
            low, high = RANGES[name]
            value = getattr(self, name)
            if not 1.5 * low <= value <= 1.5 * high:
                raise ValueError(f"build {name} {value:+.3f} m is outside [{1.5 * low:+.3f}, "
                                 f"{1.5 * high:+.3f}]")  # fmt: skip


def random_build(rng: np.random.Generator) -> Build:
    """A build with about :data:`REGION_CHANCE` of its regions changed, heavier or thinner.

    A body is mostly heavy or mostly thin (one sign for the whole build, two thirds of
    them heavier), each region's amount uniform up to its :data:`RANGES` limit.
    """
    heavier = rng.random() < 2 / 3
    amounts = {}
    for name in REGIONS:
        low, high = RANGES[name]
        if rng.random() < REGION_CHANCE:
            amounts[name] = float(rng.uniform(0.2, 1.0) * (high if heavier else low))
    return Build(**amounts)


def eval_builds(count: int) -> list:
    """The held-out builds of validation, the same every time."""
    rng = np.random.default_rng(EVAL_SEED)
    return [random_build(rng) for _ in range(count)]


def build_offsets(
    vertices: torch.Tensor, normals: torch.Tensor, build: Build, height: torch.Tensor
) -> torch.Tensor:
    """A build's rest-pose displacement field, ``(V, 3)`` metres.

    Parameters
    ----------
    vertices : torch.Tensor
        Rest vertices with the feet on ``z = 0``, anny's A-pose (facing -Y), ``(V, 3)``.
    normals : torch.Tensor
        Their unit normals, ``(V, 3)``.
    build : Build
        The amounts.
    height : torch.Tensor
        Body height in metres, scalar.
    """
    u, _, h = (vertices / height).unbind(-1)  # u: left-right, h: up (from the feet)
    au = u.abs()
    front = _smoothstep(-normals[:, 1] * 1.5)  # 1 where the surface faces forward
    side_back = _smoothstep((normals[:, 1] + 0.3) * 1.5)  # the sides and the back
    trunk = _window(h, 0.46, 0.78, 0.05) * _smoothstep((0.17 - au) / 0.04)
    limbs = (_window(h, 0.08, 0.46, 0.05) * _smoothstep((0.15 - au) / 0.03)  # legs
             + _window(h, 0.50, 0.80, 0.04) * _smoothstep((au - 0.15) / 0.03)  # arms
             * _smoothstep((0.34 - au) / 0.05))  # fmt: skip  (the hands are left alone)

    def band(centre, width):  # a Gaussian in height
        return torch.exp(-0.5 * ((h - centre) / width) ** 2)

    weight = {
        "belly": front * band(0.58, 0.07) * torch.exp(-0.5 * (u / 0.09) ** 2),
        "chest": front * band(0.71, 0.035) * _smoothstep((0.13 - au) / 0.04),
        "hips": side_back * band(0.50, 0.05) * _smoothstep((0.17 - au) / 0.04),
        "thighs": _window(h, 0.30, 0.42, 0.05) * _smoothstep((0.15 - au) / 0.03),
        "arms": _window(h, 0.55, 0.80, 0.04) * _smoothstep((au - 0.15) / 0.03)
        * _smoothstep((0.30 - au) / 0.04),
        "overall": (trunk + limbs).clamp(max=1.0),
    }  # fmt: skip
    field = torch.zeros_like(h)
    for name in REGIONS:
        amount = getattr(build, name)
        if amount:
            field = field + amount * weight[name]
    return field[:, None] * normals


def with_builds(rest, builds: list, faces: torch.Tensor):
    """Rest shapes ``rest`` (:class:`sst_core.body.RestShape`, batch B) with a build each.

    ``builds``: one :class:`Build` or None per row. The floor shift is kept (the feet are
    left alone by every field, to under a micrometre), so the neutral pose still stands on
    ``z = 0``.
    """
    verts = rest.vertices.clone()
    rows = [b for b, build in enumerate(builds) if build is not None]
    if not rows:
        return rest
    faces = torch.as_tensor(faces, dtype=torch.int64)
    normals = vertex_normals(verts[rows], faces)
    array = faces.numpy()
    average = _ring_mean(array.tobytes(), array.shape, verts.shape[1])
    for k, b in enumerate(rows):
        floor = verts[b, :, 2].amin()
        height = verts[b, :, 2].amax() - floor
        grounded = verts[b] - torch.stack([torch.zeros(()), torch.zeros(()), floor])
        field = build_offsets(grounded, normals[k], builds[b], height).double().numpy()
        edge = (verts[b, faces[:, 0]] - verts[b, faces[:, 1]]).norm(dim=-1).mean()
        for _ in range(round(float(SMOOTHING_M / edge) ** 2)):
            field = average @ field
        verts[b] = verts[b] + torch.as_tensor(field, dtype=verts.dtype)
    return dataclasses.replace(rest, vertices=verts)


@functools.lru_cache(maxsize=8)
def _ring_mean(faces_bytes: bytes, shape: tuple, n_vertices: int) -> sp.csr_matrix:
    """Each vertex's mean over itself and its 1-ring, ``(V, V)``, for faces given as bytes."""
    faces = np.frombuffer(faces_bytes, dtype=np.int64).reshape(shape)
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], np.arange(n_vertices)])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], np.arange(n_vertices)])
    adjacency = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n_vertices,) * 2)
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    return sp.diags(1.0 / np.asarray(adjacency.sum(1)).ravel()) @ adjacency
