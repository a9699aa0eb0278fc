"""Live shape exploration: an anny target body built from a phenotype, posed for ground truth.

A :class:`Shape` (six phenotype values and at most one garment) is what the sliders and
``--phenotype`` / ``--garment`` change; an :class:`ExploreSession` turns it into the
:class:`~sst_viewer.loader.ViewerData` the :class:`~sst_viewer.scene.Explorer` shows: the
target in its neutral pose as the identity, the source body moving (posed once per source
and motion, shared by every shape), the model's output and the exact ground truth (the
new target posed by the same motion).  Every frame is lazy: a new shape costs one body
build, then a frame at a time.

Every name given on the command line is checked here first, before any model or body
is loaded; a bad one is an :class:`~sst_core.errors.InputError` listing the valid choices.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch

from sst_core.body import GARMENT_KINDS, PHENOTYPE_KEYS, Garment, Identity
from sst_core.demo import DEMO
from sst_core.errors import InputError
from sst_core.identities import DETAIL_GARMENT_AMOUNTS
from sst_viewer.frames.compute import MethodTrack, model_frames, normals_of
from sst_viewer.frames.lazy import LazyFrames
from sst_viewer.loader import Inputs, ViewerData
from sst_viewer.methods import DEFAULT_NAME

NO_GARMENT = "none"
GARMENT_CHOICES = (NO_GARMENT, *GARMENT_KINDS)
EXPLORE_FRAMES = DEMO["frames"]  # frames of the motion shown (every motion has more)


@functools.lru_cache(maxsize=1)
def source_identities() -> dict:
    """The corpus identities by name (training, validation, detail): the source bodies."""
    from sst_core.corpus import CorpusConfig, all_identities

    return {identity.name: identity for identity, _ in all_identities(CorpusConfig())}


def _choice(flag: str, what: str, name: str, valid) -> str:
    if name not in valid:
        raise InputError(None, f"{flag}: unknown {what} {name!r}; valid: {', '.join(valid)}")
    return name


def check_garment(name: str) -> str:
    """``name`` if it is ``none`` or one of :data:`~sst_core.body.GARMENT_KINDS`."""
    return _choice("--garment", "garment", name, GARMENT_CHOICES)


def check_motion(name: str) -> str:
    """``name`` if it is a motion of the library."""
    from sst_core.motions import motion_names

    return _choice("--motion", "motion", name, motion_names())


def check_source(name: str) -> str:
    """``name`` if it is a corpus identity."""
    return _choice("--source", "source body", name, tuple(source_identities()))


def check_value(flag: str, key: str, text) -> float:
    """A phenotype value: ``key`` must be a phenotype parameter, ``text`` a number in [0, 1]."""
    _choice(flag, "parameter", key, PHENOTYPE_KEYS)
    try:
        value = float(text)
    except ValueError:
        raise InputError(None, f"{flag}: {key}={text!r} is not a number in [0, 1]") from None
    if not 0.0 <= value <= 1.0:
        raise InputError(None, f"{flag}: {key}={text} outside [0, 1]")
    return value


def clip_frames(motion: str) -> int:
    """Frames the explorer shows of ``motion``: its first :data:`EXPLORE_FRAMES`."""
    from sst_core.motions import get_motion

    return min(EXPLORE_FRAMES, get_motion(check_motion(motion)).n_frames)


def parse_phenotype(text: str) -> dict:
    """``"gender=0.2,weight=0.9"`` to ``{"gender": 0.2, "weight": 0.9}``, each checked.

    Examples
    --------
    >>> parse_phenotype("gender=0.2, weight=1")
    {'gender': 0.2, 'weight': 1.0}
    """
    values = {}
    for part in (p.strip() for p in text.split(",")):
        key, sep, value = part.partition("=")
        if not sep:
            raise InputError(None, f"--phenotype expects KEY=VALUE,... with KEY one of "
                                   f"{', '.join(PHENOTYPE_KEYS)}; got {part!r}")
        values[key.strip()] = check_value("--phenotype", key.strip(), value.strip())
    return values


@dataclasses.dataclass(frozen=True)
class Shape:
    """The target body being explored: a full phenotype and at most one garment.

    Attributes
    ----------
    phenotype : dict
        Every key of :data:`~sst_core.body.PHENOTYPE_KEYS`, values in [0, 1].
    garment : str
        ``none`` or a garment kind, worn at the middle of the detail identities' amounts
        (:data:`~sst_core.identities.DETAIL_GARMENT_AMOUNTS`).
    """

    phenotype: dict
    garment: str = NO_GARMENT

    @staticmethod
    def start(phenotype: dict | None = None, garment: str = NO_GARMENT) -> "Shape":
        """The demo's target (:data:`~sst_core.demo.DEMO`) with ``phenotype`` on top."""
        base = dict(source_identities()[DEMO["target"]].phenotype)
        return Shape({k: float({**base, **(phenotype or {})}[k]) for k in PHENOTYPE_KEYS},
                     check_garment(garment))

    def with_value(self, key: str, value: float) -> "Shape":
        """The same shape with ``key`` set to ``value`` (clamped to [0, 1])."""
        value = round(min(max(float(value), 0.0), 1.0), 4)
        return dataclasses.replace(self, phenotype={**self.phenotype, key: value})

    def with_garment(self, garment: str) -> "Shape":
        """The same phenotype wearing ``garment``."""
        return dataclasses.replace(self, garment=check_garment(garment))

    def identity(self) -> Identity:
        """The anny identity of this shape."""
        garments = ()
        if self.garment != NO_GARMENT:
            amount = float(np.mean(DETAIL_GARMENT_AMOUNTS[self.garment]))
            garments = (Garment(self.garment, amount),)
        return Identity("explored", dict(self.phenotype), garments=garments)

    def readout(self) -> str:
        """One line that reproduces this shape on the command line.

        Examples
        --------
        >>> Shape(dict.fromkeys(PHENOTYPE_KEYS, 0.5), "hood").readout()[-41:]
        'height=0.5,proportions=0.5 --garment hood'
        """
        values = ",".join(f"{k}={self.phenotype[k]:g}" for k in PHENOTYPE_KEYS)
        return f"--phenotype {values} --garment {self.garment}"


@dataclasses.dataclass(frozen=True)
class ExploreSpec:
    """What to explore: source body, motion and the target shape to start from.

    Attributes
    ----------
    source : str
        A corpus identity (:func:`source_identities`), the body that moves.
    motion : str
        A motion of :func:`sst_core.motions.motion_names`.
    shape : Shape
        The target body.
    """

    source: str = DEMO["source"]
    motion: str = DEMO["motion"]
    shape: Shape = dataclasses.field(default_factory=Shape.start)

    def __post_init__(self):
        check_source(self.source)
        check_motion(self.motion)

    def readout(self) -> str:
        """One line that reproduces the view: ``--source S --motion M --phenotype ...``."""
        return f"--source {self.source} --motion {self.motion} {self.shape.readout()}"


class ExploreSession:
    """Builds the explorer's data for any shape, source and motion, on one body and model.

    Parameters
    ----------
    model : torch.nn.Module
        The transfer model; its checkpoint's topology picks the body.
    batch_size : int
        Frames per model call when many are asked for at once.

    Attributes
    ----------
    body : sst_core.body.BodyModel
    faces : np.ndarray
        ``(F, 3)``.
    """

    def __init__(self, model, batch_size: int = 8):
        from sst_core.body import get_body

        self.model = model
        self.batch_size = batch_size
        self.body = get_body(model.checkpoint.topology)
        self.faces = np.asarray(self.body.faces, np.int64)
        self._motion = None  # (source, motion, rest, rotvecs, translation, poses, normals)

    def _clip(self, source: str, motion: str) -> tuple:
        """The source body moving, lazy, posed once per (source, motion)."""
        from sst_core.motions import get_motion

        if self._motion is None or self._motion[:2] != (source, motion):
            clip, n = get_motion(motion), clip_frames(motion)
            rot = torch.tensor(clip.rotvecs[:n])  # (T, J, 3)
            trans = torch.tensor(clip.translation[:n])  # (T, 3)
            rest = self.body.rest_shape([source_identities()[source]])
            poses = self.posed(rest, rot, trans, f"{source} {motion}")
            self._motion = (source, motion, rot, trans, poses, normals_of(poses, self.faces))
        return self._motion[2:]

    def posed(self, rest, rot: torch.Tensor, trans: torch.Tensor, name: str) -> LazyFrames:
        """``rest`` (batch 1) posed by ``rot`` ``(T, J, 3)`` and ``trans`` ``(T, 3)``, lazily."""

        def compute(frames: list) -> np.ndarray:
            return self.body.pose(rest, rot[frames], trans[frames]).numpy()  # (k, V, 3)

        return LazyFrames(len(rot), compute, name)

    def data(self, spec: ExploreSpec) -> ViewerData:
        """The explorer's data for ``spec``: the body is built now, every frame lazily.

        The identity is the target in its neutral pose; the ground truth is the target
        posed by the source's motion; the output is the model's, not cached on disk (each
        shape is new).
        """
        rot, trans, poses, pose_normals = self._clip(spec.source, spec.motion)
        rest = self.body.rest_shape([spec.shape.identity()])
        identity = self.body.pose(rest, *self.body.neutral_pose(1)).numpy()[0]  # (V, 3)
        gt = self.posed(rest, rot, trans, "ground truth")
        names = tuple(f"{spec.motion}_{t:04d}" for t in range(poses.n_frames))
        inputs = Inputs(identity, self.faces, poses, gt, names)
        # built in the neutral pose here, so the model need not de-pose it; the plain
        # pass alone, not the mirror average (half the time: the live preview's budget)
        output = model_frames(self.model, identity, self.faces, poses, batch_size=self.batch_size,
                              name=DEFAULT_NAME, neutral=True, mirror=False)
        track = MethodTrack.of(DEFAULT_NAME, _source_of(self.model), output, gt, self.faces)
        return ViewerData(inputs, (track,), pose_normals=pose_normals)


def _source_of(model) -> str:
    step = model.checkpoint.step
    return f"{model.checkpoint.path.name}, step {step:,}"
