"""Local barycentric coordinates: constraints to solver tolerance, lower TV than harmonic."""
import pytest

from vbc.baselines import HarmonicCoordinates, LocalBarycentricCoordinates, interior_mesh
from vbc.errors import VBCError
from vbc.metrics import total_variation

from .conftest import check_coordinates, check_lagrange


@pytest.mark.parametrize("name", ["square_cage", "l_cage"])
def test_2d_constraints_and_lower_tv_than_harmonic(name, request):
    cage = request.getfixturevalue(name)
    M = interior_mesh(cage, 0.1)
    lbc = LocalBarycentricCoordinates(cage, mesh=M, tol=1e-5)
    hc = HarmonicCoordinates(cage, mesh=M)
    assert lbc.info.converged
    check_coordinates(lbc.W_mesh, cage.V, M.V, tol=1e-10, nonneg_tol=1e-5)
    check_lagrange(lbc(cage.V), tol=1e-10)
    assert total_variation(M, lbc.W_mesh) < total_variation(M, hc.W_mesh) - 1e-3


def test_3d_cube(cube_cage):
    M = interior_mesh(cube_cage, 0.3)
    lbc = LocalBarycentricCoordinates(cube_cage, mesh=M, tol=1e-4, max_iter=1000)
    check_coordinates(lbc.W_mesh, cube_cage.V, M.V, tol=1e-10, nonneg_tol=1e-4)
    hc = HarmonicCoordinates(cube_cage, mesh=M)
    assert total_variation(M, lbc.W_mesh) <= total_variation(M, hc.W_mesh) + 1e-9


def test_weighted_tv_and_bad_weighting(square_cage):
    lbc = LocalBarycentricCoordinates(square_cage, h=0.2, weighting="wtv", tol=1e-4)
    check_coordinates(lbc.W_mesh, square_cage.V, lbc.mesh.V, tol=1e-10, nonneg_tol=1e-4)
    with pytest.raises(VBCError, match="weighting"):
        LocalBarycentricCoordinates(square_cage, h=0.2, weighting="l2")


@pytest.mark.parametrize("case", ["open box", "point cloud", "armadillo non-manifold"])
def test_unclean_3d_cages(case):
    from .test_harmonic import _unclean_cages

    cage = _unclean_cages()[case]
    M = interior_mesh(cage, 0.2 if case != "armadillo non-manifold" else 0.12)
    lbc = LocalBarycentricCoordinates(cage, mesh=M, tol=1e-4, max_iter=400)
    check_coordinates(lbc.W_mesh, cage.V, M.V, tol=1e-10, nonneg_tol=2e-3)
    check_lagrange(lbc(cage.V), tol=1e-10)
