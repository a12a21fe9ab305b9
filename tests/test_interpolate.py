"""Interpolation of per-cage-vertex values: linear precision, Lagrange property, colors, files."""
import numpy as np
import pytest

from vbc.applications import bind, interpolate, random_colors, read_values, values_to_colors
from vbc.applications.interpolate import write_values
from vbc.demo import bundled
from vbc.errors import VBCError
from vbc.geometry import make_cage, read_cage, read_mesh

from .conftest import cube_mesh
from .deform_helpers import MeanValue2D, PiecewiseLinearCoords


@pytest.fixture
def ginger():
    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    mesh = read_mesh(bundled("2d/gingerbread_mesh.obj"))
    return cage, mesh, bind(MeanValue2D(cage), mesh.V)


def test_linear_values_are_reproduced(ginger, rng):
    cage, mesh, b = ginger
    A, c = rng.standard_normal((2, 4)), rng.standard_normal(4)
    got = interpolate(b.W, cage.V @ A + c)
    assert np.abs(got - (mesh.V @ A + c)).max() < 1e-9 * np.abs(mesh.V @ A + c).max()


def test_constant_colors_stay_constant(ginger):
    cage, _, b = ginger
    got = b.interpolate(np.tile([0.2, 0.5, 0.9], (cage.n_vertices, 1)))
    assert np.allclose(got, [0.2, 0.5, 0.9], atol=1e-12)


def test_values_at_cage_vertices_are_interpolated_exactly(rng):
    cage = make_cage(*cube_mesh())
    b = bind(PiecewiseLinearCoords(cage), cage.V)
    vals = rng.random((8, 3))
    assert np.allclose(b.interpolate(vals), vals, atol=1e-12)


def test_positive_coordinates_keep_colors_in_convex_hull(rng):
    cage = make_cage(*cube_mesh())
    X = rng.random((500, 3))
    b = bind(PiecewiseLinearCoords(cage), X)
    col = b.interpolate(random_colors(8, seed=3))
    assert col.min() >= -1e-12 and col.max() <= 1 + 1e-12


def test_read_values_npy_and_text(tmp_path):
    v = np.arange(12.0).reshape(4, 3)
    np.save(tmp_path / "v.npy", v)
    (tmp_path / "v.txt").write_text("# r g b\n" + "\n".join(" ".join(map(str, r)) for r in v))
    (tmp_path / "v.csv").write_text("\n".join(",".join(map(str, r)) for r in v))
    for name in ("v.npy", "v.txt", "v.csv"):
        assert np.array_equal(read_values(tmp_path / name, 4), v)
    with pytest.raises(VBCError, match="cage has 5 vertices"):
        read_values(tmp_path / "v.npy", 5)


def test_values_to_colors():
    assert np.allclose(values_to_colors(np.array([[255.0, 0, 127.5]])), [[1, 0, 0.5]])
    c = values_to_colors(np.array([[0.0], [1.0], [2.0]]))
    assert c.shape == (3, 3) and not np.allclose(c[0], c[2])
    with pytest.raises(VBCError, match="5 channels"):
        values_to_colors(np.zeros((3, 5)))


def test_random_colors_are_seeded_and_distinct():
    a, b = random_colors(20, seed=1), random_colors(20, seed=1)
    assert np.array_equal(a, b) and len(np.unique(a.round(6), axis=0)) == 20


def test_write_colored_ply_and_obj(tmp_path, ginger):
    import trimesh

    cage, mesh, b = ginger
    cols = b.interpolate(random_colors(cage.n_vertices))
    write_values(tmp_path / "c.ply", mesh.V, mesh.F, cols)
    m = trimesh.load(tmp_path / "c.ply", process=False)
    got = np.asarray(m.visual.vertex_colors)[:, :3] / 255.0
    assert got.shape == (len(mesh.V), 3) and np.abs(got - cols).max() <= 0.5 / 255 + 1e-9
    write_values(tmp_path / "c.obj", mesh.V, mesh.F, cols)
    first_v = next(l for l in (tmp_path / "c.obj").read_text().splitlines() if l.startswith("v "))
    assert len(first_v.split()) == 7  # v x y z r g b
    write_values(tmp_path / "raw.npy", mesh.V, mesh.F, cols)
    assert np.array_equal(np.load(tmp_path / "raw.npy"), cols)


def test_values_without_channels_are_refused_in_one_line(tmp_path, capsys):
    from .conftest import error_line, run_cli

    np.save(tmp_path / "v.npy", np.zeros((20, 0)))
    for out in ("o.ply", "o.npy"):
        rc, _, err = run_cli(["interpolate", "--coords", "mvc", "--cage", bundled("2d/gingerbread_cage.txt"),
                              bundled("2d/gingerbread_mesh.obj"), "--values", tmp_path / "v.npy", "-o",
                              tmp_path / out], capsys)
        assert rc == 2 and "no channels" in error_line(err) and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.npy"]


def test_scalar_values_near_the_float64_limit_get_a_colormap_without_overflow():
    import warnings

    v = np.array([1.7e308, -1.7e308, 0.0, 1.7e308])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow / invalid-value warnings
        c = values_to_colors(v)
    assert np.isfinite(c).all() and np.allclose(c[0], c[3]) and not np.allclose(c[0], c[1])
    assert np.allclose(values_to_colors(v / 1e300), c)  # the same colours at a sane scale
