"""What the package does once, as it is imported, so that a command starts in seconds.

Two things in the libraries below import torch's whole compiler stack (``torch._dynamo``,
``torch.fx``, sympy, FSDP: ``import sst_viewer.cli`` took 4.1-4.9 s with it and 3.1-3.2 s
without, one thread on a 2-core machine) for a compiler nothing here runs
(``sst_core.inference`` says why the network is not compiled):

- roma (the rotations library that anny and :mod:`sst_core.fitting` use) wraps two of
  its functions in ``torch._dynamo.disable`` as it is imported;
- torch's optimisers (the L-BFGS of the fit) import it the first time
  ``Optimizer.add_param_group`` or ``zero_grad`` runs, to exclude them from tracing.

So roma is imported here with ``torch._dynamo`` standing in as a no-op for the length of
that import only, and those two methods are marked as already excluded. Eager execution,
all this project runs, is the same; under ``torch.compile`` dynamo would trace into these
few functions instead of stepping around them. Where ``torch._dynamo`` is already
imported nothing is changed, and it imports as usual whenever something asks for it.
"""

from __future__ import annotations

import sys
import types

import torch


def import_lightly() -> None:
    """Import roma and prepare torch's optimisers without importing ``torch._dynamo``."""
    if "torch._dynamo" in sys.modules:
        return
    for name in ("add_param_group", "zero_grad"):
        method = getattr(torch.optim.Optimizer, name)
        # torch._compile._disable_dynamo's wrapper keeps the excluded function it made
        # under this attribute of the wrapped one and makes it only when it is missing
        inner = getattr(method, "__wrapped__", None)
        if inner is not None:
            setattr(inner, "__dynamo_disable", inner)
    if "roma" in sys.modules:
        return

    def disable(fn=None, *args, **kwargs):
        return fn if fn is not None else (lambda f: f)

    torch.__dict__["_dynamo"] = types.SimpleNamespace(disable=disable)  # shadows the lazy one
    try:
        import roma  # noqa: F401
    finally:
        del torch.__dict__["_dynamo"]  # torch's lazy import of the real one takes over again
