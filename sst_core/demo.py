"""Example folders in the layout the viewer reads, and the embedded demo.

Layout::

    out/identity.ply          target identity, neutral pose
    out/seq/frame_0000.ply    source identity moving
    out/gt/frame_0000.ply     target identity in the same motion (ground truth)

A folder is written under a temporary name and renamed into place
(:func:`sst_core.atomic.atomic_folder`), so an interrupted export leaves nothing
half-written, and an existing folder is replaced only with ``force``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import torch

from sst_core.atomic import atomic_folder
from sst_core.body import DEFAULT_TOPOLOGY, get_body
from sst_core.io import write_mesh

DEMO = {"source": "train_03", "target": "val_heavy", "motion": "star_jump", "frames": 60}


@dataclasses.dataclass(frozen=True)
class DemoPaths:
    """Where an example folder's parts are."""

    root: Path
    identity: Path
    seq: Path
    gt: Path

    @staticmethod
    def of(root) -> "DemoPaths":
        """The paths inside ``root``."""
        root = Path(root)
        return DemoPaths(root, root / "identity.ply", root / "seq", root / "gt")


def catalog(config=None) -> dict:
    """Identities and motions by name: ``{"identities": [...], "motions": [...]}``.

    ``config``: the corpus's :class:`~sst_core.corpus.CorpusConfig` (its defaults).
    """
    # the corpus and its motions (scipy's interpolation, 0.3 s) are imported where a demo
    # is listed or built, not where the explorer starts
    from sst_core import motions as motion_library
    from sst_core.corpus import CorpusConfig, all_identities, motion_entry

    config = CorpusConfig() if config is None else config
    identities = [
        dict(identity.to_dict(), split=split) for identity, split in all_identities(config)
    ]
    motions = [motion_entry(motion_library.get_motion(n)) for n in motion_library.motion_names()]
    return {"identities": identities, "motions": motions}


def _identity(name: str, config):
    from sst_core.corpus import all_identities

    table = {identity.name: identity for identity, _ in all_identities(config)}
    if name not in table:
        raise KeyError(f"unknown identity {name!r}; valid: {', '.join(table)}")
    return table[name]


def export_example(
    out,
    source: str,
    motion: str,
    target: str,
    topology: str = DEFAULT_TOPOLOGY,
    config=None,
    frames: int | None = None,
    force: bool = False,
) -> DemoPaths:
    """Write identity, posed sequence and ground truth for one (source, motion, target).

    Parameters
    ----------
    out : path-like
        Folder to create.
    source, motion, target : str
        Names from :func:`catalog` (``KeyError`` listing the valid ones otherwise).
    topology : str
        Body-model topology.
    config : CorpusConfig, optional
        Which identities exist (the seed of the training sample); the corpus's defaults.
    frames : int, optional
        Keep only the first ``frames`` frames.
    force : bool
        Replace an existing non-empty folder.
    """
    from sst_core import motions as motion_library  # as in catalog: not at start
    from sst_core.corpus import CorpusConfig

    config = CorpusConfig() if config is None else config
    out = Path(out)
    src, tgt = _identity(source, config), _identity(target, config)
    clip = motion_library.get_motion(motion)
    count = clip.n_frames if frames is None else min(frames, clip.n_frames)
    body = get_body(topology)
    rest = body.rest_shape([src, tgt])
    rot = torch.tensor(clip.rotvecs[:count])
    trans = torch.tensor(clip.translation[:count])
    seq = body.pose(rest.take([0]), rot, trans).numpy()  # (T, V, 3)
    gt = body.pose(rest.take([1]), rot, trans).numpy()  # (T, V, 3)
    identity = body.pose(rest.take([1]), *body.neutral_pose(1)).numpy()[0]  # (V, 3)
    with atomic_folder(out, force=force) as staging:
        write_mesh(staging / "identity.ply", identity, body.faces)
        for t in range(count):
            write_mesh(staging / "seq" / f"frame_{t:04d}.ply", seq[t], body.faces)
            write_mesh(staging / "gt" / f"frame_{t:04d}.ply", gt[t], body.faces)
    return DemoPaths.of(out)


def demo_cache_dir() -> Path:
    """Where the demo example is cached (``$SST_CACHE`` or ``~/.cache/sst``)."""
    return Path(os.environ.get("SST_CACHE", Path.home() / ".cache" / "sst")) / "demo"


def ensure_demo(cache_dir=None) -> DemoPaths:
    """The embedded default example (unseen identity, held-out motion), built once.

    Returns
    -------
    DemoPaths
        Identity, sequence and ground-truth paths.
    """
    key = "-".join(str(DEMO[k]) for k in ("source", "motion", "target", "frames"))
    root = Path(cache_dir) if cache_dir is not None else demo_cache_dir() / key
    paths = DemoPaths.of(root)
    if paths.identity.exists() and paths.gt.is_dir():
        return paths
    return export_example(
        root, DEMO["source"], DEMO["motion"], DEMO["target"], frames=DEMO["frames"], force=True
    )


def demo_arrays(paths: DemoPaths) -> dict:
    """The demo's meshes as arrays, for tests and benchmarks."""
    from sst_core.io import read_mesh, read_sequence

    identity = read_mesh(paths.identity)
    return {
        "identity": identity.vertices,
        "faces": identity.faces,
        "seq": read_sequence(paths.seq).vertices,
        "gt": read_sequence(paths.gt).vertices,
    }


__all__ = ["DEMO", "DemoPaths", "catalog", "demo_arrays", "ensure_demo", "export_example"]
