"""Mean value coordinates: constraints, exactness on the boundary, simplex and CGAL reference values."""
import numpy as np
import pytest

from vbc.baselines import MeanValueCoordinates, mean_value_coordinates
from vbc.coordinates import evaluate
from vbc.errors import OutsideError
from vbc.geometry import make_cage

from .conftest import L_SHAPE, SQUARE, check_coordinates, check_lagrange, data_path


def _rejection(cage, n, rng):
    lo, hi = cage.V.min(0), cage.V.max(0)
    X = lo + rng.random((4 * n, cage.dim)) * (hi - lo)
    return X[cage.contains(X)][:n]


def test_set_up_once_equals_one_shot_and_evaluate_refuses_outside(l_cage, rng):
    X = _rejection(l_cage, 100, rng)
    mvc = MeanValueCoordinates(l_cage)
    assert mvc.cage is l_cage and mvc.name == "mvc"
    np.testing.assert_array_equal(evaluate(mvc, X), mean_value_coordinates(l_cage, X))
    with pytest.raises(OutsideError, match="1 of 2 points"):
        evaluate(mvc, [[0.5, 0.5], [1.5, 1.5]])  # (1.5, 1.5) is in the L's notch


def test_cgal_unit_square_centre_is_quarter(square_cage):
    W = mean_value_coordinates(square_cage, [[0.5, 0.5]])
    np.testing.assert_allclose(W, 0.25, atol=1e-15)


def test_square_constraints_and_positivity(square_cage, rng):
    X = rng.random((500, 2))
    W = mean_value_coordinates(square_cage, X)
    check_coordinates(W, square_cage.V, X, tol=1e-11, nonneg_tol=np.inf)  # MVC may be negative
    assert W.min() >= 0


def test_lagrange_and_linear_on_edges_no_nan_near_them(square_cage):
    W = mean_value_coordinates(square_cage, SQUARE)
    np.testing.assert_array_equal(W, np.eye(4))
    t = np.linspace(0, 1, 11)
    X = np.stack([t, np.zeros_like(t)], 1)  # edge 0-1
    W = mean_value_coordinates(square_cage, X)
    np.testing.assert_allclose(W[:, 0], 1 - t, atol=1e-15)
    np.testing.assert_allclose(W[:, 1], t, atol=1e-15)
    for eps in (1e-6, 1e-9, 1e-12, 1e-15, 1e-300):
        X = np.array([[0.3, eps], [eps, eps], [1 - eps, 0.5], [0.5, 1 - eps]])
        W = mean_value_coordinates(square_cage, X)
        check_coordinates(W, square_cage.V, X, tol=1e-11, nonneg_tol=np.inf)  # MVC may be negative


def test_concave_polygon_reproduces_but_goes_negative(l_cage, rng):
    X = _rejection(l_cage, 2000, rng)
    X = np.concatenate([X, [[1.47, 0.85], [1.5, 1.0], [1.0, 1.5], [1.0, 1.0]]])
    W = mean_value_coordinates(l_cage, X)
    check_coordinates(W, l_cage.V, X, tol=1e-11, nonneg_tol=np.inf)  # MVC may be negative
    assert W.min() < -1e-3  # MVC negativity in concave cages is real, not hidden


def test_orientation_and_file_order_do_not_matter(rng):
    X = rng.random((50, 2)) * [2, 1]
    a = make_cage(L_SHAPE)
    b = make_cage(L_SHAPE[::-1])
    np.testing.assert_allclose(mean_value_coordinates(a, X), mean_value_coordinates(b, X)[:, ::-1], atol=1e-13)


def test_triangle_equals_barycentric(rng):
    T = np.array([[0.0, 0.0], [3.0, 0.5], [1.0, 2.0]])
    B = rng.dirichlet([1, 1, 1], 200)
    W = mean_value_coordinates(make_cage(T), B @ T)
    np.testing.assert_allclose(W, B, atol=1e-13)


def test_tetrahedron_equals_barycentric(rng):
    T = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    B = rng.dirichlet([1, 1, 1, 1], 200)
    B = np.concatenate([B, np.eye(4), [[0.5, 0.5, 0, 0], [0.2, 0.3, 0.5, 0]]])  # vertices, edge, face
    W = mean_value_coordinates(make_cage(T, F), B @ T)
    np.testing.assert_allclose(W, B, atol=1e-12)


def test_cube_constraints_faces_edges_vertices(cube_cage, rng):
    X = rng.random((500, 3))
    special = np.array([[0.5, 0.5, 0.5], [0.3, 0.4, 0.0], [0.5, 0.0, 0.0], [1, 1, 1.0],
                        [0.3, 0.4, 1e-10], [0.5, 1e-9, 1e-9], [0.2, 0.7, 1 - 1e-13]])
    X = np.concatenate([X, special])
    W = mean_value_coordinates(cube_cage, X)
    check_coordinates(W, cube_cage.V, X, tol=1e-11, nonneg_tol=np.inf)  # MVC may be negative
    assert W.min() >= 0
    np.testing.assert_allclose(mean_value_coordinates(cube_cage, cube_cage.V), np.eye(8), atol=1e-15)
    # on the face z = 0 (triangles (0,2,1), (1,2,3)): planar barycentrics of that face
    W = mean_value_coordinates(cube_cage, [[0.25, 0.5, 0.0]])[0]
    assert np.abs(W[4:]).max() == 0 and np.isclose(W[:4] @ cube_cage.V[:4, 0], 0.25)


def test_real_3d_cage_reproduces(rng):
    from vbc.geometry import read_cage

    cage = read_cage(data_path("3d/horse_cage.obj"))
    X = _rejection(cage, 300, rng)
    W = mean_value_coordinates(cage, X)
    assert np.isfinite(W).all()
    assert np.abs(W.sum(1) - 1).max() < 1e-10
    assert np.abs(W @ cage.Vn - cage.norm.to_unit(X)).max() < 1e-10
    check_lagrange(mean_value_coordinates(cage, cage.V), tol=1e-12)


def _l_prism():
    """An L-shaped polygon extruded to z in [0, 1] (12 vertices): its inner wall's plane x = 1
    runs through the inside of the lower box."""
    from vbc.geometry import make_cage

    P = np.array([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], float)
    n = len(P)
    V = np.vstack([np.c_[P, np.zeros(n)], np.c_[P, np.ones(n)]])
    F = [f for i in range(n) for f in ((i, (i + 1) % n, n + (i + 1) % n), (i, n + (i + 1) % n, n + i))]
    F += [f for a, b in [(4, 5), (5, 0), (0, 1), (1, 2)] for f in ((3, b, a), (n + 3, n + a, n + b))]
    return make_cage(V, np.array(F))


@pytest.mark.parametrize("eps", [0.0, 1e-15, 1e-14, 1e-13, 1e-12, 1e-10, 1e-8, 1e-6])
def test_3d_points_near_a_face_s_plane_keep_w_v_equal_to_x(eps):
    """Far inside the cage but eps from the plane of a face (beyond the face): Ju et al.'s closed
    form (Cramer's rule) had lost reproduction there, |W V - x| about 4e-16 / eps of the cage
    (3e-3 at eps = 1e-14); the per-face solve with pivoting keeps it at rounding."""
    cage = _l_prism()
    X = np.array([[1 + eps, 0.5, 0.5], [1 - eps, 0.25, 0.3], [0.5, 1 + eps, 0.5], [0.3, 1 - eps, 0.9]])
    W = mean_value_coordinates(cage, X)
    assert np.abs(W.sum(1) - 1).max() < 1e-14
    assert np.abs(W @ cage.V - X).max() < 1e-14


def test_rejects_bad_points(square_cage):
    from vbc.errors import VBCError

    with pytest.raises(VBCError):
        mean_value_coordinates(square_cage, [[np.nan, 0.5]])
    with pytest.raises(VBCError):
        mean_value_coordinates(square_cage, np.zeros((3, 3)) + [0, 0, 1])


def test_the_api_refuses_3d_cages_that_are_not_clean_and_closed():
    """The registry refused them; the class itself used to return weights that missed x by 0.3 of
    the cage on an open cube."""
    from vbc.errors import VBCError

    from .conftest import cube_mesh

    V, F = cube_mesh()
    with pytest.warns(Warning):
        open_cube = make_cage(V, F[2:], name="open")
    with pytest.raises(VBCError, match="need a clean closed 3D cage, not a 'winding' one"):
        MeanValueCoordinates(open_cube)
