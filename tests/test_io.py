"""geometry.io: one reader per input kind; exact closing-vertex rule; file order kept; clear errors."""
import warnings

import numpy as np
import pytest

from vbc.errors import CageError, MeshError, VBCError, VBCWarning
from vbc.geometry import (check_interior_mesh, make_cage, read_cage, read_deformed_cage, read_interior_mesh,
                          read_mesh, read_points, write_mesh)
from vbc.geometry.io import Mesh

from .conftest import L_SHAPE, SQUARE, cube_mesh

PENTAGON = np.array([[0.0, 0.0], [2.0, 0.0], [2.5, 1.5], [1.0, 2.5], [-0.5, 1.5]])


def _write_txt(path, V):
    path.write_text("".join(f"{float(x)!r} {float(y)!r}\n" for x, y in V))
    return path


@pytest.mark.parametrize("V", [SQUARE * 1e-12, PENTAGON + 5e6, PENTAGON * 1e-9 + [3e5, -7e6]],
                         ids=["square-1e-12", "pentagon-at-5e6", "tiny-and-far"])
def test_txt_cage_keeps_every_vertex_at_any_scale(tmp_path, V):
    with warnings.catch_warnings():
        warnings.simplefilter("error", VBCWarning)  # nothing is dropped, so nothing is said
        c = read_cage(_write_txt(tmp_path / "c.txt", V))
    assert c.n_vertices == len(V) and np.array_equal(c.V, V)


@pytest.mark.parametrize("V", [SQUARE * 1e-12, PENTAGON + 5e6], ids=["square-1e-12", "pentagon-at-5e6"])
def test_txt_cage_written_closed_drops_the_repeat_and_says_so(tmp_path, V):
    p = _write_txt(tmp_path / "c.txt", np.vstack([V, V[:1]]))
    with pytest.warns(VBCWarning, match="repeats the first") as rec:
        c = read_cage(p)
    assert len(rec) == 1 and c.n_vertices == len(V) and np.array_equal(c.V, V)


def test_deformed_txt_cage_drops_only_an_exact_repeat(tmp_path):
    cage = make_cage(PENTAGON + 5e6)
    pose = cage.V * 1.0 + [1e-3, 0.0]
    with pytest.warns(VBCWarning):
        got = read_deformed_cage(_write_txt(tmp_path / "closed.txt", np.vstack([pose, pose[:1]])), cage)
    assert np.array_equal(got, pose)
    near = np.vstack([pose, pose[:1] + [1e-9, 0.0]])  # a 6th vertex 1e-9 away is a vertex, not a repeat
    with pytest.raises(CageError, match="6 vertices but the rest cage has 5"):
        read_deformed_cage(_write_txt(tmp_path / "near.txt", near), cage)


@pytest.mark.parametrize("text,msg", [("", "no cage vertices found"), ("# only a comment\n", "no cage vertices"),
                                      ("0 0\n1 zero\n1 1\n", "cannot read"), ("0 0 0 0\n1 0 0 0\n0 1 0 0\n", "found 4")])
def test_bad_txt_cage_is_one_clear_error_without_numpy_warnings(tmp_path, text, msg):
    p = tmp_path / "c.txt"
    p.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(VBCError, match=msg):
            read_cage(p)


def test_obj_mesh_keeps_file_vertex_order_and_count(tmp_path):
    # vertex 0 unused, vertices used out of order, two texture coordinates at vertex 2, a quad
    p = tmp_path / "m.obj"
    p.write_text("v 9 9 9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.5\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nvt .5 .5\n"
                 "f 4/3 3/2 2/1\nf 3/5 5/4 4/3\nf 2 3 5 4\n")
    m = read_mesh(p)
    assert m.V.shape == (5, 3) and np.array_equal(m.V[0], [9, 9, 9]) and np.array_equal(m.V[4], [1, 1, 0.5])
    assert np.array_equal(m.F[:2], [[3, 2, 1], [2, 4, 3]]) and len(m.F) == 4


@pytest.mark.parametrize("ext", ["obj", "off", "ply", "stl"])
def test_mesh_formats_round_trip_in_order(tmp_path, ext, rng):
    V, F = cube_mesh()
    V = V + np.round(rng.normal(size=V.shape) * 64) / 1024  # exact in every format's precision
    p = tmp_path / f"c.{ext}"
    write_mesh(p, V, F)
    m = read_mesh(p, dim=3)
    if ext == "stl":  # STL stores corners per face: welding restores the vertices in first-use order
        order = np.array(list(dict.fromkeys(F.ravel())))
        assert np.array_equal(m.V, V[order]) and np.array_equal(order[m.F], F)
    else:
        assert np.array_equal(m.V, V) and np.array_equal(m.F, F)


def test_stl_welds_only_exact_duplicates(tmp_path):
    import trimesh

    V, F = cube_mesh()
    V = (V * 1e-12).astype(np.float32).astype(np.float64)  # binary STL is float32
    p = tmp_path / "c.stl"
    trimesh.Trimesh(V, F, process=False).export(p)
    m = read_mesh(p)
    assert len(m.V) == 8  # trimesh's merge_vertices (a tolerance) would weld all of them


def test_read_mesh_dimension(tmp_path):
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    xy = tmp_path / "xy.obj"
    xy.write_text("v 0 0\nv 1 0\nv 0 1\nf 1 2 3\n")
    for p in (flat, xy):
        assert read_mesh(p).V.shape == (3, 2) and read_mesh(p, dim=2).V.shape == (3, 2)
        V3 = read_mesh(p, dim=3).V  # dim=3 keeps (or adds) z
        assert V3.shape == (3, 3) and np.array_equal(V3[:, 2], [0, 0, 0])
    lifted = tmp_path / "z.obj"
    lifted.write_text("v 0 0 0\nv 1 0 0\nv 0 1 1e-300\nf 1 2 3\n")
    assert read_mesh(lifted).V.shape == (3, 3)
    with pytest.raises(MeshError, match="non-zero z but the cage is 2D"):
        read_mesh(lifted, dim=2)


@pytest.mark.parametrize("ext", ["off", "stl", "ply", "obj"])
def test_garbage_mesh_file_is_not_a_valid_mesh(tmp_path, ext):
    p = tmp_path / f"junk.{ext}"
    p.write_bytes(b"\x00\x01garbage\xff\xfe" * 10)
    with pytest.raises(VBCError, match=f"not a valid {ext.upper()}"):
        read_mesh(p)
    with pytest.raises(VBCError, match=f"not a valid {ext.upper()}"):
        read_cage(p)


@pytest.mark.parametrize("body,msg", [("v 0 0 0\nv 1 0 0\n", "no triangles"), ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "refers to vertex 7, but the file has 3"),
                                      ("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
                                      # what the bulk parse leaves to the line loop, which names it
                                      ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nf 1 2 9\n", "refers to vertex 9"),
                                      ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 0 1 2\n", "index 0"),
                                      ("v 0 0 0\nv 1 0 x\nv 1 1 0\nf 1 2 3\n", "cannot parse line 2"),
                                      ("v 0 0 0\nv \nv 1 1 0\nf 1 2 3\n", "cannot parse line 2")])
def test_bad_obj_mesh(tmp_path, body, msg):
    p = tmp_path / "m.obj"
    p.write_text(body)
    with pytest.raises(MeshError, match=msg):
        read_mesh(p)


def test_interior_mesh_validator(tmp_path, l_cage):
    inside = Mesh(V=np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5]]), F=np.array([[0, 1, 2]]))
    assert np.array_equal(check_interior_mesh(inside, l_cage).V, inside.V)
    out = Mesh(V=np.array([[0.5, 0.5], [1.5, 1.5], [0.5, 1.5]]), F=np.array([[0, 1, 2]]))  # (1.5, 1.5): the notch
    with pytest.raises(MeshError, match=r"1 of 3 mesh vertices lie outside the cage \(indices 1\); fix it"):
        check_interior_mesh(out, l_cage, hint="fix it")
    assert check_interior_mesh(out, l_cage, outside="allow").V.shape == (3, 2)
    p = tmp_path / "m.obj"
    write_mesh(p, np.c_[inside.V, [0, 0, 1.0]], inside.F)
    with pytest.raises(MeshError, match="non-zero z"):
        read_interior_mesh(p, l_cage)
    cube = make_cage(*cube_mesh())
    write_mesh(p, inside.V * 0.5, inside.F)  # a flat mesh (z = 0) on the cube's face is inside the cube
    assert read_interior_mesh(p, cube).V.shape == (3, 3)


def _save(path, A, **kw):
    np.save(path, A, **kw)
    return path


@pytest.mark.parametrize("make,msg", [
    (lambda p: _save(p, np.zeros(3, dtype=[("x", "f8"), ("y", "f8")])), "dtype"),
    (lambda p: _save(p, np.array([[0.5, 0.5]], dtype=object), allow_pickle=True), "not a readable .npy"),
    (lambda p: _save(p, np.array([[0.5 + 1j, 0.5]])), "complex128"),
    (lambda p: _save(p, np.zeros((3, 4))), "4 coordinates"),
    (lambda p: _save(p, np.array([[0.5, np.nan]])), "NaN"),
    (lambda p: _save(p, np.array([[0.5, np.inf]])), "NaN or infinite"),
    (lambda p: _save(p, np.zeros((0, 2))), "no points"),
    (lambda p: _save(p, np.zeros(5)), r"shape \(5,\)"),
    (lambda p: _save(p, np.array([[True, False]])), "dtype bool"),
])
def test_bad_points_npy(tmp_path, make, msg):
    p = make(tmp_path / "p.npy")
    with pytest.raises(VBCError, match=msg):
        read_points(p, 2)


def test_npz_named_npy_is_refused(tmp_path):
    np.savez(tmp_path / "p.npz", X=np.zeros((3, 2)))
    (tmp_path / "p.npz").rename(tmp_path / "p.npy")
    with pytest.raises(VBCError, match="is an .npz archive"):
        read_points(tmp_path / "p.npy", 2)


@pytest.mark.parametrize("text,msg", [("", "no points"), ("0.5 x\n", "cannot read"), ("0.5 0.5 0.5 0.5\n", "4 coordinates")])
def test_bad_points_text(tmp_path, text, msg):
    p = tmp_path / "p.txt"
    p.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(VBCError, match=msg):
            read_points(p, 2)


def test_deformed_cage_checks_count_dimension_and_finite_only(tmp_path):
    cage = make_cage(L_SHAPE)
    twisted = L_SHAPE.copy()
    twisted[[0, 3]] = twisted[[3, 0]]  # self-intersecting pose: legitimate
    with pytest.raises(CageError, match="intersects itself"):
        make_cage(twisted)
    np.save(tmp_path / "t.npy", twisted)
    assert np.array_equal(read_deformed_cage(tmp_path / "t.npy", cage), twisted)
    np.save(tmp_path / "z.npy", np.c_[twisted, np.ones(6)])
    with pytest.raises(CageError, match="non-zero z but the rest cage is 2D"):
        read_deformed_cage(tmp_path / "z.npy", cage)
    bad = twisted.copy()
    bad[2, 1] = np.inf
    np.save(tmp_path / "inf.npy", bad)
    with pytest.raises(CageError, match="NaN or infinite"):
        read_deformed_cage(tmp_path / "inf.npy", cage)
    np.save(tmp_path / "c.npy", twisted.astype(complex))
    with pytest.raises(VBCError, match="complex"):
        read_deformed_cage(tmp_path / "c.npy", cage)
    cube = make_cage(*cube_mesh())
    np.save(tmp_path / "flat.npy", cube.V[:, :2])
    with pytest.raises(CageError, match=r"expected \(8, 3\)"):
        read_deformed_cage(tmp_path / "flat.npy", cube)  # a 2-column pose of a 3D cage is a mistake


def test_deformed_3d_cage_may_self_intersect_and_carry_vertices_only(tmp_path):
    V, F = cube_mesh()
    cube = make_cage(V, F)
    V2 = V.copy()
    V2[7] = [-0.5, -0.5, -0.5]  # pulled through the opposite corner: a strict cage read refuses it
    with pytest.raises(CageError):
        make_cage(V2, F, strict=True)
    p = tmp_path / "pose.obj"
    write_mesh(p, V2, F)
    assert np.array_equal(read_deformed_cage(p, cube), V2)
    q = tmp_path / "v_only.obj"
    q.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in V2))
    assert np.array_equal(read_deformed_cage(q, cube), V2)


OBJ_BODIES = [
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n",
    "# header\nv 0 0 0 1\nv 1 0 0 0.5 0.2 0.1\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\n",
    "v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\ng quad\r\nusemtl m\r\nf 1//1 2//1 3//1 4//1\r\n",
    "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv -1 0.5 0\nf 1 2 3 4 5\n",
    "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4 2\n",      # mixed corners: the line loop
    "v 0 0 0\nv 1 0 0\nv 1 1 0\nf -3 -2 -1\n",                     # relative indices: the line loop
    "v 0 0 0 # a comment\nv 1 0 0\nv 1 1 0\nf 1 2 3 # another\n",  # comments on data lines
    "  v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n",                      # an indented line
    "v 0 0\nv 1 0\nv 1 1\nl 1 2 3 1\n",                           # 2D: x y lines and a polyline
    "v\t0\t0\t0\nv\t1\t0\t0\nv\t1\t1\t0\nf\t1\t2\t3\n",             # tabs
    "v 1e-3 2.5E+2 -0\nv 10 0 0\nv 1 1 0\nf 1 2 3\n",               # exponents (1_0 is refused: test_io_foreign)
    "v 0 0 0\nv 1 0 0\nv\xa00 1 0\nf 1 2 3\n",                    # a no-break space separates too
]


@pytest.mark.parametrize("body", OBJ_BODIES)
def test_bulk_obj_parse_equals_the_line_loop(tmp_path, monkeypatch, body):
    from vbc.geometry import io

    p = tmp_path / "m.obj"
    p.write_bytes(body.encode())
    fast = io._parse_obj(p, MeshError)
    fast_tris = io._obj_triangles(p, len(fast[0]), io._parse_obj(p, MeshError, array_faces=True)[2])
    monkeypatch.setattr(io, "_parse_obj_bulk", lambda text: None)
    slow = io._parse_obj(p, MeshError)
    assert np.array_equal(fast[0], slow[0]) and fast[1] == slow[1] and fast[2] == slow[2]
    assert np.array_equal(fast_tris, io._obj_triangles(p, len(slow[0]), slow[2]))  # quads split, polygons fanned


def test_bulk_obj_parse_equals_the_line_loop_on_real_meshes(monkeypatch):
    from vbc.geometry import io

    from .conftest import DATA

    files = sorted(DATA.glob("*/*.obj"))
    if not files:
        pytest.skip("no shared data")
    fast = {f: read_mesh(f) for f in files if "mesh" in f.name}
    monkeypatch.setattr(io, "_parse_obj_bulk", lambda text: None)
    for f, m in fast.items():
        slow = read_mesh(f)
        assert np.array_equal(m.V, slow.V) and np.array_equal(m.F, slow.F), f
