"""vbc.viz.render: the one renderer (decimation, camera, shading, frames) and no backend side effects."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from vbc.errors import VBCError
from vbc.viz.render import (AMBIENT, LIGHT, FrameRenderer, decimate, parse_view, shading,
                            view_rotation)

ROOT = Path(__file__).resolve().parents[1]


def test_decimate_keeps_a_closed_surface_under_the_face_budget():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4)  # 5120 faces
    d = decimate(s.vertices, s.faces, 800)
    assert 100 < len(d.F) <= 800 and d.cluster.shape == (len(s.vertices),)
    V2 = d.apply(s.vertices)
    assert np.abs(np.linalg.norm(V2, axis=1) - 1).max() < 0.1  # still on the sphere
    assert (d.F[:, 0] != d.F[:, 1]).all() and (d.F[:, 1] != d.F[:, 2]).all() and (d.F[:, 0] != d.F[:, 2]).all()
    assert len(np.unique(np.sort(d.F, 1), axis=0)) == len(d.F)  # no face twice
    assert np.array_equal(np.unique(d.F), np.arange(d.n_clusters))  # every cluster is used: no holes
    under = decimate(s.vertices, s.faces, 10_000)  # under budget: unchanged
    assert np.array_equal(under.F, s.faces) and np.array_equal(under.apply(s.vertices), s.vertices)


def test_decimation_is_fixed_at_rest_and_follows_any_affine_pose():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    d = decimate(s.vertices, s.faces, 300)
    A, t = np.array([[1.0, 0.3, 0], [0, 2.0, 0], [0, 0, 0.5]]), np.array([1.0, 0, 3])
    np.testing.assert_allclose(d.apply(s.vertices @ A.T + t), d.apply(s.vertices) @ A.T + t, atol=1e-12)
    vals = np.arange(len(s.vertices), dtype=float)
    expect = [vals[d.cluster == k].mean() for k in range(d.n_clusters)]
    np.testing.assert_allclose(d.apply(vals), expect)


def test_view_rotation_convention_azimuth_about_y_then_elevation():
    np.testing.assert_allclose(view_rotation(0, 0), np.eye(3), atol=1e-15)  # x right, y up, z to the viewer
    R = view_rotation(30.0, 0.0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 1, 0], atol=1e-12)  # azimuth keeps y up
    np.testing.assert_allclose(view_rotation(90, 0) @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # +z turns right
    np.testing.assert_allclose(view_rotation(0, 90) @ [0, 1, 0], [0, 0, 1], atol=1e-12)  # seen from above


@pytest.mark.parametrize("spec, expect", [("-35,20", (-35.0, 20.0)), (" 10 , -5.5", (10.0, -5.5)),
                                          ((1, 2), (1.0, 2.0)), (None, (-35.0, 20.0))])
def test_parse_view_reads_azimuth_then_elevation(spec, expect):
    assert parse_view(spec) == expect


@pytest.mark.parametrize("spec", ["15", "1,2,3", "a,b", "nan,0", "1,inf", "", "0,91", "0,1e300", "1e300,0",
                                  "0,-90.5"])
def test_parse_view_refuses_anything_else(spec):
    """Past 90 degrees of elevation a view flips, and 1e300 degrees is no angle (both were drawn)."""
    with pytest.raises(VBCError, match="AZIM,ELEV|finite|elevation in -90..90"):
        parse_view(spec)


def test_a_flat_2d_face_has_exactly_its_colour():
    V = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 2.0]])
    col = np.array([0.2, 0.6, 0.4])
    r = FrameRenderer([[0, 1, 2]], V[None], size=100, color=col)
    img = r.render(V)
    c, row = np.round(r.pixel(np.array([[1.0, 0.8]]))[0]).astype(int)
    np.testing.assert_allclose(img[row, c], col * 255, atol=1.0)
    np.testing.assert_array_equal(img[2, 2], [255, 255, 255])  # background corner


def test_a_3d_face_has_its_colour_times_the_lambert_shade():
    V = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 2.0, 0.0]])  # in the view plane at view 0,0
    col = np.array([0.9, 0.5, 0.2])
    r = FrameRenderer([[0, 1, 2]], V[None], size=100, view=(0, 0), color=col)
    img = r.render(V)
    c, row = np.round(r.pixel(np.array([[1.0, 0.8, 0.0]]))[0]).astype(int)
    expect = col * (AMBIENT + (1 - AMBIENT) * LIGHT[2])
    np.testing.assert_allclose(img[row, c], expect * 255, atol=1.0)
    np.testing.assert_allclose(shading(V[None] @ view_rotation(0, 0).T), AMBIENT + (1 - AMBIENT) * LIGHT[2])
    tilted = FrameRenderer([[0, 1, 2]], V[None], size=100, view=(60, 0), color=col).render(V)
    assert not (np.abs(tilted.astype(int) - (expect * 255)).max(-1) <= 1).any()  # turned away: darker


def test_plotting_leaves_the_callers_matplotlib_backend_and_pyplot_alone(tmp_path):
    """In a fresh interpreter on the svg backend, every figure function keeps it and never loads pyplot."""
    code = textwrap.dedent(f"""
        import sys
        import matplotlib
        matplotlib.use("svg")
        import numpy as np
        from tests.viz_doubles import PolygonMVC, TetBarycentric, tet_cage, tet_inner_mesh
        from vbc.geometry import read_cage, read_mesh
        from vbc.simplices import build_virtual_simplices
        from vbc.viz.plot import plot_coords, plot_deformed
        from vbc.viz.render import FrameRenderer
        from vbc.viz.simplices import plot_simplices

        out = {str(tmp_path)!r}
        cage = read_cage("src/vbc/data/2d/gingerbread_cage.txt")
        plot_coords([PolygonMVC(cage)], [0], out + "/c.png", resolution=40)
        tet, inner = tet_cage(), tet_inner_mesh()
        plot_deformed([TetBarycentric(tet)], inner, tet.V * 1.1, out + "/d.png")
        plot_simplices(build_virtual_simplices(tet, coverage_samples=100), out + "/s.png")
        FrameRenderer(inner.F, inner.V[None], cage_E=tet.edges(), size=32).render(inner.V, tet.V)
        assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
        assert "matplotlib.pyplot" not in sys.modules
        print("ok")
    """)
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.png", "d.png", "s.png"]
