"""Cage and mesh files as other tools write them: the same vertices, in file order, as the plain
file, or one clear error. (OBJ is parsed by vbc itself; see vbc.geometry.io.)"""
import re

import numpy as np
import pytest

from vbc.errors import CageError, MeshError, VBCWarning
from vbc.geometry import read_cage, read_mesh, read_points

from .conftest import cube_mesh

SQUARE_WITH_HOLE = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [3, 3], [3, 7], [7, 7], [7, 3]], dtype=float)


def _v_lines(V):
    return "".join("v " + " ".join(repr(float(x)) for x in v) + "\n" for v in V)


def _f_lines(F, fmt="{}"):
    return "".join("f " + " ".join(fmt.format(i + 1) for i in f) + "\n" for f in F)


def _cube_obj(tmp_path, name, body):
    p = tmp_path / name
    p.write_text(body)
    return p


def test_obj_with_materials_groups_and_uvs_keeps_the_files_vertices(tmp_path):
    """trimesh splits and copies vertices per material; vbc keeps one vertex per 'v' line."""
    V, F = cube_mesh()
    body = ("# Blender 5.0\nmtllib cube.mtl\no Cube\n" + _v_lines(V) + "vt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\ns off\n"
            + "usemtl A\n" + _f_lines(F[:6], "{}/1/1") + "g other\nusemtl B\n" + _f_lines(F[6:], "{}//1"))
    p = _cube_obj(tmp_path, "cube.obj", body)
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    c = read_cage(p)
    assert c.n_vertices == 8 and np.array_equal(c.V, V)


def test_obj_negative_indices_count_back_from_the_vertices_so_far(tmp_path):
    V, F = cube_mesh()
    # two cubes, each block's faces written with negative indices right after its vertices
    p = _cube_obj(tmp_path, "two.obj", _v_lines(V) + _neg_faces(F) + _v_lines(V + 5) + _neg_faces(F))
    m = read_mesh(p)
    assert len(m.V) == 16
    assert np.array_equal(m.F, np.concatenate([F, F + 8]))
    # 2D: a square with a square hole, each loop closed with negative indices
    p2 = tmp_path / "hole.obj"
    p2.write_text(_v_lines(np.c_[SQUARE_WITH_HOLE[:4], np.zeros(4)]) + "l -4 -3 -2 -1 -4\n"
                  + _v_lines(np.c_[SQUARE_WITH_HOLE[4:], np.zeros(4)]) + "l -4 -3 -2 -1 -4\n")
    c = read_cage(p2)
    assert c.n_vertices == 8 and np.array_equal(c.V, SQUARE_WITH_HOLE)
    assert np.isclose(abs(c.volume()), 100 - 16)


def _neg_faces(F):
    return "".join("f " + " ".join(str(i - 8) for i in f) + "\n" for f in F)


def test_negative_index_before_any_vertex_is_an_error(tmp_path):
    p = _cube_obj(tmp_path, "m.obj", "v 0 0 0\nf -1 -2 -3\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match="line 2: a negative index counts back past the first vertex"):
        read_mesh(p)


@pytest.mark.parametrize("style", ["bom", "crlf", "tabs", "comments", "continuation"])
def test_obj_text_variants_read_as_the_plain_file(tmp_path, style):
    V, F = cube_mesh()
    plain = _v_lines(V) + _f_lines(F)
    body = {
        "bom": "\ufeff" + plain,
        "crlf": plain.replace("\n", "\r\n"),
        "tabs": plain.replace(" ", "\t"),
        "comments": plain.replace("\n", "  # note\n"),
        "continuation": plain.replace("f ", "f \\\n  "),
    }[style]
    p = tmp_path / "m.obj"
    p.write_bytes(body.encode("utf-8"))
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    # the same variants of a 2D cage
    loop = _v_lines(np.c_[SQUARE_WITH_HOLE[:4], np.zeros(4)]) + "l 1 2 3 4 1\n"
    variant = {"bom": "\ufeff" + loop, "crlf": loop.replace("\n", "\r\n"), "tabs": loop.replace(" ", "\t"),
               "comments": loop.replace("\n", " # c\n"), "continuation": loop.replace("l 1 2", "l 1 \\\n2")}[style]
    q = tmp_path / "c.obj"
    q.write_bytes(variant.encode("utf-8"))
    assert np.array_equal(read_cage(q).V, SQUARE_WITH_HOLE[:4])


def test_txt_cage_with_a_byte_order_mark(tmp_path):
    p = tmp_path / "c.txt"
    p.write_bytes(("\ufeff" + "".join(f"{x} {y}\n" for x, y in SQUARE_WITH_HOLE[:4])).encode("utf-8"))
    assert np.array_equal(read_cage(p).V, SQUARE_WITH_HOLE[:4])


def test_3d_cage_obj_with_a_loose_edge_stays_3d(tmp_path):
    V, F = cube_mesh()
    p = _cube_obj(tmp_path, "c.obj", _v_lines(V) + _f_lines(F) + "l 1 2\n")
    c = read_cage(p)
    assert c.dim == 3 and c.n_vertices == 8


def test_quads_and_polygons_are_split_as_before(tmp_path):
    p = _cube_obj(tmp_path, "q.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 2 0\nf 1 2 3 4\nf 1 2 3 4 5\n")
    assert read_mesh(p).F.tolist() == [[0, 1, 2], [2, 3, 0], [0, 1, 2], [0, 2, 3], [0, 3, 4]]


def test_ply_with_per_face_texture_coordinates_keeps_its_vertices(tmp_path):
    V, F = cube_mesh()
    head = ("ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 12\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\n"
            "end_header\n")
    rows = "".join(" ".join(map(str, v)) + "\n" for v in V)
    faces = "".join(f"3 {a} {b} {c} 6 {k / 12} 0 {k / 12} 1 1 {k / 24}\n" for k, (a, b, c) in enumerate(F))
    p = tmp_path / "c.ply"
    p.write_text(head + rows + faces)
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    assert read_cage(p).n_vertices == 8


@pytest.mark.parametrize("nv,nf,msg", [(9, 12, "counts 9 vertices and 12 faces"),
                                       (8, 10, "counts 8 vertices and 10 faces"), (8, 13, "13 faces")])
def test_off_whose_counts_do_not_match_its_lines(tmp_path, nv, nf, msg):
    V, F = cube_mesh()
    p = tmp_path / "c.off"
    p.write_text(f"OFF\n{nv} {nf} 0\n" + "".join(" ".join(map(str, v)) + "\n" for v in V)
                 + "".join(f"3 {a} {b} {c}\n" for a, b, c in F))
    with pytest.raises(MeshError, match=msg):
        read_mesh(p)
    with pytest.raises((MeshError, CageError), match=msg):
        read_cage(p)


@pytest.mark.parametrize("text", ["", "# nothing\n\n"])
def test_empty_off_says_so(tmp_path, text):
    p = tmp_path / "e.off"
    p.write_text(text)
    with pytest.raises(MeshError, match="the file is empty"):
        read_mesh(p)


def test_off_with_merged_header_and_comments_reads(tmp_path):
    V, F = cube_mesh()
    p = tmp_path / "c.off"
    p.write_text("# made by hand\nOFF 8 12 0\n" + "".join(" ".join(map(str, v)) + "  # v\n" for v in V)
                 + "\n" + "".join(f"3 {a} {b} {c} 255 0 0\n" for a, b, c in F))
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)


@pytest.mark.parametrize("header", ["off", "Off", "coff", "NOFF"])
def test_off_headers_in_any_case_and_with_their_prefixes_read(tmp_path, header):
    """trimesh looks for 'OFF' in capitals: a lowercase header was 'not enough values to unpack'."""
    V, F = cube_mesh()
    normals = " 0 0 1" if header == "NOFF" else ""
    p = tmp_path / "c.off"
    p.write_text(f"# by hand\n{header}\n8 12 0\n" + "".join(" ".join(map(str, v)) + normals + "\n" for v in V)
                 + "".join(f"3 {a} {b} {c}\n" for a, b, c in F))
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    assert len(read_cage(p).F) == 12


def test_obj_mixing_xy_and_xyz_vertices_is_refused(tmp_path):
    """x y lines get z = 0 in a 2D file; among x y z lines that would move the vertex silently."""
    p = tmp_path / "m.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0\nf 1 2 3\nf 1 2 4\n")
    with pytest.raises(MeshError, match="line 4 gives a vertex 2 coordinates and line 1 gives one 3"):
        read_mesh(p)
    p.write_text("v 0 0\nv 1 0\nv 0 1\nf 1 2 3\n")
    assert read_mesh(p).V.shape == (3, 2)


def test_obj_with_latin1_comments_reads(tmp_path):
    V, F = cube_mesh()
    p = tmp_path / "m.obj"
    p.write_bytes(("# Créé par un exporteur\no Würfel\n" + _v_lines(V) + _f_lines(F)).encode("latin-1"))
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)


def test_txt_cage_with_comma_separated_coordinates(tmp_path):
    p = tmp_path / "c.txt"
    p.write_text("# x, y\n" + "".join(f"{x}, {y}\n" for x, y in SQUARE_WITH_HOLE[:4]) + "\n"
                 + "".join(f"{x},{y}\n" for x, y in SQUARE_WITH_HOLE[4:]))
    c = read_cage(p)
    assert np.array_equal(c.V, SQUARE_WITH_HOLE) and np.isclose(abs(c.volume()), 84)


def test_points_and_poses_with_comma_separated_coordinates(tmp_path):
    from vbc.geometry.io import read_deformed_cage, read_points

    p = tmp_path / "p.txt"
    p.write_text("\ufeff# x, y\n1, 2\n3.5,4\n")
    assert np.array_equal(read_points(p, 2), [[1, 2], [3.5, 4]])
    (tmp_path / "c.txt").write_text("".join(f"{x} {y}\n" for x, y in SQUARE_WITH_HOLE[:4]))
    c = read_cage(tmp_path / "c.txt")
    pose = tmp_path / "pose.txt"
    pose.write_text("".join(f"{x + 1}, {y}\n" for x, y in SQUARE_WITH_HOLE[:4]))
    assert np.array_equal(read_deformed_cage(pose, c), SQUARE_WITH_HOLE[:4] + [1, 0])


def test_an_stl_pose_is_matched_to_the_rest_cage_through_its_faces(tmp_path):
    """STL has no vertex list: its corners weld in their own order, not the rest cage's. A pose
    written as STL (its triangles in the rest faces' order) reads as the same pose as its OBJ, in
    the rest cage's vertex order; one whose triangles are in another order is refused."""
    import trimesh

    from vbc.demo import bundled
    from vbc.geometry.io import read_deformed_cage

    rest = read_cage(bundled("3d/sphere_cage.obj"))
    pose = read_deformed_cage(bundled("3d/sphere_cage_deformed.obj"), rest)
    m = trimesh.Trimesh(pose, rest.F, process=False)
    m.export(tmp_path / "pose.stl")
    got = read_deformed_cage(tmp_path / "pose.stl", rest)
    assert np.abs(got - pose).max() < 1e-6 * np.ptp(pose)  # STL stores float32
    welded = read_mesh(tmp_path / "pose.stl").V  # the weld order differs from the cage's
    assert not np.allclose(welded, pose, atol=1e-5)
    trimesh.Trimesh(pose, rest.F[::-1], process=False).export(tmp_path / "shuffled.stl")
    with pytest.raises(CageError, match="do not follow the rest cage's"):
        read_deformed_cage(tmp_path / "shuffled.stl", rest)
    trimesh.Trimesh(pose, rest.F[:-1], process=False).export(tmp_path / "short.stl")
    with pytest.raises(CageError, match=f"its {len(rest.F) - 1} triangles .* do not follow the rest cage's "
                                        f"{len(rest.F)} faces"):
        read_deformed_cage(tmp_path / "short.stl", rest)
    # an STL rest cage and an STL pose of it agree (both matched through the same faces)
    trimesh.Trimesh(rest.V, rest.F, process=False).export(tmp_path / "rest.stl")
    rest_stl = read_cage(tmp_path / "rest.stl")
    got = read_deformed_cage(tmp_path / "pose.stl", rest_stl)
    assert np.abs(got[rest_stl.F] - pose[rest.F]).max() < 1e-6 * np.ptp(pose)
    # an STL rest cage with a repeated triangle (dropped by vbc) and its STL pose: the welds
    import warnings

    trimesh.Trimesh(rest.V, np.r_[rest.F, rest.F[:1]], process=False).export(tmp_path / "rest2.stl")
    trimesh.Trimesh(pose, np.r_[rest.F, rest.F[:1]], process=False).export(tmp_path / "pose2.stl")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rest2 = read_cage(tmp_path / "rest2.stl")
    with pytest.warns(Warning, match="taken in the order they first appear"):
        got = read_deformed_cage(tmp_path / "pose2.stl", rest2)
    assert np.abs(got[rest2.F] - pose[rest.F]).max() < 1e-6 * np.ptp(pose)


@pytest.mark.parametrize("encoding", ["latin-1", "utf-16"])
def test_txt_cages_and_points_in_other_text_encodings_read_as_the_plain_file(tmp_path, encoding):
    from vbc.geometry import read_points

    body = "# café cage\n0 0\n1 0\n1 1\n0 1\n"
    (tmp_path / "c.txt").write_bytes(body.encode(encoding))
    assert np.array_equal(read_cage(tmp_path / "c.txt").V, [[0, 0], [1, 0], [1, 1], [0, 1]])
    (tmp_path / "p.txt").write_bytes("# café\n0.5 0.5\n".encode(encoding))
    assert np.array_equal(read_points(tmp_path / "p.txt", 2), [[0.5, 0.5]])


def _ply(V, F, index_type="int", fmt="ascii", comment=""):
    head = (f"ply\nformat {fmt} 1.0\n{comment}element vertex {len(V)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(F)}\nproperty list uchar {index_type} vertex_indices\nend_header\n")
    return head


def test_off_comments_anywhere_and_latin1_comments_read_and_counts_are_always_checked(tmp_path):
    """A comment after the counts or on a data line was 'invalid literal for int()'; a Latin-1
    comment skipped the count check, and trimesh dropped the uncounted face silently."""
    V, F = cube_mesh()
    p = tmp_path / "c.off"
    body = "".join(" ".join(map(str, v)) + (" # v\n# between\n" if i == 3 else "\n") for i, v in enumerate(V))
    p.write_text("OFF\n8 12 0\n" + body + "".join(f"3 {a} {b} {c} # f\n" for a, b, c in F))
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    for header in ("OFF", "off"):
        p.write_bytes((f"{header}\n# café\n8 12 0\n" + "".join(" ".join(map(str, v)) + "\n" for v in V)
                       + "".join(f"3 {a} {b} {c}\n" for a, b, c in F)).encode("latin-1"))
        m = read_mesh(p)
        assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    p.write_bytes(("OFF\n# café\n8 11 0\n" + "".join(" ".join(map(str, v)) + "\n" for v in V)
                   + "".join(f"3 {a} {b} {c}\n" for a, b, c in F)).encode("latin-1"))
    with pytest.raises(MeshError, match="counts 8 vertices and 11 faces .* but 20 lines follow"):
        read_mesh(p)


def test_ply_face_indices_that_are_not_integers_are_refused(tmp_path):
    """trimesh truncated them (2.5 -> 2), in ASCII and binary, int and float lists alike; integral
    floats (2.0) still read."""
    import struct

    V, F = cube_mesh()
    vlines = "".join(" ".join(map(str, v)) + "\n" for v in V)
    p = tmp_path / "c.ply"
    for index_type in ("int", "float"):
        rows = [f"3 {a} {b} {c}" for a, b, c in F]
        p.write_text(_ply(V, F, index_type) + vlines + "\n".join(rows[:-1] + [rows[-1] + ".5"]) + "\n")
        with pytest.raises(MeshError, match="face 12 .* has a vertex index that is not an integer"):
            read_mesh(p)
    p.write_text(_ply(V, F, "float") + vlines + "".join(f"3 {a}.0 {b} {c}\n" for a, b, c in F))
    assert np.array_equal(read_mesh(p).F, F)
    for frac in (0.0, 0.5):
        data = b"".join(struct.pack("<B", 3) + (f.astype("<f4") + np.float32(frac * (i == 11))).tobytes()
                        for i, f in enumerate(F))
        p.write_bytes(_ply(V, F, "float", "binary_little_endian").encode() + V.astype("<f4").tobytes() + data)
        if frac:
            with pytest.raises(MeshError, match="vertex index is not an integer"):
                read_mesh(p)
        else:
            assert np.array_equal(read_mesh(p).F, F)


def test_ascii_ply_with_blank_lines_or_latin1_comments_reads(tmp_path):
    """A blank data line was an IndexError and a Latin-1 comment 'unrecognized content'."""
    V, F = cube_mesh()
    p = tmp_path / "c.ply"
    p.write_bytes((_ply(V, F, comment="comment café\nobj_info Würfel\n") + "\n"
                   + "".join(" ".join(map(str, v)) + "\n\n" for v in V)
                   + "".join(f"3 {a} {b} {c}\n" for a, b, c in F)).encode("latin-1"))
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)


def test_ascii_ply_rows_spread_over_lines_read_token_by_token(tmp_path):
    """PLY readers that read tokens accept a row over two lines, or two rows on one line; the
    count check refused such a file. Where the lines are as many as the header's rows they are
    read one row per line, as before (a line with an undeclared extra value reads, one missing a
    value is refused); tokens that do not add up to the header are refused."""
    V, F = cube_mesh()
    vlines = [" ".join(map(str, v)) for v in V]
    vlines[2] = vlines[2].replace(" ", "\n", 1)  # two vertices over two lines each
    vlines[5] = vlines[5].replace(" ", "\n", 1)
    flines = [f"3 {a} {b} {c}" for a, b, c in F]
    flines[0:2] = [flines[0] + " " + flines[1]]  # two faces on one line
    p = tmp_path / "c.ply"
    p.write_text(_ply(V, F) + "\n".join(vlines + flines) + "\n")
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    p.write_text(_ply(V, F) + "\n".join(vlines + flines[:-2]) + "\n")
    with pytest.raises(MeshError, match="the header counts 8 vertices and 12 faces"):
        read_mesh(p)
    plain = [" ".join(map(str, v)) for v in V]
    p.write_text(_ply(V, F) + "\n".join([r + " 7" for r in plain] + [f"3 {a} {b} {c} 7" for a, b, c in F]) + "\n")
    m = read_mesh(p)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    plain[1] = "1.0 0.0"  # a missing z, on as many lines as rows: never re-read as tokens
    p.write_text(_ply(V, F) + "\n".join(plain + [f"3 {a} {b} {c}" for a, b, c in F]) + "\n")
    with pytest.raises(MeshError):
        read_mesh(p)


@pytest.mark.parametrize("what", ["negative count", "unicode digit", "off overflow", "inf count"])
def test_bad_counts_and_indices_are_one_line_errors(tmp_path, what):
    """Each was a traceback (IndexError, ValueError, OverflowError) in the token reader and the
    OFF parser."""
    V, F = cube_mesh()
    vl = "".join(" ".join(map(str, v)) + "\n" for v in V)
    fl = [f"3 {a} {b} {c}\n" for a, b, c in F]
    p = tmp_path / ("m.off" if what == "off overflow" else "m.ply")
    if what == "negative count":
        p.write_text(_ply(V, F).replace("element vertex 8", "element vertex -10") + vl + "".join(fl))
        match = "the header counts -10 vertex rows"
    elif what in ("unicode digit", "inf count"):
        fl[0] = "\u00b3 0 1 2\n" if what == "unicode digit" else "inf 0 1.5 2\n"
        p.write_text(_ply(V, F) + vl + "".join(fl))
        match = "not a valid PLY mesh"
    else:
        fl[0] = "3 0 1 99999999999999999999\n"
        p.write_text("OFF\n8 12 0\n" + vl + "".join(fl))
        match = "missing vertices"
    with pytest.raises(MeshError, match=match):
        read_mesh(p)


def _mixed_polygons(rng, n_faces=60, n_vertices=40):
    """Vertices (n, 3) float32 and a list of faces of 3 to 7 corners (some degenerate 1-2)."""
    V = rng.random((n_vertices, 3)).astype(np.float32)
    sizes = rng.choice([1, 2, 3, 3, 4, 4, 5, 7], size=n_faces)
    sizes[0] = 4
    return V, [rng.choice(n_vertices, k, replace=False) for k in sizes]


def _binary_ply(V, faces, order="<", count="uchar", index="int", extra=False, vertex_lists=False):
    """A binary PLY of ``faces`` (lists of any length); ``extra``: a face colour before the
    list, a texcoord list after it and an edge element after the faces, as exporters add them;
    ``vertex_lists``: a list of 0-3 floats between each vertex's x and y."""
    import struct

    code = {"uchar": "B", "ushort": "H", "int": "i", "uint": "I", "float": "f", "double": "d", "char": "b"}
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    head = (f"ply\nformat {fmt} 1.0\ncomment made by a test\nelement vertex {len(V)}\nproperty float x\n"
            + ("property list uchar float weights\n" if vertex_lists else "")
            + f"property float y\nproperty float z\nelement face {len(faces)}\n"
            + ("property uchar red\n" if extra else "") + f"property list {count} {index} vertex_indices\n"
            + ("property list uchar float texcoord\nelement edge 2\nproperty int vertex1\nproperty int vertex2\n"
               if extra else "") + "end_header\n")
    body = V.astype(order + "f4").tobytes()
    if vertex_lists:
        body = b"".join(struct.pack(order + "fB" + "f" * (i % 4) + "ff", v[0], i % 4, *[0.5] * (i % 4), v[1], v[2])
                        for i, v in enumerate(V))
    for f in faces:
        row = (struct.pack(order + "B", 200) if extra else b"") + struct.pack(order + code[count], len(f))
        row += struct.pack(order + code[index] * len(f), *f)
        if extra:
            row += struct.pack(order + "B2f", 2, 0.5, 0.25)
        body += row
    if extra:
        body += struct.pack(order + "4i", 0, 1, 1, 2)
    return head.encode() + body


def _ascii_ply(V, faces):
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    return (head + "".join(" ".join(repr(float(x)) for x in v) + "\n" for v in V)
            + "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces))


@pytest.mark.parametrize("order, count, index, extra, vertex_lists",
                         [("<", "uchar", "int", False, False), (">", "uchar", "int", True, False),
                          ("<", "ushort", "uint", True, False), ("<", "uchar", "float", False, False),
                          (">", "int", "double", False, False), ("<", "uchar", "int", True, True),
                          (">", "ushort", "int", False, True)])
def test_binary_ply_of_mixed_polygons_reads_as_its_ascii_twin(tmp_path, order, count, index, extra, vertex_lists):
    """trimesh reads a binary list with the first row's length for every row: 'unexpected
    length', or garbage when the lengths happen to add up. vbc walks the rows and gives the
    triangles of the same faces in ASCII PLY, OFF and OBJ (split in file order), and keeps the
    faces themselves (mesh.polygons); x, y and z are found between a vertex's lists."""
    rng = np.random.default_rng(3)
    V, faces = _mixed_polygons(rng)
    (tmp_path / "a.ply").write_text(_ascii_ply(V, faces))
    (tmp_path / "b.ply").write_bytes(_binary_ply(V, faces, order, count, index, extra, vertex_lists))
    (tmp_path / "c.off").write_text(f"OFF\n{len(V)} {len(faces)} 0\n" + "".join(" ".join(map(repr, map(float, v))) + "\n" for v in V)
                                    + "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces))
    (tmp_path / "d.obj").write_text(_v_lines(V) + _f_lines([f for f in faces if len(f) >= 3]))
    meshes = [read_mesh(tmp_path / n) for n in ("a.ply", "b.ply", "c.off", "d.obj")]
    kept = [f for f in faces if len(f) >= 3]
    for m in meshes:
        assert np.array_equal(m.V, meshes[0].V) and np.array_equal(m.F, meshes[-1].F)
        assert [list(f) for f in m.polygons.rows()] == [list(f) for f in kept]
    assert np.array_equal(meshes[0].V, V.astype(float))


def test_a_binary_ply_point_cloud_with_vertex_lists_reads_as_points(tmp_path):
    """trimesh refuses vertex rows of varying length; the row walk reads x, y, z between them."""
    from vbc.geometry import read_deformed_cage

    V = np.random.default_rng(4).random((7, 3)).astype(np.float32)
    data = _binary_ply(V, [], vertex_lists=True).replace(b"element face 0\nproperty list uchar int vertex_indices\n", b"")
    p = tmp_path / "pc.ply"
    p.write_bytes(data)
    assert np.array_equal(read_points(p, 3), V.astype(float))
    cage = read_cage(p)
    assert cage.n_vertices == 7 and np.array_equal(read_deformed_cage(p, cage), V.astype(float))


@pytest.mark.parametrize("extra", [False, True])
def test_binary_ply_whose_mixed_lengths_add_up_is_not_misread(tmp_path, extra):
    """A quad, a triangle and a pentagon are 12 corners: 3 rows of 4 to trimesh, which read the
    triangle's row into the pentagon's without a word (with per-face texcoords, it failed in its
    texture code instead: an IndexError)."""
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], np.float32)
    faces = [[0, 1, 2, 3], [0, 1, 4], [1, 2, 4, 3, 0]]
    p = tmp_path / "m.ply"
    p.write_bytes(_binary_ply(V, faces, extra=extra))
    assert read_mesh(p).F.tolist() == [[0, 1, 2], [2, 3, 0], [0, 1, 4], [1, 2, 4], [1, 4, 3], [1, 3, 0]]


@pytest.mark.parametrize("cut, match", [(-3, "ends inside its face data"), (5, "5 bytes follow the data"),
                                        ("negative", "negative length"), ("huge", "ends inside its face data"),
                                        ("fraction", "not an integer")])
def test_binary_ply_of_mixed_polygons_refuses_a_wrong_length_with_one_line(tmp_path, cut, match):
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    faces = [[0, 1, 2, 3], [0, 1, 4]]
    if cut == "fraction":
        data = _binary_ply(V, [[0, 1, 2, 3], [0, 1, 4.5]], index="float")
    elif cut == "negative":
        data = _binary_ply(V, [[0, 1, 2, 3], [0, 1, 4]], count="char")
        data = data[:-13] + b"\xff" + data[-12:]  # the triangle's count byte: -1
    elif cut == "huge":  # a header count of 10^15 faces must not allocate 10^15 rows
        data = _binary_ply(V, faces).replace(b"element face 2", b"element face 1000000000000000")
    else:
        data = _binary_ply(V, faces)
        data = data[:cut] if cut < 0 else data + b"\0" * cut
    p = tmp_path / "m.ply"
    p.write_bytes(data)
    with pytest.raises(MeshError, match=match):
        read_mesh(p)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
@pytest.mark.parametrize("change, says", [("property float y\n", "header line 'property float' is not PLY"),
                                          ("element vertex", "'property float x' comes before any element"),
                                          ("format", "its header has no 'format' line"),
                                          ("end_header", "its header does not end with 'end_header'"),
                                          ("uchar", "header line 'property list float int vertex_indices' is not")])
def test_a_ply_header_is_read_one_way_for_ascii_and_binary(tmp_path, fmt, change, says):
    """One reader of PLY headers (ASCII checks, binary rows, strips): the same broken line gives
    the same one-line error in either format."""
    V, faces = _mixed_polygons(np.random.default_rng(2), n_faces=6, n_vertices=8)
    data = _ascii_ply(V, faces).encode() if fmt == "ascii" else _binary_ply(V, faces)
    head, body = data.split(b"end_header\n", 1)
    head = head.decode()
    head = {"property float y\n": head.replace("property float y\n", "property float\n"),
            "element vertex": head.replace("element vertex 8\n", ""),
            "format": "\n".join(ln for ln in head.split("\n") if not ln.startswith("format")),
            "end_header": head, "uchar": head.replace("list uchar", "list float")}[change]
    p = tmp_path / "m.ply"
    p.write_bytes(head.encode() + (b"end_header\n" if change != "end_header" else b"") + body)
    with pytest.raises(MeshError, match=re.escape(says)):
        read_mesh(p)


def _binary_off(V, faces, key="OFF", face_colours=0):
    """A binary OFF (big-endian int32 / float32) of ``faces`` (lists of any length): ``key``'s
    N / C / ST add 3 / 4 / 2 floats per vertex, and each face has ``face_colours`` floats."""
    import struct

    extra = 3 * ("N" in key[:-3]) + 4 * ("C" in key[:-3]) + 2 * key.startswith("ST")
    body = b"".join(struct.pack(">3f", *v) + struct.pack(f">{extra}f", *[0.5] * extra) for v in V)
    for f in faces:
        body += struct.pack(f">i{len(f)}ii", len(f), *f, face_colours) + struct.pack(f">{face_colours}f",
                                                                                    *[0.25] * face_colours)
    return f"{key} BINARY\n".encode() + struct.pack(">3i", len(V), len(faces), 0) + body


@pytest.mark.parametrize("key, colours", [("OFF", 0), ("COFF", 3), ("NOFF", 4), ("STCNOFF", 1)])
def test_binary_off_reads_as_its_text_twin(tmp_path, key, colours):
    """trimesh does not read binary OFF (it was 'not a valid OFF mesh'): vbc reads Geomview's
    layout, the vertices' normals / colours / texture coordinates and the faces' colours skipped,
    and keeps the polygons."""
    V, faces = _mixed_polygons(np.random.default_rng(5))
    (tmp_path / "a.off").write_text(f"OFF\n{len(V)} {len(faces)} 0\n" + "".join(" ".join(map(repr, map(float, v))) + "\n"
                                                                            for v in V)
                                    + "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces))
    (tmp_path / "b.off").write_bytes(_binary_off(V, faces, key, colours))
    a, b = read_mesh(tmp_path / "a.off"), read_mesh(tmp_path / "b.off")
    assert np.array_equal(a.V, b.V) and np.array_equal(a.F, b.F)
    assert [list(f) for f in b.polygons.rows()] == [list(f) for f in faces if len(f) >= 3]


@pytest.mark.parametrize("change, match", [("cut", "ends inside its face data"), ("more", "4 bytes follow the data"),
                                           ("negative", "negative length"), ("4OFF", "not '4OFF'"),
                                           ("huge", "ends inside its vertex data"), ("index", "missing vertices"),
                                           ("counts", "ends inside its binary counts")])
def test_binary_off_refuses_what_its_counts_do_not_say_in_one_line(tmp_path, change, match):
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    data = _binary_off(V, [[0, 1, 2, 3], [0, 1, 4]])
    data = {"cut": data[:-3], "more": data + bytes(4), "negative": data[:-24] + b"\xff" * 4 + data[-20:],
            "4OFF": data.replace(b"OFF", b"4OFF", 1), "index": data[:-8] + bytes([0, 0, 0, 9]) + data[-4:],
            "huge": data[:11] + bytes([0x7f, 0xff, 0xff, 0xff]) + data[15:], "counts": data[:15]}[change]
    p = tmp_path / "m.off"
    p.write_bytes(data)
    with pytest.raises(MeshError, match=match):
        read_mesh(p)


@pytest.mark.parametrize("line, bad", [("v 1_0 0 0", 2), ("f 1 2 1_0", 5), ("f 1/x 2 3", 5), ("f 1/2/3/4 2 3", 5)])
def test_obj_refuses_python_number_syntax_and_junk_corners(tmp_path, line, bad):
    """float() and int() read 1_0 as 10: such a token is refused, as is a corner that is not
    a, a/b, a//c or a/b/c."""
    rows = ["v 0 0 0", "v 1 0 0", "v 0 1 0", "v 0 0 1", "f 1 2 3"]
    if line.startswith("v"):
        rows[1] = line
    else:
        rows[4] = line
    p = tmp_path / "m.obj"
    p.write_text("\n".join(rows) + "\n")
    with pytest.raises(MeshError, match=f"cannot parse line {bad}"):
        read_mesh(p)


def test_points_from_an_obj_or_ply_point_cloud_read(tmp_path):
    """Points given as OBJ / PLY without faces were refused as 'no triangles found'."""
    from vbc.geometry.io import read_points

    P = np.array([[0.5, 0.25, 0.0], [0.125, 0.75, 0.0]])
    obj, ply = tmp_path / "p.obj", tmp_path / "p.ply"
    obj.write_text(_v_lines(P))
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n"
                   "property double z\nend_header\n" + "".join(" ".join(map(str, p)) + "\n" for p in P))
    for f in (obj, ply):
        assert np.array_equal(read_points(f, 3), P) and np.array_equal(read_points(f, 2), P[:, :2])
    obj.write_text(_v_lines(P + [0, 0, 1]))
    with pytest.raises(MeshError, match="non-zero z but the cage is 2D"):
        read_points(obj, 2)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("rows", [[[0, 1, 2, 3, 4, -1, 5, 6, 7]], [[0, 1, 2, 3, 4], [5, 6, 7], [0, 1, 1, 5, 7]]])
def test_a_ply_of_triangle_strips_is_read_not_taken_for_a_point_cloud(tmp_path, fmt, rows):
    """Old scans store triangle strips (element tristrips, -1 between strips); trimesh read no
    faces from them, so the file passed for a point cloud. A strip a b c d e is (a b c), (c b d),
    (c d e); the zero-area triangles that join strips are dropped."""
    import struct

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 1], [3, 0, 0], [4, 0, 0], [3, 1, 1]], float)
    head = (f"ply\nformat {fmt} 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n"
            f"element tristrips {len(rows)}\nproperty list int int vertex_indices\nend_header\n")
    p = tmp_path / "s.ply"
    if fmt == "ascii":
        p.write_text(head + "".join(" ".join(map(str, v)) + "\n" for v in V)
                     + "".join(f"{len(r)} " + " ".join(map(str, r)) + "\n" for r in rows))
    else:
        o = "<" if "little" in fmt else ">"
        p.write_bytes(head.encode() + V.astype(o + "f4").tobytes()
                      + b"".join(struct.pack(f"{o}i{len(r)}i", len(r), *r) for r in rows))
    want = [[0, 1, 2], [2, 1, 3], [2, 3, 4], [5, 6, 7]]
    if len(rows) > 1:
        want += [[1, 5, 7]]  # 0 1 1 5 7: (0 1 1) and (1 1 5) dropped, (1 5 7) even: kept as it is
    m = read_mesh(p)
    assert np.array_equal(m.V, V)
    assert m.F.tolist() == want
    if len(rows) == 1:
        with pytest.warns(VBCWarning, match="open mesh"):  # two open strips, a cage of faces
            assert read_cage(p).F.shape[0] > 0  # not a point cloud
    assert np.array_equal(read_points(p, 3), V)


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="needs POSIX FIFOs")
def test_a_2d_pose_of_closed_loops_through_a_pipe_is_read_once(tmp_path):
    """Loops written closed, from a pipe: the text is read once (the loops were a second read,
    which waited for a writer that had gone)."""
    import os
    import threading

    from vbc.geometry import read_deformed_cage

    rows = lambda L: "".join(f"{x} {y}\n" for x, y in [*L, L[0]])  # noqa: E731
    (tmp_path / "c.txt").write_text(rows(SQUARE_WITH_HOLE[:4]) + "\n" + rows(SQUARE_WITH_HOLE[4:]))
    with pytest.warns(VBCWarning, match="closed loop"):
        cage = read_cage(tmp_path / "c.txt")
    pose = SQUARE_WITH_HOLE * 2
    os.mkfifo(tmp_path / "pose.txt")

    def write():
        with open(tmp_path / "pose.txt", "w") as fh:
            fh.write(rows(pose[:4]) + "\n" + rows(pose[4:]))

    writer = threading.Thread(target=write)
    writer.start()
    try:
        with pytest.warns(VBCWarning, match="closed loop"):
            V = read_deformed_cage(tmp_path / "pose.txt", cage)
    finally:
        writer.join()
    assert np.array_equal(V, pose)


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="needs POSIX FIFOs")
@pytest.mark.parametrize("tail", [0, 7])
def test_a_binary_stl_and_a_binary_off_through_a_pipe_read_as_files(tmp_path, tail):
    """A stream is read up to the length a binary STL's header gives (its first bytes are checked
    before the rest is read); a longer one is refused as the file would be."""
    import os
    import threading

    import trimesh

    V, F = cube_mesh()
    stl = trimesh.Trimesh(V, F, process=False).export(file_type="stl") + bytes(tail)
    off = _binary_off(V, F) + bytes(tail)
    for name, data in (("m.stl", stl), ("m.off", off)):
        (tmp_path / f"file_{name}").write_bytes(data)
        os.mkfifo(tmp_path / name)

        def write():
            with open(tmp_path / name, "wb") as fh:
                try:
                    fh.write(data)
                except BrokenPipeError:
                    pass

        writer = threading.Thread(target=write)
        writer.start()
        try:
            if tail:
                with pytest.raises(MeshError, match="not a valid"):
                    read_mesh(tmp_path / name)
            else:
                m, f = read_mesh(tmp_path / name), read_mesh(tmp_path / f"file_{name}")
                assert np.array_equal(m.V, f.V) and np.array_equal(m.F, f.F) and len(m.F) == 12
        finally:
            writer.join()


def test_write_mesh_refuses_polygons_that_do_not_fit(tmp_path):
    from vbc.errors import VBCError
    from vbc.geometry import Polygons, write_mesh

    V, F = cube_mesh()
    for bad in (Polygons(np.array([4]), np.array([0, 1, 2, 8])), Polygons(np.array([4]), np.array([0, 1, 2])),
                Polygons(np.array([2, 3]), np.array([0, 1, 0, 1, 2])), [[0, 1, 2, 3]],
                Polygons(np.zeros(0, int), np.zeros(0, int)), Polygons(np.array([3.0]), np.array([0, 1, 2.5])),
                Polygons(np.array([[3]]), np.array([[0, 1, 2]]))):
        with pytest.raises(VBCError, match="polygons"):
            write_mesh(tmp_path / "m.obj", V, F, polygons=bad)
    assert not (tmp_path / "m.obj").exists()
    write_mesh(tmp_path / "l.obj", V, F, polygons=Polygons([4], [0, 1, 2, 3]))  # lists are arrays enough
    assert read_mesh(tmp_path / "l.obj").polygons.counts.tolist() == [4]
    big = Polygons(np.array([4, 300]), np.r_[0, 1, 2, 3, np.arange(300) % 8])  # PLY: uint counts past 255
    for ext in (".off", ".ply", ".obj"):
        write_mesh(tmp_path / f"m{ext}", V, F, polygons=big)
        assert read_mesh(tmp_path / f"m{ext}").polygons.counts.tolist() == [4, 300]
