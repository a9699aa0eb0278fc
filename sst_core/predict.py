"""Methods run on corpus triplets in batches: what evaluation and validation call.

:func:`predict` runs a network through :mod:`sst_core.transfer` (or any other method
given as a callable) on :class:`sst_core.corpus.Triplets`, keeping each source body as one
moving character where asked.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from sst_core.transfer import deform_world, prepare_identity, prepare_source


@torch.no_grad()
def predict(
    model,
    triplets,
    batch_size: int,
    device,
    faces=None,
    neutral: bool = False,
    sequences: bool = False,
    fit: bool | None = None,
    mirror: bool | None = None,
    template=None,
) -> tuple:
    """Run a model on triplets (:class:`sst_core.corpus.Triplets`) in batches.

    ``model`` is a network (run through :func:`deform_world`, ``neutral`` passed on to
    :func:`prepare_identity`) or any other method given as a callable
    ``method(pose (B, V, 3), identity (B, V, 3)) -> (B, V, 3)`` on world coordinates,
    such as :class:`sst_core.arap.ArapMethod`.

    ``sequences``: the triplets of one source body are frames of that one body moving, as
    a user's folder is: the body is prepared once (:func:`prepare_source`, from its first
    triplet's frame, the lowest motion and frame number) and every one of its frames reads
    it. False: each frame is de-posed on its own (the per-frame path). ``fit``, ``mirror``:
    as :func:`prepare_identity` (None: the checkpoint's settings). ``template``: anny
    registered to the triplets' template where it is not anny's
    (:func:`sst_core.foreign.foreign_template`).

    Returns
    -------
    tuple
        ``(predictions (K, V, 3) on the CPU, seconds spent in the model)``.
    """
    n = triplets.pose.shape[0]
    groups = [np.arange(n)]
    network = isinstance(model, torch.nn.Module)
    if sequences and network:
        order = {}
        for i, body in enumerate(np.asarray(triplets.source).tolist()):
            order.setdefault(body, []).append(i)
        motion, frame = np.asarray(triplets.motion), np.asarray(triplets.frame)
        groups = [np.array(sorted(rows, key=lambda i: (motion[i], frame[i], i)))
                  for rows in order.values()]  # fmt: skip
    outputs, seconds = [None] * n, 0.0
    for rows in groups:
        source = None
        for i in range(0, len(rows), batch_size):
            chunk = rows[i : i + batch_size]
            pose = triplets.pose[chunk].to(device)
            identity = triplets.identity[chunk].to(device)
            start = time.perf_counter()
            if network:
                prepared = prepare_identity(
                    model, identity, faces, neutral, mirror, fit, template=template
                )
                if sequences and source is None:
                    source = prepare_source(model, pose[:1], prepared, fit=fit)
                out = deform_world(model, pose, prepared, source)
            else:
                out = torch.as_tensor(model(pose, identity))
            if out.device.type == "cuda":
                torch.cuda.synchronize(out.device)
            seconds += time.perf_counter() - start
            for j, row in enumerate(chunk.tolist()):
                outputs[row] = out[j].float().cpu()
    return torch.stack(outputs), seconds
