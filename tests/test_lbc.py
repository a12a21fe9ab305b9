"""Local barycentric coordinates: exactly non-negative, affine constraints to rounding, lower TV
than harmonic."""
import numpy as np
import pytest

from vbc.baselines import HarmonicCoordinates, LocalBarycentricCoordinates, interior_mesh
from vbc.baselines.lbc import restore_signs
from vbc.errors import VBCError
from vbc.metrics import total_variation

from .conftest import check_coordinates, check_lagrange


@pytest.mark.parametrize("name", ["square_cage", "l_cage"])
def test_2d_constraints_and_lower_tv_than_harmonic(name, request):
    cage = request.getfixturevalue(name)
    M = interior_mesh(cage, 0.1)
    lbc = LocalBarycentricCoordinates(cage, mesh=M, tol=1e-5)
    hc = HarmonicCoordinates(cage, mesh=M)
    assert lbc.info.converged and lbc.info.sign_residual <= 1e-5  # the ADMM's own residual
    check_coordinates(lbc.W_mesh, cage.V, M.V, tol=1e-10, nonneg_tol=0.0)
    check_lagrange(lbc(cage.V), tol=1e-10)
    assert total_variation(M, lbc.W_mesh) < total_variation(M, hc.W_mesh) - 1e-3


def test_3d_cube(cube_cage):
    M = interior_mesh(cube_cage, 0.3)
    lbc = LocalBarycentricCoordinates(cube_cage, mesh=M, tol=1e-4, max_iter=1000)
    check_coordinates(lbc.W_mesh, cube_cage.V, M.V, tol=1e-10, nonneg_tol=0.0)
    hc = HarmonicCoordinates(cube_cage, mesh=M)
    assert total_variation(M, lbc.W_mesh) <= total_variation(M, hc.W_mesh) + 1e-9


def test_weighted_tv_and_bad_weighting(square_cage):
    lbc = LocalBarycentricCoordinates(square_cage, h=0.2, weighting="wtv", tol=1e-4)
    check_coordinates(lbc.W_mesh, square_cage.V, lbc.mesh.V, tol=1e-10, nonneg_tol=0.0)
    with pytest.raises(VBCError, match="weighting"):
        LocalBarycentricCoordinates(square_cage, h=0.2, weighting="l2")


@pytest.mark.parametrize("case", ["open box", "point cloud", "armadillo non-manifold"])
def test_unclean_3d_cages(case):
    from .test_harmonic import _unclean_cages

    cage = _unclean_cages()[case]
    M = interior_mesh(cage, 0.2 if case != "armadillo non-manifold" else 0.12)
    lbc = LocalBarycentricCoordinates(cage, mesh=M, tol=1e-4, max_iter=400)
    # 400 iterations leave the ADMM well short of its tolerance; the weights are still valid
    assert lbc.info.sign_residual > 1e-5
    check_coordinates(lbc.W_mesh, cage.V, M.V, tol=1e-10, nonneg_tol=0.0)
    check_lagrange(lbc(cage.V), tol=1e-10)


@pytest.mark.parametrize("rounds", [8, 0])  # 0: every row through the linear program
def test_restore_signs_makes_weights_non_negative_and_keeps_the_affine_constraints(rounds):
    rng = np.random.default_rng(3)
    V = rng.uniform(-1, 1, (12, 2))
    A = np.c_[np.ones(12), V]
    W0 = rng.dirichlet(np.full(12, 0.3), 200)  # valid weights, some near 0
    # a perturbation in the null space of A^T: the affine constraints hold, some weights dip below 0
    Q = np.linalg.svd(A.T)[2][3:]  # (9, 12) rows orthogonal to A's columns
    W = W0 + 3e-4 * rng.standard_normal((200, 9)) @ Q
    B = W0 @ A
    assert W.min() < -1e-4 and np.abs(W @ A - B).max() < 1e-14
    R = restore_signs(W, A, B, rounds=rounds)
    assert R.min() >= 0.0
    assert np.abs(R @ A - B).max() <= 1e-13
    assert np.abs(R - W).max() < 1e-2  # it moves the weights by about their negative part
    # rows that were already valid are returned unchanged
    ok = W.min(axis=1) >= 0
    assert ok.any() and np.array_equal(R[ok], W[ok])
