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
                       simplex_samples, small_config, write_obj)


def _cases():
    V, F = cube_mesh()
    return {"open box": (V, F[2:]), "duplicate face": (V, np.r_[F[2:], F[2:3]]),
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
    with pytest.raises(VBCError, match="methods for this cage: harmonic, lbc, vbc"):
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


# ------------------------------------------------------------------- exact duplicate vertices
def _unmerged_cube():
    """The cube as an unmerged export: every face has its own three vertices (36, 28 copies)."""
    V, F = cube_mesh()
    return V[F.ravel()], np.arange(36).reshape(12, 3)


def _simplices_of_distinct_vertices(cage, **kw):
    """Virtual simplices built on the merged cage, in file indices (what build_virtual_simplices
    does for cages with duplicates once it merges them; see test_cli_simplices_and_fit_...)."""
    from dataclasses import replace

    from vbc.simplices.virtual import VirtualSimplices

    merged, keep = cage.merged()
    vs = build_virtual_simplices(merged, **kw)
    return VirtualSimplices(cage=cage, simplices=keep[vs.simplices],
                            stats=replace(vs.stats, cage_vertices=cage.n_vertices))


def test_duplicate_vertices_merge_with_one_warning_and_first_copy_rule():
    Vs, Fs = _unmerged_cube()
    with pytest.warns(VBCWarning, match="28 duplicate vertices merged") as rec:
        c = make_cage(Vs, Fs, name="soup.obj")
    assert len(rec) == 1  # one line, although the soup alone would be an open, non-manifold mesh
    assert c.domain == "closed-mesh" and c.n_merged == 28 and domain_summary(c)["merged"] == 28
    assert np.array_equal(c.V, Vs)  # W columns: one per file vertex
    first = c.copies
    assert (Vs[first] == Vs).all() and (first <= np.arange(36)).all() and np.isin(c.F, c.distinct).all()
    with pytest.raises(CageError, match="exact duplicates; merge them .--strict."):
        make_cage(Vs, Fs, strict=True)
    # an unclean mesh with duplicates: still one warning line, naming both
    with pytest.warns(VBCWarning) as rec:
        make_cage(Vs[6:], Fs[2:] - 6)
    assert len(rec) == 1 and "merged" in str(rec[0].message) and "open mesh" in str(rec[0].message)


@pytest.mark.parametrize("method", ["mvc", "harmonic", "lbc", "vbc"])
def test_duplicate_vertices_every_method_keeps_the_constraints(method):
    Vs, Fs = _unmerged_cube()
    with pytest.warns(VBCWarning):
        c = make_cage(Vs, Fs)
    X = c.norm.from_unit(sample_inside(c, 2000, np.random.default_rng(0)))
    if method == "vbc":
        co = VBCModel(_simplices_of_distinct_vertices(c, seed=0), small_config())
    else:
        co = build_method(method, c, h=0.25)
    W, Wv = np.asarray(co(X)), np.asarray(co(c.V))
    # discrete harmonic coordinates on a coarse TetGen mesh dip slightly below 0 (no 3D maximum
    # principle), with or without duplicates
    neg = {"mvc": 1e-12, "harmonic": 1e-2, "lbc": 0.0, "vbc": 1e-12}[method]
    check_coordinates(W, c.V, X, tol=1e-10, nonneg_tol=neg)
    if method in ("mvc", "harmonic"):  # the same as the method on the merged cage, copies' columns 0
        merged, keep = c.merged()
        assert np.abs(W[:, keep] - build_method(method, merged, h=0.25)(X)).max() < 1e-12
    copies = np.setdiff1d(np.arange(36), c.distinct)
    assert np.abs(W[:, copies]).max() == 0  # the copies' columns are 0
    # Lagrange in the merged sense: W(v_j) = e_(first copy of j)
    assert np.abs(Wv - c.lagrange_matrix()).max() <= 1e-10


def test_duplicate_vertices_cli_coords_bind_deform_and_copies_moved_apart(tmp_path, capsys):
    from vbc.geometry import read_mesh

    Vs, Fs = _unmerged_cube()
    cage_p = tmp_path / "soup.obj"
    write_obj(cage_p, Vs, Fs)
    mesh_V = np.random.default_rng(3).uniform(0.1, 0.9, (40, 3))
    mesh_p = tmp_path / "mesh.obj"
    write_obj(mesh_p, mesh_V, [[0, 1, 2], [1, 2, 3]])
    np.save(tmp_path / "x.npy", mesh_V)
    rc, out, err = run_cli(["coords", "mvc", cage_p, tmp_path / "x.npy", "-o", tmp_path / "W.npy", "-q", "--float64"], capsys)
    assert rc == 0 and err.count("vbc: warning") == 1 and "duplicate vertices merged" in err
    W = np.load(tmp_path / "W.npy")
    assert W.shape == (40, 36) and np.abs(W @ Vs - mesh_V).max() < 1e-12
    rc, _, _ = run_cli(["bind", "--coords", "mvc", "--cage", cage_p, mesh_p, "-o", tmp_path / "b.npz", "-q"],
                       capsys)
    assert rc == 0
    A = np.diag([1.5, 0.8, 1.2])
    posed = tmp_path / "posed.obj"  # an affine pose moving every copy with its first copy
    write_obj(posed, Vs @ A.T + [0.3, -0.2, 0.1], Fs)
    for src in (["--coords", "mvc", "--cage", cage_p], [tmp_path / "b.npz"]):
        out_p = tmp_path / "out.obj"
        rc, _, _ = run_cli(["deform", *src, mesh_p, posed, "-o", out_p, "-q"], capsys)
        assert rc == 0
        assert np.abs(read_mesh(out_p).V - (mesh_V @ A.T + [0.3, -0.2, 0.1])).max() < 1e-9
    apart = Vs.copy()
    apart[35] += 0.1  # vertex 35 is a copy of an earlier vertex
    write_obj(tmp_path / "apart.obj", apart, Fs)
    for src in (["--coords", "mvc", "--cage", cage_p], [tmp_path / "b.npz"]):
        rc, _, err = run_cli(["deform", *src, mesh_p, tmp_path / "apart.obj", "-o", tmp_path / "bad.obj"], capsys)
        assert rc == 2 and "apart" in error_line(err) and not (tmp_path / "bad.obj").exists()


def test_duplicate_vertices_2d_blender_segments_and_point_clouds(tmp_path):
    # a square whose four edges were exported unmerged: each 'l a b' segment has its own vertices
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    p = tmp_path / "sq.obj"
    lines = [f"v {x} {y} 0" for i in range(4) for x, y in (sq[i], sq[(i + 1) % 4])]
    p.write_text("\n".join(lines + [f"l {2 * i + 1} {2 * i + 2}" for i in range(4)]) + "\n")
    with pytest.warns(VBCWarning, match="4 duplicate vertices merged"):
        c = read_cage(p)
    assert c.n_vertices == 8 and c.n_merged == 4 and domain_summary(c)["domain"] == "polygon"
    X = np.random.default_rng(0).random((200, 2))
    for m in ("mvc", "harmonic"):
        co = build_method(m, c)
        check_coordinates(co(X), c.V, X, tol=1e-10)
        assert np.abs(co(c.V) - c.lagrange_matrix()).max() < 1e-10
    P = np.random.default_rng(1).normal(size=(20, 3))
    with pytest.warns(VBCWarning, match="2 duplicate vertices merged"):
        pc = make_point_cloud_cage(np.r_[P, P[:2]])
    assert pc.domain == "hull" and pc.n_vertices == 22 and np.isin(pc.F, np.arange(20)).all()


def test_cli_simplices_and_fit_on_a_cage_with_duplicates(tmp_path, capsys):
    Vs, Fs = _unmerged_cube()
    cage_p = tmp_path / "soup.obj"
    write_obj(cage_p, Vs, Fs)
    rc, out, _ = run_cli(["simplices", cage_p, "--json", "-q", "--samples", "2000"], capsys)
    assert rc == 0 and json.loads(out)["merged"] == 28
    c = read_cage(cage_p)
    vs = build_virtual_simplices(c, seed=0)
    assert np.isin(vs.simplices, c.distinct).all()


# ------------------------------------------------------- a decimated armadillo (non-manifold)
ARMADILLO = {"large": "armadillo_nonmanifold.obj", "small": "armadillo_nonmanifold_small.obj"}


def test_decimated_armadillo_is_a_winding_cage_with_non_manifold_edges():
    """Its 2 non-manifold edges are where the decimation folded a face onto its reverse: the pair
    cancels (the winding number is the same without it), which leaves a closed manifold."""
    from pathlib import Path

    with pytest.warns(VBCWarning, match="2 pairs of opposite faces cancelled") as rec:
        c = read_cage(Path(__file__).parent / "data" / ARMADILLO["large"])
    assert len(rec) == 1 and c.domain == "winding" and c.n_vertices == 197 and len(c.F) == 386
    with pytest.warns(VBCWarning, match="1 non-manifold edges"):
        read_cage(Path(__file__).parent / "data" / ARMADILLO["small"])
    with pytest.raises(CageError, match="--strict"):
        read_cage(Path(__file__).parent / "data" / ARMADILLO["large"], strict=True)


@pytest.mark.skipif(__import__("os").environ.get("VBC_SLOW_TESTS") != "1",
                    reason="virtual simplices of the 92-vertex winding armadillo take ~90 s on a 2-core VM; "
                           "set VBC_SLOW_TESTS=1")
def test_decimated_armadillo_builds_fits_and_evaluates(rng):
    from pathlib import Path

    from dataclasses import replace

    from vbc.training.fit import fit
    from vbc.training.presets import get_preset

    with pytest.warns(VBCWarning, match="non-manifold"):
        c = read_cage(Path(__file__).parent / "data" / ARMADILLO["small"])
    vs = build_virtual_simplices(c, seed=0, coverage_samples=5000)
    assert c.winding_number_unit(simplex_samples(vs.corners_unit, 16, rng)).min() > 0.5 - 1e-9
    m = fit(c, simplices=vs, preset=replace(get_preset("fast"), field=small_config()), steps=3, batch=200, seed=0)
    X = c.norm.from_unit(sample_inside(c, 3000, np.random.default_rng(0)))
    check_coordinates(m(X), c.V, X, tol=1e-12)
    check_lagrange(m(c.V), tol=1e-12)


def _soups():
    """Closed parts that overlap, as artists build cages: their union is the domain, and the faces
    of one part inside another are no boundary."""
    import trimesh

    V, F = cube_mesh()
    R = trimesh.transformations.rotation_matrix(0.6, [1, 1, 0])[:3, :3]
    return {"cubes overlapping by half": (np.r_[V, V + 0.5], np.r_[F, F + 8]),
            "a tilted cube through a cube": (np.r_[V, (V - 0.5) @ R.T * 0.8 + [0.9, 0.6, 0.7]], np.r_[F, F + 8]),
            "a cross of two bars (concave notches)": (np.r_[V * [3, 1, 1] - [1, 0, 0], V * [1, 3, 1] - [0, 1, 0]],
                                                      np.r_[F, F + 8]),
            "two overlapping cubes and a third apart": (np.r_[V, V + 0.5, V + [3.0, 0, 0]], np.r_[F, F + 8, F + 16]),
            "two cubes glued face to face": (np.r_[V, V + [1.0, 0, 0]], np.r_[F, F + 8])}


@pytest.mark.parametrize("case", list(_soups()))
def test_overlapping_parts_are_covered_by_simplices_inside_their_union(case, rng):
    """Simplices may cross the faces inside another part (61% of the first case lay in no simplex
    when every crossing was refused), never the union's boundary: every kept simplex lies where
    the winding number is >= 1/2 (dense samples), and every interior sample is covered."""
    V, F = _soups()[case]
    with pytest.warns(VBCWarning, match="inside = winding number >= 0.5"):
        c = make_cage(V, F, name=case)
    vs = build_virtual_simplices(c, seed=0)
    assert vs.stats.uncoverable_points == 0
    assert c.winding_number_unit(simplex_samples(vs.corners_unit, 64, rng)).min() > 0.5 - 1e-9
    X = c.norm.from_unit(sample_inside(c, 20000, np.random.default_rng(0)))
    assert bool(vs.locator().covered(torch.as_tensor(c.norm.to_unit(X))).all())
    m = VBCModel(vs, small_config())
    check_coordinates(m(X[:2000]), c.V, X[:2000], tol=1e-12)
    first = np.sort(np.unique(c.V, axis=0, return_index=True)[1])  # glued parts share vertices: first copies
    W = m(c.V[first])
    W = W.numpy() if hasattr(W, "numpy") else np.asarray(W)
    assert np.abs(W - np.eye(len(c.V))[first]).max() <= 1e-12


def _union_boundary_points(V, F, rng, n=40):
    """Points on the faces of a soup of convex parts (8 vertices and 12 faces each) that lie on
    the union's boundary, farther than 0.01 outside every other part: (m, 3) and each one's face."""
    from scipy.spatial import ConvexHull

    X = np.einsum("fmk,fkd->fmd", rng.dirichlet(np.ones(3), size=(len(F), n)), V[F]).reshape(-1, 3)
    face = np.repeat(np.arange(len(F)), n)
    on = np.ones(len(X), bool)
    for q in range(len(V) // 8):
        eq = ConvexHull(V[8 * q:8 * q + 8]).equations
        on &= (face // 12 == q) | ((X @ eq[:, :3].T + eq[:, 3]).max(1) > 0.01)
    return X[on], face[on]


def _weight_off_their_triangles(c, vs, X, face):
    """The largest weight that points X on faces ``face`` of cage c take from corners off their
    own triangle, over every kept simplex that holds them (each point must be in one)."""
    pr = vs.locator(dtype=torch.float64).pairs(torch.as_tensor(c.norm.to_unit(X)))
    assert (pr.counts > 0).all()
    corners = vs.simplices[pr.sid.numpy()]
    off = ~(corners[:, :, None] == c.F[face[pr.pt.numpy()]][:, None, :]).any(-1)
    return pr.bary.numpy()[off].max(initial=0.0)


def test_a_flat_parts_diagonal_passes_inside_another_part_and_not_on_the_boundary(rng):
    """A box B poking out of a box A: B's side at x = 1 lies inside A, so its other diagonal (no
    face's edge) is harmless there and is kept (it was refused like a diagonal of the boundary);
    every point on the union's boundary still takes only its own triangle's corners (as on a clean
    cage, tests/test_simplices.py), and the union is covered."""
    from vbc.geometry.cage import triangle_edges
    from vbc.simplices import interior_simplices

    V, F = cube_mesh()
    A, B = V * 2.0, V * [2.0, 1.0, 1.0] + [1.0, 0.5, 0.5]
    with pytest.warns(VBCWarning, match="inside = winding number >= 0.5"):
        c = make_cage(np.r_[A, B], np.r_[F, F + 8], name="box through a box")
    S = interior_simplices(c).simplices
    inner = [8 + i for i in range(8) if B[i, 0] == 1.0]  # B's side inside A
    face_edges = {tuple(e) for e in triangle_edges(F + 8).tolist()}
    diag = [(a, b) for i, a in enumerate(inner) for b in inner[i + 1:] if (a, b) not in face_edges
            and B[a - 8, 1] != B[b - 8, 1] and B[a - 8, 2] != B[b - 8, 2]]
    assert len(diag) == 1
    assert any(set(diag[0]) <= set(s) for s in S.tolist())
    vs = build_virtual_simplices(c, seed=0)
    assert vs.stats.uncoverable_points == 0
    assert c.winding_number_unit(simplex_samples(vs.corners_unit, 64, rng)).min() > 0.5 - 1e-9
    assert _weight_off_their_triangles(c, vs, *_union_boundary_points(c.V, c.F, rng)) < 1e-9


@pytest.mark.parametrize("case", [k for k in _soups() if k != "two cubes glued face to face"])
def test_points_on_a_soups_boundary_take_only_their_own_triangles_corners(case, rng):
    """On the union's boundary a flat part's other diagonal stays refused even where it also
    crosses another part's face (a crossing that passed let it through: points on the union's
    boundary took up to 0.46 of their weight off their triangle in the tilted cube's case, 0.33 in
    the cross's)."""
    V, F = _soups()[case]
    with pytest.warns(VBCWarning):
        c = make_cage(V, F, name=case)
    assert np.array_equal(c.F, F)
    vs = build_virtual_simplices(c, seed=0)
    assert _weight_off_their_triangles(c, vs, *_union_boundary_points(V, F, rng)) < 1e-9


def test_a_face_and_its_reverse_cancel_and_same_way_copies_count_once():
    """Two cubes glued face to face (their shared vertices merge): the shared square appears once
    each way, which cancels in the winding number; keeping one of the pair had made it 0.83
    inside one cube and 1.17 inside the other."""
    V, F = cube_mesh()
    with pytest.warns(VBCWarning, match=r"2 pairs of opposite faces cancelled \(parts glued face to face, or a fold\)"):
        c = make_cage(np.r_[V, V + [1.0, 0, 0]], np.r_[F, F + 8])
    assert len(c.F) == 20
    w = c.winding_number_unit(c.norm.to_unit(np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [1.0, 0.3, 0.6]])))
    assert np.allclose(w, 1.0, atol=1e-9)
    with pytest.warns(VBCWarning, match=r"2 duplicate faces dropped, 1 pair of opposite faces cancelled"):
        c = make_cage(V, np.r_[F, F[:1], F[:1, ::-1], F[1:2, ::-1]])
    assert len(c.F) == 11  # face 0 once, face 1 gone (an open box)


def test_points_no_simplex_reaches_near_an_opening_are_named_not_silent():
    """An icosphere with one face missing: near the opening the winding number is >= 1/2 where no
    simplex of cage vertices lies inside. The build says how much (a warning), a build whose
    --mesh has vertices there is refused, and eval says those points are inside the cage rather
    than asking whether they are outside."""
    import trimesh

    from vbc.simplices.virtual import _uncovered

    s = trimesh.creation.icosphere(1)
    with pytest.warns(VBCWarning, match="winding number"):
        cage = make_cage(s.vertices, s.faces[1:], name="opening")
    with pytest.warns(VBCWarning, match="interior samples lie in no virtual simplex"):
        vs = build_virtual_simplices(cage, seed=0)
    assert vs.stats.uncoverable_points > 0
    Xn = sample_inside(cage, 20000, np.random.default_rng(0))
    X = cage.norm.from_unit(Xn[_uncovered(cage, vs.simplices, Xn)[:3]])
    assert len(X) == 3
    with pytest.raises(VBCError, match="3 of 3 mesh vertices lie in no virtual simplex"):
        build_virtual_simplices(cage, X, seed=0)
    with pytest.raises(VBCError, match=r"\(3 of the first 3 are inside the cage, where its faces cross"):
        VBCModel(vs, small_config(), seed=0)(X)


def test_a_gap_in_a_clean_cages_simplices_is_named_as_a_gap_with_the_fix_not_blamed_on_the_faces():
    """A clean closed cage's faces neither cross nor leave openings: a point inside it that no
    kept simplex holds lies in a gap the coverage samples missed, and the fix is --mesh."""
    from dataclasses import replace

    V, F = cube_mesh()
    cage = make_cage(V, F, name="cube")
    vs = build_virtual_simplices(cage, seed=0)
    X = np.array([[0.5, 0.5, 0.5]])
    centre = cage.norm.to_unit(X)[0]  # keep the two simplices farthest from it: a gap there
    far = np.linalg.norm(cage.Vn[vs.simplices].mean(1) - centre, axis=1).argsort()[-2:]
    gap = replace(vs, simplices=vs.simplices[far])
    with pytest.raises(VBCError, match=r"\(1 of the first 1 are inside the cage, in a gap between the model's "
                                       r"virtual simplices .* \(vbc fit --mesh MESH\)"):
        VBCModel(gap, small_config(), seed=0)(X)


def _two_cubes(flip_second: bool = False, inner: bool = False):
    """Two unit cubes: side by side (x + 3), or the second a cube of half the size inside the
    first (a cavity when it faces in). ``flip_second``: its faces turned inside out."""
    V, F = cube_mesh()
    V2 = V * 0.5 + 0.25 if inner else V + [3.0, 0.0, 0.0]
    F2 = F[:, ::-1] if flip_second else F
    return np.r_[V, V2], np.r_[F, F2 + 8]


def test_each_part_of_a_3d_cage_faces_the_way_its_nesting_says():
    """A part that is inside out is turned (with one warning; --strict refuses), whatever its
    size against the others: disjoint parts face out, a part inside another faces in (a cavity),
    as 2D loops nest. The total signed volume used to decide one flip for all of them."""
    centres = [[0.5, 0.5, 0.5], [3.5, 0.5, 0.5]]
    with pytest.warns(VBCWarning, match="turned 1 of its 2 parts that faced the wrong way"):
        cage = make_cage(*_two_cubes(flip_second=True), name="pair")
    assert cage.domain == "closed-mesh" and cage.contains(centres).all()
    assert np.isclose(cage.volume(), 2.0)
    with pytest.raises(CageError, match=r"1 of its 2 parts face inward.*\(--strict\)"):
        make_cage(*_two_cubes(flip_second=True), name="pair", strict=True)
    V, F = _two_cubes(inner=True)  # both parts face out: the inner one becomes the cavity
    with pytest.warns(VBCWarning, match="turned 1 of its 2 parts"):
        hollow = make_cage(V, F, name="hollow")
    assert not hollow.contains([[0.5, 0.5, 0.5]])[0] and hollow.contains([[0.1, 0.1, 0.1]])[0]
    assert np.isclose(hollow.volume(), 1.0 - 0.125)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # already the right way: no warning
        assert np.isclose(make_cage(*_two_cubes(inner=True, flip_second=True)).volume(), 0.875)


@pytest.mark.parametrize("method", ["harmonic", "lbc"])
def test_harmonic_and_lbc_leave_a_cavity_out_and_hold_its_vertices(method, rng):
    """TetGen meshes every region the facets bound; the cavity's tetrahedra are dropped, so the
    inner shell's vertices are boundary vertices with their own Lagrange values (they had weight 0
    everywhere, so moving the inner shell deformed nothing)."""
    V, F = _two_cubes(inner=True, flip_second=True)
    cage = make_cage(V, F, name="hollow")
    co = build_method(method, cage, h=0.25)
    W = co(cage.V)
    assert np.abs(W - np.eye(16)).max() < 1e-5
    X = sample_inside(cage, 300, rng)
    # harmonic: no 3D discrete maximum principle (test_harmonic's UNCLEAN_NEG); LBC: its solver's tolerance
    check_coordinates(co(X), cage.V, X, tol=1e-8, nonneg_tol=0.02 if method == "harmonic" else 1e-5)
    assert co.mesh.conforming  # for a closed cage: the mesh's volume is the cage's, the cavity left out


def test_an_open_cages_volume_does_not_depend_on_where_it_sits():
    """The signed volume of an open cube's faces is taken about the origin: moved by two sizes it
    was 0, and the sampler then drew 1,000x the points it needed."""
    V, F = cube_mesh()
    vols = []
    for shift in ([0, 0, 0], [2, 0, 0], [-40, 7, 3]):
        with pytest.warns(VBCWarning, match="open mesh"):
            vols.append(make_cage(V + shift, F[2:], name="open").volume())
    assert np.allclose(vols, vols[0]) and abs(vols[0] - 1.0) < 0.02


def test_a_closed_cage_with_only_faces_that_add_nothing_stays_a_clean_closed_mesh(tmp_path, capsys):
    """A zero-area face or a second copy of a face (an exporter's stray triangle) adds nothing to
    the surface: dropped, the rest is the clean closed cube, so mean value coordinates and TetGen
    still apply (it was a winding domain, where neither does). A vertex only such a face used, or
    a copy facing the other way (it cancels, opening the surface), keeps the winding domain."""
    V, F = cube_mesh()
    for extra, words in ((np.array([[0, 0, 1]]), "1 degenerate faces dropped"),
                         (F[:1], "1 duplicate faces dropped")):
        with pytest.warns(VBCWarning, match=f"{words}; the rest is a clean closed mesh"):
            c = make_cage(V, np.r_[F, extra], name="cube")
        assert c.domain == "closed-mesh" and len(c.F) == len(F)
        with pytest.raises(CageError, match="--strict"):
            make_cage(V, np.r_[F, extra], name="cube", strict=True)
        X = np.array([[0.3, 0.4, 0.5], [0.9, 0.1, 0.2]])
        check_coordinates(build_method("mvc", c)(X), c.V, X, tol=1e-12)
    with pytest.warns(VBCWarning, match="inside = winding number >= 0.5"):
        c = make_cage(np.r_[V, [[0.5, 0.5, 0.5]]], np.r_[F, [[0, 8, 8]]], name="cube")  # vertex 9 on no face
    assert c.domain == "winding"
    with pytest.warns(VBCWarning, match="inside = winding number >= 0.5"):
        assert make_cage(V, np.r_[F, F[:1, ::-1]], name="cube").domain == "winding"
    path = write_obj(tmp_path / "c.obj", V, np.r_[F, F[:1]])
    np.save(tmp_path / "X.npy", X)
    rc, out, err = run_cli(["coords", "mvc", path, tmp_path / "X.npy", "-o", tmp_path / "W.npy"], capsys)
    assert rc == 0 and "the rest is a clean closed mesh" in err


@pytest.mark.parametrize("body, match", [
    ("v 0 0 1\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 3 2\n", "no face is left once 1 pair of opposite faces cancelled"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nv 6 5 5\nv 5 6 5\nf 1 2 3\nf 4 5 6\n", "the mesh encloses nothing"),
])
def test_a_cage_of_nothing_but_cancelled_or_flat_parts_is_one_line(tmp_path, capsys, body, match):
    """Two flat triangles apart were a traceback (ValueError in the parts' orientation), and a
    face with its opposite would have left no face to look at."""
    p = tmp_path / "c.obj"
    p.write_text(body)
    rc, _, err = run_cli(["simplices", p], capsys)
    assert rc == 2 and match in error_line(err)


@pytest.mark.parametrize("extra", [[[0.5, 0.5, 0.0]], [[0.5, 0.0, 0.0]], [[0.25, 0.5, 1.0], [0.75, 0.5, 1.0]]])
def test_a_point_cloud_with_points_on_its_hull_faces_is_covered(extra):
    """qhull left a point on a hull face or edge out of its triangles: a cage vertex on no face,
    inside hull triangles, which blocked the simplices through them (a cube's face centre left
    4,903 of 20,000 samples uncovered; on a tetrahedron's face no simplex was left at all). The
    hull's planes through such points are triangulated through them."""
    cube = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    P = np.vstack([cube, extra])
    cage = make_point_cloud_cage(P)
    assert np.isin(np.arange(len(P)), cage.F).all()  # every point is on a face
    n = np.cross(P[cage.F[:, 1]] - P[cage.F[:, 0]], P[cage.F[:, 2]] - P[cage.F[:, 0]])
    assert (np.einsum("ij,ij->i", n, P[cage.F].mean(1) - 0.5) > 0).all()  # outward
    assert abs(np.linalg.norm(n, axis=1).sum() / 2 - 6.0) < 1e-12  # the cube's area, once
    vs = build_virtual_simplices(cage, seed=0)
    assert vs.stats.uncoverable_points == 0  # of the build's 20,000 interior samples


def test_parts_laid_face_on_face_are_not_a_clean_closed_mesh():
    """Two unit cubes overlapping by half, as separate parts: their faces on y = 0, y = 1, z = 0,
    z = 1 overlap in their planes, which the 3D overlap test read as touching, so the soup passed
    for a clean closed mesh of volume 2 and its build said no simplex fits (a thin cage). It is
    a self-intersecting soup now (the winding domain, with the warning)."""
    V, F = cube_mesh()
    V2, F2 = np.vstack([V, V + [0.5, 0, 0]]), np.vstack([F, F + 8])
    with pytest.warns(VBCWarning, match="self-intersections"):
        cage = make_cage(V2, F2)
    assert cage.domain == "winding"
    with pytest.raises(CageError, match="intersect"):
        make_cage(V2, F2, strict=True)
    assert make_cage(V, F).domain == "closed-mesh"  # a cube's own coplanar triangles touch, no more
