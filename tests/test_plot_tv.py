"""vbc plot tv: the TV-density figure of a 2D model before/after training (paper Fig. 7).

On a triangle cage the only virtual simplex is the cage itself, so any field gives the exact
barycentric coordinates: |grad W_i| = |edge opposite i| / (2 A), the density is the constant
perimeter / (2 A) and the TV is perimeter / 2 (unit frame) — closed forms to check the figure with.
"""
import numpy as np
import pytest

from vbc.field.model import VBCModel
from vbc.geometry import make_cage
from vbc.simplices import build_virtual_simplices

from .conftest import error_line, run_cli, small_config

TRIANGLE = np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 3.0]])


def model_of(cage, seed=0):
    return VBCModel(build_virtual_simplices(cage, coverage_samples=300), small_config(), seed=seed,
                    meta={"seed": seed})


@pytest.fixture
def triangle():
    cage = make_cage(TRIANGLE)
    Vn = cage.Vn
    perimeter = float(sum(np.linalg.norm(Vn[i] - Vn[(i + 1) % 3]) for i in range(3)))
    e1, e2 = Vn[1] - Vn[0], Vn[2] - Vn[0]
    area = 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0])
    return cage, perimeter, area


def test_tv_density_is_the_closed_form_of_a_triangle(triangle):
    from vbc.viz.plot import tv_density

    cage, perimeter, area = triangle
    m = model_of(cage)
    assert len(m.vs.simplices) == 1
    X = cage.norm.from_unit(np.array([[0.3, 0.2], [0.5, 0.3], [0.3, 0.5]]))
    np.testing.assert_allclose(tv_density(m, X), perimeter / (2 * area), rtol=1e-3)


def test_tv_figure_colour_scale_and_energy_match_the_closed_form(triangle, tmp_path):
    import matplotlib
    from PIL import Image

    from vbc.viz.plot import TV_CMAP, plot_tv_density

    cage, perimeter, area = triangle
    png = tmp_path / "tv.png"
    rep = plot_tv_density(model_of(cage), png, resolution=120)
    np.testing.assert_allclose(rep["vmax"], perimeter / (2 * area), rtol=1e-3)
    np.testing.assert_allclose(rep["tv"], [perimeter / 2], rtol=3e-2)
    img = np.asarray(Image.open(png).convert("RGB"), dtype=float) / 255
    top = np.asarray(matplotlib.colormaps[TV_CMAP](1.0))[:3]  # the constant density is the top of the scale
    assert (np.abs(img - top).max(-1) < 2 / 255).mean() > 0.1


def test_plot_tv_cli_writes_png_of_expected_size(l_cage, tmp_path, capsys):
    from PIL import Image

    p = tmp_path / "m.vbc"
    model_of(l_cage).save(p)
    png = tmp_path / "tv.png"
    rc, _, _ = run_cli(["plot", "tv", p, "-o", png, "--resolution", "40", "--size", "700x300", "-q"], capsys)
    assert rc == 0 and Image.open(png).size == (700, 300)
    rc, _, err = run_cli(["plot", "tv", p, "-o", tmp_path / "tv.jpg", "-q"], capsys)
    assert rc == 2 and ".png" in error_line(err) and not (tmp_path / "tv.jpg").exists()
