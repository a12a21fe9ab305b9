"""Bad input on the command line: one ``vbc: error`` line, exit code 2, nothing written.

Each case builds its inputs in a fresh folder, runs one command that would write ``OUT`` and
checks the three promises; the commands use MVC (closed form, fast) on the bundled 2D cage.
"""
import numpy as np
import pytest

from vbc.demo import bundled

from .conftest import L_SHAPE, error_line, run_cli

CAGE = bundled("2d/gingerbread_cage.txt")
MESH = bundled("2d/gingerbread_mesh.obj")
INSIDE = [[150.0, 150.0]]  # a point inside the gingerbread cage


def _npy(name, A, **kw):
    def make(d):
        np.save(d / name, A, **kw)
        return d / name
    return make


def _text(name, body):
    def make(d):
        p = d / name
        (p.write_bytes if isinstance(body, bytes) else p.write_text)(body)
        return p
    return make


def _npz_as_npy(d):
    np.savez(d / "p.npz", X=np.array(INSIDE))
    (d / "p.npz").rename(d / "p.npy")
    return d / "p.npy"


JUNK = b"\x00\x01garbage\xff\xfe" * 10

# points files given to ``vbc coords mvc CAGE POINTS -o OUT.npy``
BAD_POINTS = {
    "structured": (_npy("p.npy", np.zeros(3, dtype=[("x", "f8"), ("y", "f8")])), "dtype"),
    "npz-named-npy": (_npz_as_npy, "is an .npz archive"),
    "object": (_npy("p.npy", np.array(INSIDE, dtype=object), allow_pickle=True), "not a readable .npy"),
    "complex": (_npy("p.npy", np.array(INSIDE) + 0j), "complex128"),
    "three-columns": (_npy("p.npy", np.array([[150.0, 150.0, 1.0]])), "non-zero z"),
    "four-columns": (_npy("p.npy", np.zeros((2, 4))), "4 coordinates"),
    "nan": (_npy("p.npy", np.array([[150.0, np.nan]])), "NaN"),
    "inf": (_npy("p.npy", np.array([[np.inf, 150.0]])), "infinite"),
    "empty-npy": (_npy("p.npy", np.zeros((0, 2))), "no points"),
    "empty-txt": (_text("p.txt", ""), "no points"),
    "one-d": (_npy("p.npy", np.zeros(5)), "shape (5,)"),
    "text-words": (_text("p.txt", "150 abc\n"), "cannot read"),
    "binary-txt": (_text("p.txt", JUNK), "not a text file"),
    "garbage-off": (_text("p.off", JUNK), "not a valid OFF mesh"),
}


@pytest.mark.parametrize("case", list(BAD_POINTS))
def test_bad_points_file(tmp_path, capsys, case):
    make, msg = BAD_POINTS[case]
    pts = make(tmp_path)
    out = tmp_path / "W.npy"
    rc, _, err = run_cli(["coords", "mvc", CAGE, pts, "-o", out], capsys)
    assert rc == 2 and msg in error_line(err)
    assert not out.exists()


BAD_CAGES = {
    "empty-txt": (_text("c.txt", ""), "no cage vertices found"),
    "comments-only": (_text("c.txt", "# nothing\n\n"), "no cage vertices found"),
    "words-txt": (_text("c.txt", "0 0\n1 zero\n1 1\n"), "cannot read"),
    "binary-txt": (_text("c.txt", JUNK), "not a text file"),
    "garbage-off": (_text("c.off", JUNK), "not a valid OFF mesh"),
    "garbage-stl": (_text("c.stl", JUNK), "not a valid STL mesh"),
    "garbage-ply": (_text("c.ply", JUNK), "not a valid PLY mesh"),
    "garbage-obj": (_text("c.obj", JUNK), "not a valid OBJ"),
    "text-off": (_text("c.off", "OFF\n3 1 0\n0 0 0\n1 0\n"), "not a valid OFF mesh"),
    "ply-face-count": (_text("c.ply", "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                                      "property float z\nelement face 3\nproperty list uchar int vertex_indices\n"
                                      "end_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"),
                       "the header counts 4 vertices and 3 faces (7 lines) but 8 lines follow"),
    "off-face-lie": (_text("c.off", "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n4 1 2 3\n"),
                     "face 4 says it has 4 vertices but lists 3"),
    "huge-index-obj": (_text("c.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nl 1 2 3 99999999999999999999999\n"),
                       "vertex index 99999999999999999999999, beyond any file's vertex count"),
    "obj-xy-among-xyz": (_text("c.obj", "v 0 0 0\nv 1 0 0\nv 0 1\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"),
                         "line 3 gives a vertex 2 coordinates and line 1 gives one 3"),
}


@pytest.mark.parametrize("case", list(BAD_CAGES))
def test_bad_cage_file(tmp_path, capsys, case):
    make, msg = BAD_CAGES[case]
    cage = make(tmp_path)
    np.save(tmp_path / "p.npy", np.array([[0.5, 0.5]]))
    out = tmp_path / "W.npy"
    rc, _, err = run_cli(["coords", "mvc", cage, tmp_path / "p.npy", "-o", out], capsys)
    assert rc == 2 and msg in error_line(err)
    assert not out.exists()


@pytest.mark.parametrize("ext", ["off", "stl", "ply", "obj"])
@pytest.mark.parametrize("command", ["bind", "simplices", "plot-coords"])
def test_garbage_interior_mesh(tmp_path, capsys, ext, command):
    mesh = _text(f"m.{ext}", JUNK)(tmp_path)
    out = tmp_path / ("b.npz" if command == "bind" else "o.png")
    args = {"bind": ["bind", "--coords", "mvc", "--cage", CAGE, mesh, "-o", out],
            "simplices": ["simplices", CAGE, "--mesh", mesh, "--plot", out],
            "plot-coords": ["plot", "coords", "--coords", "mvc", "--cage", CAGE, "--mesh", mesh,
                            "--vertices", "0", "-o", out]}[command]
    rc, _, err = run_cli(args, capsys)
    assert rc == 2 and f"not a valid {ext.upper()}" in error_line(err)
    assert not out.exists()


def _out_dir(d, name):
    p = d / name
    p.mkdir()
    (p / "keep").write_text("x")
    return p


# every command that writes a file, with -o (or its figure flag) naming an existing directory
OUT_IS_DIR = {
    "coords": lambda d, o: ["coords", "mvc", CAGE, _npy("p.npy", np.array(INSIDE))(d), "-o", o],
    "bind": lambda d, o: ["bind", "--coords", "mvc", "--cage", CAGE, MESH, "-o", o],
    "deform": lambda d, o: ["deform", "--coords", "mvc", "--cage", CAGE, MESH, CAGE, "-o", o],
    "interpolate": lambda d, o: ["interpolate", "--coords", "mvc", "--cage", CAGE, MESH, "--values", "random",
                                 "-o", o],
    "animate": lambda d, o: ["animate", "--coords", "mvc", "--cage", CAGE, MESH, CAGE, CAGE, "-o", o],
    "compare": lambda d, o: ["compare", CAGE, "--methods", "mvc", "--figure", o],
    "simplices": lambda d, o: ["simplices", CAGE, "--plot", o],
    "plot-coords": lambda d, o: ["plot", "coords", "--coords", "mvc", "--cage", CAGE, "--vertices", "0", "-o", o],
    "plot-simplices": lambda d, o: ["plot", "simplices", CAGE, "-o", o],
}
SUFFIX = {"coords": ".npy", "bind": ".npz", "deform": ".obj", "interpolate": ".ply", "animate": ".gif"}


@pytest.mark.parametrize("command", list(OUT_IS_DIR))
def test_output_naming_a_directory(tmp_path, capsys, command):
    out = _out_dir(tmp_path, "out" + SUFFIX.get(command, ".png"))
    rc, _, err = run_cli(OUT_IS_DIR[command](tmp_path, out), capsys)
    assert rc == 2 and "is a directory" in error_line(err)
    assert sorted(p.name for p in out.iterdir()) == ["keep"]


@pytest.mark.parametrize("command", ["coords", "bind", "deform", "plot-coords"])
def test_output_in_a_missing_directory(tmp_path, capsys, command):
    out = tmp_path / "no" / ("out" + SUFFIX.get(command, ".png"))
    rc, _, err = run_cli(OUT_IS_DIR[command](tmp_path, out), capsys)
    assert rc == 2 and "output directory does not exist" in error_line(err)
    assert not out.parent.exists()


@pytest.fixture
def far_mesh(tmp_path):
    p = tmp_path / "far.obj"
    p.write_text("v 1000 1000 0\nv 1001 1000 0\nv 1000 1001 0\nf 1 2 3\n")
    return p


@pytest.mark.parametrize("command,hint", [
    ("bind", "--outside allow"), ("deform", "--outside allow"), ("interpolate", "--outside allow"),
    ("plot-coords", None), ("simplices", None), ("compare", None),
])
def test_mesh_outside_the_cage_suggests_only_flags_the_command_has(tmp_path, capsys, far_mesh, command, hint):
    out = tmp_path / ("o.npz" if command == "bind" else "o.obj" if command == "deform" else
                      "o.ply" if command == "interpolate" else "o.png")
    args = {"bind": ["bind", "--coords", "mvc", "--cage", CAGE, far_mesh, "-o", out],
            "deform": ["deform", "--coords", "mvc", "--cage", CAGE, far_mesh, CAGE, "-o", out],
            "interpolate": ["interpolate", "--coords", "mvc", "--cage", CAGE, far_mesh, "--values", "random",
                            "-o", out],
            "plot-coords": ["plot", "coords", "--coords", "mvc", "--cage", CAGE, "--mesh", far_mesh,
                            "--vertices", "0", "-o", out],
            "simplices": ["simplices", CAGE, "--mesh", far_mesh, "--plot", out],
            "compare": ["compare", CAGE, "--methods", "mvc", "--deformed", CAGE, "--mesh", far_mesh,
                        "--figure", out]}[command]
    rc, _, err = run_cli(args, capsys)
    line = error_line(err)
    assert rc == 2 and "3 of 3 mesh vertices lie outside the cage" in line
    assert "--outside nan" not in line and (hint in line if hint else "--outside" not in line)
    assert not out.exists()


def test_view_mesh_outside_the_cage_suggests_no_flag(capsys, far_mesh):
    rc, _, err = run_cli(["view", "--coords", "mvc", "--cage", CAGE, far_mesh, "--port", "0"], capsys)
    line = error_line(err)
    assert rc == 2 and "outside the cage" in line and "--outside" not in line


def test_points_outside_suggest_outside_nan_where_it_exists(tmp_path, capsys):
    pts = _npy("p.npy", np.array([[-1e4, 0.0]]))(tmp_path)
    rc, _, err = run_cli(["coords", "mvc", CAGE, pts, "-o", tmp_path / "W.npy"], capsys)
    assert rc == 2 and "--outside nan" in error_line(err) and not (tmp_path / "W.npy").exists()


@pytest.mark.parametrize("body,msg", [
    (lambda V: V[:-1], "vertices but the rest cage has"),
    (lambda V: np.c_[V, np.ones(len(V))], "non-zero z"),
    (lambda V: np.where(np.arange(len(V))[:, None] == 3, np.nan, V), "NaN or infinite"),
])
def test_bad_deformed_cage(tmp_path, capsys, body, msg):
    V = np.loadtxt(CAGE, comments="#")
    np.save(tmp_path / "d.npy", body(V))
    out = tmp_path / "o.obj"
    rc, _, err = run_cli(["deform", "--coords", "mvc", "--cage", CAGE, MESH, tmp_path / "d.npy", "-o", out], capsys)
    assert rc == 2 and msg in error_line(err) and not out.exists()


def test_a_self_intersecting_pose_is_accepted_by_deform_and_compare(tmp_path, capsys):
    cage = tmp_path / "L.txt"
    np.savetxt(cage, L_SHAPE)
    pose = L_SHAPE.copy()
    pose[[0, 3]] = pose[[3, 0]]  # edges cross: a legitimate pose, not a valid rest cage
    np.savetxt(tmp_path / "pose.txt", pose)
    rc, _, err = run_cli(["compare", cage, "--methods", "mvc", "--ref-h", "0.1", "--deformed",
                          tmp_path / "pose.txt", "--no-figure", "--json"], capsys)
    assert rc == 0, err
    mesh = tmp_path / "m.obj"
    mesh.write_text("v 0.5 0.5 0\nv 1.5 0.5 0\nv 0.5 1.5 0\nf 1 2 3\n")
    out = tmp_path / "o.obj"
    rc, _, err = run_cli(["deform", "--coords", "mvc", "--cage", cage, mesh, tmp_path / "pose.txt", "-o", out,
                          "-q"], capsys)
    assert rc == 0 and out.exists(), err


def test_dropped_closing_vertex_is_one_warning_line(tmp_path, capsys):
    V = L_SHAPE * 1e-12
    cage = tmp_path / "closed.txt"
    cage.write_text("".join(f"{float(x)!r} {float(y)!r}\n" for x, y in np.vstack([V, V[:1]])))
    rc, out, err = run_cli(["simplices", cage, "--json"], capsys)
    warn = [ln for ln in err.splitlines() if ln.startswith("vbc: warning:")]
    assert rc == 0 and len(warn) == 1 and "repeats the first" in warn[0] and "6 vertices kept" in warn[0]
    assert '"cage_vertices": 6' in out


def test_mesh_outside_a_vbc_models_cage_is_not_told_to_use_outside_allow(tmp_path, capsys, far_mesh):
    sq = tmp_path / "sq.txt"
    sq.write_text("0 0\n1 0\n1 1\n0 1\n")
    model = tmp_path / "m.vbc"
    assert run_cli(["fit", sq, "--steps", "2", "-o", model, "-q"], capsys)[0] == 0
    out = tmp_path / "b.npz"
    rc, _, err = run_cli(["bind", model, far_mesh, "-o", out], capsys)
    line = error_line(err)
    assert rc == 2 and "lie outside the cage" in line and "--outside" not in line and "refit" in line
    rc, _, err = run_cli(["bind", model, far_mesh, "-o", out, "--outside", "allow"], capsys)
    assert rc == 2 and "a VBC model has no coordinates outside its cage" in error_line(err)
    assert not out.exists()


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="needs POSIX FIFOs")
def test_a_pipe_is_read_like_a_file_and_a_socket_is_refused(tmp_path, capsys):
    """`vbc coords mvc cage <(python make_points.py) ...`: a pipe is read as cat reads it; a
    socket cannot be read and is refused in one line."""
    import os
    import socket
    import threading

    os.mkfifo(tmp_path / "p.txt")

    def write():
        with open(tmp_path / "p.txt", "w") as fh:
            fh.write("0.5 0.5\n")

    writer = threading.Thread(target=write)
    writer.start()
    rc, _, err = run_cli(["coords", "mvc", CAGE, tmp_path / "p.txt", "-o", tmp_path / "W.npy"], capsys)
    writer.join()
    assert rc == 0 and np.load(tmp_path / "W.npy").shape[0] == 1
    sock = socket.socket(socket.AF_UNIX)
    try:
        sock.bind(str(tmp_path / "s.txt"))
        rc, _, err = run_cli(["simplices", tmp_path / "s.txt"], capsys)
        assert rc == 2 and "not a file or a pipe" in error_line(err)
    finally:
        sock.close()


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="needs POSIX FIFOs")
def test_a_binary_ply_mesh_through_a_pipe_is_read_once(tmp_path):
    """A pipe can be read only once: the PLY checks and trimesh read the same bytes (the strips
    check took the first 64 KiB of a pipe, and trimesh then found the rest)."""
    import os
    import threading

    from vbc.geometry import read_mesh

    from .conftest import cube_mesh

    V, F = cube_mesh()
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 8\nproperty float x\nproperty float y\n"
            "property float z\nelement face 12\nproperty list uchar int vertex_indices\nend_header\n").encode()
    faces = np.zeros(12, [("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, F
    os.mkfifo(tmp_path / "m.ply")

    def write():
        with open(tmp_path / "m.ply", "wb") as fh:
            fh.write(head + V.astype("<f4").tobytes() + faces.tobytes())

    writer = threading.Thread(target=write)
    writer.start()
    try:
        m = read_mesh(tmp_path / "m.ply")
    finally:
        writer.join()
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)


@pytest.mark.skipif(not __import__("os").path.exists("/dev/zero") or not hasattr(__import__("os"), "mkfifo"),
                    reason="needs /dev/zero and FIFOs")
def test_a_device_that_never_ends_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    """`/dev/zero` as points was read until memory ran out: a stream of NUL bytes alone stops at
    its first MiB, text at its first NUL byte, a mesh whose first bytes are not its format's
    (/dev/urandom) at once, and any stream at the limit (half the free memory; made small here)."""
    import vbc.geometry.io as vio

    rc, _, err = run_cli(["coords", "mvc", CAGE, "/dev/zero", "-o", tmp_path / "W.npy"], capsys)
    assert rc == 2 and error_line(err) == ("vbc: error: /dev/zero: the pipe or device gives only NUL bytes (e.g. "
                                           "/dev/zero); give the path of a file")
    assert not (tmp_path / "W.npy").exists()
    pipe = tmp_path / "p.txt"
    __import__("os").mkfifo(pipe)
    import threading

    def write():  # text with a NUL byte, then more than the limit: refused at the NUL
        with open(pipe, "wb") as fh:
            try:
                fh.write(b"0.5 0.5\n\0" + b"1 1\n" * (1 << 20))
            except BrokenPipeError:
                pass

    writer = threading.Thread(target=write)
    writer.start()
    rc, _, err = run_cli(["coords", "mvc", CAGE, pipe, "-o", tmp_path / "W.npy"], capsys)
    writer.join()
    assert rc == 2 and "not a text file" in error_line(err)
    (tmp_path / "zero.ply").symlink_to("/dev/zero")
    rc, _, err = run_cli(["simplices", tmp_path / "zero.ply"], capsys)
    assert rc == 2 and "gives only NUL bytes" in error_line(err)
    monkeypatch.setattr(vio, "_stream_limit", lambda: 1 << 22)
    if __import__("os").path.exists("/dev/urandom"):  # refused at its first bytes, not at the limit
        for ext, says in [(".ply", "does not start with 'ply'"), (".off", "the first line is not an OFF header"),
                          (".stl", "binary STL header counts"), (".obj", "(not text)")]:
            (tmp_path / f"random{ext}").symlink_to("/dev/urandom")
            rc, _, err = run_cli(["simplices", tmp_path / f"random{ext}"], capsys)
            assert rc == 2 and says in error_line(err), (ext, err)


def test_a_binding_given_to_a_plot_says_what_the_plot_needs(tmp_path, capsys):
    sphere = [bundled(f"3d/sphere_{s}.obj") for s in ("cage", "mesh", "cage_deformed")]
    rc, _, _ = run_cli(["bind", "--coords", "mvc", "--cage", sphere[0], sphere[1], "-o", tmp_path / "b.npz"], capsys)
    assert rc == 0
    rc, _, err = run_cli(["plot", "deformed", tmp_path / "b.npz", "--mesh", sphere[1], "--deformed", sphere[2],
                          "-o", tmp_path / "d.png"], capsys)
    assert rc == 2 and "a binding holds one mesh's weights" in error_line(err) and not (tmp_path / "d.png").exists()
