"""sst core: body model, motions, corpus, mesh I/O, network, training, transfer, metrics.

Headless by design: nothing here imports the viewer, pyvista or VTK.

Examples
--------
A moving body (a folder of frames in correspondence with the identity) takes the
identity's build; the body is prepared once, then each frame costs about the network:

>>> import sst_core
>>> from sst_core.io import read_mesh, read_sequence                 # doctest: +SKIP
>>> identity = read_mesh("identity.ply")                             # doctest: +SKIP
>>> frames = read_sequence("seq/")                                   # doctest: +SKIP
>>> model = sst_core.load_pretrained()                               # doctest: +SKIP
>>> out = sst_core.transfer(model, identity.vertices, frames.vertices,
...                         faces=identity.faces)  # (T, V, 3)       # doctest: +SKIP
"""

from sst_core.startup import import_lightly

import_lightly()  # before anny or sst_core.fitting import roma: 1 to 1.7 s less at start

from sst_core.checkpoint import load_checkpoint  # noqa: E402
from sst_core.transfer import load_pretrained, transfer, transfer_stream  # noqa: E402

__all__ = ["load_checkpoint", "load_pretrained", "transfer", "transfer_stream"]
