"""Cages, I/O, normalization, winding numbers, sampling, simplex barycentrics."""
import numpy as np
import pytest
import torch

from vbc.errors import CageError, VBCError
from vbc.geometry import (make_cage, read_cage, read_mesh, read_points, sample_inside,
                          sample_near_outside, simplex_barycentric, simplex_barycentric_torch)

from .conftest import L_SHAPE, cube_mesh, data_path


def test_simplex_barycentric_reproduces_points_and_sums_to_one(rng):
    for d in (2, 3):
        S = rng.normal(size=(500, d + 1, d))
        X = rng.normal(size=(500, d))
        B = simplex_barycentric(X, S)
        assert np.allclose(B.sum(1), 1)
        assert np.allclose(np.einsum("nk,nkd->nd", B, S), X)
        Bt = simplex_barycentric_torch(torch.tensor(X), torch.tensor(S))
        assert torch.allclose(Bt, torch.tensor(B))


def test_simplex_barycentric_is_lagrange_at_corners(rng):
    S = rng.normal(size=(3, 4))[None].repeat(1, 0).reshape(1, 4, 3)
    B = simplex_barycentric(S[0], np.repeat(S, 4, 0))
    assert np.allclose(B, np.eye(4))


def test_polygon_orientation_is_fixed_and_vertex_order_kept():
    cw = L_SHAPE[::-1].copy()
    c = make_cage(cw)
    assert np.array_equal(c.V, cw)  # file order kept
    assert c.volume() > 0  # edges counter-clockwise


def test_self_intersecting_polygon_is_rejected():
    with pytest.raises(CageError, match="intersects itself"):
        make_cage(np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float))


def test_duplicate_vertex_is_merged_or_rejected_when_strict():
    from vbc.errors import VBCWarning

    V = np.array([[0, 0], [1, 0], [1, 0], [0, 1]], float)
    with pytest.raises(CageError, match=r"vertices 2 and 3 \(1-based\) are exact duplicates"):
        make_cage(V, strict=True)
    with pytest.warns(VBCWarning, match="duplicate"):
        c = make_cage(V)
    assert c.n_vertices == 4 and c.n_merged == 1


def test_open_or_misoriented_mesh_is_rejected_when_strict_else_a_winding_domain():
    from vbc.errors import VBCWarning

    V, F = cube_mesh()
    with pytest.raises(CageError, match="not closed"):
        make_cage(V, F[:-1], strict=True)
    F2 = F.copy()
    F2[0] = F2[0, ::-1]
    with pytest.raises(CageError, match="consistently oriented"):
        make_cage(V, F2, strict=True)
    with pytest.warns(VBCWarning, match="open mesh: 1 boundary loop; inside = winding number >= 0.5"):
        assert make_cage(V, F[:-1]).domain == "winding"
    with pytest.warns(VBCWarning, match="inconsistent orientation"):
        c = make_cage(V, F2)
    # reoriented: the winding number is 1 inside, 0 outside
    assert np.allclose(c.winding_number_unit(np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5]])), [1, 0], atol=1e-9)


def test_self_intersecting_mesh_is_rejected():
    V, F = cube_mesh()
    V2 = V.copy()
    V2[7] = [-0.5, -0.5, -0.5]  # pull a corner through the opposite corner
    with pytest.raises(CageError, match="intersect"):
        make_cage(V2, F, strict=True)


def test_inward_mesh_is_flipped_outward():
    V, F = cube_mesh()
    c = make_cage(V, F[:, ::-1])
    assert c.volume() > 0


def test_normalization_keeps_aspect_and_round_trips(l_cage, rng):
    Vn = l_cage.Vn
    assert np.isclose(Vn.min(), 0) and np.isclose(Vn.max(), 1)
    X = rng.normal(size=(10, 2))
    assert np.allclose(l_cage.norm.from_unit(l_cage.norm.to_unit(X)), X)


def test_winding_number_inside_outside_and_boundary(l_cage, cube_cage):
    assert l_cage.contains(np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5]])).all()
    assert not l_cage.contains(np.array([[1.5, 1.5], [3, 3]])).any()
    assert l_cage.contains(np.array([[1.0, 1.5], [2.0, 0.5], [1, 1]])).all()  # on edges / vertex
    assert cube_cage.contains(np.array([[0.5, 0.5, 0.5], [1, 0.5, 0.5], [1, 1, 1]])).all()
    assert not cube_cage.contains(np.array([[1.5, 0.5, 0.5]])).any()


def test_samples_inside_and_outside(l_cage, cube_cage, rng):
    for c in (l_cage, cube_cage):
        X = sample_inside(c, 2000, rng)
        assert (c.winding_number_unit(X) > 0.5).all()
        Y = sample_near_outside(c, 500, rng)
        assert (c.winding_number_unit(Y) < 0.5).all()
        Z = sample_inside(c, 500, rng, min_boundary_dist=0.05)
        assert (c.boundary_distance_unit(Z) >= 0.05).all()


@pytest.mark.parametrize("name", ["2d/woody_cage.txt", "2d/woody_cage.obj", "2d/gecko_cage.txt"])
def test_read_real_2d_cages(name):
    c = read_cage(data_path(name))
    assert c.dim == 2 and c.volume() > 0


def test_txt_and_obj_give_the_same_2d_cage():
    a = read_cage(data_path("2d/woody_cage.txt"))
    b = read_cage(data_path("2d/woody_cage.obj"))
    assert np.allclose(a.V, b.V) and np.array_equal(a.F, b.F)


@pytest.mark.parametrize("name", ["horse", "armadillo", "cactus", "botijo", "bishop", "cube", "sphere"])
def test_read_real_3d_cages_and_meshes_inside(name):
    c = read_cage(data_path(f"3d/{name}_cage.obj"))
    assert c.dim == 3 and c.volume() > 0
    m = read_mesh(data_path(f"3d/{name}_mesh.obj"))
    assert c.contains(m.V[::50], tol=1e-6).all()


def test_off_ply_stl_cages_read_like_obj(tmp_path):
    import trimesh

    V, F = cube_mesh()
    for ext in ("off", "ply", "stl"):
        p = tmp_path / f"c.{ext}"
        trimesh.Trimesh(V, F, process=False).export(p)
        c = read_cage(p)
        assert c.dim == 3 and np.isclose(c.volume(), 1.0)


def test_bad_files_raise_clear_errors(tmp_path):
    with pytest.raises(VBCError, match="no such file"):
        read_cage(tmp_path / "missing.obj")
    p = tmp_path / "bad.txt"
    p.write_text("1 2\nfoo bar\n")
    with pytest.raises(VBCError):
        read_cage(p)
    p = tmp_path / "x.abc"
    p.write_text("0 0\n")
    with pytest.raises(VBCError, match="unknown cage format"):
        read_cage(p)
    p = tmp_path / "x.xyz"  # a point cloud needs (K, 3) points
    p.write_text("0 0\n")
    with pytest.raises(VBCError, match="point-cloud cage"):
        read_cage(p)
    q = tmp_path / "nan.npy"
    np.save(q, np.array([[0.0, np.nan]]))
    with pytest.raises(VBCError, match="NaN"):
        read_points(q, 2)
    q3 = tmp_path / "p3.npy"
    np.save(q3, np.zeros((4, 3)) + 1)
    with pytest.raises(VBCError, match="non-zero z"):
        read_points(q3, 2)


def test_fast_winding_is_exact_where_the_inside_test_depends_on_it():
    pytest.importorskip("igl")
    from vbc.geometry import predicates as pr

    cage = read_cage(data_path("3d/armadillo_cage.obj"))
    V = cage.Vn
    F = cage.F[::3]  # an open mesh: winding numbers between 0 and 1 all around
    X = V.min(0) + (V.max(0) - V.min(0)) * np.random.default_rng(0).random((30000, 3))
    w = pr.inside_winding_3d(X, V, F)
    e = pr.winding_number_3d(X, V, F)
    assert ((w >= 0.5) == (e >= 0.5)).all()
    near = np.abs(w - 0.5) <= pr.FAST_WINDING_MARGIN
    assert near.any() and np.array_equal(w[near], e[near]) and np.abs(w - e).max() < 0.01


def test_fast_winding_is_exact_just_off_the_faces():
    """libigl's tree sums in single precision: points 3e-9 to 1e-8 off a face (either side) read
    as the wrong side there; the inside test recomputes them exactly."""
    pytest.importorskip("igl")
    import trimesh

    from vbc.geometry import predicates as pr

    s = trimesh.creation.icosphere(3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    C, N = V[F].mean(1), np.asarray(s.face_normals)
    X = np.concatenate([C + 1e-8 * N, C - 1e-8 * N, C + 3e-9 * N, C - 3e-9 * N])
    assert len(X) * len(F) >= pr.FAST_WINDING_MIN * 1000  # the fast path runs
    w = pr.inside_winding_3d(X, V, F)
    assert ((w >= 0.5) == np.repeat([False, True, False, True], len(F))).all()


def test_an_unused_3d_cage_vertex_is_named_from_1_as_in_the_file():
    from .conftest import cube_mesh

    V, F = cube_mesh()
    with pytest.raises(CageError, match=r"vertices \[9\] \(1-based\) are not used by any face"):
        make_cage(np.r_[V, [[5.0, 5.0, 5.0]]], F)


@pytest.mark.parametrize("name,d", [("2d/woody_cage.txt", 2), ("3d/armadillo_cage.obj", 3)])
def test_boundary_distance_equals_the_minimum_over_every_face(name, d):
    from vbc.geometry import predicates as pr

    cage = read_cage(data_path(name))
    V, F = cage.boundary_unit
    rng = np.random.default_rng(1)
    lo, hi = V.min(0) - 0.3, V.max(0) + 0.3
    X = np.r_[lo + (hi - lo) * rng.random((150, d)), V[:20], 0.5 * (V[F[:20, 0]] + V[F[:20, 1]])]
    V_extra = np.r_[V, [lo - 5.0]]  # a vertex on no face must not bound anything
    one = pr.point_segment_dist_2d if d == 2 else pr.point_triangle_dist
    brute = np.array([min(one(x, *(V[i] for i in f)) for f in F) for x in X])
    got = (pr.boundary_distance_2d if d == 2 else pr.boundary_distance_3d)(X, V_extra, F)
    assert np.array_equal(got, brute)
    assert np.all(got[150:] < 1e-12)  # vertices and edge midpoints lie on the boundary
