"""Transfer a folder of posed mesh files: validate, stream through the model, write.

Outputs go to a staging folder that is renamed into place when every frame is done, so
a bad frame (each is checked as it is read, once) or an interruption leaves the output
folder as it was. Outputs are written in the inputs' own frame: Y up when the inputs are
(decided once for the identity and the frames, :func:`sst_core.io.decide_files_up`),
wherever the frames stand and whichever way they face.
"""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from sst_core.atomic import atomic_folder
from sst_core.checkpoint import load_checkpoint
from sst_core.io import (
    WRITE_SUFFIXES,
    decide_files_up,
    iter_sequence,
    read_mesh,
    sequence_files,
    write_mesh,
)
from sst_core.transfer import load_pretrained, transfer_stream


def transfer_files(
    identity,
    seq_dir,
    out_dir,
    checkpoint=None,
    batch_size: int = 8,
    device: str | None = None,
    force: bool = False,
    up: str | None = None,
    progress: bool = True,
    mirror: bool = False,
    fit: bool = True,
    per_frame: bool = False,
    via_anny: bool = False,
    register: bool = True,
) -> list:
    """Write one transferred mesh per input frame, under the same file name.

    Frames in formats that cannot be written (OFF, STL, GLB) are written as PLY with the
    same stem.

    Parameters
    ----------
    identity : path-like
        Identity mesh file.
    seq_dir, out_dir : path-like
        Folder of posed frames; folder to write (must not exist unless ``force``).
    checkpoint : path-like, optional
        Model checkpoint; the shipped model by default.
    batch_size : int
        Frames per forward pass (memory is bounded by it, not by the sequence length).
    device : str, optional
        ``cpu`` or ``cuda``.
    force : bool
        Replace an existing output folder.
    up : str, optional
        The inputs' up axis, ``"y"`` or ``"z"``; outputs are written in the same frame.
        ``None``: decided once from the identity, else from the whole set
        (:func:`sst_core.io.decide_files_up`).
    progress : bool
        Show a progress bar.
    mirror : bool
        Also run the mirror images of the identity and of each frame and average the
        two answers (:mod:`sst_core.symmetry`; twice the time), whatever the
        checkpoint says.
    fit : bool
        De-pose a posed identity, and the moving body once per sequence, by fitting anny
        where the meshes are of anny's 12,272-vertex topology (seconds, once each); False:
        the learnt de-poser.
    per_frame : bool
        The frames are of different bodies: de-pose each on its own (seconds a frame
        with ``fit``), not the sequence's one body once.
    via_anny : bool
        Meshes of another template go through anny's topology
        (:func:`sst_core.transfer.transfer_stream`'s ``via_anny``).
    register : bool
        Meshes of another template are read in canonical frames weighted by a
        registration of anny to the identity (:func:`sst_core.foreign.foreign_template`).

    Returns
    -------
    list of Path
        The files written.
    """
    model = load_checkpoint(checkpoint) if checkpoint is not None else load_pretrained()
    if device is not None:
        model = model.to(device)
    up_axis = decide_files_up(identity, seq_dir, given=up)
    ident = read_mesh(identity, up=up_axis.axis)
    expect = {
        "expect_vertices": len(ident.vertices),
        "expected_by": f"the identity {Path(identity).name} has",
    }
    paths = sequence_files(seq_dir)
    out_dir = Path(out_dir)
    written = []
    with atomic_folder(out_dir, force=force) as staging:
        frames = (v for _, v in iter_sequence(seq_dir, up=up_axis.axis, **expect))
        outputs = transfer_stream(
            model, ident.vertices, frames, batch_size, device, faces=ident.faces,
            per_frame=per_frame, fit=fit, mirror=True if mirror else None, via_anny=via_anny,
            register=register,
        )  # fmt: skip
        bar = tqdm(total=len(paths), desc="sst-transfer", unit="frame", disable=not progress)
        try:
            for path, vertices in zip(paths, outputs):
                writable = path.suffix.lower() in WRITE_SUFFIXES
                name = path.name if writable else path.with_suffix(".ply").name
                write_mesh(staging / name, up_axis.from_z_up(vertices), ident.faces)
                written.append(out_dir / name)
                bar.update(1)
        except BaseException:
            bar.leave = False  # a bad frame's one-line error replaces the bar on screen
            raise
        finally:
            bar.close()
    return written
