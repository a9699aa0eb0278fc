"""De-posing: a posed body turned into its own build in the neutral pose.

:class:`sst_core.residual.BaseResidual` reads its identity in the neutral pose, and its
base reads the posed body's rotations from that body's own neutral mesh
(``ModelConfig.base_rotations``). Both meshes come from here: by rotation transfer onto
anny's reference body, by fitting anny (:mod:`sst_core.fitting`, on anny's 12,272-vertex
topology), or by the de-poser network, which this module is *given* as a function
(``learnt``, :func:`sst_core.transfer.deposer_run`) and never runs itself. The methods are
a mixin of :class:`~sst_core.residual.BaseResidual` (they read its ``config``,
``transfer_for``, ``reference`` and ``deposer``); the per-pose cache of de-posed meshes is
theirs.
"""

from __future__ import annotations

import collections
import itertools
import threading

import numpy as np
import torch

from sst_core.frames import Frame, identity_frame
from sst_core.metrics import rmse
from sst_core.topology import anny_reference, anny_topology, faces_digest

# an identity this far (RMSE) from its de-posed mesh is read as it is, this far de-posed
DEPOSE_FROM_M, DEPOSE_FULL_M = 0.06, 0.09
# a posed identity of anny's topology that anny fits to within this (RMS) is de-posed by
# the fit (:mod:`sst_core.fitting`); one fitted worse goes to the learnt de-poser
FIT_MAX_RMS_M = 0.02
FIT_QUANTUM_M = 1e-5  # a fitted mesh's canonical vertices are rounded to this first
# a pose within this (RMS, canonical frames) of the last pose fitted starts from its fit
# (a sequence's next frame: sst_core.fitting.fit_anny's start); a start that ends worse
# than WARM_WORSE times its own error (and over WARM_FLOOR_M) is fitted again from scratch
WARM_FROM_M, WARM_WORSE, WARM_FLOOR_M = 0.05, 2.0, 0.003
DEPOSED_CACHE = 128  # de-posed poses kept by BaseResidual.deposed_pose (300 KB each here)
# a pose is found again among them where its canonical vertices (_pose_signature) are
# all this close to a kept one's; the first SIGNATURE_VERTICES are compared first
SIGNATURE_VERTICES, SAME_POSE_M = 64, 1e-6


def _pose_signature(pose: np.ndarray) -> np.ndarray:
    """A mesh ``(V, 3)`` in its canonical frame, float32.

    The same, to rounding error (nanometres), wherever the mesh stands and whichever way
    it faces. Two are compared within :data:`SAME_POSE_M` (:meth:`BaseResidual._kept_pose`),
    not hashed: a digest of rounded coordinates changes whenever one coordinate of the
    thousands lies at a rounding boundary.
    """
    mesh = torch.as_tensor(pose)[None]
    return identity_frame(mesh).to_canonical(mesh)[0].numpy().astype(np.float32)


def _same_pose(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two :func:`_pose_signature` are of one pose, within :data:`SAME_POSE_M`."""
    if a.shape != b.shape:
        return False
    if np.abs(a[:SIGNATURE_VERTICES] - b[:SIGNATURE_VERTICES]).max() > SAME_POSE_M:
        return False  # most poses are told apart by their first vertices
    return bool(np.abs(a - b).max() <= SAME_POSE_M)


class Deposing:
    """The de-posing steps of a :class:`~sst_core.residual.BaseResidual` (module docstring)."""

    def _init_deposing(self) -> None:
        self._deposed: collections.OrderedDict = collections.OrderedDict()  # deposed_pose
        self._deposed_keys = itertools.count()
        self._deposed_lock = threading.Lock()
        self._last_fit = None  # (canonical pose, AnnyFit): the start of the next (_fit_poses)

    def deposed_pose(self, pose: np.ndarray, faces, learnt=None) -> np.ndarray | None:
        """Canonical poses ``(B, V, 3)`` turned into the reference's neutral pose (or None).

        The posed body keeps its own build, so the rotations from these meshes' 1-rings
        to the pose's are the pose's alone (``ModelConfig.base_rotations`` ``"pose"``, or
        ``"learnt"``: de-posed further by the :attr:`deposer`, :meth:`_depose_poses`).
        The reference is taken into its canonical frame, the frame the identity is read
        in, so that both are turned alike. None for a topology with no known reference:
        the base then reads its rotations from the identity.

        The result does not depend on where the pose stands or which way it faces (the
        transfer reads rotations and edges alike), so it is kept for the last
        :data:`DEPOSED_CACHE` poses, found again by the pose's vertices in a frame of its
        own (:func:`_pose_signature`): the explorer runs the same frames again for every
        new identity. In training mode nothing is kept across calls (every batch draws
        poses of its own), but a pose given to several pairs of a batch
        is de-posed once for all of them.
        """
        found = self._canonical_reference(faces, pose.shape[1])
        if found is None:
            return None
        faces_np, ref, transfer = found
        signatures = [_pose_signature(p) for p in pose]
        if self.training:  # each batch draws poses of its own: nothing to keep
            first = []  # the first row with each row's pose
            for b, signature in enumerate(signatures):
                rows = dict.fromkeys(first)  # the rows seen so far with a pose of their own
                first.append(next((a for a in rows if _same_pose(signatures[a], signature)), b))
            rows = list(dict.fromkeys(first))
            deposed = self._depose_poses(pose[rows], ref, transfer, faces_np, learnt=learnt)
            return deposed[[rows.index(a) for a in first]]  # (B, V, 3)
        with self._deposed_lock:  # training draws its next batch in a second thread
            keys = [self._kept_pose(signature) for signature in signatures]
            missing = [b for b, key in enumerate(keys) if key is None]
            if missing:
                rows = self._depose_poses(pose[missing], ref, transfer, faces_np, learnt=learnt)
                for b, mesh in zip(missing, rows):
                    keys[b] = self._keep(signatures[b], mesh)
            out = []
            for key in keys:
                self._deposed.move_to_end(key)
                out.append(self._deposed[key][1])
            self._evict()
        return np.stack(out)  # (B, V, 3)

    def _canonical_reference(self, faces, n_vertices: int) -> tuple | None:
        """``(faces (F, 3), reference (1, V, 3) in its canonical frame, RotationTransfer)``.

        None for a topology with no known reference body (:meth:`reference_for`).
        """
        faces_np = faces.detach().cpu().numpy() if torch.is_tensor(faces) else np.asarray(faces)
        reference = self.reference_for(faces_np, n_vertices)
        if reference is None:
            return None
        ref = torch.as_tensor(np.asarray(reference, dtype=np.float64))[None]  # (1, V, 3)
        ref = identity_frame(ref).to_canonical(ref).numpy()
        return faces_np, ref, self.transfer_for(torch.as_tensor(faces_np), n_vertices)

    def _keep(self, signature: np.ndarray, mesh: np.ndarray, key: int | None = None) -> int:
        """Keep ``mesh`` as the de-posed pose of ``signature`` (under ``key``); its key."""
        key = next(self._deposed_keys) if key is None else key
        self._deposed[key] = (signature, mesh)
        self._deposed.move_to_end(key)
        return key

    def _evict(self) -> None:
        """Drop the least recently used kept poses past :data:`DEPOSED_CACHE`."""
        while len(self._deposed) > DEPOSED_CACHE:
            self._deposed.popitem(last=False)

    def _depose_poses(
        self,
        pose: np.ndarray,
        ref: np.ndarray,
        transfer,
        faces,
        fit: bool | None = None,
        learnt=None,
    ) -> np.ndarray:
        """Canonical poses ``(B, V, 3)`` de-posed onto the canonical reference ``ref``.

        ``"pose"``: by the rotation transfer alone. ``"learnt"``: by :meth:`depose`, with
        its :attr:`deposer` (the rotation transfer, then the network trained to de-pose,
        which keeps the body's lengths better: ``docs/training/README.md``), taken into
        its own canonical frame, the frame the identity is read in; ``depose`` runs the
        same rotation transfer itself, so ``ref`` and ``transfer`` serve ``"pose"`` only.

        ``"fitted"``: by fitting anny to each pose (:func:`sst_core.fitting.fit_anny`, on
        the pose's own canonical vertices rounded to :data:`FIT_QUANTUM_M`, so a pose
        moved or turned gives the same mesh), where :attr:`fit_anny` is set, the topology
        is one of anny's that can be fitted and the fit comes within
        :data:`FIT_MAX_RMS_M`; the rest as ``"learnt"``. Such a model was trained on the
        corpus's true neutral meshes of its poses (:meth:`with_base`'s ``rest``), for
        which the fit stands in: within a millimetre or two on bodies without garments.
        """
        mode = self.config.base_rotations
        if mode not in ("learnt", "fitted"):
            return transfer(pose, np.broadcast_to(ref, pose.shape))
        if self.deposer is None:
            raise ValueError(
                f"base_rotations {mode!r} de-poses the pose by a de-poser: none is attached"
            )
        out = np.empty(pose.shape, dtype=np.float64)
        rest = list(range(len(pose)))
        if mode == "fitted" and (self.fit_anny if fit is None else fit):
            # a sequence's body is fitted from scratch (fit given, source_rest), so that
            # it does not depend on what the process fitted before; a per-frame caller
            # (fit None) starts each frame from the last one's fit
            rest = self._fit_poses(pose, faces, out, warm=fit is None)
        if rest:
            given = torch.as_tensor(pose[rest], dtype=torch.float32)
            mesh = self.depose(given, torch.as_tensor(faces), ramp=False, learnt=learnt)
            out[rest] = identity_frame(mesh).to_canonical(mesh).double().numpy()
        return out

    def _fit_poses(self, pose: np.ndarray, faces, out: np.ndarray, warm: bool = True) -> list:
        """Fit anny to the poses ``(B, V, 3)`` into ``out``; the rows it could not fit.

        ``warm``: a pose near the last one fitted starts from its fit (a sequence's frames
        one by one); False: every pose is fitted from scratch.
        """
        topology = anny_topology(faces_digest(faces), pose.shape[1])
        if topology is None:
            return list(range(len(pose)))
        from sst_core.fitting import can_fit, fit_anny  # it builds anny: lazily

        if not can_fit(topology):
            return list(range(len(pose)))
        left = []
        for row, mesh in enumerate(pose):
            canonical = _pose_signature(mesh.astype(np.float64)).astype(np.float64)
            canonical = np.round(canonical / FIT_QUANTUM_M).astype(np.float32) * FIT_QUANTUM_M
            start = None
            if warm and self._last_fit is not None and self._last_fit[0].shape == canonical.shape:
                near = np.sqrt(((self._last_fit[0] - canonical) ** 2).sum(-1).mean())
                start = self._last_fit[1] if near <= WARM_FROM_M else None
            result = fit_anny(canonical, topology, start=start)
            if start is not None and result.rms_m > max(WARM_WORSE * start.rms_m, WARM_FLOOR_M):
                result = fit_anny(canonical, topology)  # the start led it astray
            if warm:
                self._last_fit = (canonical, result)
            if result.rms_m > FIT_MAX_RMS_M:
                left.append(row)
                continue
            neutral = torch.as_tensor(result.neutral, dtype=torch.float64)[None]
            out[row] = identity_frame(neutral).to_canonical(neutral)[0].numpy()
        return left

    def keep_deposed(self, pose, rest) -> None:
        """Keep ``rest`` ``(B, V, 3)`` as the de-posed meshes of ``pose`` ``(B, V, 3)``.

        :meth:`deposed_pose` then answers them for these poses, wherever they stand,
        without de-posing: a trainer validating a ``"fitted"`` model gives the corpus's
        true neutral meshes, which it was trained on, in place of seconds-long fits.
        """
        pose = torch.as_tensor(pose).detach().cpu().double().numpy()
        rest = torch.as_tensor(rest).detach().cpu().double()
        rest = identity_frame(rest).to_canonical(rest).numpy()
        with self._deposed_lock:
            for p, r in zip(pose, rest):
                signature = _pose_signature(p)
                self._keep(signature, r, self._kept_pose(signature))
            self._evict()

    @torch.no_grad()
    def source_rest(
        self, pose: np.ndarray, faces, fit: bool = True, learnt=None
    ) -> np.ndarray | None:
        """The moving body's own mesh in the neutral pose, estimated from some of its frames.

        A sequence has one body, so its neutral mesh, which the base reads its rotations
        from (``base_rotations`` ``"pose"``, ``"learnt"``, ``"fitted"``), is the same in
        every frame: it is estimated once, from the frames given (frame 0 of a sequence,
        or a few frames, whose estimates are averaged), and every frame's base reads it
        (:meth:`with_base`'s ``rest``, :class:`sst_core.transfer.PreparedSource`).
        Unlike :meth:`deposed_pose`, nothing is kept or warm-started: the same frames
        give the same mesh whatever was computed before.

        Parameters
        ----------
        pose : numpy.ndarray
            Frames of one body, each in a canonical frame, ``(K, V, 3)``.
        faces : array-like
            ``(F, 3)`` int64.
        fit : bool
            With ``base_rotations`` ``"fitted"``: fit anny to the frames where the
            topology allows; False: the learnt de-poser (milliseconds against seconds).
        learnt : callable, optional
            The :attr:`deposer` network, run (:meth:`depose`'s ``learnt``).

        Returns
        -------
        numpy.ndarray or None
            ``(V, 3)`` float64 in its own canonical frame; None where the base reads its
            rotations from the identity (``"identity"``, or a topology with no reference).
        """
        if self.config.base_rotations == "identity":
            return None
        found = self._canonical_reference(faces, pose.shape[1])
        if found is None:
            return None
        faces_np, ref, transfer = found
        rests = torch.as_tensor(
            self._depose_poses(
                np.asarray(pose, dtype=np.float64), ref, transfer, faces_np, fit, learnt
            )
        )  # (K, V, 3), each in its own canonical frame
        mean = rests.mean(dim=0, keepdim=True)  # (1, V, 3)
        return identity_frame(mean).to_canonical(mean)[0].numpy()

    def _kept_pose(self, signature: np.ndarray) -> int | None:
        """The key of the kept de-posed pose with this :func:`_pose_signature`, or None."""
        for key, (kept, _) in self._deposed.items():
            if _same_pose(kept, signature):
                return key
        return None

    def reference_for(self, faces, n_vertices: int) -> np.ndarray | None:
        """The neutral reference body of a topology: the checkpoint's, else anny's, else None."""
        digest = faces_digest(faces)
        if self.reference is not None and self.reference[1].shape[0] == n_vertices:
            if self.reference[0] == digest:
                return self.reference[1]
        return anny_reference(digest, n_vertices)

    @torch.no_grad()
    def depose(
        self, identity: torch.Tensor, faces, ramp: bool = True, fit: bool = False, learnt=None
    ) -> torch.Tensor:
        """Identity meshes ``(B, V, 3)`` turned into the neutral pose, where one is known.

        An identity given in a pose of its own (the paper's identity mesh comes with
        one) is turned into the reference body's neutral pose by the same rotation
        transfer as the base: its edges turned by the 1-ring rotations from it to the
        reference, integrated. The network then reads every identity in the pose most
        of its training identities had, and the base starts from it too. Only the
        reference's pose matters, not its build. For a topology with no known
        reference (neither the checkpoint's nor one of anny's) the identity is used as
        given.

        With a :attr:`deposer` (a network trained on the corpus's posed bodies and their
        neutral meshes, ``sst-train --task depose``), an identity found to be posed (by
        the ramp below) is de-posed by it instead: it is run with the identity as its
        identity and the reference body as its pose, and answers the identity's build
        in the neutral pose. Neutral identities never reach it.

        A mesh already in the neutral pose would only lose detail (the transfer's
        artefacts, worst on garments), so the de-posed mesh is used in proportion to how
        far it is from the given one (RMSE in their canonical frames): not at all below
        :data:`DEPOSE_FROM_M`, fully above :data:`DEPOSE_FULL_M`, blended between. On the
        corpus the neutral identities are 4 to 58 mm from their de-posed meshes and the
        posed ones 91 to 572 mm (``docs/training/README.md``). ``ramp=False`` de-poses
        every mesh fully, however close to the neutral pose: the base's rotations are
        read from it (:meth:`_depose_poses`), and a pose 50 mm from the neutral one taken
        as neutral would give the base no rotation at all.

        ``fit``: a posed identity of one of anny's topologies is de-posed by fitting anny
        to it and undoing the fitted skinning (:func:`sst_core.fitting.fit_anny`: within
        a millimetre or two of the true neutral mesh on the corpus's posed unseen
        identities, against about 10 for the learnt de-poser), where the fit comes within
        :data:`FIT_MAX_RMS_M` of the mesh; the rest go on as above. It takes seconds a
        mesh, so inference asks for it where :attr:`fit_anny` says so, once per identity
        (:func:`sst_core.transfer.prepare_identity`), and training does not. The base's
        poses are fitted only by a model trained for it (``base_rotations`` ``"fitted"``,
        :meth:`_depose_poses`): a network trained on the de-poser's poses reads fitted
        ones worse on keyframed motions (``docs/training/README.md``).

        ``learnt``: the :attr:`deposer` network as a function ``learnt(ring (B, V, 3),
        faces, reference (V, 3)) -> (B, V, 3)``, which answers the rings' builds in the
        reference's pose; this module runs no network but its own, so the caller that
        runs networks (:func:`sst_core.transfer.deposer_run`) gives it. Needed only by a
        model with a de-poser, for identities found to be posed.
        """
        faces = torch.as_tensor(faces, dtype=torch.int64)
        reference = self.reference_for(faces.cpu().numpy(), identity.shape[1])
        if reference is None:
            return identity
        transfer = self.transfer_for(faces, identity.shape[1])
        ref = np.broadcast_to(np.asarray(reference, dtype=np.float64), identity.shape)
        given = identity.detach().cpu().double()  # (B, V, 3)
        deposed = torch.as_tensor(transfer(given.numpy(), ref))  # (B, V, 3)
        given_frame = identity_frame(given)

        def onto_given(mesh, rows=slice(None)):  # moved rigidly through the canonical frames
            frame = Frame(given_frame.rotation[rows], given_frame.centre[rows])
            return frame.to_world(identity_frame(mesh).to_canonical(mesh))

        deposed = onto_given(deposed)
        if ramp:
            distance = torch.as_tensor(rmse(deposed, given))  # (B,)
            weight = ((distance - DEPOSE_FROM_M) / (DEPOSE_FULL_M - DEPOSE_FROM_M)).clamp(0, 1)
        else:
            weight = torch.ones(len(given), dtype=given.dtype)
        posed = torch.nonzero(weight > 0)[:, 0]
        topology = None
        if fit and len(posed):
            topology = anny_topology(faces_digest(faces.cpu().numpy()), identity.shape[1])
        if topology is not None:
            from sst_core.fitting import can_fit, fit_anny_kept  # it builds anny: lazily

            fitted = []
            for row in posed.tolist() if can_fit(topology) else []:
                # fitted in the mesh's canonical frame, rounded to FIT_QUANTUM_M: the same
                # mesh moved or turned gives the same bytes, so the same fit (kept once)
                frame = Frame(given_frame.rotation[[row]], given_frame.centre[[row]])
                canonical = frame.to_canonical(given[[row]])[0].numpy()
                canonical = np.round(canonical / FIT_QUANTUM_M) * FIT_QUANTUM_M
                result = fit_anny_kept(canonical.astype(np.float32), topology)
                if result.rms_m <= FIT_MAX_RMS_M:
                    mesh = torch.as_tensor(result.neutral, dtype=given.dtype)[None]
                    deposed[row] = onto_given(mesh, [row])[0]
                    weight[row] = 1.0  # the fit keeps what a neutral mesh has: no blend
                    fitted.append(row)
            posed = torch.as_tensor([row for row in posed.tolist() if row not in fitted])
        out = given + weight[:, None, None] * (deposed - given)
        if self.deposer is not None and len(posed):  # neutral identities skip the network
            if learnt is None:
                raise ValueError(
                    "this model de-poses by its de-poser network: pass learnt "
                    "(sst_core.transfer runs it)"
                )
            # the de-poser reads an identity as this method leaves it (its own depose, the
            # same computation, is how it was trained), so it is given as neutral
            ring = out[posed].to(dtype=identity.dtype, device=identity.device)
            learnt_mesh = learnt(ring, faces.to(identity.device), reference).cpu().double()
            deposed[posed] = onto_given(learnt_mesh, posed)
            out = given + weight[:, None, None] * (deposed - given)
        return out.to(dtype=identity.dtype, device=identity.device)
