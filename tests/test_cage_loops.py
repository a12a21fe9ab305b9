"""2D cages of several loops: holes and islands, read from .txt (blank-line separated) and .obj
(``l`` loops, ``l a b`` segments, polygon faces); every method's constraints on them."""
from pathlib import Path

import numpy as np
import pytest
import torch

from vbc.errors import CageError, OutsideError
from vbc.field.model import VBCModel
from vbc.geometry import read_cage, sample_inside
from vbc.geometry.cage import domain_summary, polygon_loops
from vbc.registry import build_method
from vbc.simplices import build_virtual_simplices

from .conftest import check_coordinates, check_lagrange, error_line, run_cli, simplex_samples, small_config

HERE = Path(__file__).parent / "data"
ANNULUS, ISLANDS, SEGMENTS = HERE / "annulus.txt", HERE / "two_islands.obj", HERE / "two_islands_segments.obj"


def test_annulus_txt_loops_nesting_orientation_and_file_order():
    cage = read_cage(ANNULUS)
    rows = np.loadtxt(ANNULUS)  # numpy skips the blank line: the file's vertex order
    assert np.array_equal(cage.V, rows)
    assert domain_summary(cage) == {"domain": "polygon-with-holes", "components": 1, "holes": 1, "merged": 0}
    # winding number 1 in the ring, 0 in the hole and outside, whatever the files' orientations
    w = cage.winding_number_unit(cage.norm.to_unit(np.array([[1.3, 0.0], [0.0, 0.0], [3.0, 0.0]])))
    assert np.allclose(w, [1, 0, 0], atol=1e-12)
    assert sorted(map(len, polygon_loops(cage.F))) == [4, 8]


def test_obj_loops_and_blender_segments_give_the_same_islands():
    a, b = read_cage(ISLANDS), read_cage(SEGMENTS)
    assert np.array_equal(a.V, b.V)
    assert {tuple(e) for e in a.F} == {tuple(e) for e in b.F}
    assert domain_summary(a) == {"domain": "polygon", "components": 2, "holes": 0, "merged": 0}


@pytest.mark.parametrize("path", [ANNULUS, ISLANDS])
def test_vbc_constraints_simplices_inside_and_coverage(path, rng):
    cage = read_cage(path)
    vs = build_virtual_simplices(cage, seed=0)
    # every kept simplex lies in the domain: dense samples in each have winding number 1
    assert cage.winding_number_unit(simplex_samples(vs.corners_unit, 64, rng)).min() > 0.5
    X = cage.norm.from_unit(sample_inside(cage, 20000, np.random.default_rng(1)))
    assert bool(vs.locator().covered(torch.as_tensor(cage.norm.to_unit(X))).all())
    m = VBCModel(vs, small_config())
    check_coordinates(m(X), cage.V, X, tol=1e-12)
    check_lagrange(m(cage.V), tol=1e-12)


def test_points_in_the_hole_are_outside():
    cage = read_cage(ANNULUS)
    m = VBCModel(build_virtual_simplices(cage, seed=0), small_config())
    with pytest.raises(OutsideError):
        m(np.array([[0.0, 0.1]]))


@pytest.mark.parametrize("method", ["mvc", "harmonic", "lbc"])
@pytest.mark.parametrize("path", [ANNULUS, ISLANDS])
def test_classical_coordinates_with_holes_and_islands(method, path):
    cage = read_cage(path)
    X = cage.norm.from_unit(sample_inside(cage, 1500, np.random.default_rng(2)))
    co = build_method(method, cage)
    neg = {"mvc": 1.0, "harmonic": 1e-9, "lbc": 0.0}[method]  # MVC may be negative in concave cages
    check_coordinates(co(X), cage.V, X, tol=1e-9, nonneg_tol=neg)
    check_lagrange(co(cage.V), tol=1e-9)


@pytest.mark.parametrize("content,words", [
    ("0 0\n4 0\n4 4\n0 4\n\n1 1\n5 2\n1 3\n", "intersect"),           # a hole crossing the outer loop
    ("0 0\n4 0\n4 4\n0 4\n\n1 1\n2 1\n", "at least 3"),                # a two-vertex loop
    ("0 0\n4 0\n4 4\n0 4\n\n0 0\n2 1\n1 2\n", "used twice"),          # a vertex shared by two loops
])
def test_bad_loops_exit_2_with_one_line(tmp_path, capsys, content, words):
    p = tmp_path / "bad.txt"
    p.write_text(content)
    with pytest.raises(CageError):
        read_cage(p)
    rc, _, err = run_cli(["simplices", p, "--json"], capsys)
    assert rc == 2 and words in error_line(err)


def test_open_segments_exit_2(tmp_path, capsys):
    p = tmp_path / "open.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nl 1 2\nl 2 3\nl 3 4\n")
    rc, _, err = run_cli(["simplices", p], capsys)
    assert rc == 2 and "do not close" in error_line(err)


def test_cli_simplices_json_and_rest_deformation_reproduces_a_mesh(tmp_path, capsys):
    import json

    from vbc.baselines.meshing import interior_mesh
    from vbc.geometry.io import write_mesh

    rc, out, _ = run_cli(["simplices", ANNULUS, "--json", "-q"], capsys)
    d = json.loads(out)
    assert rc == 0 and (d["domain"], d["components"], d["holes"]) == ("polygon-with-holes", 1, 1)
    cage = read_cage(ANNULUS)
    M = interior_mesh(cage, 0.1)
    mesh = tmp_path / "ring.obj"
    write_mesh(mesh, M.V, M.T)  # user units
    posed = tmp_path / "posed.txt"
    np.savetxt(posed, cage.V)
    outp = tmp_path / "out.obj"
    rc, _, _ = run_cli(["deform", "--coords", "mvc", "--cage", ANNULUS, mesh, posed, "-o", outp, "-q"], capsys)
    from vbc.geometry import read_mesh

    assert rc == 0 and np.abs(read_mesh(outp, dim=2).V - read_mesh(mesh, dim=2).V).max() < 1e-12


def test_loops_closer_than_the_simplex_tolerance_are_refused_with_one_line(tmp_path, capsys):
    """Two squares 1e-8 apart (unit frame) passed the crossing test and then got no simplices, or
    left two thirds of a third part uncovered: now the gap is named."""
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    gap = 2e-8 * 12  # the unit frame divides by the longest side (12 here)
    loops = [sq * 2 - [2, 0], sq * 2 + [gap, 0], sq * 2 + [9, 0]]
    path = tmp_path / "close.txt"
    path.write_text("\n\n".join("\n".join(f"{x:.12g} {y:.12g}" for x, y in lp) for lp in loops) + "\n")
    with pytest.raises(CageError, match=r"edges [1-4]-[1-4] and [5-8]-[5-8] \(vertex numbers, 1-based\) come "
                                        r"within 1\.\de-08"):
        read_cage(path)
    rc, _, err = run_cli(["simplices", path], capsys)
    assert rc == 2 and "move them apart" in error_line(err)
    far = tmp_path / "apart.txt"  # 1e-6 apart: accepted
    far.write_text("\n\n".join("\n".join(f"{x:.12g} {y:.12g}" for x, y in lp)
                               for lp in (sq - [1, 0], sq + [1e-6, 0])) + "\n")
    assert read_cage(far).n_vertices == 8
