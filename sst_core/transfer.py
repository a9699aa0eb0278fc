"""Transfer an identity's body shape onto posed frames: the public inference API.

Meshes go into canonical frames before the network sees them and come back out of them
(:mod:`sst_core.frames`), so the output follows the posed frames wherever they stand and
whichever way they face, and the identity's own position and heading do not matter.

Any topology works, as long as the identity and the frames are *in correspondence*: the
same number of vertices, vertex ``i`` at the same place on the body in every mesh, and
the same faces. The shipped model was trained on anny's ``notoes`` topology (12,272
vertices); its layers work per vertex or over per-mesh means, and its geometric base
(:class:`~sst_core.rotation_transfer.RotationTransfer`) is factorised per topology, so
it also runs on anny's coarser topologies.

The identity's AdaIN modulations are computed once per sequence; frames stream through
the network in batches, so memory is bounded by the batch, not the sequence length.

Asked to (``mirror=True``, ``--mirror`` of the command lines, or a checkpoint exported
with ``--mirror-average``: the shipped one is not), the mirror images of the identity and
of each frame (:mod:`sst_core.symmetry`) run too and the two answers are averaged, on
anny's symmetric topologies, in twice the time; ``mirror=False`` runs the plain pass.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Iterable, Iterator

import numpy as np
import torch

from sst_core.checkpoint import load_pretrained, pretrained_path  # noqa: F401 (the API's)
from sst_core.foreign import (
    foreign_template,
    rest_through_map,
    template_bones,
    template_weights,
    through_anny,
    through_map,
)
from sst_core.frames import Frame, canonical_inputs, identity_frame, pose_frame
from sst_core.inference import NETWORK_VERTICES, NetworkSubset, fast_deform
from sst_core.model import Generator
from sst_core.register import TemplateMap
from sst_core.residual import BaseResidual
from sst_core.symmetry import mirror as mirror_image
from sst_core.symmetry import topology_mirror_map


def _device_of(model, device) -> torch.device:
    return torch.device(device) if device is not None else next(model.parameters()).device


def _faces_for(model, faces, device) -> torch.Tensor | None:
    """The faces a model's inputs need (``None`` for models that read no normals)."""
    if not model.config.normals:
        return None
    if faces is None:
        raise ValueError("this model reads vertex normals: pass the meshes' faces")
    return torch.as_tensor(np.asarray(faces), dtype=torch.int64, device=device)


@dataclasses.dataclass
class PreparedIdentity:
    """An identity ready for many frames: its canonical form and its modulations.

    Attributes
    ----------
    frame : Frame
        Its canonical frame.
    canonical : torch.Tensor
        Its vertices in that frame, ``(B, V, 3)``.
    style : list or None
        The generator's modulations (``model.style``); None where ``network`` holds them.
    faces : torch.Tensor or None
        Faces, when the model reads normals.
    mirrored : PreparedIdentity or None
        The identity's mirror image, prepared, where each frame is also run mirrored
        (:mod:`sst_core.symmetry`); None: the plain pass alone.
    twin : np.ndarray or None
        The topology's twin map, with ``mirrored``.
    network : NetworkSubset or None
        The vertices the network reads, on a mesh denser than
        :data:`~sst_core.inference.NETWORK_VERTICES`; None: all of them.
    weights, template : torch.Tensor, TemplateMap or None
        On a template that is not anny's (:mod:`sst_core.foreign`): each vertex's count in
        the canonical frames ``(V,)``, and anny registered to the template.
    as_given : PreparedIdentity or None
        Where the identity was de-posed through ``template`` (:attr:`deposed`): it prepared
        as given, which :func:`deform_world` reads where the moving body was not.
    """

    frame: Frame
    canonical: torch.Tensor  # (B, V, 3)
    style: list
    faces: torch.Tensor | None
    mirrored: "PreparedIdentity | None" = None
    twin: np.ndarray | None = None
    network: NetworkSubset | None = None
    weights: torch.Tensor | None = None
    template: TemplateMap | None = None
    as_given: "PreparedIdentity | None" = None

    @functools.cached_property
    def bones(self) -> np.ndarray | None:
        """The skinning weights of anny carried onto ``template`` ``(V, J)``, or None without one.

        A base that reads the identity's rotations reads them per bone from these
        (:func:`sst_core.foreign.template_bones`).
        """
        return None if self.template is None else template_bones(self.template)

    @property
    def deposed(self) -> bool:
        """Whether the identity was de-posed through its template's map."""
        return self.as_given is not None

    @property
    def n_vertices(self) -> int:
        """Vertices per mesh."""
        return self.canonical.shape[1]


def prepare_identity(
    model,
    identity: torch.Tensor,
    faces=None,
    neutral: bool = False,
    mirror: bool | None = None,
    fit: bool | None = None,
    network_vertices: int = NETWORK_VERTICES,
    template: TemplateMap | None = None,
) -> PreparedIdentity:
    """Canonical frame and modulations of identities ``(B, V, 3)`` (world coordinates).

    A model that reads a base de-poses an identity given in a pose of its own
    (:meth:`sst_core.residual.BaseResidual.depose`; one of anny's topologies by fitting
    anny to it, :mod:`sst_core.fitting`); ``neutral`` says the identity is
    known to be in the neutral pose already (anny's bodies as the explorer builds them),
    which saves that step's rotation transfer. ``mirror``: also prepare the identity's
    mirror image, so that :func:`deform_world` averages the plain and the mirrored
    answers (None: the model's ``mirror_average``), the image of the identity as
    de-posed, so that it is de-posed once; ignored on a topology with no
    twin map (:func:`sst_core.symmetry.topology_mirror_map`) or without faces.
    ``fit``: de-pose a posed identity of anny's topology by fitting anny (None: the
    model's ``fit_anny``, set from its checkpoint). ``network_vertices``: on a mesh of
    more vertices, a residual model's network reads only a spread subset of them
    (:class:`~sst_core.inference.NetworkSubset`), its style computed there alone.
    ``template``: anny registered to a template that is not anny's
    (:func:`sst_core.foreign.foreign_template`): the canonical frames are weighted, and
    with ``fit`` the identity is de-posed through the map (:func:`~sst_core.foreign.through_map`).
    """
    faces_t = _faces_for(model, faces, identity.device)
    given = identity
    if fit is None:
        fit = model.fit_anny
    weights, original, mapped = None, identity, False
    if template is not None:
        weights = template_weights(template, identity, faces)
        if model.reads_base and fit and not neutral:
            neutrals = through_map(template, identity.detach().cpu().numpy(), faces)
            if neutrals is not None:
                identity = torch.as_tensor(neutrals, dtype=identity.dtype, device=identity.device)
                given, neutral, mapped = identity, True, True
    if model.reads_base and not neutral:
        identity = model.depose(identity, faces_t, fit=fit, learnt=deposer_run(model))
        given, neutral = identity, True  # the mirror image is the de-posed one's
    frame = identity_frame(identity, weights)
    inputs = canonical_inputs(identity, frame, faces_t)  # (B, V, C_in)
    network = NetworkSubset.build(model, faces_t, inputs, network_vertices)
    style = None if network is not None else model.style(inputs)  # else the subset's own
    prepared = PreparedIdentity(
        frame, inputs[..., :3], style, faces_t, network=network, weights=weights,
        template=template,
    )  # fmt: skip
    if mapped:
        prepared.as_given = prepare_identity(
            model, original, faces, neutral=False, mirror=mirror, fit=False,
            network_vertices=network_vertices, template=template,
        )  # fmt: skip
    if model.mirror_average if mirror is None else mirror:
        twin, n = None, given.shape[1]
        if faces_t is not None:
            faces_np = faces_t.cpu().numpy()
            reference = model.reference_for(faces_np, n)
            twin = topology_mirror_map(faces_np, n, reference)
        if twin is not None:
            image = mirror_image(given, twin)
            prepared.mirrored = prepare_identity(
                model, image, faces, neutral, False, fit, network_vertices, template
            )
            prepared.twin = twin
    return prepared


def deposer_run(model, network_vertices: int = NETWORK_VERTICES) -> Callable | None:
    """A model's de-poser network as the function its de-posing steps are given, or None.

    ``run(ring (B, V, 3), faces, reference (V, 3)) -> (B, V, 3)``: the de-poser reads each
    ring as its identity (as neutral: it was trained on meshes as
    :meth:`~sst_core.residual.BaseResidual.depose` leaves them) and the reference body as
    its pose, and answers the rings' builds in the reference's pose. ``network_vertices``:
    as :func:`prepare_identity`'s (training passes fewer than a mesh has: its batches
    de-pose half their identities, and the de-poser is their cost).
    """
    deposer = getattr(model, "deposer", None)
    if deposer is None:
        return None

    def run(ring: torch.Tensor, faces, reference) -> torch.Tensor:
        pose = torch.tensor(np.asarray(reference), dtype=ring.dtype, device=ring.device)
        pose = pose[None].expand(len(ring), -1, -1)
        prepared = prepare_identity(
            deposer, ring, faces, neutral=True, network_vertices=network_vertices
        )
        return deform_world(deposer, pose, prepared)

    return run


@dataclasses.dataclass
class PreparedSource:
    """The moving body of a sequence, prepared once: its own mesh in the neutral pose.

    Attributes
    ----------
    rest : numpy.ndarray or None
        The body's neutral mesh in its canonical frame, ``(V, 3)`` float64, which every
        frame's base reads its rotations from; None: the base reads them from the
        identity (a model whose base does, or a topology with no reference body).
    mirrored : PreparedSource or None
        The mirror image's, where the identity was prepared with its mirror image.
    """

    rest: np.ndarray | None  # (V, 3)
    mirrored: "PreparedSource | None" = None

    def rests(self, n: int) -> np.ndarray | None:
        """``rest`` for a batch of ``n`` frames, ``(n, V, 3)`` (a view), or None."""
        return None if self.rest is None else np.broadcast_to(self.rest, (n, *self.rest.shape))


def prepare_source(
    model, frames: torch.Tensor, prepared: PreparedIdentity, fit: bool | None = None
) -> PreparedSource:
    """Estimate the moving body's neutral mesh once, from some of its frames.

    Every frame of a sequence shows one body, so what its base needs of that body (the
    mesh its rotations are read from, :meth:`sst_core.residual.BaseResidual.source_rest`)
    is worked out once, from ``frames`` (frame 0, or a few frames, averaged), and every
    frame then costs little more than the network. A frame's output then depends on the
    sequence's body and on the frame alone, not on which frames were computed before.

    Parameters
    ----------
    model : Generator
        A loaded model.
    frames : torch.Tensor
        A few frames of the moving body, world coordinates, ``(K, V, 3)``.
    prepared : PreparedIdentity
        The identity, prepared (:func:`prepare_identity`): its faces and mirror image.
    fit : bool, optional
        Fit anny to the frames where the model's base reads fitted poses and the topology
        is one of anny's (seconds, once), or, on a template registered to anny whose
        identity was de-posed through the map, through that map (:mod:`sst_core.foreign`);
        False: the learnt de-poser. None: the model's ``fit_anny``.
    """
    if not model.reads_base or model.config.base_rotations == "identity":
        return PreparedSource(None)
    if fit is None:
        fit = model.fit_anny
    frames = frames.detach().cpu().double()
    weights = None if prepared.weights is None else prepared.weights.cpu().double()
    canonical = identity_frame(frames, weights).to_canonical(frames).numpy()  # (K, V, 3)
    rest = model.source_rest(canonical, prepared.faces, fit=fit, learnt=deposer_run(model))
    if rest is None and prepared.deposed and fit:  # a foreign template, through its map
        rest = rest_through_map(prepared.template, frames, prepared.faces, weights)
    source = PreparedSource(rest)
    if prepared.mirrored is not None and source.rest is not None:
        image = mirror_image(torch.as_tensor(source.rest)[None], prepared.twin)  # (1, V, 3)
        source.mirrored = PreparedSource(identity_frame(image).to_canonical(image)[0].numpy())
    return source


def deform_world(
    model, pose: torch.Tensor, prepared: PreparedIdentity, source: PreparedSource | None = None
) -> torch.Tensor:
    """Posed frames ``(B, V, 3)`` in world coordinates -> outputs ``(B, V, 3)`` beside them.

    ``source``: the moving body, prepared once for its sequence (:func:`prepare_source`);
    None: each frame's base de-poses that frame on its own (the per-frame path, for frames
    of different bodies: :meth:`sst_core.residual.BaseResidual.deposed_pose`).
    """
    if prepared.deposed and (source is None or source.rest is None):
        prepared = prepared.as_given  # the base reads the identity's own rotations
    if pose.shape[1] != prepared.n_vertices:
        raise ValueError(
            f"frames have {pose.shape[1]:,} vertices, the identity {prepared.n_vertices:,}"
        )
    frame = pose_frame(pose, prepared.canonical, prepared.weights)
    inputs = canonical_inputs(pose, frame, prepared.faces)
    if model.reads_base:
        if source is None:  # each frame de-posed on its own
            learnt = deposer_run(model)
            inputs = model.with_base(
                inputs, prepared.canonical, prepared.faces, learnt=learnt, bones=prepared.bones
            )
        else:
            rest = source.rests(len(pose))
            inputs = model.with_base(
                inputs, prepared.canonical, prepared.faces, rest=rest, bones=prepared.bones
            )
    # the fused path computes exactly the deform of the paper's Generator and of the
    # shipped BaseResidual (tested to 1e-5 m), without autograd; other subclasses that
    # override deform (the absolute-output ablation) take their own
    if prepared.network is not None:  # a dense mesh: the network on a subset, no gradient
        out = prepared.network.deform(model, inputs)
    elif type(model) in (Generator, BaseResidual) and not torch.is_grad_enabled():
        out = fast_deform(model, inputs, prepared.style)
    else:
        out = model.deform(inputs, prepared.style)
    if model.reads_base:
        out = model.smooth_correction(out, inputs, prepared.faces)
    out = frame.to_world(out.to(pose.dtype))
    if prepared.mirrored is None:
        return out
    # the mirror image's answer, mirrored back: the same body, an error partly its own
    mirrored = None if source is None else source.mirrored
    other = deform_world(model, mirror_image(pose, prepared.twin), prepared.mirrored, mirrored)
    return 0.5 * (out + mirror_image(other, prepared.twin))


def run_model(
    model,
    pose: torch.Tensor,
    identity: torch.Tensor,
    faces=None,
    neutral: bool = False,
    mirror: bool | None = None,
) -> torch.Tensor:
    """One output per (pose, identity) pair, world coordinates in and out, ``(B, V, 3)``.

    ``neutral``: the identities are known to be in the neutral pose; ``mirror``: average
    with the mirror images' answers (None: the model's own setting; :func:`prepare_identity`).
    """
    return deform_world(model, pose, prepare_identity(model, identity, faces, neutral, mirror))


@torch.no_grad()
def transfer_stream(
    model: Generator,
    identity_vertices,
    frames: Iterable,
    batch_size: int = 8,
    device=None,
    faces=None,
    *,
    per_frame: bool = False,
    source_frames: int = 1,
    fit: bool | None = None,
    mirror: bool | None = None,
    via_anny: bool = False,
    register: bool = False,
) -> Iterator[np.ndarray]:
    """Yield one ``(V, 3)`` output per ``(V, 3)`` input frame, in order.

    The frames are one body moving: the identity is prepared once and so is the moving
    body (:func:`prepare_source`, from the first ``source_frames`` frames), so that each
    further frame costs little more than the network.

    Parameters
    ----------
    model : Generator
        A loaded model (:func:`load_pretrained`, :func:`load_checkpoint`).
    identity_vertices : array-like
        The target identity, ``(V, 3)`` metres, Z up, anywhere, facing anywhere.
    frames : iterable of array-like
        Posed frames ``(V, 3)`` in correspondence with the identity; read lazily,
        ``batch_size`` at a time.
    batch_size : int
        Frames per forward pass.
    device : str or torch.device, optional
        Where to run; defaults to the model's device.
    faces : array-like, optional
        ``(F, 3)`` triangles shared by every mesh; needed by models that read normals.
    per_frame : bool
        The frames are of different bodies: de-pose each on its own (seconds a frame
        where the model fits anny), not the sequence's body once.
    source_frames : int
        How many of the first frames the moving body is estimated from (averaged).
    fit : bool, optional
        Fit anny to a posed identity and to the moving body, where the topology is
        anny's (seconds, once each); False: the learnt de-poser. None: the checkpoint's
        setting.
    mirror : bool, optional
        Also run the mirror images and average (twice the time); None: the checkpoint's
        setting.
    via_anny : bool
        Meshes of a template that is not anny's are resampled onto anny's topology,
        transferred there and mapped back (:func:`sst_core.foreign.through_anny`).
    register : bool
        On a template that is not anny's, register anny to the identity once (cached) and
        read the meshes through it, on the template (:mod:`sst_core.foreign`); False: every
        vertex counts once, and the base reads the identity's rotations.
    """
    if via_anny:
        yield from through_anny(transfer_stream, model, identity_vertices, frames, faces,
                                batch_size, device, per_frame=per_frame,
                                source_frames=source_frames, fit=fit, mirror=mirror)  # fmt: skip
        return
    if batch_size < 1:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    if source_frames < 1:
        raise ValueError(f"source_frames must be positive, got {source_frames}")
    device = _device_of(model, device)
    model = model.to(device).eval()
    identity = torch.as_tensor(np.asarray(identity_vertices, dtype=np.float32), device=device)
    template = foreign_template(identity_vertices, faces) if register else None
    prepared = prepare_identity(
        model, identity[None], faces, mirror=mirror, fit=fit, template=template
    )
    source = None  # the moving body, prepared from the first batch (not per_frame)
    for chunk in _batches(frames, batch_size, source_frames):
        pose = torch.as_tensor(np.stack(chunk), device=device)  # (b, V, 3)
        if source is None and not per_frame:
            source = prepare_source(model, pose[:source_frames], prepared, fit=fit)
        yield from deform_world(model, pose, prepared, source).cpu().numpy()


def _batches(frames: Iterable, size: int, first: int) -> Iterator[list]:
    """``frames`` read lazily, ``size`` at a time; the first batch at least ``first``."""
    pending, want = [], max(size, first)
    for frame in frames:
        pending.append(np.asarray(frame, dtype=np.float32))
        if len(pending) == want:
            yield pending
            pending, want = [], size
    if pending:
        yield pending


def transfer(
    model: Generator,
    identity_vertices,
    pose_vertices,
    batch_size: int = 8,
    device=None,
    progress: Callable[[int], None] | None = None,
    faces=None,
    **options,
) -> np.ndarray:
    """Give posed frames the identity's body shape.

    The frames are one body moving, prepared once (:func:`transfer_stream`, whose keyword
    options ``per_frame``, ``source_frames``, ``fit`` and ``mirror`` it takes).

    Parameters
    ----------
    model : Generator
        A loaded model.
    identity_vertices : array-like
        ``(V, 3)`` metres, Z up.
    pose_vertices : array-like
        ``(T, V, 3)`` (or ``(V, 3)`` for one frame) in correspondence with the identity.
    batch_size : int
        Frames per forward pass.
    device : str or torch.device, optional
        Where to run.
    progress : callable, optional
        Called with the number of frames done after each frame.
    faces : array-like, optional
        ``(F, 3)`` triangles shared by every mesh; needed by models that read normals.

    Returns
    -------
    numpy.ndarray
        ``(T, V, 3)`` float32 (``(V, 3)`` for a single frame).

    Examples
    --------
    >>> model = load_pretrained()                             # doctest: +SKIP
    >>> out = transfer(model, identity, frames, faces=faces)  # doctest: +SKIP
    """
    poses = np.asarray(pose_vertices, dtype=np.float32)
    single = poses.ndim == 2
    poses = poses[None] if single else poses
    if poses.ndim != 3 or poses.shape[-1] != 3:
        raise ValueError(f"pose_vertices must be (T, V, 3), got {poses.shape}")
    out = np.empty_like(poses)
    stream = transfer_stream(model, identity_vertices, poses, batch_size, device, faces, **options)
    for t, frame in enumerate(stream):
        out[t] = frame
        if progress is not None:
            progress(t + 1)
    return out[0] if single else out
