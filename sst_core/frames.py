"""Canonical frames: what makes a transfer independent of where a body stands and faces.

The network never sees world coordinates. Each identity and each posed frame is moved
into a canonical frame first, and the output is moved back into the posed frame's world
frame, so translation and heading (rotation about the vertical axis) do not matter by
construction, exactly rather than by training:

- **identity frame**: its centroid at the origin, turned about Z so that its horizontal
  principal axis of largest spread (shoulder to shoulder, arms out, for a standing body)
  lies on X, with the front (read from the feet, :func:`_front_skew`) on -Y, as anny's bodies
  face; a body already facing -Y stays as it is;
- **pose frame**: the posed frame's centroid at the origin, turned about Z by the angle
  that best aligns it with the canonical identity through the vertex correspondence (a
  least-squares rotation about Z, Procrustes in the plane).

Every statistic here is a mean over vertices, so it follows how densely the mesh is
sampled: anny's meshes are dense at the head and hands, and on another meshing of the same
body the feet's third moment can change sign (the eval meshing of ``val_foreign_template``
came out facing +Y, turned by 180 degrees, in every triplet). A template that is not anny's
is therefore read with ``weights`` (``(V,)``, :meth:`sst_core.register.TemplateMap.vertex_weights`):
each vertex counts as many of anny's vertices as lie about it, so the means are those of
anny's own sampling of that surface. Without ``weights`` (anny's topologies, the network's
own) every vertex counts once, as in training.

Turning or moving the identity, the sequence, or both, changes neither canonical input,
so the network's output, moved back, follows the sequence exactly. The vertical axis
stays as given (Z up: the model's frame), so a body lying down is a different input.

All functions are batched, ``(B, V, 3)``, and keep the inputs' device and dtype.
"""

from __future__ import annotations

import dataclasses

import torch

from sst_core.geometry import vertex_normals

FEET_FRACTION = 0.08  # lowest part of the body's height read for its facing


@dataclasses.dataclass
class Frame:
    """A rigid map from world coordinates to a canonical frame, per batch item.

    ``canonical = (world - centre) @ rotation.T``; ``world = canonical @ rotation + centre``.

    Attributes
    ----------
    rotation : torch.Tensor
        Rotations about Z, ``(B, 3, 3)``.
    centre : torch.Tensor
        Centroids, ``(B, 1, 3)``.
    """

    rotation: torch.Tensor  # (B, 3, 3)
    centre: torch.Tensor  # (B, 1, 3)

    def to_canonical(self, vertices: torch.Tensor) -> torch.Tensor:
        """World ``(B, V, 3)`` -> canonical ``(B, V, 3)``."""
        return (vertices - self.centre) @ self.rotation.transpose(1, 2)

    def to_world(self, vertices: torch.Tensor) -> torch.Tensor:
        """Canonical ``(B, V, 3)`` -> world ``(B, V, 3)``."""
        return vertices @ self.rotation + self.centre

    def rotate(self, directions: torch.Tensor) -> torch.Tensor:
        """World directions (normals) ``(B, V, 3)`` -> canonical ones, no translation."""
        return directions @ self.rotation.transpose(1, 2)


def rotation_z(angle: torch.Tensor) -> torch.Tensor:
    """Rotations about Z by ``angle (B,)`` radians (counter-clockwise seen from above).

    Returns
    -------
    torch.Tensor
        ``(B, 3, 3)``.
    """
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    rows = [torch.stack([c, -s, zero], -1), torch.stack([s, c, zero], -1)]
    rows.append(torch.stack([zero, zero, one], -1))
    return torch.stack(rows, dim=-2)  # (B, 3, 3)


def _mean(x: torch.Tensor, weights: torch.Tensor | None, dim: int, keepdim: bool = False):
    """Mean over vertices (dimension ``dim``), each vertex counted ``weights[v]`` times."""
    if weights is None:
        return x.mean(dim=dim, keepdim=keepdim)
    shape = [1] * x.dim()
    shape[dim] = -1
    w = weights.to(device=x.device, dtype=x.dtype).reshape(shape)
    return (x * w).sum(dim=dim, keepdim=keepdim) / w.sum()


def heading(vertices: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """The angle that turns a body into its canonical heading, ``(B,)`` radians.

    Parameters
    ----------
    vertices : torch.Tensor
        ``(B, V, 3)``, any origin.
    weights : torch.Tensor, optional
        ``(V,)``: how many times each vertex counts in the moments (see the module
        docstring); None: once each.

    Returns
    -------
    torch.Tensor
        ``(B,)``: ``rotation_z(angle)`` applied to the centred vertices puts the
        principal horizontal axis on X and the front (third moment) on -Y.
    """
    w = None if weights is None else weights.double()
    centred = vertices - _mean(vertices, weights, 1, keepdim=True)
    xy = centred[..., :2].double()  # (B, V, 2)
    cxx, cyy = _mean(xy[..., 0] ** 2, w, 1), _mean(xy[..., 1] ** 2, w, 1)
    cxy = _mean(xy[..., 0] * xy[..., 1], w, 1)
    axis = 0.5 * torch.atan2(2 * cxy, cxx - cyy)  # (B,) direction of the largest spread
    angle = -axis
    turned = xy @ rotation_z(angle)[:, :2, :2].transpose(1, 2)  # (B, V, 2)
    skew = _front_skew(vertices, turned[..., 1], w)
    angle = torch.where(skew < 0, angle + torch.pi, angle)
    return angle.to(vertices.dtype)


def _front_skew(vertices: torch.Tensor, y: torch.Tensor, weights=None) -> torch.Tensor:
    """Third central moment of ``y (B, V)`` over the feet: positive for anny's bodies (front -Y).

    The feet (vertices in the lowest ``FEET_FRACTION`` of the height) are the most
    front-back asymmetric part of a standing body; on every one of the corpus's 45
    phenotype identities in the neutral pose this moment has the same sign, where the
    whole body's third moment does not (bellies and buttocks outweigh each other). It
    is a moment of anny's sampling of the feet: on a uniform sampling of the same feet
    (every vertex weighted by its area) it has the other sign, hence ``weights``
    ``(V,)`` for other meshes.
    """
    z = vertices[..., 2].double()  # (B, V)
    low, high = z.amin(1, keepdim=True), z.amax(1, keepdim=True)
    feet = (z <= low + FEET_FRACTION * (high - low)).double()  # (B, V)
    if weights is not None:
        feet = feet * weights[None]
    count = feet.sum(1).clamp(min=1e-12)
    mean = (y * feet).sum(1, keepdim=True) / count[:, None]
    return (((y - mean) ** 3) * feet).sum(1) / count  # (B,)


def identity_frame(identity: torch.Tensor, weights: torch.Tensor | None = None) -> Frame:
    """Canonical frame of identity meshes ``(B, V, 3)`` (centroid, principal heading).

    ``weights`` ``(V,)``: each vertex's count in the centroid and the heading (a
    template that is not anny's: the module docstring); None: once each.
    """
    centre = _mean(identity, weights, 1, keepdim=True)  # (B, 1, 3)
    return Frame(rotation_z(heading(identity, weights)), centre)


def pose_frame(
    pose: torch.Tensor, canonical_identity: torch.Tensor, weights: torch.Tensor | None = None
) -> Frame:
    """Canonical frame of posed meshes, aligned about Z with their canonical identity.

    Parameters
    ----------
    pose : torch.Tensor
        Posed meshes, world coordinates, ``(B, V, 3)``.
    canonical_identity : torch.Tensor
        The identity in its canonical frame, ``(B, V, 3)`` or ``(1, V, 3)``; same vertex
        order as ``pose``.
    weights : torch.Tensor, optional
        ``(V,)``: each vertex's count, as for :func:`identity_frame`.

    Returns
    -------
    Frame
        The rotation minimises the sum of squared horizontal distances between the
        turned, centred pose and the identity.
    """
    centre = _mean(pose, weights, 1, keepdim=True)  # (B, 1, 3)
    p = (pose - centre)[..., :2].double()  # (B, V, 2)
    q = canonical_identity[..., :2].double().expand_as(p)
    cross = p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]  # (B, V)
    if weights is None:
        cross, dot = cross.sum(1), (p * q).sum((1, 2))
    else:
        w = weights.to(p.device).double()[None]
        cross, dot = (cross * w).sum(1), ((p * q).sum(-1) * w).sum(1)
    angle = torch.atan2(cross, dot).to(pose.dtype)  # (B,)
    return Frame(rotation_z(angle), centre)


def canonical_inputs(
    vertices: torch.Tensor, frame: Frame, faces: torch.Tensor | None = None
) -> torch.Tensor:
    """Meshes in their canonical frame, with unit normals appended when faces are given.

    Parameters
    ----------
    vertices : torch.Tensor
        World coordinates, ``(B, V, 3)``.
    frame : Frame
        Their frame (:func:`identity_frame` or :func:`pose_frame`).
    faces : torch.Tensor, optional
        ``(F, 3)`` int64; when given, each vertex also carries its unit normal.

    Returns
    -------
    torch.Tensor
        ``(B, V, 3)``, or ``(B, V, 6)`` with normals.
    """
    canonical = frame.to_canonical(vertices)
    if faces is None:
        return canonical
    return torch.cat([canonical, vertex_normals(canonical, faces)], dim=-1)
