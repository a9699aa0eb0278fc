"""Which way is up: decided once for an identity and its frames together, never per frame.

Our frame (the body model's) is Z up. Files from most other tools are Y up. A standing
body is much taller along its up axis than it is deep, so one upright mesh settles the
question; a frame of someone crouching, kneeling or lying settles nothing and is never
refused for its pose. The rule, in order:

1. ``--y-up`` / ``--z-up`` given: that, whatever the meshes look like;
2. the identity votes, if it stands upright along Y or Z (:func:`upright_votes`);
3. else the whole set (identity and frames) votes, and a clear majority decides;
4. else the set really is ambiguous: one line asking for ``--y-up`` or ``--z-up``.

Examples
--------
>>> up = decide_up(identity, frames)           # doctest: +SKIP
>>> frames_z = up.to_z_up(frames)              # what the model reads
>>> written = up.from_z_up(outputs)            # outputs in the input's own frame
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sst_core.errors import InputError

UP_AXES = ("z", "y")
UPRIGHT_RATIO = 1.5  # an upright body: extent along up >= this x extent front to back
UPRIGHT_SHARE = 0.6  # ... and at least this share of its largest extent (not lying along X)
MAJORITY = 0.75  # share of the set's upright meshes that must agree
PROBE_FRAMES = 64  # frames of a sequence read to decide, evenly spaced


def y_up_to_z_up(vertices: np.ndarray) -> np.ndarray:
    """Turn Y-up coordinates into ours: ``(x, y, z) -> (x, -z, y)``, +90 degrees about X.

    Y-up files (glTF, most DCC exports) have the body facing +Z; after this it faces -Y
    with Z up, as the body model does.
    """
    return np.stack([vertices[..., 0], -vertices[..., 2], vertices[..., 1]], axis=-1)  # (..., 3)


def z_up_to_y_up(vertices: np.ndarray) -> np.ndarray:
    """Back to a Y-up file's frame: ``(x, y, z) -> (x, z, -y)``, inverse of :func:`y_up_to_z_up`."""
    return np.stack([vertices[..., 0], vertices[..., 2], -vertices[..., 1]], axis=-1)  # (..., 3)


def upright_votes(vertices) -> np.ndarray:
    """Each mesh's vote for its up axis: ``+1`` Z, ``-1`` Y, ``0`` it cannot tell.

    A mesh votes for the axis, of Y and Z, along which it extends at least
    :data:`UPRIGHT_RATIO` times as far as along the other, if that extent is also at least
    :data:`UPRIGHT_SHARE` of its largest one (a body lying along X is short along both).

    Parameters
    ----------
    vertices : array_like
        ``(V, 3)`` or ``(T, V, 3)``.

    Returns
    -------
    np.ndarray
        ``()`` or ``(T,)`` int64.
    """
    v = np.asarray(vertices, dtype=np.float64)
    extent = v.max(axis=-2) - v.min(axis=-2)  # (..., 3)
    y, z = extent[..., 1], extent[..., 2]
    longest = extent.max(axis=-1)
    z_up = (z >= UPRIGHT_RATIO * y) & (z >= UPRIGHT_SHARE * longest)
    y_up = (y >= UPRIGHT_RATIO * z) & (y >= UPRIGHT_SHARE * longest)
    return z_up.astype(np.int64) - y_up.astype(np.int64)


@dataclasses.dataclass(frozen=True)
class UpAxis:
    """An up-axis decision and how it was made.

    Attributes
    ----------
    axis : str
        ``"z"`` or ``"y"``: the input files' up axis.
    automatic : bool
        Decided from the meshes, not given.
    basis : str
        What decided it, for the message: ``"--y-up"``, ``"the identity"``, ``"7 of the
        8 upright meshes of the set"``.
    """

    axis: str
    automatic: bool = False
    basis: str = ""

    def __post_init__(self):
        if self.axis not in UP_AXES:
            raise ValueError(f"axis must be one of {UP_AXES}, got {self.axis!r}")

    def to_z_up(self, vertices: np.ndarray) -> np.ndarray:
        """Input-frame coordinates ``(..., 3)`` -> ours (Z up)."""
        return y_up_to_z_up(vertices) if self.axis == "y" else vertices

    def from_z_up(self, vertices: np.ndarray) -> np.ndarray:
        """Ours ``(..., 3)`` -> the input files' frame."""
        return z_up_to_y_up(vertices) if self.axis == "y" else vertices

    def note(self, what) -> str | None:
        """The one line to print about an automatic Y-up decision, else ``None``."""
        if not (self.automatic and self.axis == "y"):
            return None
        return (f"{what}: Y up, decided from {self.basis}; converted to Z up, outputs "
                "written Y up (pass --z-up to read it as Z up)")  # fmt: skip


def given_up(y_up: bool = False, z_up: bool = False) -> str | None:
    """The axis of ``--y-up`` / ``--z-up``, ``None`` for neither (decide automatically)."""
    if y_up and z_up:
        raise InputError(None, "--y-up and --z-up exclude each other")
    return "y" if y_up else "z" if z_up else None


def decide_up(identity, frames=None, given: str | None = None, path=None) -> UpAxis:
    """Decide the up axis of an identity and its frames, once for all of them.

    Parameters
    ----------
    identity : array_like
        ``(V, 3)`` as stored in its file.
    frames : array_like, optional
        ``(T, V', 3)`` as stored (a sample of a long sequence is enough); read only when
        the identity cannot tell.
    given : str, optional
        ``"y"`` or ``"z"`` from the command line: taken as it is.
    path : str or os.PathLike, optional
        Named in the error.

    Returns
    -------
    UpAxis

    Raises
    ------
    InputError
        Neither the identity nor a clear majority of the set stands upright along Y or Z.
    """
    if given is not None:
        return UpAxis(given, automatic=False, basis=f"--{given}-up")
    vote = int(upright_votes(identity))
    if vote:
        return UpAxis("z" if vote > 0 else "y", automatic=True, basis="the standing identity")
    votes = [np.atleast_1d(upright_votes(identity))]
    if frames is not None:
        votes += [np.atleast_1d(upright_votes(f)) for f in frames]
    votes = np.concatenate(votes)  # (1 + T,)
    n_z, n_y = int((votes > 0).sum()), int((votes < 0).sum())
    n = n_z + n_y
    if n and max(n_z, n_y) >= MAJORITY * n:
        axis, agree = ("z", n_z) if n_z > n_y else ("y", n_y)
        basis = f"{agree} of the {n} upright meshes among the set's {len(votes)}"
        return UpAxis(axis, automatic=True, basis=basis)
    seen = f"{n_z} of {len(votes)} meshes stand upright along Z, {n_y} along Y"
    raise InputError(path, f"cannot tell the up axis ({seen}); pass --y-up or --z-up")


def add_arguments(parser) -> None:
    """Add ``--y-up`` and ``--z-up`` (exclusive) to an ``argparse`` parser."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--y-up", action="store_true", help="the input meshes are Y up "
                       "(converted to Z up inside, outputs written Y up)")
    group.add_argument("--z-up", action="store_true", help="the input meshes are Z up "
                       "(default: decided from the standing identity, else from the whole "
                       "set)")  # fmt: skip
