"""sst core: body model, motions, corpus, mesh I/O, network, training, transfer, metrics.

Headless by design: nothing here imports the viewer, pyvista or VTK.

Examples
--------
>>> import sst_core                                                # doctest: +SKIP
>>> model = sst_core.load_pretrained()                             # doctest: +SKIP
>>> out = sst_core.transfer(model, identity_vertices, pose_frames)  # (T, V, 3)  # doctest: +SKIP
"""

from sst_core.checkpoint import load_checkpoint
from sst_core.transfer import load_pretrained, transfer, transfer_stream

__all__ = ["load_checkpoint", "load_pretrained", "transfer", "transfer_stream"]
