"""The two minimisers the fits use: Levenberg-Marquardt (anny's fit) and L-BFGS (the map's)."""

from __future__ import annotations

import torch

# Levenberg-Marquardt's first damping (times the normal equations' diagonal), the factor a
# refused step grows it by and an accepted one shrinks it by, the damping it gives up at,
# and the relative decrease of the error it stops under
LM_DAMPING, LM_GROW, LM_MAX_DAMPING, LM_TOLERANCE = 1e-4, 10.0, 1e4, 1e-3


def levenberg_marquardt(state, error, linearise, apply, steps: int) -> tuple:
    """Minimise ``error(state) -> (value, kept)`` from ``state``; ``(state, value)``.

    ``linearise(state, kept) -> (normal, gradient)``: the Gauss-Newton normal equations
    at ``state`` in float64 (``kept``: what ``error`` worked out there), ``apply(state,
    step)``: the state moved by the solution. A step that does not lower the error is
    solved again with :data:`LM_GROW` times the damping (of the normal equations'
    diagonal). It stops after ``steps`` steps, where a step lowers the error by less than
    :data:`LM_TOLERANCE` of it, or where no damping up to :data:`LM_MAX_DAMPING` lowers it:
    near the minimum, not after a count of iterations, so that two meshes a rounding
    error apart end about a rounding error apart.
    """
    now, kept = error(state)
    damping = LM_DAMPING
    for _ in range(steps):
        normal, gradient = linearise(state, kept)
        diagonal = torch.diagonal(normal)
        diagonal = diagonal.clamp(min=1e-9 * float(diagonal.max()))
        while damping <= LM_MAX_DAMPING:
            step = torch.linalg.solve(normal + torch.diag(damping * diagonal), -gradient)
            moved = apply(state, step.float())
            after, moved_kept = error(moved)
            if after < now:
                break
            damping *= LM_GROW
        else:
            break  # no damping lowers the error: at the minimum
        state, lowered, now, kept = moved, now - after, after, moved_kept
        damping = max(damping / LM_GROW, LM_DAMPING)
        if lowered < LM_TOLERANCE * now:
            break
    return state, now


def lbfgs(
    params,
    loss_fn,
    iterations: int,
    history_size: int = 30,
    tolerance_grad: float = 1e-12,
    tolerance_change: float = 1e-16,
) -> None:
    """Minimise ``loss_fn()`` over ``params`` by L-BFGS (strong Wolfe line search), in place.

    The defaults run the full ``iterations``; :mod:`sst_core.register_fit` passes torch's
    own tolerances and a shorter history.
    """
    optimiser = torch.optim.LBFGS(
        params,
        lr=1.0,
        max_iter=iterations,
        history_size=history_size,
        line_search_fn="strong_wolfe",
        tolerance_grad=tolerance_grad,
        tolerance_change=tolerance_change,
    )

    def closure():
        optimiser.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    optimiser.step(closure)
