"""Shared fixtures: real data from ../shared/data, small synthetic cages, seeded RNG."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def data_path(rel: str) -> Path:
    p = DATA / rel
    if not p.exists():
        pytest.skip(f"shared data {rel} not found at {DATA}")
    return p


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
# concave "L" polygon, counter-clockwise
L_SHAPE = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)


def cube_mesh():
    V = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float)
    F = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return V, F


@pytest.fixture
def square_cage():
    from vbc.geometry import make_cage

    return make_cage(SQUARE)


@pytest.fixture
def l_cage():
    from vbc.geometry import make_cage

    return make_cage(L_SHAPE)


@pytest.fixture
def cube_cage():
    from vbc.geometry import make_cage

    return make_cage(*cube_mesh())


# --------------------------------------------------------------------------- shared helpers
# A small field: the tests check properties that hold for any field, not the trained quality.
def small_config():
    from vbc.field.config import FieldConfig

    return FieldConfig(levels=8, features=2, log2_table=12, hidden=32, layers=2)


def check_coordinates(W, V, X, tol=1e-10, nonneg_tol=None, rel=True):
    """Assert the coordinate constraints of W (n, K) at X (n, d) for cage vertices V (K, d):
    finite, W >= -nonneg_tol (default ``tol``), rows sum to 1 and W V = X, the last within ``tol``
    of the cage's size (``rel``) or absolutely. Returns the worst errors as a dict."""
    W, V, X = np.asarray(W), np.asarray(V), np.asarray(X)
    assert W.shape == (len(X), len(V)), (W.shape, len(X), len(V))
    assert np.isfinite(W).all(), "non-finite coordinates"
    scale = float(np.ptp(V, axis=0).max()) if rel else 1.0
    err = {"min": float(W.min()) if W.size else 0.0,
           "sum": float(np.abs(W.sum(1) - 1).max()) if W.size else 0.0,
           "repro": float(np.abs(W @ V - X).max() / scale) if W.size else 0.0}
    assert err["min"] >= -(tol if nonneg_tol is None else nonneg_tol), err
    assert err["sum"] <= tol, err
    assert err["repro"] <= tol, err
    return err


def check_lagrange(W_at_vertices, tol=1e-10):
    """Assert W(v_j) = e_j for W (K, K) evaluated at the cage vertices."""
    W = np.asarray(W_at_vertices)
    assert np.abs(W - np.eye(len(W))).max() <= tol, np.abs(W - np.eye(len(W))).max()


def run_cli(args, capsys):
    """Run ``vbc ARGS`` in-process: (exit code, stdout, stderr)."""
    from vbc.cli import main

    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def error_line(err: str) -> str:
    """The single ``vbc: error: ...`` line of stderr (asserts there is exactly one and no traceback)."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("vbc: error")]
    assert len(lines) == 1, err
    return lines[0]


def simplex_samples(corners, m, rng):
    """m random points in each simplex of corners (s, d+1, d): (s * m, d), for checking that kept
    simplices lie in a domain against an independent inside test."""
    C = np.asarray(corners)
    B = rng.dirichlet(np.ones(C.shape[1]), size=(len(C), m))
    return np.einsum("smk,skd->smd", B, C).reshape(-1, C.shape[2])


def write_obj(path, V, F=()):
    """Write vertices V (n, 3) and optional triangles F (0-based) as an .obj; returns ``path``."""
    with open(path, "w") as fh:
        np.savetxt(fh, V, fmt="v %.17g %.17g %.17g")
        if len(F):
            np.savetxt(fh, np.asarray(F) + 1, fmt="f %d %d %d")
    return path
