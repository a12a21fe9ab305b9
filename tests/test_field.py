"""The VBC field: constraints by construction, heads agree, encodings agree, persistence."""
import numpy as np
import pytest
import torch

from vbc.errors import ModelFileError, OutsideError
from vbc.field.config import FieldConfig
from vbc.field.encoding import HashGridEncoding
from vbc.field.model import VBCModel, load_model
from vbc.geometry import sample_inside
from vbc.simplices import build_virtual_simplices

from .conftest import check_coordinates, check_lagrange, small_config

SMALL = small_config()


def _model(cage, head="sparse", seed=0):
    vs = build_virtual_simplices(cage, coverage_samples=2000)
    m = VBCModel(vs, FieldConfig(**{**SMALL.as_dict(), "head": head}), seed=seed)
    with torch.no_grad():  # a non-trivial field: random hash table and weights
        m.encoding.table.normal_(0, 1)
    return m


def _boundary_points(cage, n, rng):
    if cage.dim == 2:
        a, b = cage.V[cage.F[:, 0]], cage.V[cage.F[:, 1]]
        e = rng.integers(0, len(a), n)
        t = rng.random((n, 1))
        return a[e] + t * (b[e] - a[e])
    f = rng.integers(0, len(cage.F), n)
    B = rng.dirichlet(np.ones(3), n)
    return np.einsum("nk,nkd->nd", B, cage.V[cage.F[f]])


def _check_constraints(model, X, tol=1e-12):
    """The constraints of W = model(X) to float64 round-off (of the cage's size)."""
    W = model(X)
    check_coordinates(W, model.cage.V, X, tol=tol)
    return W


@pytest.mark.parametrize("which", ["l_cage", "cube_cage"])
def test_constraints_hold_inside_on_boundary_and_at_vertices(which, request, rng):
    cage = request.getfixturevalue(which)
    m = _model(cage)
    X = cage.norm.from_unit(sample_inside(cage, 3000, rng))
    _check_constraints(m, X)
    _check_constraints(m, _boundary_points(cage, 1000, rng))
    W = _check_constraints(m, cage.V)
    check_lagrange(W, tol=1e-12)


def test_constraints_on_real_cage_woody(rng):
    from vbc.geometry import read_cage

    from .conftest import data_path

    cage = read_cage(data_path("2d/woody_cage.txt"))
    m = _model(cage)
    _check_constraints(m, cage.norm.from_unit(sample_inside(cage, 2000, rng)))
    check_lagrange(m(cage.V), tol=1e-12)


def test_vertex_barycentrics_exact_on_thin_simplices_horse():
    """W(v_j) is a mixture of the barycentrics of v_j in its simplices, so the Lagrange property
    holds for every mixture only if each of those is one-hot: float32 points and affine maps gave
    errors of 2.5e-5 on the horse's thin tetrahedra."""
    from vbc.geometry import read_cage, read_mesh

    from .conftest import data_path

    cage = read_cage(data_path("3d/horse_cage.obj"))
    vs = build_virtual_simplices(cage, read_mesh(data_path("3d/horse_mesh.obj")).V, coverage_samples=5000)
    m = VBCModel(vs, SMALL, seed=0)
    for backend in ("numba", "torch"):  # the torch path is the one CUDA runs
        pr = m.locator().pairs(torch.as_tensor(cage.Vn, dtype=torch.float64), None, 1e-6, backend=backend)
        onehot = (m.simplices[pr.sid] == pr.pt[:, None]).to(pr.bary.dtype)
        assert (pr.bary - onehot).abs().max() < 1e-6, backend
    assert np.abs(m(cage.V) - np.eye(cage.n_vertices)).max() < 1e-5
    t = VBCModel(vs, FieldConfig(**{**SMALL.as_dict(), "encoding_impl": "torch"}), seed=0)
    assert t.backend == "torch"
    assert np.abs(t(cage.V) - np.eye(cage.n_vertices)).max() < 1e-5


@pytest.mark.parametrize("which", ["l_cage", "cube_cage"])
def test_sparse_and_dense_heads_give_the_same_coordinates(which, request, rng):
    cage = request.getfixturevalue(which)
    a = _model(cage, "sparse")
    b = _model(cage, "dense")
    b.load_state_dict(a.state_dict())
    X = cage.norm.from_unit(sample_inside(cage, 2000, rng))
    assert np.abs(a(X) - b(X)).max() < 1e-5


def test_sparse_head_gradients_match_dense(l_cage, rng):
    a, b = _model(l_cage, "sparse"), _model(l_cage, "dense")
    b.load_state_dict(a.state_dict())
    x = torch.as_tensor(sample_inside(l_cage, 500, rng), dtype=torch.float32)
    for m in (a, b):
        m.zero_grad()
        W, _ = m.coords_mollified(x, 5e-3, 3000.0)
        (W * torch.arange(W.shape[1])).sum().backward()
    ga = a.head.linear.weight.grad
    gb = b.head.linear.weight.grad
    assert torch.allclose(ga, gb, atol=1e-5 * ga.abs().max())


@pytest.mark.parametrize("dim", [2, 3])
def test_numba_hash_grid_matches_torch(dim):
    enc = HashGridEncoding(dim, levels=6, features=2, log2_table=12, base_resolution=4, max_resolution=256)
    with torch.no_grad():
        enc.table.normal_()
    x = torch.rand(4000, dim, generator=torch.Generator().manual_seed(0))
    a = enc.forward_torch(x)
    b = enc(x)
    assert torch.allclose(a, b, atol=1e-5)
    g = torch.randn_like(a)
    ga = torch.autograd.grad((a * g).sum(), enc.table)[0]
    gb = torch.autograd.grad((enc(x) * g).sum(), enc.table)[0]
    assert torch.allclose(ga, gb, atol=1e-4)


@pytest.mark.parametrize("dim", [2, 3])
def test_hash_grid_backward_from_kept_corners_is_the_recomputed_one_bit_for_bit(dim, monkeypatch):
    """A differentiated forward pass keeps its corners for the backward pass; the gradient is the
    one recomputed from x, bit for bit, also through a second backward (retain_graph), and a pass
    under no_grad keeps nothing."""
    from vbc.field import hashgrid_numba as H

    enc = HashGridEncoding(dim, levels=6, features=2, log2_table=12, base_resolution=4, max_resolution=256)
    with torch.no_grad():
        enc.table.normal_()
    x = torch.rand(3000, dim, generator=torch.Generator().manual_seed(1))
    g = torch.randn(3000, enc.out_dim, generator=torch.Generator().manual_seed(2))
    res, dense = np.asarray(enc.resolutions, np.int64), enc.dense.numpy()
    recomputed = torch.autograd.grad((H.HashGridFunction.apply(x, enc.table, res, dense, True, False) * g).sum(),
                                     enc.table)[0]
    out = enc(x)  # grad enabled: keeps
    assert out.grad_fn is not None
    first = torch.autograd.grad((out * g).sum(), enc.table, retain_graph=True)[0]
    second = torch.autograd.grad((out * g).sum(), enc.table)[0]  # the kept corners went back to the pool
    assert torch.equal(first, recomputed) and torch.equal(second, recomputed)
    pooled = {id(r) for r, _ in H._POOL}
    for m in (3000, 2900, 2950, 2800):  # a step's point count varies: the pooled pair serves nearby counts
        grads = torch.autograd.grad((enc(x[:m]) * g[:m]).sum(), enc.table)[0]
        if m == 2800:
            ref = H.HashGridFunction.apply(x[:m], enc.table, res, dense, True, False)
            assert torch.equal(grads, torch.autograd.grad((ref * g[:m]).sum(), enc.table)[0])
    assert len(H._POOL) <= H.POOL_SIZE and pooled & {id(r) for r, _ in H._POOL}
    def no_keeping(shape):
        raise AssertionError("a pass that will not be differentiated kept its corners")

    monkeypatch.setattr(H, "_take", no_keeping)
    with torch.no_grad():
        torch.testing.assert_close(enc(x), out.detach(), rtol=0, atol=0)
    enc.table.requires_grad_(False)
    torch.testing.assert_close(enc(x), out.detach(), rtol=0, atol=0)


def test_mollified_coordinates_tend_to_exact_inside(l_cage, rng):
    m = _model(l_cage)
    x = torch.as_tensor(sample_inside(l_cage, 1000, rng, min_boundary_dist=0.01), dtype=torch.float32)
    with torch.no_grad():
        W_exact, _ = m.coords_unit(x)
        W_moll, valid = m.coords_mollified(x, 5e-3, 1e6)
    assert valid.all()
    # away from simplex boundaries (farther than r) the two agree
    assert (W_moll - W_exact).abs().max(1).values.median() < 1e-5


def test_save_load_round_trip_and_bad_files(l_cage, tmp_path, rng):
    m = _model(l_cage)
    p = tmp_path / "m.vbc"
    m.save(p)
    m2 = load_model(p)
    X = l_cage.norm.from_unit(sample_inside(l_cage, 500, rng))
    assert np.array_equal(m(X), m2(X))
    assert np.array_equal(m2.cage.V, l_cage.V)
    bad = tmp_path / "bad.vbc"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelFileError):
        load_model(bad)
    from safetensors.torch import save_file

    foreign = tmp_path / "foreign.vbc"
    save_file({"x": torch.zeros(1)}, str(foreign), metadata={"format": "something-else"})
    with pytest.raises(ModelFileError, match="not a vbc model"):
        load_model(foreign)
    newer = tmp_path / "newer.vbc"
    save_file({"x": torch.zeros(1)}, str(newer), metadata={"format": "vbc-model", "format_version": "99"})
    with pytest.raises(ModelFileError, match="newer"):
        load_model(newer)


def test_points_outside_raise(l_cage):
    m = _model(l_cage)
    from vbc.coordinates import evaluate

    with pytest.raises(OutsideError):
        evaluate(m, np.array([[1.5, 1.5]]))
    W = evaluate(m, np.array([[1.5, 1.5], [0.5, 0.5]]), outside="nan")
    assert np.isnan(W[0]).all() and np.isfinite(W[1]).all()


@pytest.mark.parametrize("which", ["l_cage", "cube_cage"])
def test_torch_backend_matches_numba_kernels(which, request, rng):
    """The pure-torch path (the one CUDA runs) computes the same coordinates and gradients."""
    cage = request.getfixturevalue(which)
    a = _model(cage)
    b = VBCModel(a.vs, FieldConfig(**{**SMALL.as_dict(), "encoding_impl": "torch"}), seed=0)
    b.load_state_dict(a.state_dict())
    assert a.backend == "numba" and b.backend == "torch"
    X = cage.norm.from_unit(sample_inside(cage, 1000, rng))
    assert np.abs(a(X) - b(X)).max() < 1e-5
    x = torch.as_tensor(sample_inside(cage, 400, rng), dtype=torch.float32)
    grads = []
    target = torch.rand(len(x), cage.n_vertices, generator=torch.Generator().manual_seed(0))
    for m in (a, b):
        m.zero_grad()
        W, valid = m.coords_mollified(x, 8e-3, 1000.0)
        ((W - target) ** 2).sum().backward()
        grads.append((m.head.linear.weight.grad.clone(), m.encoding.table.grad.clone()))
    for ga, gb in zip(*grads):
        assert torch.allclose(ga, gb, atol=1e-4 * ga.abs().max())


@pytest.mark.parametrize("hidden", [13, 64])
def test_sparse_head_kernels_match_a_dense_product(hidden, rng):
    """The numba head (eight partial sums, a remainder loop for widths not a multiple of 8) and
    its backward pass against torch's dense product on the same pairs."""
    from vbc.field.pairs_numba import PairLogits

    n, S = 50, 9
    h = torch.as_tensor(rng.standard_normal((n, hidden)), dtype=torch.float32).requires_grad_()
    W = torch.as_tensor(rng.standard_normal((S, hidden)), dtype=torch.float32).requires_grad_()
    b = torch.as_tensor(rng.standard_normal(S), dtype=torch.float32).requires_grad_()
    counts = rng.integers(0, 5, n)
    ptr = torch.as_tensor(np.r_[0, np.cumsum(counts)], dtype=torch.int64)
    sid = torch.as_tensor(rng.integers(0, S, int(counts.sum())), dtype=torch.int64)
    pt = torch.repeat_interleave(torch.arange(n), torch.as_tensor(counts))
    g = torch.as_tensor(rng.standard_normal(len(sid)), dtype=torch.float32)
    out = PairLogits.apply(h, W, b, ptr, sid)
    ref = (h[pt] * W[sid]).sum(1) + b[sid]
    assert torch.allclose(out, ref, atol=1e-5)
    grads = torch.autograd.grad(out, (h, W, b), g)
    want = torch.autograd.grad(ref, (h, W, b), g)
    for a, e in zip(grads, want):
        assert torch.allclose(a, e, atol=1e-5)


@pytest.mark.parametrize("hidden", [3, 8, 13, 64, 256])
def test_the_heads_vector_dot_adds_in_the_order_of_eight_scalar_sums(hidden, rng):
    """head_logit's 8-wide vector lanes (vecmath.lane_sums8) give the bits of eight scalar
    running sums in block order, the remainder on the first, compiled with the same flags: the
    fixed order that keeps a seeded fit the same whether its kernels compile or load."""
    import numba as nb

    from vbc.field.pairs_numba import head_logit
    from vbc.kernel_flags import FASTMATH_IN_ORDER

    @nb.njit(fastmath=FASTMATH_IN_ORDER)
    def scalar(h, W, b):
        out = np.empty((h.shape[0], W.shape[0]), np.float32)
        for i in range(h.shape[0]):
            for s in range(W.shape[0]):
                a = np.zeros(8, np.float32)
                for k in range(h.shape[1] - h.shape[1] % 8):
                    a[k % 8] += h[i, k] * W[s, k]
                for k in range(h.shape[1] - h.shape[1] % 8, h.shape[1]):
                    a[0] += h[i, k] * W[s, k]
                out[i, s] = b[s] + (((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7])))
        return out

    @nb.njit(fastmath=FASTMATH_IN_ORDER)
    def vector(h, W, b):
        out = np.empty((h.shape[0], W.shape[0]), np.float32)
        for i in range(h.shape[0]):
            for s in range(W.shape[0]):
                out[i, s] = head_logit(h, i, W, b, s)
        return out

    h = rng.standard_normal((20, hidden)).astype(np.float32)
    W = rng.standard_normal((7, hidden)).astype(np.float32)
    b = rng.standard_normal(7).astype(np.float32)
    got, want = vector(h, W, b), scalar(h, W, b)
    assert np.array_equal(got, want)
    assert np.allclose(got, h.astype(np.float64) @ W.T.astype(np.float64) + b, atol=1e-4)


def test_vectorizable_softplus_and_sigmoid_match_torch():
    import numba as nb

    from vbc.field import vecmath

    @nb.njit
    def apply(x):
        sp, sg = np.empty_like(x), np.empty_like(x)
        for i in range(x.shape[0]):
            sp[i] = vecmath.softplus(x[i])
            sg[i] = vecmath.sigmoid(x[i])
        return sp, sg

    x = np.concatenate([np.linspace(-700, 50, 20001), np.random.default_rng(0).normal(0, 5, 5000)])
    sp, sg = apply(x)
    t = torch.as_tensor(x)
    ref_sp, ref_sg = torch.nn.functional.softplus(t).numpy(), torch.sigmoid(t).numpy()
    assert (np.abs(sp - ref_sp) / ref_sp).max() < 1e-8
    assert (np.abs(sg - ref_sg) / ref_sg).max() < 1e-8


@pytest.mark.parametrize("which", ["l_cage", "cube_cage"])
def test_fused_inference_matches_the_pair_path(which, request, rng):
    """model(X) on the CPU runs one fused kernel; it is the same function as the pair pipeline."""
    cage = request.getfixturevalue(which)
    m = _model(cage)
    X = cage.norm.from_unit(sample_inside(cage, 1500, rng))
    W_pairs, cov = m.coords_unit(torch.as_tensor(cage.norm.to_unit(X), dtype=torch.float64))
    assert bool(cov.all())
    assert np.abs(m(X) - W_pairs.detach().double().numpy()).max() < 1e-6


def _every_path(cage):
    """One field on every code path: (fused numba inference + numba pair kernels, torch path).
    The backend is chosen once, at construction, from the configuration and the device."""
    a = _model(cage)
    b = VBCModel(a.vs, FieldConfig(**{**SMALL.as_dict(), "encoding_impl": "torch"}), seed=0)
    b.load_state_dict(a.state_dict())
    assert a.backend == "numba" and b.backend == "torch"
    return a, b


def _set_logits(models, case, rng):
    S = len(models[0].simplices)
    if case == "mixed":  # magnitudes from overflow-free to far below any underflow, per simplex
        bias = torch.as_tensor(rng.choice([-1e4, -700.0, -80.0, -32.0, 0.0, 30.0], S), dtype=torch.float32)
    elif case == "nonfinite":  # a diverged field: the one fallback (uniform), still valid
        bias = torch.as_tensor(rng.choice([np.nan, np.inf, -np.inf, 0.0], S), dtype=torch.float32)
    else:
        bias = torch.full((S,), float(case))
    for m in models:
        with torch.no_grad():
            m.head.linear.weight.mul_(0.0 if case != "mixed" else 1.0)
            m.head.linear.bias.copy_(bias)


@pytest.mark.parametrize("case", ["-32", "-80", "-1e4", "3e38", "mixed", "nonfinite"])
def test_underflowing_and_nonfinite_logits_give_valid_coordinates_on_every_path(l_cage, rng, case):
    """Every logit at -32, -80, -1e4 or 3e38 (float32 sums overflow), mixed magnitudes, or non-finite:
    every constraint holds on
    the fused inference, the numba pair kernels (fine-tuning), the torch path and the mollified
    training fields of both backends."""
    models = _every_path(l_cage)
    _set_logits(models, case, rng)
    X = np.concatenate([l_cage.norm.from_unit(sample_inside(l_cage, 500, rng)), _boundary_points(l_cage, 100, rng)])
    xn = torch.as_tensor(l_cage.norm.to_unit(X))
    Vn = torch.as_tensor(l_cage.Vn)
    for m in models:
        check_coordinates(m(X), l_cage.V, X, tol=1e-12)
        check_lagrange(m(l_cage.V), tol=1e-12)
        W, cov = m.coords_unit(xn)
        assert bool(cov.all())
        check_coordinates(W.double().detach().numpy(), l_cage.Vn, xn.numpy(), tol=1e-5)
        x_in = torch.as_tensor(sample_inside(l_cage, 300, rng), dtype=torch.float32)
        Wm, valid = m.coords_mollified(x_in, 5e-3, 3000.0)
        assert bool(valid.all())
        Wm = Wm.detach().double()
        assert (Wm.sum(1) - 1).abs().max() < 1e-5 and Wm.min() > -1e-2
        assert (Wm @ Vn - x_in.double()).abs().max() < 1e-5


def test_reproduction_to_round_off_at_a_million_points():
    """W V = x to float64 round-off: only simplices that contain the point are mixed (a
    tolerance only for points on shared faces), at 1e6 random points of a concave 2D cage."""
    from vbc.demo import bundled
    from vbc.geometry import read_cage

    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    m = _model(cage)
    X = cage.norm.from_unit(sample_inside(cage, 10 ** 6, np.random.default_rng(0)))
    check_coordinates(m(X), cage.V, X, tol=1e-12)
    torch_path = VBCModel(m.vs, FieldConfig(**{**SMALL.as_dict(), "encoding_impl": "torch"}), seed=0)
    torch_path.load_state_dict(m.state_dict())
    check_coordinates(torch_path(X[:20000]), cage.V, X[:20000], tol=1e-12)


def _rewrite_model(src, dst, tensors=None, drop=(), meta=None, config=None):
    """Copy a model file with some tensors replaced or dropped and metadata / config changed."""
    import json

    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(src), framework="pt") as f:
        md = dict(f.metadata())
        T = {k: f.get_tensor(k) for k in f.keys()}
    T.update(tensors or {})
    for k in drop:
        T.pop(k)
    if config:
        md["config"] = json.dumps({**json.loads(md["config"]), **config})
    md.update(meta or {})
    save_file(T, str(dst), metadata=md)


def _corruptions(S, table_shape=(1,)):
    bad_s = S.clone()
    bad_s[0, 0] = -1
    flat = S.clone()
    flat[0, 1] = flat[0, 0]
    big = S.clone()
    big[0, 0] = 10 ** 6
    return {
        "no simplices": dict(drop=["simplices"]),
        "no cage.V": dict(drop=["cage.V"]),
        "no cage.F": dict(drop=["cage.F"]),
        "negative simplex index": dict(tensors={"simplices": bad_s}),
        "simplex index out of range": dict(tensors={"simplices": big}),
        "degenerate simplex": dict(tensors={"simplices": flat}),
        "inf head bias": dict(tensors={"param.head.linear.bias": torch.full((len(S),), float("inf"))}),
        "nan hash table": dict(tensors={"param.encoding.table": torch.full(table_shape, float("nan"))}),
        "400 TB hash table": dict(config={"log2_table": 40}),
        "huge hidden": dict(config={"hidden": 10 ** 7}),
        "config / weights mismatch": dict(config={"hidden": 64}),
        "float config": dict(config={"levels": 4.5}),
        "zero scale": dict(meta={"norm": '{"offset": [0, 0], "scale": 0.0}'}),
        "nan offset": dict(meta={"norm": '{"offset": [NaN, 0], "scale": 1.0}'}),
        "no config": dict(meta={"config": "[1]"}),
        "deep JSON": dict(meta={"stats": "[" * 100000}),
    }


@pytest.mark.parametrize("case", list(_corruptions(torch.zeros((3, 3), dtype=torch.long))))
def test_corrupt_model_files_are_refused_with_one_line_exit_2(l_cage, tmp_path, capsys, case):
    from .conftest import error_line, run_cli

    m = _model(l_cage)
    good = tmp_path / "m.vbc"
    m.save(good)
    bad = tmp_path / "bad.vbc"
    _rewrite_model(good, bad, **_corruptions(m.simplices.clone(), tuple(m.encoding.table.shape))[case])
    with pytest.raises(ModelFileError):
        load_model(bad)
    pts = tmp_path / "p.npy"
    np.save(pts, l_cage.norm.from_unit(sample_inside(l_cage, 10, np.random.default_rng(0))))
    out = tmp_path / "W.npy"
    rc, _, err = run_cli(["eval", bad, pts, "-o", out], capsys)
    assert rc == 2 and "corrupt" in error_line(err)
    assert not out.exists()
