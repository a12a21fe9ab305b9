"""Metrics: energies of known functions, constraint checks, locality, ARAP of rigid and non-rigid maps."""
import numpy as np
import pytest

from vbc.baselines import HarmonicCoordinates, MeanValueCoordinates
from vbc.metrics import (arap_energy, constraint_violations, dirichlet_energy, evaluate_metrics,
                         locality, reference_mesh, sampled_energies, total_variation,
                         weighted_total_variation)


@pytest.fixture
def square_ref(square_cage):
    return reference_mesh(square_cage, h=0.1)


def test_energies_of_linear_functions(square_ref):
    x = square_ref.Vn[:, :1]
    assert np.isclose(dirichlet_energy(square_ref, x), 1.0)
    assert np.isclose(total_variation(square_ref, x), 1.0)
    assert np.isclose(dirichlet_energy(square_ref, 3 * x), 9.0)
    assert np.isclose(total_variation(square_ref, np.hstack([x, 1 - x])), 2.0)
    # Psi = 0.1 + 0.9 |x - v|^2 with v = 0: int_[0,1]^2 Psi = 0.1 + 0.9 * 2/3 = 0.7 (centroid rule)
    wtv = weighted_total_variation(square_ref, x, np.zeros((1, 2)))
    assert wtv == pytest.approx(0.7, rel=0.01)


def test_locality_fractions(square_ref):
    n = square_ref.n_vertices
    assert locality(square_ref, np.ones((n, 2))) == pytest.approx(1.0)
    W = np.stack([np.ones(n), np.zeros(n)], 1)
    assert locality(square_ref, W) == pytest.approx(0.5)


def test_constraints_of_mvc_hold_and_concave_negativity_is_reported(square_cage, square_ref, l_cage):
    c = constraint_violations(MeanValueCoordinates(square_cage), square_ref)
    assert c["min_W"] >= 0 and c["sum_err"] < 1e-12 and c["repro_err"] < 1e-12 and c["lagrange_err"] < 1e-12
    c = constraint_violations(MeanValueCoordinates(l_cage), reference_mesh(l_cage, h=0.05))
    assert c["min_W"] < -1e-3 and c["repro_err"] < 1e-12


def test_arap_zero_for_rigid_positive_for_stretch(l_cage):
    M = reference_mesh(l_cage, h=0.2)
    hc = HarmonicCoordinates(l_cage, mesh=M)
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    rigid = l_cage.V @ R.T + [3.0, -1.0]
    assert arap_energy(hc, rigid, M.V, M.T) < 1e-20
    stretch = l_cage.V * [2.0, 1.0]
    assert arap_energy(hc, stretch, M.V, M.T) > 1e-4


def test_evaluate_metrics_has_every_field(cube_cage):
    M = reference_mesh(cube_cage, h=0.3)
    out = evaluate_metrics(MeanValueCoordinates(cube_cage), M, deformed=cube_cage.V * 1.1)
    for k in ("min_W", "sum_err", "repro_err", "lagrange_err", "dirichlet", "tv", "wtv", "locality",
              "eval_seconds", "arap"):
        assert k in out and np.isfinite(out[k])
    assert out["arap"] > 0


def test_sampled_energies_of_barycentric_coordinates():
    """MVC on a triangle are its barycentric coordinates: constant gradients, known energies."""
    from vbc.geometry import make_cage

    tri = make_cage(np.array([[0.0, 0.0], [1.0, 0.0], [0.2, 0.8]]))
    out = sampled_energies(MeanValueCoordinates(tri), n=20000, seed=3)
    M = reference_mesh(tri, h=0.1)
    W = MeanValueCoordinates(tri)(M.V)
    assert out["sampled_tv"] == pytest.approx(total_variation(M, W), rel=0.02)
    assert out["sampled_dirichlet"] == pytest.approx(dirichlet_energy(M, W), rel=0.02)


class _Step:
    """W = [1 - s, s] with s the indicator of x > 0.5 on the unit square: two unit jumps."""

    name = "step"

    def __init__(self, cage):
        self.cage = cage

    def __call__(self, X):
        s = (np.asarray(X)[:, 0] > 0.5).astype(float)
        return np.stack([1 - s, s], 1)


def test_sampled_tv_counts_a_jump_by_its_height_times_length(square_cage):
    assert np.allclose(square_cage.V.min(0), 0) and np.allclose(square_cage.V.max(0), 1)
    for h in (1e-2, 2.5e-3):
        out = sampled_energies(_Step(square_cage), n=400000, h=h, seed=1)
        assert out["sampled_tv"] == pytest.approx(2.0, rel=0.05)


@pytest.mark.parametrize("seed", [0, 7])
def test_ruler_samples_are_not_a_fits_training_samples(square_cage, seed):
    """The ruler draws from its own stream: with the fit's stream, its points at the fit's seed
    were mostly the points the fit had trained on (both reject candidates of one sequence)."""
    from scipy.spatial import cKDTree

    from vbc.metrics import ruler_samples
    from vbc.training import get_preset
    from vbc.training.samples import SamplePool

    tc = get_preset("fast").train(2)
    pool = SamplePool(square_cage, tc.r, 20000, seed, "cpu").X.double().numpy()
    X, _, _ = ruler_samples(square_cage, 20000, seed=seed)
    dist, _ = cKDTree(pool).query(X)
    assert (dist < 1e-6).mean() < 0.01  # float32 pool points: the same point lies within 1e-7
