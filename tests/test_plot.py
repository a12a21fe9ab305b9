"""Figures: ``vbc plot coords|deformed|simplices`` write PNGs of the expected size; renderer pieces."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from .viz_doubles import PolygonMVC, TetBarycentric, double_factory, tet_cage, tet_inner_mesh

DATA = Path(__file__).resolve().parents[1] / "src" / "vbc" / "data"
GB_CAGE = str(DATA / "2d" / "gingerbread_cage.txt")
GB_MESH = str(DATA / "2d" / "gingerbread_mesh.obj")


def png_size(path) -> tuple[int, int]:
    b = Path(path).read_bytes()
    assert b[:8] == b"\x89PNG\r\n\x1a\n" and b[12:16] == b"IHDR", "not a PNG"
    return struct.unpack(">II", b[16:24])


def png_pixels(path) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(str(path))


@pytest.fixture
def doubles(monkeypatch):
    """``--coords mvc`` (and ``harmonic``) resolve to the exact test doubles."""
    from vbc.registry import METHODS, Method

    for name in ("mvc", "harmonic"):
        monkeypatch.setitem(METHODS, name, Method(name, build=lambda cage, **kw: double_factory(cage)))


def test_plot_coords_cli_2d_writes_png_of_default_size(tmp_path, doubles, capsys):
    from vbc.cli import main
    from vbc.viz.plot import default_size

    out = tmp_path / "coords.png"
    rc = main(["plot", "coords", "--coords", "mvc,harmonic", "--cage", GB_CAGE, "--mesh", GB_MESH,
               "--vertices", "0,5,9", "-o", str(out), "--resolution", "80", "--quiet"])
    assert rc == 0 and out.stat().st_size > 10_000
    assert png_size(out) == default_size(2, 3, colorbar=True) == (680, 900)
    assert capsys.readouterr().out == ""
    img = png_pixels(out)
    assert img[..., :3].std() > 0.05  # not a blank image
    assert not list(tmp_path.glob(".*"))  # no temporary file left beside it


def test_plot_coords_cli_json_and_explicit_size(tmp_path, doubles, capsys):
    import json

    from vbc.cli import main

    out = tmp_path / "c.png"
    rc = main(["plot", "coords", "--coords", "mvc", "--cage", GB_CAGE, "--vertices", "3",
               "--size", "400x320", "--resolution", "60", "-o", str(out), "--json"])
    assert rc == 0 and png_size(out) == (400, 320)
    rep = json.loads(capsys.readouterr().out)
    lo, hi = rep["range"]
    assert rep["vertices"] == [3] and -0.5 < lo < 0.01 and 0.5 < hi <= 1.0 + 1e-9


def test_plot_coords_2d_range_reaches_one_near_its_vertex(tmp_path):
    """The plotted coordinate of vertex v is ~1 near v (Lagrange property), and the PNG has the size asked."""
    from vbc.geometry import read_cage
    from vbc.viz.plot import plot_coords

    cage = read_cage(GB_CAGE)
    out = tmp_path / "one.png"
    rep = plot_coords([PolygonMVC(cage)], [0], out, size=(300, 300), resolution=100)
    assert png_size(out) == (300, 300) and rep["range"][1] > 0.9


def test_plot_coords_3d_paints_the_mesh(tmp_path):
    from vbc.viz.plot import plot_coords

    cage, mesh = tet_cage(), tet_inner_mesh()
    out = tmp_path / "c3.png"
    rep = plot_coords([TetBarycentric(cage)], [0, 3], out, mesh=mesh)
    assert png_size(out) == (380, 600)
    # barycentric coordinates of an inner sphere centred at (.25,.25,.25) range around 0.25
    assert 0.0 < rep["range"][0] < 0.25 < rep["range"][1] < 0.5
    img = png_pixels(out)[..., :3]
    assert (np.abs(img[..., 0] - img[..., 2]) > 0.15).mean() > 0.01  # coloured (not grey) pixels


def test_plot_coords_3d_without_mesh_draws_the_mid_slice_in_the_shared_colour_scale(tmp_path):
    """On the mid-slice x = 1/2 of the unit tetrahedron, W_1 = x = 1/2 everywhere: the range is
    exactly [1/2, 1/2] and the slice is painted in the top colour of the symmetric scale."""
    from vbc.viz.plot import coord_cmap, plot_coords

    out = tmp_path / "slice.png"
    rep = plot_coords([TetBarycentric(tet_cage())], [1], out, resolution=60)
    np.testing.assert_allclose(rep["range"], [0.5, 0.5], atol=1e-12)
    img = png_pixels(out)[..., :3]
    top = np.asarray(coord_cmap()(1.0))[:3]
    assert (np.abs(img - top).max(-1) < 2 / 255).mean() > 0.05


def test_coord_norm_is_symmetric_about_zero_and_ignores_nan():
    from vbc.errors import VBCError
    from vbc.viz.plot import coord_norm

    norm, lo, hi = coord_norm(np.array([-0.2, np.nan, 0.7, 0.1]))
    assert (lo, hi) == (-0.2, 0.7) and (norm.vmin, norm.vmax) == (-0.7, 0.7)
    assert norm(0.0) == 0.5  # white at 0
    with pytest.raises(VBCError, match="no finite"):
        coord_norm(np.array([np.nan]))


def test_plot_deformed_cli_2d_and_the_deformation_is_W_times_cage(tmp_path, doubles):
    from vbc.cli import main
    from vbc.geometry import read_cage, read_mesh
    from vbc.viz.plot import deform_mesh

    cage = read_cage(GB_CAGE)
    V2 = cage.V.copy()
    V2[5] += [25.0, 10.0]
    tgt = tmp_path / "deformed.txt"
    np.savetxt(tgt, V2)
    out = tmp_path / "d.png"
    rc = main(["plot", "deformed", "--coords", "mvc", "--cage", GB_CAGE, "--mesh", GB_MESH,
               "--deformed", str(tgt), "-o", str(out), "--quiet"])
    assert rc == 0 and png_size(out) == (600, 300)
    mesh = read_mesh(GB_MESH)
    f = PolygonMVC(cage)
    D = deform_mesh(f, mesh, V2)
    np.testing.assert_allclose(D, f(mesh.V) @ V2, atol=1e-12)
    np.testing.assert_allclose(deform_mesh(f, mesh, cage.V), mesh.V, atol=1e-9)  # rest cage: identity


def test_plot_deformed_3d_tetrahedron(tmp_path):
    from vbc.viz.plot import plot_deformed

    cage, mesh = tet_cage(), tet_inner_mesh()
    V2 = cage.V.copy()
    V2[3] += [0.3, 0.2, 0.0]
    out = tmp_path / "d3.png"
    rep = plot_deformed([TetBarycentric(cage)], mesh, V2, out, size=(500, 260))
    assert png_size(out) == (500, 260)
    assert rep["max_displacement"]["tet-double"] > 0.05


def test_plot_simplices_cli(tmp_path):
    from vbc.cli import main

    out = tmp_path / "s.png"
    assert main(["plot", "simplices", GB_CAGE, "--vertex", "2", "-o", str(out), "--quiet"]) == 0
    w, h = png_size(out)
    assert out.stat().st_size > 2000 and w > 100 and h > 100


@pytest.mark.parametrize("argv, msg", [
    (["--vertices", "0,99"], "out of range"),
    (["--vertices", "0", "--size", "10x10"], "between 64"),
    (["--vertices", "a,b"], "comma-separated"),
])
def test_plot_coords_bad_input_exits_2_with_one_line(tmp_path, doubles, capsys, argv, msg):
    from vbc.cli import main

    out = tmp_path / "x.png"
    rc = main(["plot", "coords", "--coords", "mvc", "--cage", GB_CAGE, "-o", str(out),
               "--resolution", "40"] + argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and msg in err[-1] and err[-1].startswith("vbc: error:")
    assert not out.exists()


def test_plot_unknown_method_and_wrong_suffix_exit_2(tmp_path, capsys):
    from vbc.cli import main

    assert main(["plot", "coords", "--coords", "nope", "--cage", GB_CAGE, "--vertices", "0",
                 "-o", str(tmp_path / "x.png")]) == 2
    assert "unknown coordinate method" in capsys.readouterr().err
    assert main(["plot", "coords", "--coords", "mvc", "--cage", GB_CAGE, "--vertices", "0",
                 "-o", str(tmp_path / "x.jpg")]) == 2
    assert ".png" in capsys.readouterr().err


@pytest.mark.parametrize("figure", ["coords", "deformed"])
def test_plot_bad_view_exits_2_with_one_line(tmp_path, doubles, capsys, figure):
    from .conftest import error_line, run_cli

    out = tmp_path / "x.png"
    extra = ["--vertices", "0"] if figure == "coords" else ["--deformed", GB_CAGE]
    rc, _, err = run_cli(["plot", figure, "--coords", "mvc", "--cage", GB_CAGE, "--mesh", GB_MESH, "-o", out,
                          "--view", "15"] + extra, capsys)
    assert rc == 2 and "AZIM,ELEV" in error_line(err)
    assert not out.exists()


def test_real_baselines_plot_if_available(tmp_path):
    """With the real ``vbc.baselines`` MVC (when present), the 2D figure is drawn."""
    baselines = pytest.importorskip("vbc.baselines")
    if not hasattr(baselines, "MeanValueCoordinates"):
        pytest.skip("vbc.baselines.MeanValueCoordinates not available yet")
    from vbc.cli import main

    out = tmp_path / "mvc.png"
    assert main(["plot", "coords", "--coords", "mvc", "--cage", GB_CAGE, "--vertices", "0,5",
                 "--resolution", "60", "-o", str(out), "--quiet"]) == 0
    assert png_size(out) == (380, 600)


@pytest.mark.parametrize("argv, flag", [
    (["coords", "--coords", "mvc", "--cage", "3d/sphere_cage.obj", "--mesh", "3d/sphere_mesh.obj", "--vertices", "0",
      "--resolution", "0"], "--resolution"),
    (["coords", "--coords", "mvc", "--cage", "2d/gingerbread_cage.txt", "--vertices", "0", "--max-faces=-1"],
     "--max-faces"),
    (["deformed", "--coords", "mvc", "--cage", "2d/gingerbread_cage.txt", "--mesh", "2d/gingerbread_mesh.obj",
      "--deformed", "2d/gingerbread_cage.txt", "--max-faces=-3"], "--max-faces"),
])
def test_a_size_option_the_figure_does_not_use_is_still_checked(tmp_path, capsys, argv, flag):
    """A painted 3D figure took --resolution 0 and a 2D one --max-faces -1 without a word."""
    from vbc.demo import bundled

    from .conftest import error_line, run_cli

    args = [str(bundled(a)) if a.startswith(("2d/", "3d/")) else a for a in argv]
    rc, _, err = run_cli(["plot", *args, "-o", tmp_path / "f.png"], capsys)
    assert rc == 2 and flag in error_line(err) and not (tmp_path / "f.png").exists()
