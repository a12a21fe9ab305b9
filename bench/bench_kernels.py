"""Microbenchmarks behind the CPU kernel choices (bench/bench_kernels.md).

Each row times two ways of doing one thing, side by side in one process (medians):
- softplus over 1M float64 values: ``vbc.field.vecmath.softplus`` (polynomial, vectorized by
  LLVM) vs numba calling libm's ``log1p(exp(.))`` per element, with torch's softplus beside them;
- point location on woody (9,000 training points, pairs within r): the unrolled barycentric
  kernel vs the same loop over a run-time dimension;
- the sparse head's logits on woody's pairs (6,000 points within r = 5e-3 of the default
  preset's simplices, hidden width 64): ``pair_logits_forward`` (eight in-order partial sums as
  one 8-wide vector, ``vecmath.lane_sums8``) vs the same eight sums as scalar chains under the
  same flags (the previous kernel; equal bits), with full fast-math beside them;
- LeakyReLU forward + backward on (9000, 64): ``F.leaky_relu`` vs ``max(x, 0.01 x)``;
- one Adam step on the default hash table (8 x 2^15 x 2): ``fused=True`` vs the plain loop;
- the default hash grid's forward + backward pass on a step's points (2D: 9,000, 3D: 6,000;
  uniform in the unit box): the backward pass from the corners the forward pass kept (pooled
  arrays) vs recomputing them (the previous kernel; equal gradients, checked);
- the boundary distance of 100,000 interior samples (what a fit's sample pool needs):
  ``vbc.geometry.predicates.boundary_distance_3d`` (nearest-vertex bound, triangles culled by
  their bounding boxes) vs the minimum over every triangle, on the horse and the armadillo;
- reading the horse and armadillo meshes (OBJ): numpy's loadtxt for the common layout vs the
  line-by-line loop (which still reads every other layout).

Run: ``.venv/bin/python -m bench.bench_kernels`` (under a minute).
"""
from __future__ import annotations

import numba as nb
import numpy as np
import torch

from vbc.geometry.predicates import point_triangle_dist
from vbc.kernel_flags import FASTMATH_IN_ORDER
from vbc.simplices.locate import cell_of

from .common import DATA, median_time, write_table


def _softplus_rows() -> list:
    from vbc.field import vecmath

    @nb.njit(fastmath=True, error_model="numpy")
    def vec(x, out):
        for i in range(x.shape[0]):
            out[i] = vecmath.softplus(x[i])

    @nb.njit(fastmath=True)
    def libm(x, out):
        for i in range(x.shape[0]):
            v = x[i]
            out[i] = max(v, 0.0) + np.log1p(np.exp(-abs(v)))

    x = np.random.default_rng(0).normal(0, 5, 1_000_000)
    out = np.empty_like(x)
    t_vec = median_time(lambda: vec(x, out), repeat=15, warmup=2)
    t_lib = median_time(lambda: libm(x, out), repeat=15, warmup=2)
    xt = torch.as_tensor(x)
    t_torch = median_time(lambda: torch.nn.functional.softplus(xt), repeat=15, warmup=2)
    per = lambda t: f"{1e9 * t / len(x):.1f} ns"  # noqa: E731
    return [["softplus, 1M float64 (per element)", per(t_vec), per(t_lib), t_lib / t_vec,
             f"torch {per(t_torch)}"]]


@nb.njit(parallel=True, fastmath=True)
def _count_loop(X, lo, cell, res, ptr, items, A, o, ginv, dist, out):
    """The location count pass with loops over a run-time dimension (the previous kernel)."""
    n, d = X.shape
    for i in nb.prange(n):
        cid = cell_of(X, i, lo, cell, res)
        m = 0
        b = np.empty(4)
        for q in range(ptr[cid], ptr[cid + 1]):
            s = items[q]
            tot = 0.0
            dmin = 1e30
            for r in range(d):
                v = 0.0
                for c in range(d):
                    v += A[s, r, c] * (X[i, c] - o[s, c])
                b[r + 1] = v
                tot += v
                dmin = min(dmin, v * ginv[s, r + 1])
            dmin = min(dmin, (1.0 - tot) * ginv[s, 0])
            if dmin >= -dist:
                m += 1
        out[i + 1] = m


def _location_rows() -> list:
    from vbc.geometry import read_cage, read_mesh, sample_inside
    from vbc.simplices import build_virtual_simplices
    from vbc.simplices.locate import SimplexLocator, _pairs_kernel

    cage = read_cage(DATA / "2d/woody_cage.txt")
    vs = build_virtual_simplices(cage, read_mesh(DATA / "2d/woody_mesh.obj").V, seed=0)
    r = 5e-4
    loc = SimplexLocator(vs.corners_unit, dilate=r)
    X = sample_inside(cage, 9000, np.random.default_rng(1)).astype(np.float64)
    lo, ptr_c, items, A, o = loc.cpu_tables()
    gi = loc._ginv.numpy().astype(np.float64)
    n, d = X.shape
    ptr = np.zeros(n + 1, np.int64)
    e1, e2, e3 = np.zeros(1, np.int64), np.zeros((1, d + 1), np.float32), np.zeros(1, np.float32)
    best, no_mark = np.zeros(n), np.zeros(0, np.uint8)  # best: unused when dist >= 0; no marks
    t_new = median_time(lambda: _pairs_kernel(X, lo, loc.cell, loc.res, ptr_c, items, A, o, gi, r, best, True,
                                              ptr, e1, e1, e2, e3, no_mark, e1), repeat=15, warmup=2)
    out = np.zeros(n + 1, np.int64)
    t_old = median_time(lambda: _count_loop(X, lo, loc.cell, loc.res, ptr_c, items, A, o, gi, r, out),
                        repeat=15, warmup=2)
    assert np.array_equal(out[1:], ptr[1:])
    return [["location count pass, woody, 9,000 points", f"{1e3 * t_new:.2f} ms", f"{1e3 * t_old:.2f} ms",
             t_old / t_new, "unrolled vs loops over d"]]


@nb.njit(parallel=True, fastmath=FASTMATH_IN_ORDER)
def _head_scalar_chains(h, W, b, ptr, sid):
    """The head's logits as eight scalar running sums (the previous kernel)."""
    H = h.shape[1]
    out = np.empty(sid.shape[0], np.float32)
    for i in nb.prange(h.shape[0]):
        for j in range(ptr[i], ptr[i + 1]):
            s = sid[j]
            z = np.float32(0.0)
            a0, a1, a2, a3, a4, a5, a6, a7 = z, z, z, z, z, z, z, z
            k = 0
            while k + 8 <= H:
                a0 += h[i, k] * W[s, k]
                a1 += h[i, k + 1] * W[s, k + 1]
                a2 += h[i, k + 2] * W[s, k + 2]
                a3 += h[i, k + 3] * W[s, k + 3]
                a4 += h[i, k + 4] * W[s, k + 4]
                a5 += h[i, k + 5] * W[s, k + 5]
                a6 += h[i, k + 6] * W[s, k + 6]
                a7 += h[i, k + 7] * W[s, k + 7]
                k += 8
            while k < H:
                a0 += h[i, k] * W[s, k]
                k += 1
            out[j] = b[s] + (((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7)))
    return out


@nb.njit(parallel=True, fastmath=True)
def _head_full_fastmath(h, W, b, ptr, sid):
    """The head's logits as one running sum, reassociated by LLVM (not reproducible)."""
    out = np.empty(sid.shape[0], np.float32)
    for i in nb.prange(h.shape[0]):
        for j in range(ptr[i], ptr[i + 1]):
            s = sid[j]
            a = np.float32(0.0)
            for k in range(h.shape[1]):
                a += h[i, k] * W[s, k]
            out[j] = b[s] + a
    return out


def _head_rows() -> list:
    from vbc.field.pairs_numba import pair_logits_forward
    from vbc.geometry import read_cage, sample_inside
    from vbc.simplices import build_virtual_simplices
    from vbc.simplices.locate import SimplexLocator
    from vbc.training import get_preset

    cage = read_cage(DATA / "2d/woody_cage.txt")
    vs = build_virtual_simplices(cage, max_per_vertex=get_preset("fast").max_per_vertex(2), seed=0)
    r = 5e-3
    X = sample_inside(cage, 6000, np.random.default_rng(1))  # unit frame
    pairs = SimplexLocator(vs.corners_unit, dilate=r).pairs(torch.as_tensor(X), r)
    ptr, sid = pairs.ptr.numpy(), pairs.sid.numpy()
    rng = np.random.default_rng(2)
    h = rng.standard_normal((len(X), 64)).astype(np.float32)
    W = rng.standard_normal((len(vs.simplices), 64)).astype(np.float32)
    b = rng.standard_normal(len(vs.simplices)).astype(np.float32)
    f = {"vector": pair_logits_forward, "scalar": _head_scalar_chains, "full": _head_full_fastmath}
    t = {k: median_time(lambda g=g: g(h, W, b, ptr, sid), repeat=31, warmup=2) for k, g in f.items()}
    assert np.array_equal(pair_logits_forward(h, W, b, ptr, sid), _head_scalar_chains(h, W, b, ptr, sid))
    return [[f"head logits, woody, {len(sid):,} pairs x 64", f"{1e3 * t['vector']:.2f} ms",
             f"{1e3 * t['scalar']:.2f} ms", t["scalar"] / t["vector"],
             f"8-wide vector vs 8 scalar chains (equal bits); full fast-math {1e3 * t['full']:.2f} ms"]]


@nb.njit(parallel=True)
def _distance_every_face(P, V, F):
    """The boundary distance as the minimum over every face (the previous kernel)."""
    out = np.empty(P.shape[0])
    for i in nb.prange(P.shape[0]):
        best = 1e300
        for f in range(F.shape[0]):
            best = min(best, point_triangle_dist(P[i], V[F[f, 0]], V[F[f, 1]], V[F[f, 2]]))
        out[i] = best
    return out


def _boundary_distance_rows() -> list:
    from vbc.geometry import read_cage, sample_inside
    from vbc.geometry.predicates import boundary_distance_3d as boundary_distance

    rows = []
    for name in ("3d/horse_cage.obj", "3d/armadillo_cage.obj"):
        cage = read_cage(DATA / name)
        V, F = cage.boundary_unit
        X = sample_inside(cage, 100_000, np.random.default_rng(0))
        assert np.array_equal(boundary_distance(X, V, F), _distance_every_face(X, V, F))
        t_new = median_time(lambda: boundary_distance(X, V, F), repeat=5, warmup=1)
        t_old = median_time(lambda: _distance_every_face(X, V, F), repeat=5, warmup=1)
        rows.append([f"boundary distance, {name.split('/')[1].split('_')[0]} ({len(F)} faces), 100,000 points",
                     f"{1e3 * t_new:.0f} ms", f"{1e3 * t_old:.0f} ms", t_old / t_new,
                     "culled vs every triangle (equal values)"])
    return rows


def _obj_rows() -> list:
    from vbc.geometry import io

    rows = []
    for name in ("3d/horse_mesh.obj", "3d/armadillo_mesh.obj"):
        t_bulk = median_time(lambda: io.read_mesh(DATA / name), repeat=5, warmup=1)
        bulk = io._parse_obj_bulk
        io._parse_obj_bulk = lambda text: None
        try:
            m = io.read_mesh(DATA / name)
            t_loop = median_time(lambda: io.read_mesh(DATA / name), repeat=5, warmup=1)
        finally:
            io._parse_obj_bulk = bulk
        fast = io.read_mesh(DATA / name)
        assert np.array_equal(fast.V, m.V) and np.array_equal(fast.F, m.F)
        rows.append([f"read_mesh, {name.split('/')[1]} ({len(m.V):,} vertices)", f"{1e3 * t_bulk:.0f} ms",
                     f"{1e3 * t_loop:.0f} ms", t_loop / t_bulk, "loadtxt vs line loop (equal arrays)"])
    return rows


def _torch_rows() -> list:
    x = torch.randn(9000, 64, requires_grad=True)

    def step(f):
        f(x).sum().backward()

    t_leaky = median_time(lambda: step(lambda v: torch.nn.functional.leaky_relu(v, 0.01)), repeat=21, warmup=3)
    t_max = median_time(lambda: step(lambda v: torch.maximum(v, 0.01 * v)), repeat=21, warmup=3)
    rows = [["LeakyReLU fwd + bwd, (9000, 64)", f"{1e3 * t_leaky:.2f} ms", f"{1e3 * t_max:.2f} ms",
             t_max / t_leaky, "F.leaky_relu vs max(x, 0.01 x)"]]
    times = {}
    for fused in (True, False):
        p = torch.nn.Parameter(torch.randn(8, 2 ** 15, 2))
        opt = torch.optim.Adam([p], lr=1e-3, fused=fused)
        p.grad = torch.randn_like(p)
        times[fused] = median_time(opt.step, repeat=21, warmup=3)
    rows.append(["Adam step, hash table 8 x 2^15 x 2", f"{1e3 * times[True]:.2f} ms", f"{1e3 * times[False]:.2f} ms",
                 times[False] / times[True], "fused=True vs plain"])
    return rows


def _hashgrid_rows() -> list:
    from vbc.field import hashgrid_numba as H
    from vbc.field.encoding import HashGridEncoding
    from vbc.training.presets import _FAST_FIELD as c

    rows = []
    for dim, n in ((2, 9_000), (3, 6_000)):
        enc = HashGridEncoding(dim, c.levels, c.features, c.log2_table, c.base_resolution, c.max_resolution)
        x = torch.rand(n, dim, generator=torch.Generator().manual_seed(0))
        go = torch.randn(n, enc.out_dim, generator=torch.Generator().manual_seed(1))
        res, dense = np.asarray(enc.resolutions, np.int64), enc.dense.numpy()

        def step(keep):
            out = H.HashGridFunction.apply(x, enc.table, res, dense, enc.smoothstep, keep)
            return torch.autograd.grad(out, enc.table, go)[0]

        assert torch.equal(step(True), step(False))
        times = {}
        for keep in (True, False, True, False):  # interleaved, the medians of the later round kept
            times[keep] = median_time(lambda: step(keep), repeat=41, warmup=3)
        rows.append([f"hash grid fwd + bwd, {dim}D default ({c.levels} x 2^{c.log2_table} x {c.features}), "
                     f"{n:,} points", f"{1e3 * times[True]:.2f} ms", f"{1e3 * times[False]:.2f} ms",
                     times[False] / times[True], "backward from kept corners vs recomputed (equal gradients)"])
    return rows


def main(quick: bool = False) -> None:
    torch.set_flush_denormal(True)
    rows = _softplus_rows() + _location_rows() + _head_rows() + _torch_rows() + _hashgrid_rows() + _boundary_distance_rows() + _obj_rows()
    write_table("bench_kernels", "CPU kernel choices (microbenchmarks)",
                ["what", "chosen", "alternative", "alternative / chosen", "note"], rows,
                notes="Medians of repeated runs in one process; see bench/bench_kernels.py for each case.")


if __name__ == "__main__":
    main()
