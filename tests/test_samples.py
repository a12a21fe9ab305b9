"""Training samples: fixed batches cover the pool every epoch, frames are orthonormal, the pair
memo never returns pairs of other points and keeps to its budget, and a fit is the same with
and without the memo."""
import importlib

import pytest
import torch

from vbc.energies.smoothness import fd_gradient
from vbc.field.model import VBCModel
from vbc.geometry import make_cage
from vbc.simplices import build_virtual_simplices
from vbc.training import TrainConfig, train
from vbc.training.samples import FixedBatches, PairMemo, SamplePool, pairs_nbytes

from .conftest import L_SHAPE, small_config


@pytest.fixture(scope="module")
def l_simplices():
    return build_virtual_simplices(make_cage(L_SHAPE), coverage_samples=1000)


@pytest.fixture(scope="module")
def l_model(l_simplices):
    return VBCModel(l_simplices, small_config(), seed=0)


@pytest.mark.parametrize("n, b", [(10, 3), (12, 4), (5, 9), (1, 1)])
def test_fixed_batches_cover_every_index_once_per_epoch(n, b):
    fb = FixedBatches(n, b, torch.Generator().manual_seed(0))
    for epoch in range(3):
        seen, numbers = [], []
        for _ in range(fb.count):
            i, c, e = fb.next()
            assert e == epoch
            seen.append(i)
            numbers.append(c)
        assert sorted(torch.cat(seen).tolist()) == list(range(n))
        assert sorted(numbers) == list(range(fb.count))
    assert all(len(fb._idx[c]) >= min(b, n) for c in range(fb.count))


def test_fixed_batches_refuse_empty_input():
    with pytest.raises(ValueError):
        FixedBatches(0, 3, torch.Generator())


@pytest.mark.parametrize("dim", [2, 3])
def test_frames_are_orthonormal_and_seeded(dim, cube_cage):
    cage = make_cage(L_SHAPE) if dim == 2 else cube_cage
    pool = SamplePool(cage, 1e-3, 500, seed=0, device="cpu")
    F = pool.frames(7)
    assert F.shape == (500, dim, dim)
    eye = torch.eye(dim).expand(500, dim, dim)
    assert torch.allclose(F @ F.transpose(1, 2), eye, atol=1e-5)
    assert torch.equal(F, pool.frames(7)) and not torch.equal(F, pool.frames(8))
    # uniform directions: the first rows have no preferred axis
    assert float(F[:, 0].mean(0).abs().max()) < 0.15


def test_pair_memo_returns_kept_pairs_only_for_the_same_points(l_model):
    memo = PairMemo()
    calls = []

    def locate(p):
        calls.append(len(p))
        return l_model.pairs_mollified(p, 5e-3)

    x = torch.rand(200, 2, generator=torch.Generator().manual_seed(0)) * 0.5
    a = memo.pairs("k", x, locate)
    b = memo.pairs("k", x.clone(), locate)
    assert b is a and memo.hits == 1 and calls == [200]
    y = x.clone()
    y[3, 0] += 1e-6  # one coordinate moved: located anew, and the new pairs replace the old
    c = memo.pairs("k", y, locate)
    assert c is not a and memo.misses == 2 and len(calls) == 2
    assert memo.pairs("k", y, locate) is c
    assert memo.pairs("k", x[:100], locate) is not c  # another shape under the same key
    assert memo.used == pairs_nbytes(memo._kept["k"][1]) + 100 * 2 * 4


def test_pair_memo_keeps_nothing_beyond_its_budget(l_model):
    memo = PairMemo(budget=1)
    x = torch.rand(50, 2, generator=torch.Generator().manual_seed(1)) * 0.5

    def locate(p):
        return l_model.pairs_mollified(p, 5e-3)

    a, b = memo.pairs("k", x, locate), memo.pairs("k", x, locate)
    assert memo.used == 0 and memo.hits == 0 and a is not b
    assert torch.equal(a.sid, b.sid) and torch.equal(a.bary, b.bary)


def test_given_directions_are_the_random_mode_with_those_directions():
    A = torch.tensor([[1.0, 2.0], [-3.0, 0.5], [2.0, 1.5]])  # W = x A^T, exact gradient A

    def ev(p):
        return p @ A.T, torch.ones(len(p), dtype=torch.bool)

    x = torch.rand(40, 2, generator=torch.Generator().manual_seed(2))
    u = torch.nn.functional.normalize(torch.randn(40, 1, 2, generator=torch.Generator().manual_seed(3)), dim=-1)
    g = fd_gradient(ev, x, 1e-2, "random", directions=u)
    assert g.mode == "random" and torch.allclose(g.G[:, :, 0], u[:, 0] @ A.T, atol=1e-4)
    with pytest.raises(ValueError):
        fd_gradient(ev, x, 1e-2, "axes", directions=u)
    with pytest.raises(ValueError):
        fd_gradient(ev, x, 1e-2, "random", directions=u[:10])


@pytest.mark.parametrize("fd", ["random", "axes"])
def test_a_fit_is_the_same_with_and_without_the_pair_memo(fd, l_simplices):
    tc = TrainConfig(steps=12, batch=400, lr=1e-2, fd=fd, eval_every=4)
    out = []
    for memo_bytes in (1 << 28, 0):
        m = VBCModel(l_simplices, small_config(), seed=1)
        rep = train(m, "dirichlet", tc, seed=1, pool_size=1200, memo_bytes=memo_bytes)  # 3 batches, 4 epochs
        out.append((rep, [p.detach().clone() for p in m.parameters()]))
    (r1, p1), (r0, p0) = out
    assert r1.best_loss == r0.best_loss and r1.final_loss == r0.final_loss
    assert all(torch.equal(a, b) for a, b in zip(p1, p0))


@pytest.mark.parametrize("fd, kept", [("axes", 3), ("random", 6)])
def test_the_memo_keeps_each_recurring_stencil_once(fd, kept, monkeypatch, l_simplices):
    """3 batches, 4 epochs: axes stencils recur every epoch (3 kept), a 2D frame's rows every 2 (6)."""
    F = importlib.import_module("vbc.training.fit")
    made = []

    class Recording(PairMemo):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            made.append(self)

    monkeypatch.setattr(F, "PairMemo", Recording)
    train(VBCModel(l_simplices, small_config(), seed=1), "dirichlet", TrainConfig(steps=12, batch=400, lr=1e-2, fd=fd),
          seed=1, pool_size=1200)
    (memo,) = made
    assert len({key for key, _call in memo._kept if key[0] == "fit"}) == kept
    assert memo.hits >= 12 - kept


def test_held_out_checkpoints_are_measured_on_samples_no_step_trains_on(monkeypatch, l_simplices):
    """checkpoint='held-out': the checkpoint energy is evaluated at a batch of its own stream (none of
    the pool's points), the same batch at every checkpoint; 'pool' evaluates the pool's first batch."""
    F = importlib.import_module("vbc.training.fit")
    seen = {}
    real = F.energy_of

    def recording(model, energy, X, tc, **kw):
        seen.setdefault(kw.get("key") if kw.get("key") == "checkpoint" else "fit", []).append(X.detach().clone())
        return real(model, energy, X, tc, **kw)

    monkeypatch.setattr(F, "energy_of", recording)
    for mode in ("pool", "held-out"):
        seen.clear()
        tc = TrainConfig(steps=8, batch=300, lr=1e-2, eval_every=4, checkpoint=mode)
        rep = train(VBCModel(l_simplices, small_config(), seed=1), "tv", tc, seed=1, pool_size=1200)
        assert rep.steps_done == 8 and len(seen["checkpoint"]) == 3  # steps 0, 4, 8
        first = seen["checkpoint"][0]
        assert first.shape == (300, 2) and all(torch.equal(first, X) for X in seen["checkpoint"])
        pool = SamplePool(l_simplices.cage, tc.r, 1200, 1, "cpu").X
        shared = (first[:, None] == pool[None]).all(-1).any(1).sum().item()
        assert shared == (300 if mode == "pool" else 0)
    with pytest.raises(ValueError, match="checkpoint"):
        TrainConfig(checkpoint="train")
