"""Finite-difference energies against analytic values; the mollifier's limits."""
import pytest
import torch

from vbc.energies import dirichlet, fd_gradient, total_variation, weighted_total_variation
from vbc.field.model import mollifier


def _linear_field(A, c):
    """W(x) = x A + c: constant gradients, all points valid."""
    A = torch.as_tensor(A, dtype=torch.float32)
    c = torch.as_tensor(c, dtype=torch.float32)
    return lambda p: (p @ A + c, torch.ones(p.shape[0], dtype=torch.bool))


@pytest.mark.parametrize("mode", ["axes", "random"])
@pytest.mark.parametrize("dim", [2, 3])
def test_tv_and_dirichlet_of_linear_functions_match_analytic(mode, dim):
    g = torch.Generator().manual_seed(0)
    A = torch.randn(dim, 4, generator=g)
    x = torch.rand(20000, dim, generator=g)
    G = fd_gradient(_linear_field(A, torch.zeros(4)), x, 2.5e-2, mode, generator=g)
    tv_true = A.norm(dim=0).sum().item()
    dir_true = (A ** 2).sum().item()
    tol = 1e-4 if mode == "axes" else 0.03  # the random-direction estimator is unbiased, not exact
    assert abs(total_variation(G).item() - tv_true) / tv_true < tol
    assert abs(dirichlet(G).item() - dir_true) / dir_true < tol


def test_weighted_tv_uses_distance_weights():
    A = torch.tensor([[1.0, 0.0], [0.0, 0.0]])  # W_0 = x, W_1 = 0
    x = torch.rand(50000, 2, generator=torch.Generator().manual_seed(1))
    G = fd_gradient(_linear_field(A, torch.zeros(2)), x, 1e-2)
    V = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    c = 0.1
    # E[c + (1-c)|x|^2] over the unit square = c + (1-c) * 2/3
    expect = c + (1 - c) * 2 / 3
    assert abs(weighted_total_variation(G, x, V, c).item() - expect) < 0.01


def test_one_sided_differences_where_the_stencil_leaves_the_domain():
    A = torch.tensor([[2.0], [0.0]])

    def ev(p):
        return p @ A, p[:, 0] <= 1.0  # right of x = 1 is outside

    x = torch.tensor([[0.99, 0.5], [0.5, 0.5]])
    G = fd_gradient(ev, x, 0.05)
    assert torch.allclose(G.G[:, 0, 0], torch.tensor([2.0, 2.0]))
    assert G.ok.all()


def test_mollifier_limits_and_jump_total_variation():
    r = 5e-3
    d = torch.linspace(-2 * r, 2 * r, 2001, dtype=torch.float64)
    for delta in (10.0, 1000.0, 3000.0):
        f = mollifier(d, r, delta)
        assert abs(f[0].item()) < 1e-12 and abs(f[-1].item() - 1) < 1e-12
        assert (f.diff() >= -1e-12).all()  # monotone: the total variation of the step is 1
        tv = f.diff().abs().sum().item()
        assert abs(tv - 1.0) < 1e-9
    # as delta grows the mollified indicator tends to the step function (paper Fig. 6)
    pts = torch.tensor([-r / 10, r / 10], dtype=torch.float64)
    errs = [abs(mollifier(pts, r, dl)[0].item()) + abs(1 - mollifier(pts, r, dl)[1].item())
            for dl in (1.0, 10.0, 100.0, 1000.0)]
    assert all(a > b for a, b in zip(errs, errs[1:])) and errs[-1] < 1e-6


def test_fd_tv_of_mollified_jump_tends_to_jump_length():
    """A field jumping from 0 to 1 across x = 0.5 inside the unit square: TV = 1 (jump x length)."""
    r = 5e-3

    def ev(p):
        f = mollifier((p[:, 0] - 0.5).double(), r, 3000.0).float()
        return torch.stack([f, 1 - f], 1), torch.ones(len(p), dtype=torch.bool)

    x = torch.rand(200000, 2, generator=torch.Generator().manual_seed(3))
    G = fd_gradient(ev, x, 2.5e-2)
    # sum over the two coordinate functions: each jumps by 1 across a unit-length line
    assert abs(total_variation(G).item() - 2.0) < 0.02
