"""Metrics: energies of known functions, constraint checks, locality, ARAP of rigid and non-rigid maps."""
import numpy as np
import pytest

from vbc.baselines import HarmonicCoordinates, MeanValueCoordinates
from vbc.metrics import (arap_energy, constraint_violations, dirichlet_energy, evaluate_metrics,
                         locality, reference_mesh, total_variation)


@pytest.fixture
def square_ref(square_cage):
    return reference_mesh(square_cage, h=0.1)


def test_energies_of_linear_functions(square_ref):
    x = square_ref.Vn[:, :1]
    assert np.isclose(dirichlet_energy(square_ref, x), 1.0)
    assert np.isclose(total_variation(square_ref, x), 1.0)
    assert np.isclose(dirichlet_energy(square_ref, 3 * x), 9.0)
    assert np.isclose(total_variation(square_ref, np.hstack([x, 1 - x])), 2.0)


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
    for k in ("min_W", "sum_err", "repro_err", "lagrange_err", "dirichlet", "tv", "locality",
              "eval_seconds", "arap"):
        assert k in out and np.isfinite(out[k])
    assert out["arap"] > 0
