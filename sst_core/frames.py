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


def heading(vertices: torch.Tensor) -> torch.Tensor:
    """The angle that turns a body into its canonical heading, ``(B,)`` radians.

    Parameters
    ----------
    vertices : torch.Tensor
        ``(B, V, 3)``, any origin.

    Returns
    -------
    torch.Tensor
        ``(B,)``: ``rotation_z(angle)`` applied to the centred vertices puts the
        principal horizontal axis on X and the front (third moment) on -Y.
    """
    xy = (vertices - vertices.mean(dim=1, keepdim=True))[..., :2].double()  # (B, V, 2)
    cxx, cyy = (xy[..., 0] ** 2).mean(1), (xy[..., 1] ** 2).mean(1)
    cxy = (xy[..., 0] * xy[..., 1]).mean(1)
    axis = 0.5 * torch.atan2(2 * cxy, cxx - cyy)  # (B,) direction of the largest spread
    angle = -axis
    turned = xy @ rotation_z(angle)[:, :2, :2].transpose(1, 2)  # (B, V, 2)
    angle = torch.where(_front_skew(vertices, turned[..., 1]) < 0, angle + torch.pi, angle)
    return angle.to(vertices.dtype)


def _front_skew(vertices: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Third central moment of ``y (B, V)`` over the feet: positive for anny's bodies (front -Y).

    The feet (vertices in the lowest ``FEET_FRACTION`` of the height) are the most
    front-back asymmetric part of a standing body; on every one of the corpus's 45
    phenotype identities in the neutral pose this moment has the same sign, where the
    whole body's third moment does not (bellies and buttocks outweigh each other).
    """
    z = vertices[..., 2].double()  # (B, V)
    low, high = z.amin(1, keepdim=True), z.amax(1, keepdim=True)
    feet = (z <= low + FEET_FRACTION * (high - low)).double()  # (B, V)
    count = feet.sum(1).clamp(min=1.0)
    mean = (y * feet).sum(1, keepdim=True) / count[:, None]
    return (((y - mean) ** 3) * feet).sum(1) / count  # (B,)


def identity_frame(identity: torch.Tensor) -> Frame:
    """Canonical frame of identity meshes ``(B, V, 3)`` (centroid, principal heading)."""
    centre = identity.mean(dim=1, keepdim=True)  # (B, 1, 3)
    return Frame(rotation_z(heading(identity)), centre)


def pose_frame(pose: torch.Tensor, canonical_identity: torch.Tensor) -> Frame:
    """Canonical frame of posed meshes, aligned about Z with their canonical identity.

    Parameters
    ----------
    pose : torch.Tensor
        Posed meshes, world coordinates, ``(B, V, 3)``.
    canonical_identity : torch.Tensor
        The identity in its canonical frame, ``(B, V, 3)`` or ``(1, V, 3)``; same vertex
        order as ``pose``.

    Returns
    -------
    Frame
        The rotation minimises the sum of squared horizontal distances between the
        turned, centred pose and the identity.
    """
    centre = pose.mean(dim=1, keepdim=True)  # (B, 1, 3)
    p = (pose - centre)[..., :2].double()  # (B, V, 2)
    q = canonical_identity[..., :2].double().expand_as(p)
    cross = (p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]).sum(1)
    dot = (p * q).sum((1, 2))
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
