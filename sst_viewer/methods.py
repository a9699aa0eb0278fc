"""The methods the explorer compares: ``NAME=CHECKPOINT`` or ``NAME=DIR``.

A checkpoint is a model run here (cached per frame); a folder holds meshes another tool
produced, named as the input frames.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from sst_core.errors import InputError
from sst_viewer.frames.cache import FrameCache, frame_digest
from sst_viewer.frames.compute import MethodTrack, model_frames, output_folder_frames
from sst_viewer.loader import Inputs, in_z_up

DEFAULT_NAME = "sst"
NAME_PATTERN = r"[A-Za-z0-9_.+-]{1,24}"


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """One method to show.

    Attributes
    ----------
    name : str
        Panel title and legend entry.
    checkpoint : Path or None
        A model checkpoint; ``None`` with ``folder`` ``None`` is the shipped model.
    folder : Path or None
        Precomputed output meshes.
    mirror : bool
        For a model: average each answer with its mirror image's
        (:mod:`sst_core.symmetry`; ``sst-view --mirror``), whatever its checkpoint says.
    fit : bool
        For a model that de-poses: fit anny to a posed identity of its topology, and to
        each frame where its base reads fitted poses
        (:attr:`sst_core.residual.BaseResidual.fit_anny`); False (``sst-view --no-fit``):
        the learnt de-poser, faster and less accurate.
    register : bool
        For a model on a template that is not anny's: read the meshes' canonical frames
        with the weights of a registration of anny to the identity (minutes once per
        template, cached; :func:`sst_core.foreign.foreign_template`); False
        (``sst-view --no-register``): every vertex counts once.
    """

    name: str
    checkpoint: Path | None = None
    folder: Path | None = None
    mirror: bool = False
    fit: bool = True
    register: bool = True

    @staticmethod
    def parse(text: str, kind: str) -> "MethodSpec":
        """``NAME=PATH`` of ``--method`` (``kind="checkpoint"``) or ``--output`` (``"folder"``).

        Examples
        --------
        >>> MethodSpec.parse("npt=runs/npt/last.pt", "checkpoint").checkpoint
        PosixPath('runs/npt/last.pt')
        """
        name, sep, path = text.partition("=")
        flag = "--method" if kind == "checkpoint" else "--output"
        if not sep or not path or not re.fullmatch(NAME_PATTERN, name):
            raise InputError(None, f"{flag} expects NAME=PATH (NAME of letters, digits, "
                                   f"_.+-, at most 24), got {text!r}")
        return MethodSpec(name, **{kind: Path(path)})

    @property
    def source(self) -> str:
        """Where its output comes from, for the legend."""
        if self.folder is not None:
            return str(self.folder)
        return str(self.checkpoint) if self.checkpoint else "shipped model"


def _foreign(faces, n_vertices: int) -> bool:
    """Whether meshes of ``faces`` are of a template that is not one of anny's."""
    from sst_core.topology import anny_reference, faces_digest

    return anny_reference(faces_digest(faces), n_vertices) is None


def load_model(checkpoint=None):
    """The model of ``checkpoint``, else the shipped one."""
    from sst_core.checkpoint import load_checkpoint
    from sst_core.transfer import load_pretrained

    return load_checkpoint(checkpoint) if checkpoint else load_pretrained()


def method_track(
    spec: MethodSpec, inputs: Inputs, *, cache_dir=None, batch_size: int = 8
) -> MethodTrack:
    """The lazy track of ``spec`` on ``inputs`` (a model is loaded now, run later)."""
    if spec.folder is not None:
        verts = in_z_up(output_folder_frames(
            spec.folder, inputs.frame_names, inputs.faces, inputs.n_vertices, spec.name
        ), inputs.up)  # the inputs' up axis, as the inputs'  # fmt: skip
        source = spec.source
    else:
        model = load_model(spec.checkpoint)
        mirror = spec.mirror or model.mirror_average
        fits = model.fit_anny and spec.fit
        # the mirror average and the fitted de-posing are other outputs of the same
        # weights, and every frame reads the moving body prepared from frame 0: other caches
        fingerprint = model.checkpoint.sha256 + (":mirror" if mirror else "")
        fingerprint += ":fit" if fits else ""
        register = spec.register and _foreign(inputs.faces, inputs.n_vertices)
        fingerprint += ":register" if register else ""
        fingerprint += ":source " + frame_digest(inputs.poses.take([0])[0])
        cache = FrameCache(cache_dir, inputs.identity, inputs.faces, fingerprint)
        verts = model_frames(model, inputs.identity, inputs.faces, inputs.poses,
                             batch_size=batch_size, cache=cache, name=spec.name,
                             mirror=mirror, fit=fits, register=register)
        source = f"{spec.source}, step {model.checkpoint.step:,}"
        source += ", mirror average" if spec.mirror else ""
    return MethodTrack.of(spec.name, source, verts, inputs.reference, inputs.faces)
