"""Harmonic coordinates: constraints, convergence to bilinear on a square, CGAL reference values."""
import numpy as np
import pytest

from vbc.baselines import HarmonicCoordinates, harmonic_coordinates, interior_mesh
from vbc.errors import VBCError

from .conftest import SQUARE, check_coordinates, check_lagrange


def _bilinear(X):
    x, y = X[:, 0], X[:, 1]
    return np.stack([(1 - x) * (1 - y), x * (1 - y), x * y, (1 - x) * y], 1)


def test_square_constraints_and_lagrange(square_cage, rng):
    hc = HarmonicCoordinates(square_cage, h=0.1)
    X = rng.random((300, 2))
    check_coordinates(hc(X), square_cage.V, X)
    check_lagrange(hc(SQUARE), tol=1e-12)


def test_boundary_values_are_linear_on_edges(l_cage):
    hc = HarmonicCoordinates(l_cage, h=0.2)
    t = np.linspace(0, 1, 7)
    X = np.stack([2 * t, np.zeros_like(t)], 1)  # edge 0 -> 1 of the L
    W = hc(X)
    np.testing.assert_allclose(W[:, 0], 1 - t, atol=1e-12)
    np.testing.assert_allclose(W[:, 1], t, atol=1e-12)


def test_square_converges_to_bilinear(square_cage, rng):
    X = rng.random((400, 2))
    errs = [np.abs(harmonic_coordinates(square_cage, X, h=h) - _bilinear(X)).max() for h in (0.2, 0.1, 0.05)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 2e-3


def test_cgal_unit_square_values(square_cage):
    hc = HarmonicCoordinates(square_cage, h=0.03)
    W = hc([[0.5, 0.5]])
    np.testing.assert_allclose(W, 0.25, atol=2e-3)
    X = np.array([[0.25, 0.25], [0.75, 0.25], [0.2, 0.8], [0.9, 0.9]])
    np.testing.assert_allclose(hc(X)[:, 2], X[:, 0] * X[:, 1], atol=2e-3)  # W of corner (1,1) ~ x*y


def test_concave_polygon_is_non_negative(l_cage, rng):
    hc = HarmonicCoordinates(l_cage, h=0.1)
    X = rng.random((2000, 2)) * 2
    X = X[l_cage.contains(X)]
    check_coordinates(hc(X), l_cage.V, X)


@pytest.mark.parametrize("backend", ["auto", "delaunay"])
def test_cube_constraints(cube_cage, rng, backend):
    hc = HarmonicCoordinates(cube_cage, h=0.25, backend=backend)
    assert hc.mesh.conforming
    X = rng.random((300, 3))
    check_coordinates(hc(X), cube_cage.V, X)
    check_lagrange(hc(cube_cage.V), tol=1e-12)
    # boundary values are linear on the cage triangles (not bilinear on the square faces)
    W = hc([[0.25, 0.5, 0.0]])[0]
    assert np.abs(W[4:]).max() < 1e-12 and np.isclose(W[:4] @ cube_cage.V[:4, 0], 0.25)


def test_mesh_volume_matches_cage(l_cage, cube_cage):
    for cage, h in ((l_cage, 0.2), (cube_cage, 0.3)):
        M = interior_mesh(cage, h)
        assert abs(M.volumes.sum() - abs(cage.volume()) * cage.norm.scale ** cage.dim) < 1e-12
        assert (M.volumes > 0).all()


def test_bad_resolution_is_rejected(square_cage):
    with pytest.raises(VBCError, match="resolution"):
        HarmonicCoordinates(square_cage, h=0.0)
    with pytest.raises(VBCError, match="backend"):
        interior_mesh(square_cage, 0.1, backend="nope")


def test_the_mesh_budget_matches_the_unit_box_and_a_small_cap_refuses(square_cage, cube_cage):
    from vbc.baselines.meshing import MESH_BUDGET, mesh_budget

    for cage, h in ((square_cage, 0.1), (square_cage, 0.05), (cube_cage, 0.1)):
        n = interior_mesh(cage, h).n_vertices  # the unit box (TetGen in 3D when installed)
        c = MESH_BUDGET[cage.dim][1]
        assert 0.75 * c <= n * h ** cage.dim <= 1.35 * c, (cage.dim, h, n)
    assert mesh_budget(2, 0.02) == 200_000 and mesh_budget(2, 5e-4) == int(4 * 1.9 / 5e-4 ** 2)
    with pytest.raises(VBCError, match=r"h=0.1 needs over 50 vertices more than the cage's own; it has a part "
                                       r"far thinner than h.*max_vertices=N"):
        interior_mesh(cube_cage, 0.1, max_vertices=50)
    assert interior_mesh(square_cage, 0.1, max_vertices=1000).n_vertices < 1004
    for bad in (0, -3, 2.5, True, "many"):
        with pytest.raises(VBCError, match=r"max_vertices must be an integer >= 1, got .*; change the max_vertices "
                                           r"argument"):
            interior_mesh(square_cage, 0.1, max_vertices=bad)


def _hole_near_the_boundary(gap: float) -> str:
    """A 2D cage file: a 10 x 10 square with a square hole ``gap`` of its size above the bottom edge."""
    outer = "0 0\n10 0\n10 10\n0 10\n"
    g = 10 * gap
    return outer + f"\n2 {g!r}\n2 6\n8 6\n8 {g!r}\n"


def test_a_gap_far_narrower_than_h_is_refused_in_one_line_not_meshed_for_minutes(tmp_path, capsys):
    """Quality meshing grades down to a gap: a hole 1e-6 from the boundary asks Triangle for over a
    million vertices at h = 0.02. The mesher stops at the budget and the cage is refused with
    where the gap is; a gap of 1e-3 meshes as before."""
    from vbc.geometry import read_cage

    from .conftest import error_line, run_cli

    path = tmp_path / "gap.txt"
    path.write_text(_hole_near_the_boundary(1e-6))
    cage = read_cage(path)
    with pytest.raises(VBCError, match=r"needs over 200,000 vertices more than the cage's own; two of its "
                                       r"edges come within 1.0e-06 of each other \(unit-box units, as h\) "
                                       r"near \((2|8), 1e-05\)"):
        interior_mesh(cage, 0.02)
    np.save(tmp_path / "p.npy", np.array([[5.0, 8.0]]))
    out = tmp_path / "W.npy"
    for method in ("harmonic", "lbc"):
        rc, _, err = run_cli(["coords", method, str(path), str(tmp_path / "p.npy"), "-o", str(out)], capsys)
        assert rc == 2 and "needs over 200,000 vertices" in error_line(err) and "Traceback" not in err
        assert not out.exists()
    path.write_text(_hole_near_the_boundary(1e-3))
    M = interior_mesh(read_cage(path), 0.02)
    assert M.n_vertices < 20_000 and M.volumes.sum() > 0


def test_a_3d_gap_far_narrower_than_h_is_refused_naming_where_the_faces_come_close():
    """A cavity 1e-3 above the bottom of a cube: TetGen grades down to it, stops at the budget, and
    the refusal names the gap and a point of it (on the bottom face, under the cavity); a cavity
    0.1 above meshes."""
    from vbc.geometry import make_cage

    from .conftest import cube_mesh

    V, F = cube_mesh()
    pytest.importorskip("tetgen")

    def cavity(gap):
        inner = V * np.array([0.6, 0.6, 0.5]) + np.array([0.2, 0.2, gap])
        return make_cage(10.0 * np.vstack([V, inner]), np.vstack([F, F[:, ::-1] + len(V)]))

    with pytest.raises(VBCError, match=r"needs over 2,000 vertices more than the cage's own; two of its faces "
                                       r"come within 1.0e-03 of each other \(unit-box units, as h\) near "
                                       r"\([28](\.0*)?, [28](\.0*)?, 0.005\)"):
        interior_mesh(cavity(1e-3), 0.1, max_vertices=2000)
    assert interior_mesh(cavity(0.1), 0.1).n_vertices < 10_000


def test_the_closest_face_pair_is_exact_for_corners_and_crossing_edges():
    from vbc.geometry.cage import _closest_face_pair

    d = 1e-3
    # two triangles in perpendicular planes whose closest points lie inside an edge of each
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, -1], [0.5, -0.5, d], [0.5, 0.5, d], [0.5, 0, d + 1]], float)
    g, x = _closest_face_pair(V, np.array([[0, 1, 2], [3, 4, 5]]), 0.01)
    assert abs(g - d) < 1e-15 and np.allclose(x, [0.5, 0, d / 2], atol=1e-15)
    # a corner over the middle of a face; faces sharing a vertex are not pairs
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.3, d], [1, 1, 1], [0.2, 1, 1]], float)
    g, x = _closest_face_pair(V, np.array([[0, 1, 2], [3, 4, 5]]), 0.01)
    assert abs(g - d) < 1e-15 and np.allclose(x, [0.2, 0.3, d / 2], atol=1e-15)
    assert _closest_face_pair(V, np.array([[0, 1, 2], [3, 4, 5]]), d / 2) is None
    assert _closest_face_pair(V, np.array([[0, 1, 2], [2, 3, 4]]), 0.01) is None


# ------------------------------------------------- 3D cages that are not clean closed manifolds
def _unclean_cages():
    import warnings
    from pathlib import Path

    from vbc.geometry import make_cage, read_cage
    from vbc.geometry.cage import make_point_cloud_cage

    from .conftest import cube_mesh

    V, F = cube_mesh()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {"open box": make_cage(V, F[2:]), "duplicate face": make_cage(V, np.r_[F[2:], F[2:3]]),
                "point cloud": make_point_cloud_cage(np.random.default_rng(0).normal(size=(25, 3))),
                "armadillo non-manifold": read_cage(Path(__file__).parent / "data" / "armadillo_nonmanifold.obj")}


# bounds on the negative weights of these h = 0.1 Delaunay meshes (measured -0.0032, -0.0019,
# -0.042, -0.12): no 3D discrete maximum principle; at h = 0.05 a TetGen mesh of the clean horse
# cage dips to -0.013, the closed-mesh 'delaunay' backend to -0.035
UNCLEAN_NEG = {"open box": 0.01, "duplicate face": 0.01, "point cloud": 0.06, "armadillo non-manifold": 0.15}


@pytest.mark.parametrize("case", list(UNCLEAN_NEG))
def test_unclean_3d_cages_constraints_and_lagrange_to_round_off(case):
    from vbc.geometry import sample_inside
    from vbc.registry import build_method

    cage = _unclean_cages()[case]
    assert cage.domain in ("winding", "hull")
    hc = build_method("harmonic", cage, h=0.1)
    assert hc.mesh.backend == "delaunay" and hc.mesh.fallback is not None
    X = cage.norm.from_unit(sample_inside(cage, 3000, np.random.default_rng(0)))
    check_coordinates(hc(X), cage.V, X, tol=1e-12, nonneg_tol=UNCLEAN_NEG[case])
    check_lagrange(hc(cage.V), tol=1e-12)  # interior points of the cloud too
    # the kept tetrahedra lie in the domain: independent winding numbers at their centroids
    M = hc.mesh
    assert (cage.winding_number_unit(M.Vn[M.T].mean(1)) > 0.5).all()
    # every Dirichlet row is a valid coordinate of its vertex
    b, bc = M.boundary_condition()
    assert np.abs(bc @ cage.Vn - M.Vn[b]).max() < 1e-12 and bc.min() >= 0


def test_tetgen_backend_refuses_a_winding_cage():
    with pytest.raises(VBCError, match="clean closed cage"):
        interior_mesh(_unclean_cages()["open box"], 0.3, backend="tetgen")


def test_vertex_delaunay_fallback_is_a_valid_coordinate():
    from vbc.baselines.meshing import VertexDelaunayCoordinates

    cage = _unclean_cages()["point cloud"]
    fb = VertexDelaunayCoordinates(cage)
    from vbc.geometry import sample_inside

    Xn = sample_inside(cage, 2000, np.random.default_rng(1))
    check_coordinates(fb(Xn), cage.Vn, Xn, tol=1e-12)
    check_lagrange(fb(cage.Vn), tol=1e-12)


def test_tetgen_prints_nothing_even_when_sys_stdout_is_redirected(cube_cage, capfd):
    """TetGen prints "parsing switches" with C's printf (fd 1); ``vbc compare --json`` run in-process
    under ``contextlib.redirect_stdout`` (the demo) let it through to the terminal."""
    import contextlib
    import io

    pytest.importorskip("tetgen")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        interior_mesh(cube_cage, 0.3, backend="tetgen")
    out, _ = capfd.readouterr()
    assert "parsing switches" not in out and "success" not in out and buf.getvalue() == ""


def test_a_point_just_outside_a_thin_spike_gets_its_nearest_mesh_point_coordinates():
    """Accepted as on the boundary (within 1e-7), a point beside a spike 1e-5 wide had the
    clamped barycentrics of a sliver: the coordinates of a point far along the spike
    (|W V - x| up to 4e-3). Now those of its nearest point on the mesh: off by its distance."""
    from vbc.coordinates import evaluate
    from vbc.geometry import make_cage

    w = 1e-5
    V = np.array([(0, 0), (1, 0), (1, 0.5), (0.5 + w / 2, 0.5), (0.5, 1.0), (0.5 - w / 2, 0.5), (0, 0.5)])
    hc = HarmonicCoordinates(make_cage(V))
    y = np.array([0.6, 0.75, 0.9, 0.99])
    for d in (1e-8, 5e-8, 9e-8):
        X = np.c_[0.5 + (w / 2) * (1 - (y - 0.5) / 0.5) + d, y]
        W = evaluate(hc, X)
        assert W.min() >= 0 and np.abs(W.sum(1) - 1).max() < 1e-14
        assert np.linalg.norm(W @ V - X, axis=1).max() < 1.01 * d


@pytest.mark.parametrize("d", [2, 3])
def test_the_nearest_point_of_a_simplex_is_no_farther_than_any_of_its_points(d):
    from vbc.baselines.meshing import _closest_in_simplices

    rng = np.random.default_rng(d)
    S = rng.normal(size=(50, 3, d + 1, d))
    X = rng.normal(size=(50, d)) * 2
    B, dist = _closest_in_simplices(X, S)
    assert B.min() >= 0 and np.allclose(B.sum(-1), 1)
    np.testing.assert_allclose(np.linalg.norm(np.einsum("pcn,pcnd->pcd", B, S) - X[:, None], axis=-1), dist,
                               atol=1e-12)
    # against many points of each simplex (random barycentrics, its corners and edge midpoints)
    R = rng.dirichlet(np.ones(d + 1), size=4000)
    R = np.vstack([R, np.eye(d + 1), (np.eye(d + 1)[:, None] + np.eye(d + 1)[None]).reshape(-1, d + 1) / 2])
    P = np.einsum("rn,pcnd->pcrd", R, S)
    assert (dist <= np.linalg.norm(P - X[:, None, None], axis=-1).min(-1) + 1e-12).all()
