"""Virtual simplices: validity (independent dense check), degenerate cases, pruning, coverage,
point location against brute force."""
import numpy as np
import pytest
import torch

from vbc.geometry import make_cage, read_cage, read_mesh, sample_inside, simplex_barycentric
from vbc.simplices import build_virtual_simplices, interior_simplices
from vbc.simplices.prune import hole_probes

from .conftest import data_path


def _dense_check(cage, S, rng, m=64):
    """Independent check: random points of every simplex lie in the cage; no other vertex lies in
    any simplex (barycentrics with numpy)."""
    from vbc.geometry.barycentric import simplex_barycentric

    V = cage.Vn
    d = cage.dim
    B = rng.dirichlet(np.ones(d + 1), size=(len(S), m))
    X = np.einsum("smk,skd->smd", B, V[S]).reshape(-1, d)
    inside = cage.winding_number_unit(X) > 0.5
    if not inside.all():
        assert cage.boundary_distance_unit(X[~inside]).max() < 1e-6
    for v in range(cage.n_vertices):
        cand = ~(S == v).any(1)
        b = simplex_barycentric(np.repeat(V[v][None], cand.sum(), 0), V[S[cand]])
        assert (b.min(1) < -1e-9).all(), f"cage vertex {v} lies in a kept simplex"


def test_square_with_midpoint_vertex_has_no_simplex_through_it(rng):
    cage = make_cage(np.array([[0, 0], [0.5, 0], [1, 0], [1, 1], [0, 1]], float))
    r = interior_simplices(cage)
    S = r.simplices
    # the triangle (0, 2, x) would hold vertex 1 on its edge
    assert not ((S == 0).any(1) & (S == 2).any(1)).any()
    assert r.interior == 7  # 10 candidates - 1 degenerate - 2 holding vertex 1 on an edge
    _dense_check(cage, S, rng)


def test_collinear_vertices_give_no_degenerate_triangles(rng):
    cage = make_cage(np.array([[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [0, 1]], float))
    r = interior_simplices(cage)
    assert len(r.simplices) > 0
    V = cage.Vn[r.simplices]
    e1, e2 = V[:, 1] - V[:, 0], V[:, 2] - V[:, 0]
    area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert area.min() > 1e-6
    _dense_check(cage, r.simplices, rng)


def test_concave_polygon_triangles_stay_inside(l_cage, rng):
    r = interior_simplices(l_cage)
    _dense_check(l_cage, r.simplices, rng)
    # the triangle across the notch (vertices 2, 3, 4 span it but 1-2-4 leaves the L) is absent
    assert not any(set(s) == {1, 2, 4} for s in r.simplices.tolist())


def test_cube_tetrahedra_are_inside(cube_cage, rng):
    r = interior_simplices(cube_cage)
    assert r.possible == 70
    # 8 cube corners: 58 non-degenerate tetrahedra (none holds another corner), less the 44 with
    # an edge that runs through a square side across its triangles (the other diagonal)
    assert r.interior == 14
    _dense_check(cube_cage, r.simplices, rng)


@pytest.mark.parametrize("shape", ["cube", "L prism"])
def test_points_on_a_flat_part_take_only_their_own_triangles_corners(shape, rng):
    """A flat part of the surface made of several triangles (a box's square side, an L-shaped
    cap): a point on one of its triangles lies only in simplices whose face there is that
    triangle, so its coordinates are that triangle's (linear on the cage's faces, like mean value
    and harmonic coordinates). Simplices with the flat part's other diagonal gave weight to a
    corner off the point's triangle."""
    from .conftest import L_SHAPE, cube_mesh

    cage = make_cage(*(cube_mesh() if shape == "cube" else _extruded(L_SHAPE)))
    vs = build_virtual_simplices(cage, coverage_samples=2000)
    loc = vs.locator(dtype=torch.float64)
    F, V = cage.F, cage.Vn
    B = rng.dirichlet(np.ones(3), size=(len(F), 40))
    X = np.einsum("fmk,fkd->fmd", B, V[F]).reshape(-1, 3)
    face = np.repeat(np.arange(len(F)), 40)
    pr = loc.pairs(torch.as_tensor(X))
    assert (pr.counts > 0).all()
    corners = vs.simplices[pr.sid.numpy()]
    off = ~(corners[:, :, None] == F[face[pr.pt.numpy()]][:, None, :]).any(-1)
    assert pr.bary.numpy()[off].max(initial=0.0) < 1e-9
    _dense_check(cage, vs.simplices, rng, m=16)


def test_notch_tetrahedron_through_an_edge_is_rejected(rng):
    """A 'V'-shaped prism: the tet spanning both arms passes exactly through the reflex edge."""
    P2 = np.array([[0, 0], [2, 0], [2, 2], [1, 1], [0, 2]], float)  # concave pentagon
    V = np.concatenate([np.c_[P2, np.zeros(5)], np.c_[P2, np.ones(5)]])
    cap = [[0, 1, 3], [1, 2, 3], [0, 3, 4]]
    F = [f[::-1] for f in cap] + [[a + 5, b + 5, c + 5] for a, b, c in cap]
    for i in range(5):
        j = (i + 1) % 5
        F += [[i, j, j + 5], [i, j + 5, i + 5]]
    cage = make_cage(V, np.array(F))
    r = interior_simplices(cage)
    _dense_check(cage, r.simplices, rng)
    # tets joining the two arm tips (2 and 4 at different heights) cross the notch at edge 3-8
    bad = [s for s in r.simplices.tolist() if {2, 9} <= set(s) or {4, 7} <= set(s)]
    for s in bad:
        X = cage.Vn[s].mean(0)
        assert cage.winding_number_unit(X[None])[0] > 0.5


@pytest.mark.parametrize("name,paper_interior", [("2d/woody_cage.txt", 738), ("2d/gecko_cage.txt", 388)])
def test_real_2d_cages_valid_and_close_to_paper(name, paper_interior, rng):
    cage = read_cage(data_path(name))
    r = interior_simplices(cage)
    assert abs(r.interior - paper_interior) <= 0.02 * paper_interior
    _dense_check(cage, r.simplices, rng)


@pytest.mark.parametrize("name", ["horse", "cactus", "bishop"])
def test_real_3d_cages_kept_simplices_valid(name, rng):
    cage = read_cage(data_path(f"3d/{name}_cage.obj"))
    mesh = read_mesh(data_path(f"3d/{name}_mesh.obj"))
    vs = build_virtual_simplices(cage, mesh.V, coverage_samples=5000)
    _dense_check(cage, vs.simplices, rng, m=32)
    loc = vs.locator(dtype=torch.float64)
    assert loc.covered(torch.as_tensor(cage.norm.to_unit(mesh.V))).all()
    X = sample_inside(cage, 5000, np.random.default_rng(3))
    assert loc.covered(torch.as_tensor(X)).all()


def test_pruning_keeps_at_most_mp_per_vertex_before_coverage(l_cage):
    vs = build_virtual_simplices(l_cage, max_per_vertex=2, coverage=0, coverage_samples=0)
    r = interior_simplices(l_cage)
    assert vs.stats.used <= 2 * l_cage.n_vertices
    # every vertex keeps min(Mp, its incident count) of its shortest-longest-edge simplices
    for v in range(l_cage.n_vertices):
        assert (vs.simplices == v).any(1).sum() >= min(2, (r.simplices == v).any(1).sum())


def test_coverage_adds_simplices_for_uncovered_points(l_cage):
    vs = build_virtual_simplices(l_cage, max_per_vertex=1, coverage=5, coverage_samples=4000)
    loc = vs.locator(dtype=torch.float64)
    X = sample_inside(l_cage, 4000, np.random.default_rng(0))
    assert loc.covered(torch.as_tensor(X)).all()
    assert vs.stats.coverage_added >= 0 and vs.stats.uncoverable_points == 0


def _taken(pr):
    """Per point, the set of simplices it takes."""
    ptr, sid = pr.ptr.tolist(), pr.sid.tolist()
    return [set(sid[ptr[i]:ptr[i + 1]]) for i in range(len(ptr) - 1)]


@pytest.mark.parametrize("dim", [2, 3])
def test_point_location_agrees_with_brute_force(dim, rng, l_cage, cube_cage):
    cage = l_cage if dim == 2 else cube_cage
    vs = build_virtual_simplices(cage, coverage_samples=1000)
    loc = vs.locator(dtype=torch.float64)
    X = torch.as_tensor(np.concatenate([sample_inside(cage, 3000, rng), cage.Vn]))
    a, b = loc.pairs(X), loc.pairs_bruteforce(X)
    assert _taken(a) == _taken(b)
    # barycentrics reproduce the points to round-off and sum to one
    C = torch.as_tensor(vs.corners_unit)
    rec = torch.einsum("pk,pkd->pd", a.bary, C[a.sid])
    assert (rec - X[a.pt]).norm(dim=-1).max() < 1e-13
    assert (a.bary.sum(-1) - 1).abs().max() < 1e-14 and a.bary.min() >= 0


def test_location_takes_only_containing_simplices_and_snaps_boundary_points(l_cage):
    """Inside a simplex only the simplices containing the point (to round-off) are taken, never one
    it lies 1e-8 outside of; a point 1e-9 outside the cage takes its nearest simplices."""
    vs = build_virtual_simplices(l_cage, coverage_samples=0)
    loc = vs.locator(dtype=torch.float64)
    C = vs.corners_unit
    rng = np.random.default_rng(0)
    X = []
    for s in range(len(C)):  # points 1e-8 inside the face opposite corner 0 of each simplex
        b = np.r_[1e-8, rng.dirichlet(np.ones(2)) * (1 - 1e-8)]
        X.append(b @ C[s])
    pr = loc.pairs(torch.as_tensor(np.array(X)))
    for i, taken in enumerate(_taken(pr)):
        assert i in taken
    rec = torch.einsum("pk,pkd->pd", pr.bary, torch.as_tensor(C)[pr.sid])
    assert (rec - pr.bary.new_tensor(np.array(X))[pr.pt]).abs().max() < 1e-14
    edge_mid = (l_cage.Vn[0] + l_cage.Vn[1]) / 2 - np.array([0.0, 1e-9])  # just below the bottom edge
    near = loc.pairs(torch.as_tensor(edge_mid[None]))
    assert near.counts.item() >= 1 and loc.covered(torch.as_tensor(edge_mid[None])).all()
    far = np.array([[0.5, -1e-3]])
    assert loc.pairs(torch.as_tensor(far)).counts.item() == 0 and not loc.covered(torch.as_tensor(far)).any()


def test_points_on_shared_edges_find_every_simplex(square_cage):
    vs = build_virtual_simplices(square_cage, coverage_samples=0)
    loc = vs.locator(dtype=torch.float64)
    X = torch.tensor([[0.5, 0.5], [0.0, 0.0], [0.5, 0.0]], dtype=torch.float64)
    cnt = loc.pairs(X).counts
    # the centre lies on the diagonal shared by all 4 triangles of the square
    assert int(cnt[0]) == 4
    assert int(cnt[1]) == 3  # corner 0 is in 3 of the 4 triangles


@pytest.mark.parametrize("dist", [None, 0.01])
def test_torch_path_matches_numba_path(rng, cube_cage, dist):
    vs = build_virtual_simplices(cube_cage, coverage_samples=0)
    loc = vs.locator(dtype=torch.float64, dilate=0.01)
    X = torch.as_tensor(np.concatenate([sample_inside(cube_cage, 2000, rng), cube_cage.Vn]))
    a, b = loc.pairs(X, dist), loc.pairs(X, dist, backend="torch")
    assert _taken(a) == _taken(b)
    key = lambda pr: torch.stack([pr.pt, pr.sid], 1)
    oa, ob = torch.argsort(key(a)[:, 0] * 10**6 + key(a)[:, 1]), torch.argsort(key(b)[:, 0] * 10**6 + key(b)[:, 1])
    assert (a.bary[oa] - b.bary[ob]).abs().max() < 1e-14
    if dist is not None:
        assert (a.dist[oa] - b.dist[ob]).abs().max() < 1e-12
        # every simplex that contains a point is among its near simplices, with dist >= 0
        inside, near = _taken(loc.pairs(X)), _taken(a)
        assert all(i <= n for i, n in zip(inside, near))


@pytest.mark.parametrize("dist", [None, 0.01])
def test_pairs_without_the_candidate_marks_are_the_same(rng, cube_cage, dist, monkeypatch):
    """A query too big to mark its candidates (MARK_BUDGET) tests each one twice: same pairs."""
    from vbc.simplices import locate

    vs = build_virtual_simplices(cube_cage, coverage_samples=0)
    loc = vs.locator(dtype=torch.float64, dilate=0.01)
    X = torch.as_tensor(np.concatenate([sample_inside(cube_cage, 2000, rng), cube_cage.Vn]))
    a = loc.pairs(X, dist)
    monkeypatch.setattr(locate, "MARK_BUDGET", 0)
    b = loc.pairs(X, dist)
    assert torch.equal(a.ptr, b.ptr) and torch.equal(a.sid, b.sid) and torch.equal(a.bary, b.bary)
    if dist is not None:
        assert torch.equal(a.dist, b.dist)


def test_hole_probes_lie_just_outside_faces(l_cage, rng):
    r = interior_simplices(l_cage)
    kept = r.simplices[::3]
    C = l_cage.Vn[kept]
    P = hole_probes(l_cage.Vn, kept, rng, per_face=2, eta=1e-3)
    m = len(kept) * 2
    assert len(P) == 3 * m
    for i in range(3):  # the face opposite corner i: that barycentric is -eta, the others sum to 1 + eta
        Q = P[i * m:(i + 1) * m].reshape(len(kept), 2, 2)
        A = np.concatenate([C.transpose(0, 2, 1), np.ones((len(kept), 1, 3))], 1)  # (s, 3, 3)
        b = np.linalg.solve(A[:, None], np.concatenate([Q, np.ones((len(kept), 2, 1))], -1)[..., None])[..., 0]
        assert np.allclose(b[..., i], -1e-3) and (np.delete(b, i, -1) > -1e-9).all()


def test_hole_rounds_cover_the_interior_without_samples(l_cage):
    vs = build_virtual_simplices(l_cage, max_per_vertex=1, coverage=5, coverage_samples=0)
    X = sample_inside(l_cage, 20000, np.random.default_rng(5))
    assert vs.locator(dtype=torch.float64).covered(torch.as_tensor(X)).all()


def test_full_rows_are_not_overwritten_by_rejected_candidates(cube_cage):
    """A point with exactly as many containing simplices as the row capacity used to have its last
    barycentrics overwritten by the candidates tested after it (rows no longer summing to 1)."""
    vs = build_virtual_simplices(cube_cage, coverage_samples=2000)
    loc = vs.locator()
    X = torch.as_tensor(sample_inside(cube_cage, 3000, np.random.default_rng(0)), dtype=torch.float64)
    for pr in (loc.pairs(X, None, 1e-6), loc.pairs(X, None, 1e-6)):  # first call grows the rows
        assert (pr.bary.sum(1) - 1).abs().max() < 1e-6
        rec = torch.einsum("pk,pkd->pd", pr.bary.double(), torch.as_tensor(vs.corners_unit)[pr.sid])
        assert (rec - X[pr.pt]).abs().max() < 1e-6


# ------------------------------------------------ the search finds the pruned set without the list
@pytest.mark.parametrize("name,Mp", [("2d/woody_cage.txt", 28), ("2d/gecko_cage.txt", 28), ("2d/gecko_cage.txt", 3),
                                     ("3d/cube_cage.obj", 80), ("3d/horse_cage.obj", 80), ("3d/horse_cage.obj", 7)])
def test_search_equals_pruning_the_full_enumeration(name, Mp):
    from vbc.simplices.prune import min_longest_edge
    from vbc.simplices.search import SimplexSearch

    cage = read_cage(data_path(name))
    full = interior_simplices(cage)
    ref = full.simplices[min_longest_edge(full.simplices, cage.Vn, Mp)]
    s = SimplexSearch(cage.Vn, cage.F)
    got = s.pruned(Mp)
    assert sorted(map(tuple, got.simplices)) == sorted(map(tuple, ref))
    assert got.candidates_tested <= full.tested  # it never tests more than the full enumeration


def test_search_equals_pruning_on_holes_and_open_meshes():
    from pathlib import Path

    from vbc.simplices.prune import min_longest_edge
    from vbc.simplices.search import SimplexSearch

    for cage in (read_cage(Path(__file__).parent / "data" / "annulus.txt"), open_box()):
        full = interior_simplices(cage)
        ref = full.simplices[min_longest_edge(full.simplices, cage.Vn, 6)]
        got = SimplexSearch(cage.Vn, cage.F, winding=cage.domain == "winding").pruned(6)
        assert sorted(map(tuple, got.simplices)) == sorted(map(tuple, ref))


def open_box():
    """A cube cage with one triangle missing (a winding domain)."""
    import warnings

    from .conftest import cube_mesh

    Vc, Fc = cube_mesh()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_cage(Vc, Fc[:-1])


def test_coverage_search_takes_containing_simplices_at_the_closest_vertex(l_cage, rng):
    """Every simplex coverage adds for a point contains it and has its closest cage vertex as a
    corner, and is among the M_c with the shortest longest edge there (checked on the full list)."""
    from vbc.geometry.barycentric import simplex_barycentric
    from vbc.simplices.prune import longest_edge
    from vbc.simplices.search import SimplexSearch

    full = interior_simplices(l_cage).simplices
    X = sample_inside(l_cage, 40, rng)
    s = SimplexSearch(l_cage.Vn, l_cage.F)
    for x in X:
        added, none = s.cover(x[None], 2)
        assert none == 0
        got = np.concatenate(added)
        v = np.argmin(np.linalg.norm(l_cage.Vn - x, axis=1))
        b = simplex_barycentric(np.repeat(x[None], len(full), 0), l_cage.Vn[full])
        cont = full[(b.min(1) >= -1e-10) & (full == v).any(1)]
        L = longest_edge(l_cage.Vn[cont])
        best = cont[np.lexsort((cont[:, 2], cont[:, 1], cont[:, 0], L))][:2]
        assert sorted(map(tuple, got)) == sorted(map(tuple, best))


def test_too_big_for_memory_is_one_line():
    from vbc.errors import VBCError
    from vbc.simplices.search import check_memory

    with pytest.raises(VBCError, match="GiB.*decimate"):
        check_memory(200_000, 3)
    check_memory(50, 3)


def test_a_cage_too_big_for_memory_exits_2_with_one_line(tmp_path, capsys, monkeypatch):
    from vbc.simplices import search

    from .conftest import error_line, run_cli

    monkeypatch.setattr(search, "memory_needed", lambda K, dim: 1 << 62)
    rc, _, err = run_cli(["simplices", data_path("2d/woody_cage.txt")], capsys)
    assert rc == 2 and "decimate" in error_line(err)
    # any other allocation failure is one line too
    from vbc.simplices import virtual

    def no_memory(K, dim):
        raise MemoryError("Unable to allocate 9 GiB")

    monkeypatch.setattr(virtual, "check_memory", no_memory)
    rc, _, err = run_cli(["simplices", data_path("2d/woody_cage.txt")], capsys)
    assert rc == 2 and "out of memory (Unable to allocate 9 GiB)" in error_line(err)


def _probes_beyond_half(d):
    """Simplex s and a simplex t that covers only half of the face of s opposite corner 0 from
    beyond: the gap probes of that face lie over the other half, just beyond it."""
    if d == 2:
        V = np.array([[0.0, 0.0], [1.0, -1.0], [1.0, 1.0], [1.0, 0.0], [2.0, -1.0]])
        kept = np.array([[0, 1, 2], [1, 3, 4]])  # t spans the face's half y < 0, beyond x = 1
    else:
        V = np.array([[0.0, 0.0, 0.0], [1.0, -1.0, -1.0], [1.0, 1.0, -1.0], [1.0, 0.0, 1.0],
                      [1.0, 1.0, 0.0], [2.0, 0.0, -1.0]])
        kept = np.array([[0, 1, 2, 3], [1, 2, 4, 5]])  # t spans the face's part below (1,2,4)
    return V, kept


@pytest.mark.parametrize("d", [2, 3])
def test_gap_probes_lie_beyond_the_uncovered_part_of_a_face(d):
    from vbc.simplices.gaps import PROBE_DEPTH, gap_probes

    V, kept = _probes_beyond_half(d)
    P, owner, complete = gap_probes(V, kept, np.array([[0, 0]]), np.random.default_rng(0))
    assert len(P) > 0 and (owner == 0).all() and complete.all()
    B = simplex_barycentric(P, np.repeat(V[kept[:1]], len(P), 0))
    assert np.allclose(B[:, 0], -PROBE_DEPTH)  # just beyond the face opposite corner 0
    T = simplex_barycentric(P, np.repeat(V[kept[1:]], len(P), 0))
    assert (T.min(1) < -1e-9).all()  # none where t covers
    if d == 2:
        assert (P[:, 1] > 0).all()
    if d == 2:  # a face whose whole beyond t covers: nothing to probe
        P2, _, _ = gap_probes(V, np.r_[kept, [[1, 3, 0]]], np.array([[2, 2]]), np.random.default_rng(0))
        assert len(P2) == 0


def test_a_simplex_beyond_a_face_that_misses_it_leaves_the_face_whole():
    """The face z = 0 of s, and t beyond it whose cross-section there (the triangle Q) misses the
    face though no side of the face separates them (only a side of Q does) and their boxes
    overlap: the face stays one piece, with one probe over its centroid, not pieces cut along the
    lines of Q's sides."""
    from vbc.simplices.gaps import PROBE_DEPTH, gap_probes

    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0],
                  [0.99, -0.05, 0.0], [1.2, 0.2, 0.0], [1.5, -0.3, 0.0], [1.2, -0.05, 1.0]])
    kept = np.array([[0, 1, 2, 3], [4, 5, 6, 7]])
    P, owner, complete = gap_probes(V, kept, np.array([[0, 3]]), np.random.default_rng(0))
    assert len(P) == 1 and complete.all()
    assert np.allclose(P[0], [1 / 3, 1 / 3, PROBE_DEPTH])  # beyond the face's centroid (height 1)


def test_twinned_faces_are_faces_shared_across():
    from vbc.simplices.virtual import _twinned_faces

    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
                  [0.1, 0.1, 0.5]])
    kept = np.array([[0, 1, 2, 3], [0, 1, 2, 4], [0, 1, 2, 5]])  # 3 and 5 on one side of (0,1,2), 4 on the other
    tw = _twinned_faces(V, kept)
    assert tw[0, 3] and tw[1, 3] and tw[2, 3]
    assert not tw[0, :3].any()


# ------------------------------------------------ thin parts of the cage: the boundary round
def _spike_polygon(w: float) -> np.ndarray:
    """A unit square with a spike on its top edge: base w wide, tip at height 1.5."""
    return np.array([[0, 0], [1, 0], [1, 1], [0.5 + w / 2, 1], [0.5, 1.5], [0.5 - w / 2, 1], [0, 1]])


def _extruded(P: np.ndarray):
    """The prism P x [0, 1] (P (n, 2) counter-clockwise in (y, z)): vertices (2n, 3), outward faces."""
    import triangle

    n = len(P)
    cap = triangle.triangulate({"vertices": P, "segments": np.c_[np.arange(n), (np.arange(n) + 1) % n]}, "p")
    V = np.vstack([np.c_[np.zeros(n), P], np.c_[np.ones(n), P]])
    i = np.arange(n)
    j = (i + 1) % n
    F = np.vstack([np.c_[i, j, n + j], np.c_[i, n + j, n + i], cap["triangles"][:, ::-1], cap["triangles"] + n])
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum()
    return V, (F if vol > 0 else F[:, ::-1])


@pytest.mark.parametrize("dim", [2, 3])
def test_a_spike_narrower_than_min_height_gets_thin_simplices_and_valid_coordinates(dim):
    """A spike 3e-6 wide at its base: every simplex with its tip is flatter than the default
    min_height (1e-5), and interior samples almost never land in it, so the build used to keep
    none there and eval refused its tip. The boundary round finds the cage's vertices and edge /
    face points in no simplex and covers them with the thin search (heights down to 2 tol)."""
    import warnings

    from vbc.field.model import VBCModel
    from vbc.geometry.cage import make_polygons
    from vbc.simplices.virtual import _uncovered, boundary_points

    from .conftest import check_coordinates, small_config

    P = _spike_polygon(3e-6)
    if dim == 2:
        cage = make_polygons(P, [np.arange(len(P))])
        tips = np.array([4])
        X = np.array([[0.5, 1.5], [0.5, 1.4], [0.5, 1.1], [0.5 + 7e-7, 1.0], [0.5, 1.2]])
    else:
        cage = make_cage(*_extruded(P))
        tips = np.array([4, 11])
        X = np.array([[0.0, 0.5, 1.5], [0.5, 0.5, 1.4], [0.3, 0.5, 1.2], [0.7, 0.5 + 7e-7, 1.05]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning: everything is covered
        vs = build_virtual_simplices(cage, seed=0)
    B, _ = boundary_points(cage)
    assert _uncovered(cage, vs.simplices, B).size == 0
    assert _uncovered(cage, vs.simplices, cage.norm.to_unit(X)).size == 0
    for t in tips:
        assert (vs.simplices == t).any(axis=1).any()  # a kept simplex has the tip as a corner
    model = VBCModel(vs, small_config())
    W = np.asarray(model(X))
    check_coordinates(W, cage.V, X, tol=1e-9, nonneg_tol=0.0)
    assert np.abs(np.asarray(model(cage.V[tips])) - np.eye(cage.n_vertices)[tips]).max() < 1e-9
    # the default search alone keeps no simplex at the 2D tip (what the build did before)
    from vbc.simplices.search import SimplexSearch

    if dim == 2:
        res = SimplexSearch(cage.Vn, cage.F).pruned(28)
        assert not (res.simplices == 4).any()


@pytest.mark.parametrize("dim", [2, 3])
def test_points_within_the_boundary_tolerance_are_judged_by_distance_not_by_simplex_height(dim):
    """The locator's snap is barycentric, so its reach is 1e-6 of the nearest simplex's height:
    in a thin spike a point 1e-9 outside an edge or face (inside by Cage.contains) was refused
    as lying in a gap. Points near the boundary are now judged by their distance to it, with
    bind's tolerance (1e-6 of the cage's size): within it a point takes its closest boundary
    point's coordinates, beyond it a point is refused."""
    from vbc.errors import OutsideError
    from vbc.field.model import VBCModel
    from vbc.geometry.cage import make_polygons

    from .conftest import check_coordinates, small_config

    P = _spike_polygon(1e-4)
    cage = make_polygons(P, [np.arange(len(P))]) if dim == 2 else make_cage(*_extruded(P))
    model = VBCModel(build_virtual_simplices(cage, seed=0), small_config())
    a, b = P[3], P[4]  # the spike's right edge, counter-clockwise: outside is to its right
    e = (b - a) / np.linalg.norm(b - a)
    out = np.array([e[1], -e[0]])
    size = 1.0 / cage.norm.scale
    x = a + 0.5 * (b - a) + 1e-9 * size * out  # 1e-9 of the cage's size outside the spike
    far = np.array([0.3, -2e-6 * size])  # 2e-6 below the bottom edge
    if dim == 3:
        x, far = np.r_[0.5, x], np.r_[0.5, far]
    assert cage.contains(x[None])[0] and not cage.contains(far[None], 1e-6)[0]
    W = np.asarray(model(x[None]))
    check_coordinates(W, cage.V, x[None], tol=3e-9 * size, nonneg_tol=0.0)
    with pytest.raises(OutsideError, match="outside the cage"):
        model(far[None])


def test_a_part_too_thin_for_any_simplex_is_named_by_the_build():
    """Below the thin search's height (2e-7 of the cage's size) but above the 1e-7 edge gap that
    a cage file is refused at: the build warns in one line, naming the vertex."""
    from vbc.errors import VBCWarning
    from vbc.geometry.cage import make_polygons

    P = _spike_polygon(2.2e-7)  # 1.5e-7 of the cage's size
    cage = make_polygons(P, [np.arange(len(P))])
    with pytest.warns(VBCWarning, match=r"1 of the cage's 7 vertices and points on 2 of its 7 edges lie in no "
                                        r"virtual simplex \(first at \[0.5, 1.5\]\).*under 2e-07 of its size"):
        build_virtual_simplices(cage, seed=0)


def test_boundary_points_leave_out_vertices_outside_the_domain():
    """A vertex that no face uses and that lies outside (the decimated armadillo's cancelled fold
    leaves two) is not a boundary point, and the build does not warn of it; a point cloud's inner
    points are boundary points."""
    import warnings
    from pathlib import Path

    from vbc.geometry.cage import make_point_cloud_cage
    from vbc.simplices.virtual import boundary_points

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the cage's own warning (the cancelled pair)
        cage = read_cage(Path(__file__).parent / "data" / "armadillo_nonmanifold.obj")
    P, owner = boundary_points(cage)
    unused = np.setdiff1d(np.arange(cage.n_vertices), cage.F)
    assert len(unused) == 2 and not np.isin(unused, owner).any()
    assert set(owner[owner >= 0]) == set(np.unique(cage.F)) and len(P) == cage.n_vertices - 2 + 7 * len(cage.F)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        build_virtual_simplices(cage, seed=0)
    assert not [w for w in rec if "lie in no virtual simplex" in str(w.message)]
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.2, 0.2, 0.2]], float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cloud = make_point_cloud_cage(V)
    _, owner = boundary_points(cloud)
    assert set(owner[owner >= 0]) == {0, 1, 2, 3, 4}
