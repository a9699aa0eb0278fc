"""Garments as smooth rest-pose displacement fields: shirt, puffer, skirt, backpack, hood, hair.

Each field is a smooth weight built from smoothsteps and Gaussians of the rest-pose
position (placed by a few points measured on each body, scaled by its height) times a
direction, added to the rest shape before skinning, so a dressed identity follows the
body and keeps an exact posed ground truth (:mod:`sst_core.body`).
"""

from __future__ import annotations

import dataclasses

import torch

GARMENT_KINDS = ("shirt", "puffer", "skirt", "backpack", "hood", "hair")


@dataclasses.dataclass(frozen=True)
class Garment:
    """A smooth rest-pose displacement that imitates clothing.

    Parameters
    ----------
    kind : str
        One of :data:`GARMENT_KINDS`: ``shirt`` (loose torso and short sleeves),
        ``puffer`` (a thick quilted jacket with long sleeves and a collar), ``skirt``
        (flares from the waist to above the knee and bridges the legs), ``backpack`` (a
        rounded box on the upper back), ``hood`` (a hood lying behind the neck and the
        back of the head) or ``hair`` (volume on the top and back of the head).
    amount : float
        Peak displacement in metres (the depth of a backpack, the thickness of a shirt).
    length : float
        Scale of the vertical extent: hem depth of a shirt, puffer or skirt, height of a
        backpack or hood, how far down the back of the head hair reaches.
    width : float
        Scale of the horizontal extent: sleeve reach of a shirt or puffer, width of a
        backpack or hood, how far a skirt flares out sideways.
    lift : float
        Vertical shift of the whole garment, as a fraction of body height.
    """

    kind: str
    amount: float
    length: float = 1.0
    width: float = 1.0
    lift: float = 0.0

    def __post_init__(self):
        if self.kind not in GARMENT_KINDS:
            raise ValueError(f"unknown garment {self.kind!r}; valid: {', '.join(GARMENT_KINDS)}")
        if self.amount < 0 or self.length <= 0 or self.width <= 0:
            raise ValueError(f"garment {self.kind}: amount must be >= 0, length and width > 0")


def _smoothstep(x: torch.Tensor) -> torch.Tensor:
    x = x.clamp(0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _window(t: torch.Tensor, low: float, high: float, soft: float) -> torch.Tensor:
    """1 on ``[low, high]``, easing to 0 at ``low - soft`` and ``high + soft``."""
    return _smoothstep((t - low + soft) / soft) * _smoothstep((high + soft - t) / soft)


@dataclasses.dataclass(frozen=True)
class _BodyFrame:
    """Rest-pose coordinates in body heights, and the landmarks garments are placed by.

    ``u`` is x (the body's left positive), ``v`` is y measured from the back of the torso
    (0 there, negative toward the front), ``h`` is z (0 at the feet, 1 at the top).
    """

    u: torch.Tensor  # (V,)
    v: torch.Tensor  # (V,)
    h: torch.Tensor  # (V,)
    normals: torch.Tensor  # (V, 3)
    height: torch.Tensor  # ()
    hip_v: torch.Tensor  # () depth centre of the hips
    head_v: torch.Tensor  # () depth centre of the head


def _midrange(values: torch.Tensor) -> torch.Tensor:
    return 0.5 * (values.amin() + values.amax())


def _body_frame(vertices: torch.Tensor, normals: torch.Tensor, height: torch.Tensor) -> _BodyFrame:
    x, y, z = (vertices / height).unbind(-1)
    torso = (z > 0.62) & (z < 0.80) & (x.abs() < 0.08)  # between the arms
    v = y - y[torso].amax()
    hips = (z > 0.50) & (z < 0.58) & (x.abs() < 0.13)  # inside the hands
    return _BodyFrame(
        u=x,
        v=v,
        h=z,
        normals=normals,
        height=height,
        hip_v=_midrange(v[hips]),
        head_v=_midrange(v[z > 0.90]),
    )


def _top_field(f: _BodyFrame, g: Garment, puffer: bool) -> torch.Tensor:
    # torso from the neckline down to the hem, and the arms out to the sleeve's end; the
    # neckline eases over 7 % of the height so that it leaves no ridge across the chest
    neckline = (0.80 if puffer else 0.79) + g.lift
    hem = neckline - (0.30 if puffer else 0.27) * g.length
    sleeve = 0.11 + (0.10 if puffer else 0.06) * g.width  # the hands start at 0.25
    weight = (
        _smoothstep((neckline + 0.07 - f.h) / 0.07)
        * _smoothstep((f.h - hem + 0.05) / 0.05)
        * _smoothstep((sleeve + 0.03 - f.u.abs()) / 0.03)
    )  # (V,)
    if puffer:
        # horizontal quilting: the padding dips every 5 % of the height
        weight = weight * (1.0 - 0.09 * (1.0 - torch.cos(2 * torch.pi * (f.h - hem) / 0.05)))
    return g.amount * weight[:, None] * f.normals


def _leg_centres(f: _BodyFrame, at: torch.Tensor) -> tuple:
    """Centre of the left leg's cross-section (``|u|``, ``v``) at heights ``at``.

    Averages of the leg's vertices weighted by a Gaussian in height, 1 % wide, so that
    the centre moves smoothly with the height; the hands (``|u| > 0.15``) are left out.
    """
    legs = (f.u.abs() < 0.15) & (f.h > 0.2) & (f.h < 0.6)  # (V,)
    u, v, h = f.u[legs].abs(), f.v[legs], f.h[legs]
    kernel = torch.exp(-0.5 * ((at[:, None] - h[None]) / 0.01) ** 2)  # (N, L)
    kernel = kernel / kernel.sum(-1, keepdim=True).clamp(min=1e-12)
    return kernel @ u, kernel @ v  # (N,), (N,)


def _skirt_field(f: _BodyFrame, g: Garment) -> torch.Tensor:
    # the skirt's surface is an elliptic cone about the hips' axis, from the waist to the
    # hem; above the crotch the body is pushed out radially onto it (never pulled in),
    # below it each leg's cross-section is mapped onto one half of the cone: its outer
    # part onto the half-ellipse and its inner part onto the mid-plane x = 0, where the
    # two legs meet, so that the cloth spans the gap between them
    waist = 0.585 + g.lift
    hem = waist - 0.22 * g.length  # above the knee, which is at about 0.28
    depth = ((waist - f.h) / (waist - hem)).clamp(0.0, 1.0)  # 0 at the waist, 1 at the hem
    hips = (f.h > 0.50) & (f.h < 0.56) & (f.u.abs() < 0.15)
    flare = g.amount / f.height  # in body heights
    half_width = f.u[hips].abs().amax() + 0.01 + flare * g.width * depth  # (V,)
    half_depth = (f.v[hips] - f.hip_v).abs().amax() + 0.01 + 0.35 * flare * depth  # (V,)
    # the legs are mapped from around the crotch down; above it the same map, about the
    # hips' axis, puts the pelvis on the cone by its angle
    crotch = f.h[(f.u.abs() < 0.015) & (f.h > 0.38) & (f.h < 0.56)].amin()
    legness = _smoothstep((crotch + 0.08 - f.h) / 0.05)  # (V,) 1 up to 3 % above the crotch
    leg_u, leg_v = _leg_centres(f, f.h)
    centre_u = legness * leg_u
    centre_v = f.hip_v + legness * (leg_v - f.hip_v)
    theta = torch.atan2(f.v - centre_v, f.u.abs() - centre_u)  # 0 outward, -pi/2 forward
    outer = (0.5 + 0.25 * legness) * torch.pi  # the outer arc, |theta| < outer, lines the cone
    phi = (theta / outer).clamp(-1.0, 1.0) * (0.5 * torch.pi)
    across = ((torch.pi - theta.abs()) / (torch.pi - outer)).clamp(0.0, 1.0)  # 1 to 0 inward
    on_cone = theta.abs() <= outer
    side = torch.where(f.u < 0, -1.0, 1.0)
    # the inner arc crosses the mid-plane by up to 2 % of the height, and stays near the
    # cone at first, so that the two legs' halves overlap there rather than leave a slit
    # between their (few) vertices
    target_u = side * torch.where(on_cone, half_width * torch.cos(phi), -0.02 * (1.0 - across))
    mid_v = torch.sign(theta) * (1.0 - (1.0 - across) ** 3)
    target_v = f.hip_v + half_depth * torch.where(on_cone, torch.sin(phi), mid_v)
    mapped = torch.stack([target_u - f.u, target_v - f.v], -1)  # (V, 2)
    # the hem falls off from 2 % of the height above it to 3 % below, and the hands
    # hanging beside the hips are kept out
    weight = (
        _smoothstep((waist - f.h) / 0.05)
        * _smoothstep((f.h - hem + 0.03) / 0.05)
        * _smoothstep((0.17 - f.u.abs()) / 0.04)
    )  # (V,)
    planar = weight[:, None] * mapped
    return torch.cat([planar, torch.zeros_like(f.u)[:, None]], -1) * f.height


def _backpack_field(f: _BodyFrame, g: Garment) -> torch.Tensor:
    # a rounded box: a plateau over the shoulder blades, soft edges, pushed out backward
    centre = 0.72 + g.lift
    half_height = 0.10 * g.length
    half_width = 0.075 * g.width
    weight = (
        _window(f.h, centre - half_height, centre + half_height, 0.035)
        * _window(f.u, -half_width, half_width, 0.03)
        * _smoothstep((f.v + 0.07) / 0.035)  # the back faces +Y
    )  # (V,)
    return g.amount * weight[:, None] * f.normals.new_tensor([0.0, 1.0, 0.0])


def _hood_field(f: _BodyFrame, g: Garment) -> torch.Tensor:
    # a hood folded down: a thick roll of cloth behind the neck, from the top of the
    # shoulders up under the back of the head, wrapping partly around the sides of the
    # neck; its thickness peaks at the nape and eases off above and below, so that it
    # stands clear of a backpack below it
    nape = 0.85 + g.lift
    half = 0.02 * g.length
    bump = torch.cos(0.5 * torch.pi * ((f.h - nape) / (half + 0.03)).clamp(-1.0, 1.0)) ** 2
    weight = (
        bump
        * _window(f.u, -0.05 * g.width, 0.05 * g.width, 0.04)
        * _smoothstep((f.v + 0.07) / 0.04)  # the back faces +Y
    )  # (V,)
    # backward and a little up, and out along the normals on the sides of the neck
    back = f.normals.new_tensor([0.0, 1.0, 0.25])
    direction = torch.nn.functional.normalize(back + 0.5 * f.normals, dim=-1)  # (V, 3)
    return g.amount * weight[:, None] * direction


def _hair_field(f: _BodyFrame, g: Garment) -> torch.Tensor:
    # the hairline runs from the forehead down to the nape, lower for longer hair
    front = _smoothstep((f.head_v - f.v - 0.01) / 0.05)  # 1 on the face side
    back_line = 0.90 - 0.04 * (g.length - 1.0)
    hairline = back_line + (0.965 - back_line) * front + g.lift
    weight = _smoothstep((f.h - hairline) / 0.03)  # (V,)
    # out from the centre of the head rather than along the normals, which would crumple
    # the ears
    radial = torch.stack([f.u, f.v - f.head_v, f.h - 0.92], dim=-1)
    radial = torch.nn.functional.normalize(radial, dim=-1, eps=1e-9)  # (V, 3)
    return g.amount * weight[:, None] * radial


def garment_offsets(
    vertices: torch.Tensor, normals: torch.Tensor, garments: tuple, height: torch.Tensor
) -> torch.Tensor:
    """Rest-pose displacement fields for a set of garments.

    Each field is a smooth weight (built from smoothsteps of the rest-pose position in
    body heights, placed by landmarks of the body: the back of the torso, the centre of
    the hips and of the head) times a direction, so that it stays smooth on the surface
    and follows the body when skinned.

    Parameters
    ----------
    vertices : torch.Tensor
        Rest vertices with the feet on ``z = 0``, in anny's A-pose, ``(V, 3)``.
    normals : torch.Tensor
        Their unit normals, ``(V, 3)``.
    garments : tuple of Garment
        What to add.
    height : torch.Tensor
        Body height in metres, scalar.

    Returns
    -------
    torch.Tensor
        ``(V, 3)`` offsets in metres.
    """
    offsets = torch.zeros_like(vertices)
    if not garments:
        return offsets
    frame = _body_frame(vertices, normals, height)
    for garment in garments:
        if garment.kind in ("shirt", "puffer"):
            offsets = offsets + _top_field(frame, garment, puffer=garment.kind == "puffer")
        elif garment.kind == "skirt":
            offsets = offsets + _skirt_field(frame, garment)
        elif garment.kind == "backpack":
            offsets = offsets + _backpack_field(frame, garment)
        elif garment.kind == "hood":
            offsets = offsets + _hood_field(frame, garment)
        elif garment.kind == "hair":
            offsets = offsets + _hair_field(frame, garment)
    return offsets
