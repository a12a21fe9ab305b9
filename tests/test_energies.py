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


@pytest.mark.parametrize("mode", ["axes", "random"])
def test_centre_evaluated_with_the_stencil_or_later_gives_the_same_gradient(mode):
    """The centre value is needed only for one-sided stencils; flagging samples in advance (one
    call) or not (a second call for those that turn out one-sided) is the same estimator as
    evaluating every centre: W (x) = (x0^2 + x1, x0 x1) inside the unit disk, centres on the rim
    and inside."""
    def ev(p):
        W = torch.stack([p[:, 0] ** 2 + p[:, 1], p[:, 0] * p[:, 1]], 1)
        return W, (p ** 2).sum(1) <= 1.0

    g = torch.Generator().manual_seed(3)
    th = torch.rand(400, generator=g) * 6.283
    rad = torch.cat([torch.full((200,), 0.995), torch.rand(200, generator=g) * 0.9])
    x = torch.stack([rad * torch.cos(th), rad * torch.sin(th)], 1)
    h = 0.02
    runs = []
    for centre in (None, torch.ones(400, dtype=torch.bool), rad > 0.98, rad < 0.5):
        runs.append(fd_gradient(ev, x, h, mode, torch.Generator().manual_seed(7), centre=centre))
    # reference: every centre evaluated
    U = runs[0].G  # same directions in every run (same generator seed)
    for r in runs[1:]:
        assert torch.equal(r.ok, runs[0].ok)
        assert torch.allclose(r.G, U, atol=1e-6)
    assert (~runs[0].ok).sum() < 400 and runs[0].ok[200:].all()
    if mode == "axes":  # the textbook stencil with every centre
        W0, v0 = ev(x)
        for k in range(2):
            e = torch.zeros(2)
            e[k] = h
            (Wf, vf), (Wb, vb) = ev(x + e), ev(x - e)
            ref = torch.where((vf & vb)[:, None], (Wf - Wb) / (2 * h),
                              torch.where(vf[:, None], (Wf - W0) / h, (W0 - Wb) / h))
            keep = runs[0].ok
            assert torch.allclose(runs[0].G[keep, :, k], ref[keep], atol=1e-5)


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
