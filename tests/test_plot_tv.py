"""vbc plot tv: the TV-density figure of a 2D model before/after training (paper Fig. 7)."""
import torch

from vbc.cli import main
from vbc.field.config import FieldConfig
from vbc.field.model import VBCModel
from vbc.simplices import build_virtual_simplices


def test_plot_tv_writes_png_of_expected_size(l_cage, tmp_path, capsys):
    from PIL import Image

    vs = build_virtual_simplices(l_cage, coverage_samples=500)
    m = VBCModel(vs, FieldConfig(levels=4, features=2, log2_table=10, hidden=16, layers=1), seed=0,
                 meta={"seed": 0})
    p = tmp_path / "m.vbc"
    m.save(p)
    png = tmp_path / "tv.png"
    assert main(["plot", "tv", str(p), "-o", str(png), "--resolution", "40", "--size", "700x300", "-q"]) == 0
    assert Image.open(png).size == (700, 300)
    assert main(["plot", "tv", str(p), "-o", str(tmp_path / "tv.jpg"), "-q"]) == 2


def test_tv_density_of_fresh_model_is_finite(l_cage):
    import numpy as np

    from vbc.viz.plot import tv_density

    vs = build_virtual_simplices(l_cage, coverage_samples=500)
    m = VBCModel(vs, FieldConfig(levels=4, features=2, log2_table=10, hidden=16, layers=1), seed=0)
    X = l_cage.norm.from_unit(np.array([[0.25, 0.25], [0.25, 0.75], [0.75, 0.25]]))
    d = tv_density(m, X)
    assert d.shape == (3,) and np.isfinite(d).all() and (d >= 0).all()
