"""``vbc bind | deform | interpolate | animate``: outputs, figures, exit codes, no half-written files."""
import json

import numpy as np
import pytest

from vbc import registry
from vbc.demo import bundled
from vbc.geometry import read_mesh

from .conftest import cube_mesh, error_line, run_cli
from .deform_helpers import MeanValue2D, PiecewiseLinearCoords

CAGE2 = bundled("2d/gingerbread_cage.txt")
MESH2 = bundled("2d/gingerbread_mesh.obj")


@pytest.fixture(autouse=True)
def test_methods(monkeypatch):
    """--coords mvc2d / pl: the exact test methods, whatever baselines this build has."""
    monkeypatch.setitem(registry.METHODS, "mvc2d", registry.Method("mvc2d", build=MeanValue2D, dims=(2,)))
    monkeypatch.setitem(registry.METHODS, "pl", registry.Method("pl", build=PiecewiseLinearCoords))


def _affine_cage_txt(tmp_path, A, t, name="def.txt"):
    V = np.loadtxt(CAGE2, comments="#")
    p = tmp_path / name
    np.savetxt(p, V @ A.T + t)
    return p


def test_bind_then_deform_with_binding_is_affine_exact(tmp_path, capsys):
    A, t = np.array([[1.2, 0.3], [-0.1, 0.9]]), np.array([5.0, -2.0])
    binding = tmp_path / "b.npz"
    rc, out, _ = run_cli(["bind", "--coords", "mvc2d", "--cage", CAGE2, MESH2, "-o", binding, "--json"], capsys)
    assert rc == 0
    d = json.loads(out)
    assert d["n_points"] == 672 and d["n_cage"] == 20 and d["reproduction_error"] < 1e-10
    out_obj = tmp_path / "d.obj"
    rc, out, _ = run_cli(["deform", binding, MESH2, _affine_cage_txt(tmp_path, A, t), "-o", out_obj, "--json"], capsys)
    assert rc == 0
    d = json.loads(out)
    assert d["deform_ms"] < 50 and d["bind_seconds"] == 0.0
    V = read_mesh(MESH2).V
    assert np.abs(read_mesh(out_obj).V - (V @ A.T + t)).max() < 1e-6 * np.ptp(V)


def test_deform_with_coords_matches_binding_route(tmp_path, capsys):
    A, t = np.eye(2) * 0.5, np.zeros(2)
    dc = _affine_cage_txt(tmp_path, A, t)
    rc, _, _ = run_cli(["deform", "--coords", "mvc2d", "--cage", CAGE2, MESH2, dc, "-o", tmp_path / "a.obj", "-q"], capsys)
    assert rc == 0
    assert np.allclose(read_mesh(tmp_path / "a.obj").V, read_mesh(MESH2).V * 0.5, atol=1e-6)


def test_deformed_cage_with_wrong_vertex_count_exits_2(tmp_path, capsys):
    V = np.loadtxt(CAGE2, comments="#")
    bad = tmp_path / "bad.txt"
    np.savetxt(bad, V[:-2])
    out = tmp_path / "o.obj"
    rc, _, err = run_cli(["deform", "--coords", "mvc2d", "--cage", CAGE2, MESH2, bad, "-o", out], capsys)
    assert rc == 2 and "18 vertices but the rest cage has 20" in error_line(err)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.txt"]


def test_deform_3d_cube_cage(tmp_path, capsys):
    from vbc.geometry import write_mesh

    V, F = cube_mesh()
    cage = tmp_path / "cube.obj"
    write_mesh(cage, V * 2 - 0.5, F)
    inner = read_mesh(bundled("3d/sphere_mesh.obj"))
    c, r = inner.V.mean(0), np.abs(inner.V - inner.V.mean(0)).max()
    mesh = tmp_path / "ball.obj"
    write_mesh(mesh, (inner.V - c) / r * 0.4 + 0.5, inner.F)
    Vd = (V * 2 - 0.5) * np.array([1.0, 2.0, 0.5]) + 1
    dc = tmp_path / "cube_d.npy"
    np.save(dc, Vd)
    out = tmp_path / "out.ply"
    rc, _, err = run_cli(["deform", "--coords", "pl", "--cage", cage, mesh, dc, "-o", out, "-q"], capsys)
    assert rc == 0, err
    want = read_mesh(mesh).V * np.array([1.0, 2.0, 0.5]) + 1
    assert np.abs(read_mesh(out).V - want).max() < 1e-6


def _quad_grid(n=6, lo=0.3, hi=0.7):
    """A 3D grid patch of n x n quads and one pentagon row end: V (m, 3), faces (lists)."""
    g = np.linspace(lo, hi, n + 1)
    V = np.array([[x, y, 0.5 + 0.1 * x * y] for y in g for x in g])
    at = lambda i, j: j * (n + 1) + i  # noqa: E731
    faces = [[at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)] for j in range(n) for i in range(n)]
    V = np.vstack([V, [[0.5, 0.25, 0.5]]])
    faces.append([at(0, 0), len(V) - 1, at(1, 0)])  # a triangle under the first row
    return V, faces


@pytest.mark.parametrize("ext", [".obj", ".off", ".ply"])
def test_deform_keeps_the_meshs_quads_and_ngons(tmp_path, capsys, ext):
    """A Blender quad mesh came back triangulated; deform, interpolate and --frames-dir now
    write the file's own faces (STL, triangles only, and glTF stay triangles)."""
    from vbc.geometry import write_mesh

    V, F = cube_mesh()
    cage = tmp_path / "cube.obj"
    write_mesh(cage, V, F)
    Vm, faces = _quad_grid()
    src = tmp_path / f"grid{ext}"
    lines = ("".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in Vm) + "".join("f " + " ".join(str(i + 1) for i in f) + "\n"
                                                                    for f in faces))
    (tmp_path / "grid.obj").write_text(lines)
    m = read_mesh(tmp_path / "grid.obj")
    write_mesh(src, m.V, m.F, polygons=m.polygons)
    dc = tmp_path / "cube_d.npy"
    np.save(dc, V * np.array([1.0, 2.0, 0.5]))
    out = tmp_path / f"out{ext}"
    rc, _, err = run_cli(["deform", "--coords", "pl", "--cage", cage, src, dc, "-o", out, "-q"], capsys)
    assert rc == 0, err
    d = read_mesh(out)
    assert [list(f) for f in d.polygons.rows()] == faces and np.array_equal(d.F, m.F)
    assert np.abs(d.V - m.V * np.array([1.0, 2.0, 0.5])).max() < 1e-9
    if ext == ".obj":
        assert out.read_text().count("\nf ") == len(faces)  # one line per face
        vals = tmp_path / "vals.npy"
        np.save(vals, np.arange(8.0)[:, None])
        rc, _, err = run_cli(["interpolate", "--coords", "pl", "--cage", cage, src, "--values", vals, "-o",
                              tmp_path / "c.ply", "-q"], capsys)
        assert rc == 0, err
        assert [list(f) for f in read_mesh(tmp_path / "c.ply").polygons.rows()] == faces
        rc, _, err = run_cli(["animate", "--coords", "pl", "--cage", cage, src, cage, dc, "--frames", "2",
                              "--frames-dir", tmp_path / "fr", "-q"], capsys)
        assert rc == 0, err
        assert [list(f) for f in read_mesh(tmp_path / "fr" / "frame_0001.obj").polygons.rows()] == faces
    rc, _, err = run_cli(["deform", "--coords", "pl", "--cage", cage, src, dc, "-o", tmp_path / "t.stl", "-q"], capsys)
    assert rc == 0 and read_mesh(tmp_path / "t.stl").polygons is None


@pytest.mark.parametrize("args,msg", [
    (["deform", "--coords", "mvc2d", MESH2, CAGE2, "-o", "x.obj"], "needs the rest cage"),
    (["deform", MESH2, CAGE2, "-o", "x.obj"], "expected [MODEL"),
    (["deform", "--coords", "mvc2d", "--cage", CAGE2, MESH2, CAGE2, "-o", "x.xyz"], "unknown output format"),
    (["bind", "--coords", "mvc2d", "--cage", CAGE2, MESH2, "-o", "b.bin"], "use .npz"),
    (["animate", "--coords", "mvc2d", "--cage", CAGE2, MESH2, CAGE2, CAGE2], "nothing to write"),
    (["animate", "--coords", "mvc2d", "--cage", CAGE2, MESH2, CAGE2, CAGE2, "-o", "a.avi"], "use .gif, .mp4"),
])
def test_bad_usage_exits_2_with_one_line(tmp_path, capsys, monkeypatch, args, msg):
    monkeypatch.chdir(tmp_path)
    rc, _, err = run_cli(args, capsys)
    assert rc == 2 and msg in error_line(err)
    assert list(tmp_path.iterdir()) == []


def test_mesh_outside_cage_exits_2(tmp_path, capsys):
    p = tmp_path / "m.obj"
    p.write_text("v 1000 1000 0\nv 1001 1000 0\nv 1000 1001 0\nf 1 2 3\n")
    rc, _, err = run_cli(["bind", "--coords", "mvc2d", "--cage", CAGE2, p, "-o", tmp_path / "b.npz"], capsys)
    assert rc == 2 and "outside" in error_line(err) and not (tmp_path / "b.npz").exists()


def test_binding_for_another_mesh_or_corrupt_exits_2(tmp_path, capsys):
    b = tmp_path / "b.npz"
    assert run_cli(["bind", "--coords", "mvc2d", "--cage", CAGE2, MESH2, "-o", b, "-q"], capsys)[0] == 0
    other = tmp_path / "other.obj"
    other.write_text("v 50 50 0\nv 60 50 0\nv 50 60 0\nf 1 2 3\n")
    rc, _, err = run_cli(["deform", b, other, CAGE2, "-o", tmp_path / "o.obj"], capsys)
    assert rc == 2 and "binding was made for 672" in error_line(err)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b.read_bytes()[:100])
    rc, _, err = run_cli(["deform", bad, MESH2, CAGE2, "-o", tmp_path / "o.obj"], capsys)
    assert rc == 2 and "corrupt" in error_line(err)


def test_method_for_other_cage_dimension_exits_2(tmp_path, capsys):
    from vbc.geometry import write_mesh

    cage = tmp_path / "cube.obj"
    write_mesh(cage, *cube_mesh())
    rc, _, err = run_cli(["bind", "--coords", "mvc2d", "--cage", cage, cage, "-o", tmp_path / "b.npz"], capsys)
    assert rc == 2 and "supports 2D cages, not this 3D one" in error_line(err)
    assert not (tmp_path / "b.npz").exists()


def test_interpolate_writes_colored_ply(tmp_path, capsys):
    import trimesh

    vals = tmp_path / "v.txt"
    V = np.loadtxt(CAGE2, comments="#")
    np.savetxt(vals, (V - V.min(0)) / np.ptp(V, 0) @ np.array([[1.0, 0, 0.5], [0, 1.0, 0.5]]))
    out = tmp_path / "c.ply"
    rc, o, _ = run_cli(["interpolate", "--coords", "mvc2d", "--cage", CAGE2, MESH2, "--values", vals, "-o", out,
                    "--json"], capsys)
    assert rc == 0 and json.loads(o)["channels"] == 3
    m = trimesh.load(out, process=False)
    Xm = read_mesh(MESH2).V
    want = (Xm - V.min(0)) / np.ptp(V, 0) @ np.array([[1.0, 0, 0.5], [0, 1.0, 0.5]])  # linear -> exact
    got = np.asarray(m.visual.vertex_colors)[:, :3] / 255.0
    assert np.abs(got - np.clip(want, 0, 1)).max() <= 0.5 / 255 + 1e-6
    rc, _, _ = run_cli(["interpolate", "--coords", "mvc2d", "--cage", CAGE2, MESH2, "--values", "random",
                    "-o", tmp_path / "r.obj", "-q"], capsys)
    assert rc == 0 and (tmp_path / "r.obj").exists()
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    rc, _, err = run_cli(["interpolate", "--coords", "mvc2d", "--cage", CAGE2, MESH2, "--values", bad,
                      "-o", tmp_path / "x.ply"], capsys)
    assert rc == 2 and "cage has 20 vertices" in error_line(err)


def test_animate_writes_gif_and_frames(tmp_path, capsys):
    from PIL import Image

    k1 = _affine_cage_txt(tmp_path, np.array([[1.0, 0.4], [0.0, 1.0]]), np.zeros(2), "k1.txt")
    k2 = _affine_cage_txt(tmp_path, np.eye(2) * 0.7, np.array([10.0, 0]), "k2.txt")
    gif, fdir = tmp_path / "a.gif", tmp_path / "frames"
    rc, out, err = run_cli(["animate", "--coords", "mvc2d", "--cage", CAGE2, MESH2, k1, k2, "--from-rest",
                        "--frames", 5, "--interp", "catmull-rom", "--size", 64, "-o", gif,
                        "--frames-dir", fdir, "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    assert d["frames"] == 5 and d["deform_ms_per_frame"] < 50
    with Image.open(gif) as g:
        assert g.n_frames == 5 and g.size == (64, 64)
    objs = sorted(fdir.iterdir())
    assert len(objs) == 5
    assert np.allclose(read_mesh(objs[0]).V, read_mesh(MESH2).V, atol=1e-6)  # starts at rest
    assert np.allclose(read_mesh(objs[-1]).V, read_mesh(MESH2).V * 0.7 + [10, 0], atol=1e-6)


def test_animate_frames_dir_with_other_files_is_refused_before_binding(tmp_path, capsys):
    k1 = _affine_cage_txt(tmp_path, np.eye(2) * 0.9, np.zeros(2), "k1.txt")
    fdir = tmp_path / "mine"
    fdir.mkdir()
    (fdir / "notes.txt").write_text("precious")
    rc, _, err = run_cli(["animate", "--coords", "mvc2d", "--cage", CAGE2, MESH2, k1, "--from-rest", "--frames", 3,
                          "--frames-dir", fdir], capsys)
    assert rc == 2 and "holds other files (notes.txt)" in error_line(err) and "binding" not in err
    assert [p.name for p in fdir.iterdir()] == ["notes.txt"] and (fdir / "notes.txt").read_text() == "precious"


def test_animate_3d_real_cages_with_binding(tmp_path, capsys):
    """3D: bind once to a file, animate a twist of the cube cage from the binding."""
    from vbc.geometry import write_mesh

    V, F = cube_mesh()
    cage = tmp_path / "cube.obj"
    write_mesh(cage, V, F)
    inner = read_mesh(bundled("3d/sphere_mesh.obj"))
    c, r = inner.V.mean(0), np.abs(inner.V - inner.V.mean(0)).max()
    mesh = tmp_path / "ball.obj"
    write_mesh(mesh, (inner.V - c) / r * 0.3 + 0.5, inner.F)
    b = tmp_path / "b.npz"
    assert run_cli(["bind", "--coords", "pl", "--cage", cage, mesh, "-o", b, "-q"], capsys)[0] == 0
    twist = V.copy()
    twist[4:] = twist[4:] @ np.array([[0, -1.0, 0], [1, 0, 0], [0, 0, 1]]).T + [1, 0, 0]
    np.save(tmp_path / "k.npy", twist)
    gif = tmp_path / "a.gif"
    rc, _, err = run_cli(["animate", b, mesh, tmp_path / "k.npy", "--from-rest", "--frames", 3, "--size", 64,
                      "--max-faces", 400, "-o", gif, "-q"], capsys)
    assert rc == 0, err
    assert gif.read_bytes()[:6] == b"GIF89a"
