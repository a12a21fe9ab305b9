"""3D cages that are not clean closed manifolds (open, duplicate faces, several components,
self-intersecting) and point clouds: accepted with one warning line (a winding-number or
convex-hull domain), refused with --strict; VBC's constraints hold on them; the classical
methods that need a clean cage refuse them with one line."""
import json

import numpy as np
import pytest
import torch

from vbc.errors import CageError, VBCError, VBCWarning
from vbc.field.model import VBCModel, load_model
from vbc.geometry import make_cage, read_cage, sample_inside
from vbc.geometry.cage import domain_summary, make_point_cloud_cage
from vbc.registry import build_method
from vbc.simplices import build_virtual_simplices

from .conftest import (check_coordinates, check_lagrange, cube_mesh, data_path, error_line, run_cli,
                       simplex_samples, small_config)


def _cases():
    V, F = cube_mesh()
    return {"open box": (V, F[2:]), "duplicate face": (V, np.r_[F, F[:1]]),
            "two cubes": (np.r_[V, V + [2.0, 0, 0]], np.r_[F, F + 8])}


@pytest.mark.parametrize("case", list(_cases()))
def test_unclean_meshes_constraints_and_simplices_inside_the_winding_domain(case, rng):
    V, F = _cases()[case]
    if case == "two cubes":  # clean: closed, two components
        c = make_cage(V, F, name=case)
        assert c.domain == "closed-mesh" and domain_summary(c)["components"] == 2
    else:
        with pytest.warns(VBCWarning, match="inside = winding number >= 0.5"):
            c = make_cage(V, F, name=case)
        assert c.domain == "winding"
        with pytest.raises(CageError, match="--strict"):
            make_cage(V, F, name=case, strict=True)
    vs = build_virtual_simplices(c, seed=0)
    # independent dense check: kept simplices lie where the winding number >= 1/2
    assert c.winding_number_unit(simplex_samples(vs.corners_unit, 64, rng)).min() > 0.5 - 1e-9
    X = c.norm.from_unit(sample_inside(c, 5000, np.random.default_rng(0)))
    assert bool(vs.locator().covered(torch.as_tensor(c.norm.to_unit(X))).all())
    m = VBCModel(vs, small_config())
    check_coordinates(m(X), c.V, X, tol=1e-12)
    check_lagrange(m(c.V), tol=1e-12)


def test_open_box_domain_is_the_winding_region():
    V, F = _cases()["open box"]
    with pytest.warns(VBCWarning):
        c = make_cage(V, F)
    w = c.winding_number_unit(np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 1.5], [3.0, 3.0, 3.0]]))
    assert w[0] > 0.5 and w[1] < 0.5 and abs(w[2]) < 0.5


def test_point_cloud_cage_is_its_convex_hull(tmp_path, rng):
    P = rng.normal(size=(25, 3))
    np.save(tmp_path / "pts.npy", P)
    c = read_cage(tmp_path / "pts.npy")
    assert c.domain == "hull" and np.array_equal(c.V, P)
    from scipy.spatial import Delaunay

    X = c.norm.from_unit(sample_inside(c, 3000, np.random.default_rng(1)))
    assert (Delaunay(P).find_simplex(X) >= 0).all()  # samples inside the hull (independent test)
    vs = build_virtual_simplices(c, seed=0)
    m = VBCModel(vs, small_config())
    check_coordinates(m(X), c.V, X, tol=1e-12)
    check_lagrange(m(c.V), tol=1e-12)  # interior points of the cloud too
    p = tmp_path / "m.vbc"
    m.save(p)
    assert load_model(p).cage.domain == "hull"
    with pytest.raises(VBCError, match="methods for this cage: vbc"):
        build_method("mvc", c)


def test_coplanar_points_and_open_meshes_with_mvc_exit_2(tmp_path, capsys):
    P = np.c_[np.random.default_rng(0).random((10, 2)), np.zeros(10)]
    np.savetxt(tmp_path / "flat.xyz", P)
    rc, _, err = run_cli(["simplices", tmp_path / "flat.xyz"], capsys)
    assert rc == 2 and "coplanar" in error_line(err)
    V, F = _cases()["open box"]
    import trimesh

    trimesh.Trimesh(V, F, process=False).export(tmp_path / "open.obj")
    np.save(tmp_path / "x.npy", np.array([[0.5, 0.5, 0.5]]))
    rc, _, err = run_cli(["coords", "mvc", tmp_path / "open.obj", tmp_path / "x.npy", "-o", tmp_path / "W.npy"], capsys)
    assert rc == 2 and "not defined" in error_line(err) and not (tmp_path / "W.npy").exists()


def test_horse_with_a_face_removed(rng):
    cage = read_cage(data_path("3d/horse_cage.obj"))
    with pytest.warns(VBCWarning, match="open mesh"):
        c = make_cage(cage.V, cage.F[1:])
    vs = build_virtual_simplices(c, seed=0, coverage_samples=5000)
    assert c.winding_number_unit(simplex_samples(vs.corners_unit, 16, rng)).min() > 0.5 - 1e-9
    X = c.norm.from_unit(sample_inside(c, 3000, np.random.default_rng(0)))
    m = VBCModel(vs, small_config())
    check_coordinates(m(X), c.V, X, tol=1e-12)
