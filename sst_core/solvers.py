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


def levenberg_marquardt_batch(state, error, linearise, apply, steps: int) -> tuple:
    """:func:`levenberg_marquardt` from ``B`` starts at once, each on its own path.

    ``state`` ``(B, P)``: the starts of one problem; ``error(state) -> (values (B,)
    float64, kept)``, ``kept`` a tuple of ``(B, ...)`` tensors; ``linearise(state, kept) ->
    (normal (B, P, P), gradient (B, P))``; ``apply(state, step (B, P)) -> state``; each is
    given the rows still going on, in order. Every start takes the steps, dampings and
    stops it would take alone: one trial of each a round, so ``B`` starts cost about the
    Python of one. ``(state, values)``.
    """
    state = state.clone()
    now, kept = error(state)
    n = len(state)
    damping = torch.full((n,), LM_DAMPING, dtype=torch.float64)
    taken = torch.zeros(n, dtype=torch.long)
    going = torch.full((n,), steps > 0)
    stale = torch.ones(n, dtype=torch.bool)  # to be linearised (new, or a step accepted)
    normal = gradient = None
    while going.any():
        rows = torch.nonzero(going)[:, 0]
        fresh = rows[stale[rows]]
        if len(fresh):
            normal_rows, gradient_rows = linearise(state[fresh], tuple(k[fresh] for k in kept))
            if normal is None:
                normal = normal_rows.new_zeros(n, *normal_rows.shape[1:])
                gradient = gradient_rows.new_zeros(n, *gradient_rows.shape[1:])
            normal[fresh], gradient[fresh] = normal_rows, gradient_rows
            stale[fresh] = False
        diagonal = torch.diagonal(normal[rows], dim1=-2, dim2=-1)
        diagonal = torch.maximum(diagonal, 1e-9 * diagonal.amax(-1, keepdim=True))
        damped = normal[rows] + torch.diag_embed(damping[rows, None] * diagonal)
        step = torch.linalg.solve(damped, -gradient[rows])
        moved = apply(state[rows], step.float())
        after, moved_kept = error(moved)
        better = after < now[rows]
        up, down = rows[better], rows[~better]
        lowered = now[up] - after[better]
        state[up], now[up] = moved[better], after[better]
        for k, m in zip(kept, moved_kept):
            k[up] = m[better]
        damping[up] = torch.clamp(damping[up] / LM_GROW, min=LM_DAMPING)
        taken[up] += 1
        stale[up] = True
        going[up] = (lowered >= LM_TOLERANCE * now[up]) & (taken[up] < steps)
        damping[down] *= LM_GROW
        going[down] = damping[down] <= LM_MAX_DAMPING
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
