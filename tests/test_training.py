"""Training: a few steps lower the energy and keep the constraints; CLI fit/eval."""
import json

import numpy as np
import pytest
import torch

from vbc.cli import main
from vbc.field.config import FieldConfig
from vbc.field.model import VBCModel, load_model
from vbc.geometry import sample_inside
from vbc.simplices import build_virtual_simplices
from vbc.training import TrainConfig, measure_energy, train

SMALL = FieldConfig(levels=8, features=2, log2_table=12, hidden=32, layers=2)


@pytest.mark.parametrize("energy", ["tv", "wtv", "dirichlet"])
def test_few_steps_lower_the_energy_and_keep_constraints(l_cage, energy, rng):
    vs = build_virtual_simplices(l_cage, coverage_samples=2000)
    m = VBCModel(vs, SMALL, seed=0)
    tc = TrainConfig(steps=60, batch=1000, lr=1e-2)
    e0 = measure_energy(m, energy, tc, n=4000)
    rep = train(m, energy, tc, seed=0)
    e1 = measure_energy(m, energy, tc, n=4000)
    assert rep.steps_done == 60 and e1 < e0
    X = l_cage.norm.from_unit(sample_inside(l_cage, 1000, rng))
    W = m(X)
    assert W.min() >= -1e-6 and np.abs(W.sum(1) - 1).max() < 1e-5
    assert np.abs(W @ l_cage.V - X).max() < 1e-5 * 2


def test_3d_fit_runs(cube_cage):
    vs = build_virtual_simplices(cube_cage, coverage_samples=1000)
    m = VBCModel(vs, SMALL, seed=0)
    rep = train(m, "tv", TrainConfig(steps=5, batch=300, lr=1e-2, r=8e-3, delta=1000.0), seed=0)
    assert rep.steps_done == 5 and np.isfinite(rep.final_loss)


def test_training_is_seeded(l_cage):
    vs = build_virtual_simplices(l_cage, coverage_samples=1000)
    out = []
    for _ in range(2):
        m = VBCModel(vs, SMALL, seed=3)
        out.append(train(m, "tv", TrainConfig(steps=10, batch=500), seed=3).final_loss)
    assert out[0] == out[1]


def test_cli_fit_then_eval(tmp_path, capsys):
    from vbc.demo import bundled

    model = tmp_path / "g.vbc"
    rc = main(["fit", str(bundled("2d/gingerbread_cage.txt")), "--steps", "5", "--batch", "500",
               "-o", str(model), "--json"])
    out = capsys.readouterr().out
    assert rc == 0 and json.loads(out)["steps"] == 5 and model.exists()
    m = load_model(model)
    pts = tmp_path / "p.npy"
    X = m.cage.norm.from_unit(sample_inside(m.cage, 100, np.random.default_rng(0)))
    np.save(pts, np.vstack([X, [[1e4, 1e4]]]))
    Wp = tmp_path / "W.npy"
    rc = main(["eval", str(model), str(pts), "-o", str(Wp), "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "outside" in err and not Wp.exists()
    rc = main(["eval", str(model), str(pts), "-o", str(Wp), "--outside", "nan", "-q"])
    W = np.load(Wp)
    assert rc == 0 and W.shape == (101, 20) and W.dtype == np.float32
    assert np.isnan(W[-1]).all() and np.allclose(W[:-1].sum(1), 1, atol=1e-5)


def test_cli_fit_rejects_bad_output_and_device(tmp_path, capsys):
    from vbc.demo import bundled

    cage = str(bundled("2d/gingerbread_cage.txt"))
    assert main(["fit", cage, "-o", str(tmp_path / "nodir" / "m.vbc")]) == 2
    assert main(["fit", cage, "-o", str(tmp_path / "m.txt")]) == 2
    if not torch.cuda.is_available():
        assert main(["fit", cage, "--device", "cuda", "-o", str(tmp_path / "m.vbc")]) == 2
    assert "error" in capsys.readouterr().err
