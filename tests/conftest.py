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
