"""The batched Levenberg-Marquardt takes each start's own path."""

import torch

from sst_core.solvers import levenberg_marquardt, levenberg_marquardt_batch

XS = torch.linspace(0, 1, 20)
YS = 0.5 * torch.exp(2.0 * XS) + 0.01 * torch.randn(20, generator=torch.Generator().manual_seed(0))


def _error(state):  # y = a exp(b x) fitted to YS from each row's (a, b)
    residual = state[:, :1] * torch.exp(state[:, 1:] * XS) - YS  # (B, N)
    return residual.double().pow(2).sum(1), (residual,)


def _linearise(state, kept):
    (residual,) = kept
    e = torch.exp(state[:, 1:] * XS)  # (B, N)
    jacobian = torch.stack([e, state[:, :1] * XS * e], -1)  # (B, N, 2)
    gradient = (jacobian.transpose(1, 2) @ residual[..., None])[..., 0]
    return (jacobian.transpose(1, 2) @ jacobian).double(), gradient.double()


def _apply(state, step):
    return state + step


def _alone(start, steps: int) -> tuple:
    """levenberg_marquardt from one start ``(1, 2)``: its normal equations unbatched."""

    def error(state):
        values, kept = _error(state)
        return float(values[0]), kept

    def linearise(state, kept):
        normal, gradient = _linearise(state, kept)
        return normal[0], gradient[0]

    return levenberg_marquardt(start, error, linearise, lambda s, d: _apply(s, d[None]), steps)


def test_each_start_ends_where_it_would_alone():
    starts = torch.tensor([[1.0, 0.0], [5.0, -3.0], [0.1, 1.0], [0.5, 2.5]])
    given = starts.clone()
    for steps in (1, 3, 40):
        together, values = levenberg_marquardt_batch(starts, _error, _linearise, _apply, steps)
        for k in range(len(starts)):
            alone, value = _alone(starts[k : k + 1], steps)
            torch.testing.assert_close(together[k : k + 1], alone)
            assert abs(float(values[k]) - value) <= 1e-9 * value
    assert torch.allclose(together, torch.tensor([0.5, 2.0]), atol=0.02)  # and it does fit
    assert torch.equal(starts, given)  # the starts are left as given
