"""``--domain MESH``: a cage's vertices with the inside of another mesh (closed or a soup) as the
domain. Kept simplices lie inside it, cover it, and the constraints hold there; the classical
methods refuse it with one line; cage vertices outside it, and a domain the cage's vertices
do not span, exit 2 with one line."""
import json

import numpy as np
import pytest
import torch

from vbc.errors import CageError, VBCError, VBCWarning
from vbc.field.model import VBCModel, load_model
from vbc.geometry import read_cage, sample_inside
from vbc.geometry.cage import domain_summary
from vbc.registry import build_method
from vbc.simplices import build_virtual_simplices

from .conftest import (check_coordinates, check_lagrange, cube_mesh, data_path, error_line, run_cli,
                       simplex_samples, small_config, write_obj)


def _box_points(rng, n_inner=6):
    """The unit cube's 8 corners and a few interior points: a point-cloud cage."""
    V, _ = cube_mesh()
    return np.r_[V, rng.uniform(0.2, 0.8, (n_inner, 3))]


def test_horse_points_with_the_horse_cage_as_domain_keep_the_clean_cages_simplices(tmp_path):
    path = data_path("3d/horse_cage.obj")
    clean = read_cage(path)
    np.save(tmp_path / "pts.npy", clean.V)
    c = read_cage(tmp_path / "pts.npy", domain=path)
    assert c.domain == "mesh" and c.domain_clean and np.array_equal(c.V, clean.V)
    s = domain_summary(c)
    assert s["domain"] == "mesh" and s["components"] == 1 and s["holes"] == 0
    a = build_virtual_simplices(clean, seed=0, coverage_samples=5000)
    b = build_virtual_simplices(c, seed=0, coverage_samples=5000)
    assert np.array_equal(a.simplices, b.simplices)  # the same exact test, the boundary given apart
    # the cage file's own faces stay for display; the domain comes from the other mesh
    c2 = read_cage(path, domain=path)
    assert c2.domain == "mesh" and np.array_equal(c2.F, clean.F)


@pytest.mark.parametrize("kind", ["open box", "duplicate face"])
def test_soup_domain_simplices_inside_cover_and_constraints(kind, tmp_path, rng):
    V, F = cube_mesh()
    F = F[2:] if kind == "open box" else np.r_[F[2:], F[2:3]]  # open, one face twice
    dom = write_obj(tmp_path / "dom.obj", V, F)
    P = _box_points(rng)
    np.save(tmp_path / "pts.npy", P)
    with pytest.warns(VBCWarning, match="inside = winding number >= 0.5"):
        c = read_cage(tmp_path / "pts.npy", domain=dom)
    assert c.domain == "mesh" and not c.domain_clean and c.winding_domain
    with pytest.raises(CageError, match="--strict"):
        read_cage(tmp_path / "pts.npy", domain=dom, strict=True)
    vs = build_virtual_simplices(c, seed=0)
    # independent dense check: every kept simplex lies where the domain's winding number >= 1/2
    from vbc.geometry import predicates as pr

    Y = simplex_samples(vs.corners_unit, 64, rng)
    assert pr.winding_number_3d(Y, *c.boundary_unit).min() > 0.5 - 1e-9
    X = c.norm.from_unit(sample_inside(c, 5000, np.random.default_rng(0)))
    assert bool(vs.locator().covered(torch.as_tensor(c.norm.to_unit(X))).all())
    m = VBCModel(vs, small_config())
    check_coordinates(m(X), c.V, X, tol=1e-12)
    check_lagrange(m(c.V), tol=1e-12)
    m.save(tmp_path / "m.vbc")
    back = load_model(tmp_path / "m.vbc").cage
    assert back.domain == "mesh" and np.array_equal(back.domain_V, c.domain_V) and not back.domain_clean
    with pytest.raises(VBCError, match="not defined on a 'mesh' 3D domain.*methods for this cage: vbc"):
        build_method("harmonic", c)
    # a point outside the domain mesh but inside the cage's hull is outside
    assert not c.contains(np.array([[0.5, 0.5, 1.0 + 1e-3]]))[0] or kind == "duplicate face"


def test_vertices_outside_the_domain_or_a_domain_they_do_not_span_exit_2(tmp_path, capsys, rng):
    V, F = cube_mesh()
    dom = write_obj(tmp_path / "dom.obj", V, F)
    P = np.r_[_box_points(rng), [[0.5, 0.5, 1.5]]]  # one point above the box
    np.save(tmp_path / "out.npy", P)
    out = tmp_path / "s.png"
    rc, _, err = run_cli(["simplices", tmp_path / "out.npy", "--domain", dom, "--plot", out], capsys)
    assert rc == 2 and "1 of 15 cage vertices lie outside this domain (indices 14)" in error_line(err)
    assert not out.exists()
    big = write_obj(tmp_path / "big.obj", 3.0 * V - 1.0, F)  # reaches far beyond the points
    np.save(tmp_path / "in.npy", _box_points(rng))
    rc, _, err = run_cli(["simplices", tmp_path / "in.npy", "--domain", big, "-q"], capsys)
    assert rc == 2 and "do not span this domain" in error_line(err)
    rc, _, err = run_cli(["simplices", data_path("2d/woody_cage.txt"), "--domain", dom], capsys)
    assert rc == 2 and "for 3D cages" in error_line(err)
    rc, _, err = run_cli(["simplices", tmp_path / "in.npy", "--domain", tmp_path / "nope.obj"], capsys)
    assert rc == 2 and "no such file" in error_line(err)


def test_cli_end_to_end_simplices_fit_eval_coords_deform(tmp_path, capsys, rng):
    V, F = cube_mesh()
    dom = write_obj(tmp_path / "dom.obj", V, F[1:])  # one face missing: a soup domain
    pts = tmp_path / "pts.xyz"
    P = _box_points(rng)
    np.savetxt(pts, P)
    rc, out, err = run_cli(["simplices", pts, "--domain", dom, "--json", "-q", "--samples", "3000"], capsys)
    rep = json.loads(out)
    assert rc == 0 and rep["domain"] == "mesh" and rep["holes"] == 1 and rep["uncoverable_points"] == 0
    model = tmp_path / "m.vbc"
    rc, _, err = run_cli(["fit", pts, "--domain", dom, "--steps", "5", "--batch", "500", "-o", model, "-q"], capsys)
    assert rc == 0 and load_model(model).cage.domain == "mesh"
    X = rng.uniform(0.05, 0.95, (200, 3))
    np.save(tmp_path / "x.npy", X)
    rc, _, _ = run_cli(["eval", model, tmp_path / "x.npy", "-o", tmp_path / "W.npy", "-q", "--dtype", "float64"], capsys)
    W = np.load(tmp_path / "W.npy")
    assert rc == 0
    check_coordinates(W, P, X, tol=1e-10)
    rc, _, err = run_cli(["coords", "harmonic", pts, tmp_path / "x.npy", "--domain", dom, "-o",
                          tmp_path / "H.npy"], capsys)
    assert rc == 2 and "methods for this cage: vbc" in error_line(err) and not (tmp_path / "H.npy").exists()
    mesh = write_obj(tmp_path / "mesh.obj", X[:30], [[0, 1, 2], [2, 3, 4]])
    posed = tmp_path / "posed.xyz"
    A = np.diag([1.2, 0.9, 1.1])
    np.savetxt(posed, P @ A.T)
    rc, _, err = run_cli(["deform", model, mesh, posed, "-o", tmp_path / "d.obj", "-q"], capsys)
    from vbc.geometry import read_mesh

    assert rc == 0 and np.abs(read_mesh(tmp_path / "d.obj").V - X[:30] @ A.T).max() < 1e-5


def test_search_equals_pruning_the_full_enumeration_on_a_domain_mesh(tmp_path, rng):
    from vbc.simplices.enumerate import corners_and_boundary, interior_simplices
    from vbc.simplices.prune import min_longest_edge
    from vbc.simplices.search import SimplexSearch

    V, F = cube_mesh()
    dom = write_obj(tmp_path / "dom.obj", V, F[1:])
    np.save(tmp_path / "pts.npy", _box_points(rng, 10))
    with pytest.warns(VBCWarning):
        c = read_cage(tmp_path / "pts.npy", domain=dom)
    full = interior_simplices(c)
    ref = full.simplices[min_longest_edge(full.simplices, c.Vn, 6)]
    got = SimplexSearch(*corners_and_boundary(c), winding=c.winding_domain, n_corners=c.n_vertices).pruned(6)
    assert len(ref) and sorted(map(tuple, got.simplices)) == sorted(map(tuple, ref))


def _l_prism():
    """An L-shaped prism (12 vertices, closed, outward): non-convex, so its hull holds the notch."""
    import trimesh

    P = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    T = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 5], [3, 4, 5]])
    m = trimesh.creation.extrude_triangulation(P, T, 1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_non_convex_domain_mesh_excludes_what_the_hull_would_take(tmp_path, capsys, rng):
    V, F = _l_prism()
    dom = write_obj(tmp_path / "L.obj", V, F)
    np.savetxt(tmp_path / "pts.xyz", V)
    c = read_cage(tmp_path / "pts.xyz", domain=dom)
    assert c.domain == "mesh" and c.domain_clean
    notch, inside = np.array([[1.3, 1.3, 0.5]]), np.array([[0.5, 1.5, 0.5], [1.5, 0.5, 0.2]])
    assert not c.contains(notch)[0] and c.contains(inside).all()
    assert read_cage(tmp_path / "pts.xyz", domain="hull").contains(notch)[0]
    vs = build_virtual_simplices(c, seed=0)
    from vbc.geometry import predicates as pr

    Y = simplex_samples(vs.corners_unit, 64, rng)
    assert pr.winding_number_3d(Y, *c.boundary_unit).min() > 0.5 - 1e-9  # none reaches into the notch
    X = c.norm.from_unit(sample_inside(c, 4000, np.random.default_rng(0)))
    m = VBCModel(vs, small_config())
    check_coordinates(m(X), c.V, X, tol=1e-12)
    check_lagrange(m(c.V), tol=1e-12)
    model = tmp_path / "m.vbc"
    m.save(model)
    np.save(tmp_path / "x.npy", np.r_[inside, notch])
    rc, _, err = run_cli(["eval", model, tmp_path / "x.npy", "-o", tmp_path / "W.npy"], capsys)
    assert rc == 2 and "outside" in error_line(err) and not (tmp_path / "W.npy").exists()
    mesh = write_obj(tmp_path / "mesh.obj", np.r_[inside, notch], [[0, 1, 2]])
    rc, _, err = run_cli(["bind", model, mesh, "-o", tmp_path / "b.npz"], capsys)
    assert rc == 2 and "outside" in error_line(err) and not (tmp_path / "b.npz").exists()


def test_an_empty_domain_exits_2_as_cage_or_as_domain(tmp_path, capsys, rng):
    # two triangles hinged on an edge: an open surface that encloses nothing
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    empty = write_obj(tmp_path / "empty.obj", V, [[0, 1, 2], [0, 1, 3]])
    rc, _, err = run_cli(["simplices", empty, "--plot", tmp_path / "s.png"], capsys)
    assert rc == 2 and "encloses nothing" in error_line(err) and not (tmp_path / "s.png").exists()
    np.save(tmp_path / "pts.npy", V)
    rc, _, err = run_cli(["fit", tmp_path / "pts.npy", "--domain", empty, "-o", tmp_path / "m.vbc"], capsys)
    assert rc == 2 and "encloses nothing" in error_line(err) and not (tmp_path / "m.vbc").exists()
