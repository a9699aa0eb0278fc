"""The anny body model, wrapped for identities given by phenotype, local changes and garments.

The garment fields themselves are in :mod:`sst_core.garments`.

Every identity is posed by the same skeleton, so ground truth exists for every identity in
every pose: ``GT(b, pose_t) = BodyModel.pose(b, pose_t)``.  Garment offsets are smooth
displacement fields added in the rest pose *before* skinning, so a clothed-like identity
still has an exact posed shape.

Units are metres, Z is up, the body faces -Y.  Every identity stands with its feet on
``z = 0`` in the rest pose.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from pathlib import Path

import numpy as np
import roma
import torch

from sst_core.garments import GARMENT_KINDS, Garment, garment_offsets
from sst_core.geometry import vertex_normals

TOPOLOGIES = {
    "notoes": 12272,
    "notoes_collapse10pc": 1229,
    "notoes_collapse5pc": 615,
}
DEFAULT_TOPOLOGY = "notoes"
PHENOTYPE_KEYS = ("gender", "age", "muscle", "weight", "height", "proportions")


@dataclasses.dataclass(frozen=True)
class Identity:
    """A character: phenotype in [0, 1], optional anny local changes and garments."""

    name: str
    phenotype: dict
    local_changes: dict = dataclasses.field(default_factory=dict)
    garments: tuple = ()

    def __post_init__(self):
        unknown = set(self.phenotype) - set(PHENOTYPE_KEYS)
        if unknown:
            raise ValueError(f"identity {self.name}: unknown phenotype keys {sorted(unknown)}")
        for key, value in self.phenotype.items():
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"identity {self.name}: {key}={value} outside [0, 1]")

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "name": self.name,
            "phenotype": dict(self.phenotype),
            "local_changes": dict(self.local_changes),
            "garments": [dataclasses.asdict(g) for g in self.garments],
        }

    @staticmethod
    def from_dict(d: dict) -> "Identity":
        """Inverse of :meth:`to_dict`."""
        return Identity(
            name=d["name"],
            phenotype=dict(d["phenotype"]),
            local_changes=dict(d.get("local_changes", {})),
            garments=tuple(Garment(**g) for g in d.get("garments", [])),
        )


@dataclasses.dataclass
class RestShape:
    """What posing needs of an identity, computed once.

    Attributes
    ----------
    vertices : torch.Tensor
        Rest-pose vertices with garments, before skinning, ``(B, V, 3)``.
    bone_poses : torch.Tensor
        Rest bone poses, ``(B, J, 4, 4)``.
    floor_shift : torch.Tensor
        Vertical shift that puts the feet of the neutral pose on ``z = 0``, ``(B,)``.
    stride : torch.Tensor
        Root height over the reference body's, ``(B,)``. A motion's vertical root
        displacement is scaled by it, so that a short body squats less deep and feet that
        stay on the floor for the reference body stay on it for every body. The
        horizontal trajectory is kept as captured, so that an output and its ground truth
        share it (a body with shorter legs may slide its feet a little).
    """

    vertices: torch.Tensor  # (B, V, 3)
    bone_poses: torch.Tensor  # (B, J, 4, 4)
    floor_shift: torch.Tensor  # (B,)
    stride: torch.Tensor  # (B,)

    def take(self, indices) -> "RestShape":
        """The rest shapes of some identities of the batch, in the given order."""
        idx = torch.as_tensor(indices, dtype=torch.int64)
        return RestShape(
            self.vertices[idx], self.bone_poses[idx], self.floor_shift[idx], self.stride[idx]
        )


def _say_first_build(topology: str) -> None:
    cache = Path.home() / ".cache" / "anny"
    if not cache.exists():
        print(
            f"sst: building the anny body model ({topology}) for the first time; "
            "this takes about 30 s and is cached afterwards",
            file=sys.stderr,
            flush=True,
        )


@functools.lru_cache(maxsize=4)
def _anny(topology: str, with_local_changes: bool):
    import warp

    # anny's skinning kernels initialise warp, which greets on stdout; keep stdout clean
    # for machine-readable output such as ``sst-data list --json``
    warp.config.log_level = max(warp.config.log_level, warp.LOG_WARNING)
    import anny

    from sst_core.anny_build import faster_blend_shapes

    _say_first_build(topology)
    start = time.perf_counter()
    with faster_blend_shapes():  # a first build reads anny's files 10x faster
        local = "default" if with_local_changes else "none"
        model = anny.Anny(topology=topology, local_changes=local)
    model = model.float().eval()
    for p in model.parameters():
        p.requires_grad_(False)
    elapsed = time.perf_counter() - start
    if elapsed > 10:
        print(f"sst: anny model ready in {elapsed:.0f} s", file=sys.stderr, flush=True)
    return model


class BodyModel:
    """Identities and poses in, vertices out.

    Parameters
    ----------
    topology : str
        One of :data:`TOPOLOGIES`.
    local_changes : bool
        Load anny's local-change blend shapes (slower to build; needed by detail
        identities).

    Examples
    --------
    >>> body = BodyModel("notoes_collapse5pc")
    >>> ident = Identity("a", {"weight": 0.8})
    >>> rest = body.rest_shape([ident])
    >>> rest.vertices.shape
    torch.Size([1, 615, 3])
    """

    def __init__(self, topology: str = DEFAULT_TOPOLOGY, local_changes: bool = True):
        if topology not in TOPOLOGIES:
            raise ValueError(f"unknown topology {topology!r}; valid: {', '.join(TOPOLOGIES)}")
        self.topology = topology
        self.model = _anny(topology, local_changes)
        self.faces_t = self.model.get_triangular_faces().to(torch.int64)  # (F, 3)
        self.bone_labels = list(self.model.bone_labels)
        self.n_vertices = TOPOLOGIES[topology]
        # strides are relative to the reference body (every phenotype 0.5), whose own
        # stride, computed here with a provisional height of 1, is not used
        self.reference_root_height = 1.0
        reference = self.rest_shape([Identity("reference", {})])
        self.reference_root_height = float(reference.stride[0])

    @property
    def faces(self) -> np.ndarray:
        """Triangles, ``(F, 3)`` int64."""
        return self.faces_t.numpy()

    @property
    def n_bones(self) -> int:
        """Number of bones of the rig."""
        return len(self.bone_labels)

    def _phenotype_tensor(self, identities) -> torch.Tensor:
        rows = [[float(i.phenotype.get(k, 0.5)) for k in PHENOTYPE_KEYS] for i in identities]
        return torch.tensor(rows, dtype=torch.float32)  # (B, 6)

    def _local_change_tensor(self, identities) -> torch.Tensor:
        labels = self.model.local_change_labels
        out = torch.zeros(len(identities), len(labels))
        for row, ident in enumerate(identities):
            for key, value in ident.local_changes.items():
                if key not in labels:
                    raise ValueError(f"identity {ident.name}: unknown local change {key!r}")
                out[row, labels.index(key)] = float(value)
        return out  # (B, L)

    @torch.no_grad()
    def rest_shape(self, identities) -> RestShape:
        """Rest-pose shape of each identity, with garments, and its floor shift."""
        coeffs = self.model._get_phenotype_blendshape_coefficients(
            self._phenotype_tensor(identities),
            self._local_change_tensor(identities),
            torch.zeros(len(identities), len(self.model.facial_action_labels)),
        )
        rest = self.model.get_rest_model(coeffs)
        verts = rest["rest_vertices"].float()  # (B, V, 3)
        normals = vertex_normals(verts, self.faces_t)
        floor = verts[..., 2].amin(dim=1)  # (B,)
        height = verts[..., 2].amax(dim=1) - floor
        grounded = verts - torch.stack([torch.zeros_like(floor)] * 2 + [floor], -1)[:, None]
        offsets = torch.stack(
            [
                garment_offsets(grounded[b], normals[b], ident.garments, height[b])
                for b, ident in enumerate(identities)
            ]
        )
        shape = RestShape(
            vertices=(verts + offsets).contiguous(),
            bone_poses=rest["rest_bone_poses"].float(),
            floor_shift=torch.zeros(len(identities)),
            stride=torch.ones(len(identities)),
        )
        # the floor is set by the neutral pose (zero rotations), which is what anny shows
        # with no pose and what an identity mesh is
        neutral = self.pose(shape, *self.neutral_pose(len(identities)))
        shape.floor_shift = -neutral[..., 2].amin(dim=1)
        root_height = shape.bone_poses[:, 0, 2, 3] + shape.floor_shift
        shape.stride = root_height / self.reference_root_height
        return shape

    def neutral_pose(self, batch: int = 1) -> tuple:
        """Zero rotations and translation: ``(B, J, 3)`` and ``(B, 3)``."""
        return torch.zeros(batch, self.n_bones, 3), torch.zeros(batch, 3)

    @torch.no_grad()
    def pose(
        self, rest: RestShape, rotvecs: torch.Tensor, translation: torch.Tensor
    ) -> torch.Tensor:
        """Pose rest shapes.

        Parameters
        ----------
        rest : RestShape
            From :meth:`rest_shape`, batch 1 (broadcast) or ``B``.
        rotvecs : torch.Tensor
            Per-bone rotation vectors in world-aligned axes (anny's ``local-ref``),
            ``(B, J, 3)``.
        translation : torch.Tensor
            Root displacement from its rest position in metres for the reference body
            (all phenotypes 0.5); its vertical part is scaled by ``rest.stride``,
            ``(B, 3)``.

        Returns
        -------
        torch.Tensor
            Posed vertices, feet on the floor at rest, ``(B, V, 3)`` float32.
        """
        batch = rotvecs.shape[0]
        delta = torch.eye(4).repeat(batch, self.n_bones, 1, 1)  # (B, J, 4, 4)
        delta[..., :3, :3] = roma.rotvec_to_rotmat(rotvecs.float())
        bone_poses = rest.bone_poses.expand(batch, -1, -1, -1)
        # the root's delta is its world pose (anny's local-ref): keep its rest head
        translation = translation.float().clone()
        translation[:, 2] *= rest.stride.expand(batch)
        delta[:, 0, :3, 3] = bone_poses[:, 0, :3, 3] + translation
        transforms, _ = self.model.get_bone_transforms(delta, bone_poses)
        verts = self.model.get_skinned_vertices(
            rest_vertices=rest.vertices.expand(batch, -1, -1), bone_transforms=transforms
        )
        verts = verts.float()
        verts[..., 2] += rest.floor_shift.expand(batch)[:, None]
        return verts  # (B, V, 3)

    def neutral_vertices(self, identities) -> torch.Tensor:
        """Identities in the neutral A-pose, feet on the floor, ``(B, V, 3)``."""
        return self.pose(self.rest_shape(identities), *self.neutral_pose(len(identities)))


@functools.lru_cache(maxsize=4)
def get_body(topology: str = DEFAULT_TOPOLOGY) -> BodyModel:
    """A shared :class:`BodyModel` per topology."""
    return BodyModel(topology)


# an Identity's garments are part of this module's vocabulary
__all__ = [
    "DEFAULT_TOPOLOGY",
    "GARMENT_KINDS",
    "PHENOTYPE_KEYS",
    "TOPOLOGIES",
    "BodyModel",
    "Garment",
    "Identity",
    "RestShape",
    "get_body",
]
