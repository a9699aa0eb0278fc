"""A template that is not anny's: anny registered to it once, and the meshes read through it.

The network learnt anny's topology, where the moving body's neutral mesh comes from a fit
of anny and every canonical frame from anny's sampling. A user's template (SMPL's, a
scan's, a character's) gets both through a registration of anny to its identity
(:func:`foreign_template`, :mod:`sst_core.register`, cached per template):

- **weights** (:func:`template_weights`): each vertex counts in the canonical frames as
  the anny vertices it stands for (:mod:`sst_core.frames`), so a meshing that samples the
  body unlike anny is not read turned about;
- **de-posing** (:func:`through_map`, :func:`rest_through_map`): anny fitted to a mesh
  resampled onto its topology, the fit's neutral mesh mapped back, for the identity and the
  moving body, where the fit comes close enough;
- **bones** (:func:`template_bones`): where it does not, anny's skinning weights carried onto
  the template, so that the base reads each bone's rotation from the identity to the pose
  rather than each 1-ring's, which would carry the moving body's build;
- **or the whole transfer on anny's topology** (:func:`through_anny`, ``--via-anny``).
"""

from __future__ import annotations

import hashlib
import sys

import numpy as np
import torch

from sst_core.frames import identity_frame
from sst_core.register import TemplateMap, template_map


def foreign_template(identity_vertices, faces) -> TemplateMap | None:
    """The registration of anny to the identity's template, where it is not anny's.

    Registered once per template (:func:`sst_core.register.template_map`: a minute or
    three the first time, said in one line on stderr, then read from the cache). None on
    anny's own topologies (nothing to map), without faces, or where anny does not register
    to the identity (one line on stderr; the meshes then go on as given).
    """
    from sst_core.errors import InputError
    from sst_core.register import cache_folder, template_digest
    from sst_core.topology import anny_reference, faces_digest

    if faces is None:
        return None
    identity = np.asarray(identity_vertices, dtype=np.float32)
    faces = np.asarray(faces, dtype=np.int64)
    if anny_reference(faces_digest(faces), len(identity)) is not None:
        return None
    if not (cache_folder() / f"{template_digest(faces, len(identity))}.npz").exists():
        print(f"sst: registering anny to a template of {len(identity):,} vertices, once "
              f"(a minute or three; cached in {cache_folder()})", file=sys.stderr)  # fmt: skip
    try:
        return template_map(identity, faces)
    except InputError as e:
        print(f"sst: {e}; the meshes go on as given", file=sys.stderr)
        return None


# a fit of anny through a template's map is used within this (RMS; on anny's own topologies
# sst_core.depose.FIT_MAX_RMS_M, 20 mm, where the bodies are anny's with garments on)
MAP_FIT_MAX_RMS_M = 0.015


def through_map(template: TemplateMap, meshes: np.ndarray, faces, every: bool = True):
    """Meshes of a foreign template de-posed by anny fitted to them through its map.

    Each mesh ``(V, 3)`` of ``meshes`` ``(B, V, 3)`` is resampled onto anny's topology, anny
    is fitted to it (:func:`sst_core.fitting.fit_anny`, seconds; the last few fits are
    kept), and the fit's neutral mesh (the given mesh with its fitted skinning undone) is
    mapped back onto the template. A fit further than :data:`MAP_FIT_MAX_RMS_M` (RMS) from
    its resampled mesh is not used: TOSCA's people come within 7 to 12 mm, SMPL's bodies,
    beyond anny's builds and with mitten hands, 16 to 68 mm off, and through a fit that far
    the de-posed mesh keeps the pose's folds (the SMPL pairs 13>29 and 29>13, fitted within
    18.3 mm, miss the identity's volume by 8 and 15 % that way, 3.6 and 0.6 % per bone:
    :mod:`sst_core.rotation_transfer`). Returns ``(B', V, 3)`` float64: every mesh
    (``every``) or those whose fit is used; None where none (or, with ``every``, not all) are.
    """
    from sst_core.fitting import fit_anny_kept

    out = []
    for mesh in np.asarray(meshes, dtype=np.float32):
        fit = fit_anny_kept(template.to_anny(mesh, faces), template.topology)
        if fit.rms_m <= MAP_FIT_MAX_RMS_M:
            out.append(template.from_anny(fit.neutral).astype(np.float64))
        elif every:
            return None
    return np.stack(out) if out else None


BONES_KEPT = 4  # template_bones keeps the weights of this many templates


def template_bones(template: TemplateMap) -> np.ndarray:
    """The skinning weights of anny at each vertex of the template, ``(V, J)`` float64.

    Each vertex takes the weights of its point of anny's surface (the registration's
    barycentric coordinates, :func:`skinning_at`): which of anny's bones move it. Kept for
    the last :data:`BONES_KEPT` templates (an identity, its mirror image and the identity as
    given read the same ones).
    """
    face, bary = np.ascontiguousarray(template.from_face), np.ascontiguousarray(template.from_bary)
    key = (template.topology, hashlib.sha1(face.tobytes() + bary.tobytes()).hexdigest())
    if key not in _bones_kept:
        if len(_bones_kept) >= BONES_KEPT:
            _bones_kept.pop(next(iter(_bones_kept)))
        _bones_kept[key] = skinning_at(template.topology, template.anny_faces, face, bary)
    return _bones_kept[key]


_bones_kept: dict = {}  # (anny's topology, the map's points) -> (V, J)


def skinning_at(topology: str, faces, face, bary) -> np.ndarray:
    """The skinning weights of anny at points of its surface, ``(N, J)`` float64, rows summing to 1.

    Parameters
    ----------
    topology : str
        anny's topology whose surface the points are on.
    faces : array-like
        Its triangles ``(F, 3)``.
    face, bary : array-like
        The points: a face each ``(N,)`` and barycentric weights on its corners ``(N, 3)``.
    """
    from sst_core.body import get_body
    from sst_core.surface import interpolate

    body = get_body(topology)
    index = body.model.vertex_bone_indices.long()  # (A, K)
    weight = body.model.vertex_bone_weights.double()  # (A, K)
    dense = torch.zeros(len(index), body.n_bones, dtype=torch.float64)
    dense = dense.scatter_add_(1, index, weight).numpy()  # (A, J)
    bones = interpolate(dense, np.asarray(faces), np.asarray(face), np.asarray(bary))
    bones = np.clip(bones, 0.0, None)
    return bones / bones.sum(axis=1, keepdims=True)


def template_weights(template: TemplateMap, identity: torch.Tensor, faces) -> torch.Tensor:
    """The template's vertex weights ``(V,)`` from the first mesh of ``identity`` (B, V, 3).

    :meth:`~sst_core.register.TemplateMap.vertex_weights`, on the identity's device and in
    its dtype.
    """
    first = identity[0].detach().cpu().numpy()
    weights = template.vertex_weights(first, np.asarray(faces, dtype=np.int64))
    return torch.as_tensor(weights, dtype=identity.dtype, device=identity.device)


def rest_through_map(template: TemplateMap, frames: torch.Tensor, faces, weights):
    """The moving body's neutral mesh from ``frames`` ``(K, V, 3)`` through the map.

    The mean of the frames' neutral meshes whose fit is used (:func:`through_map`), in its
    canonical frame (``weights``), ``(V, 3)`` float64; None where no frame's fit is used.
    """
    faces = np.asarray(torch.as_tensor(faces).cpu(), dtype=np.int64)
    neutrals = through_map(template, frames.detach().cpu().numpy(), faces, every=False)
    if neutrals is None:
        return None
    mean = torch.as_tensor(neutrals, dtype=torch.float64).mean(dim=0, keepdim=True)
    return identity_frame(mean, weights).to_canonical(mean)[0].numpy()


def through_anny(stream, model, identity_vertices, frames, faces, batch_size, device, **options):
    """``stream`` (:func:`sst_core.transfer.transfer_stream`) run on anny's topology.

    anny is registered once to the identity (minutes, cached per template; the identity
    must stand in an A or T pose), every mesh is resampled onto anny's topology,
    transferred there by ``stream``, and mapped back.
    """
    if faces is None:
        raise ValueError("via_anny maps meshes by their surfaces: pass the meshes' faces")
    identity = np.asarray(identity_vertices, dtype=np.float32)
    faces = np.asarray(faces, dtype=np.int64)
    template = template_map(identity, faces)  # (A, 3) <-> (V, 3), cached per template
    resampled = (template.to_anny(np.asarray(f, dtype=np.float32), faces) for f in frames)
    outputs = stream(model, template.to_anny(identity, faces), resampled, batch_size, device,
                     template.anny_faces, **options)  # fmt: skip
    for out in outputs:
        yield template.from_anny(out)
