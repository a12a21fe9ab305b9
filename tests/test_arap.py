"""ARAP fine-tuning (paper §5.4): rotation maps, best-fit rotations, the Monte Carlo estimator, and
that fine-tuning lowers vbc.metrics.arap_energy while the coordinates stay barycentric."""
import json

import numpy as np
import pytest
import torch

from vbc.geometry.io import read_deformed_cage
from vbc.cli import main
from vbc.demo import bundled
from vbc.energies.arap import (arap_edge_energy, best_fit_rotations, mesh_edges, rotation_matrices,
                               rotation_params, so3_exp)
from vbc.errors import VBCError
from vbc.field.config import FieldConfig
from vbc.field.model import VBCModel, load_model
from vbc.geometry import read_cage, read_mesh
from vbc.metrics import arap_energy
from vbc.simplices import build_virtual_simplices
from vbc.training.finetune import finetune_arap

SMALL = FieldConfig(levels=8, features=2, log2_table=12, hidden=32, layers=2)


@pytest.fixture(scope="module")
def sphere():
    cage = read_cage(bundled("3d/sphere_cage.obj"))
    mesh = read_mesh(bundled("3d/sphere_mesh.obj"))
    Vd = read_deformed_cage(bundled("3d/sphere_cage_deformed.obj"), cage)
    vs = build_virtual_simplices(cage, mesh.V, seed=0, coverage_samples=2000)
    return cage, mesh, Vd, vs


def _constraints(model, X):
    W = model(X)
    V = model.cage.V
    ext = np.ptp(V, axis=0).max()
    return (W.min(), np.abs(W.sum(1) - 1).max(), np.abs(W @ V - X).max() / ext,
            np.abs(model(V) - np.eye(len(V))).max())


def test_so3_exp_is_a_rotation_and_inverts_rotation_params(rng):
    w = rng.normal(size=(50, 3)) * rng.uniform(0, 3, (50, 1))
    w[0] = 0.0
    w[1] = [1e-6, -2e-6, 0]
    R = so3_exp(torch.as_tensor(w, dtype=torch.float64)).numpy()
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1, atol=1e-12)
    from scipy.spatial.transform import Rotation

    assert np.allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    back = rotation_matrices(torch.as_tensor(rotation_params(R))).numpy()
    assert np.allclose(back, R, atol=1e-10)
    th = rng.uniform(-3, 3, (10, 1))
    R2 = rotation_matrices(torch.as_tensor(th)).numpy()
    assert np.allclose(rotation_params(R2), th)


def test_best_fit_rotations_recover_a_rigid_motion_with_zero_energy(sphere, rng):
    _, mesh, _, _ = sphere
    from scipy.spatial.transform import Rotation

    Rt = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    X = mesh.V
    Xd = X @ Rt.T + [1.0, 2.0, -0.5]
    ptr, nbr = mesh_edges(mesh.F, len(X))
    R = best_fit_rotations(X, Xd, ptr, nbr)
    assert np.allclose(R, Rt, atol=1e-8)
    i = np.repeat(np.arange(len(X)), np.diff(ptr))
    t = lambda a: torch.as_tensor(a)  # noqa: E731
    assert float(arap_edge_energy(t(Xd[i]), t(Xd[nbr]), t(X[i]), t(X[nbr]), t(R[i]))) < 1e-20


def test_single_edge_estimator_is_unbiased_for_the_per_vertex_mean(sphere, rng):
    _, mesh, _, _ = sphere
    X = mesh.V
    Xd = X * [1.3, 0.8, 1.0] + 0.05 * np.sin(4 * X)
    ptr, nbr = mesh_edges(mesh.F, len(X))
    R = best_fit_rotations(X, Xd, ptr, nbr)
    deg = np.diff(ptr)
    i = np.repeat(np.arange(len(X)), deg)
    res = ((Xd[i] - Xd[nbr]) - np.einsum("eab,eb->ea", R[i], X[i] - X[nbr])) ** 2
    exact = float((np.bincount(i, res.sum(1)) / deg).mean())
    n = 400_000
    vi = rng.integers(0, len(X), n)
    vj = nbr[ptr[vi] + (rng.random(n) * deg[vi]).astype(int)]
    t = lambda a: torch.as_tensor(a)  # noqa: E731
    est = float(arap_edge_energy(t(Xd[vi]), t(Xd[vj]), t(X[vi]), t(X[vj]), t(R[vi])))
    assert abs(est - exact) < 0.02 * exact


def test_finetune_arap_3d_lowers_arap_energy_and_keeps_constraints(sphere):
    cage, mesh, Vd, vs = sphere
    model = VBCModel(vs, SMALL, seed=0)
    e0 = arap_energy(model, Vd, mesh.V, mesh.F)
    model, rep = finetune_arap(model, mesh.V, mesh.F, Vd, steps=20, batch=128, decay_every=5, seed=0,
                               lr_net=1e-2)
    e1 = arap_energy(model, Vd, mesh.V, mesh.F)
    assert rep.energy_before == pytest.approx(e0, rel=1e-5)
    assert rep.energy_after == pytest.approx(e1, rel=1e-5)
    assert e1 < 0.9 * e0
    mn, sum_err, repro, lag = _constraints(model, mesh.V)
    assert mn >= -1e-7 and sum_err < 1e-5 and repro < 1e-5 and lag < 1e-5
    assert model.meta["finetune"]["energy"] == "arap"
    assert np.allclose(model.meta["finetune"]["deformed_cage"], Vd, atol=1e-8)


def test_finetune_arap_2d_triangle_mesh(rng):
    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    mesh = read_mesh(bundled("2d/gingerbread_mesh.obj"))
    vs = build_virtual_simplices(cage, mesh.V, seed=0, coverage_samples=2000)
    model = VBCModel(vs, SMALL, seed=0)
    c, th = cage.V.mean(0), 0.5
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    up = cage.V[:, 1] > c[1]
    Vd = cage.V.copy()
    Vd[up] = (cage.V[up] - c) @ R.T + c  # bend: the upper half turned by 0.5 rad
    e0 = arap_energy(model, Vd, mesh.V, mesh.F)
    # a larger network rate than the paper's 1e-3 so that 20 steps show the trend
    model, rep = finetune_arap(model, mesh.V, mesh.F, Vd, steps=20, batch=128, decay_every=5, seed=0,
                               lr_net=1e-2)
    assert rep.energy_after < 0.8 * e0
    mn, sum_err, repro, lag = _constraints(model, mesh.V)
    assert mn >= -1e-7 and sum_err < 1e-5 and repro < 1e-5 and lag < 1e-5


def test_finetune_settings_follow_the_models_preset_and_refit_keeps_constraints(sphere):
    """'paper' models get the paper's settings, others the measured ones; resetting the rotations
    to their best fit mid-run still lowers the energy and keeps the coordinates valid."""
    from vbc.training.presets import finetune_preset

    cage, mesh, Vd, vs = sphere
    assert finetune_preset("paper").lr_net == 1e-3 and finetune_preset("paper").steps == 1200
    assert finetune_preset("paper").refit_every == 0
    paper = VBCModel(vs, SMALL, seed=0, meta={"preset": "paper"})
    _, rep = finetune_arap(paper, mesh.V, mesh.F, Vd, steps=4, batch=64, seed=0)
    assert rep.extra["lr_net"] == 1e-3 and rep.extra["decay_every"] == 150
    model = VBCModel(vs, SMALL, seed=0, meta={"preset": "fast"})
    e0 = arap_energy(model, Vd, mesh.V, mesh.F)
    model, rep = finetune_arap(model, mesh.V, mesh.F, Vd, steps=20, batch=128, decay_every=5, refit_every=5,
                               seed=0)
    assert rep.extra["lr_net"] == finetune_preset("fast").lr_net and rep.extra["refit_every"] == 5
    assert rep.energy_after < 0.9 * e0
    mn, sum_err, repro, lag = _constraints(model, mesh.V)
    assert mn >= -1e-7 and sum_err < 1e-5 and repro < 1e-5 and lag < 1e-5


def test_finetune_arap_rejects_a_cage_of_the_wrong_size(sphere):
    cage, mesh, Vd, vs = sphere
    with pytest.raises(VBCError, match="vertices"):
        finetune_arap(VBCModel(vs, SMALL, seed=0), mesh.V, mesh.F, Vd[:-1], steps=1)


def test_cli_finetune_writes_a_tuned_model_and_reports_energies(sphere, tmp_path, capsys):
    cage, mesh, Vd, vs = sphere
    src = tmp_path / "m.vbc"
    VBCModel(vs, SMALL, seed=0).save(src)
    out = tmp_path / "m2.vbc"
    args = ["finetune", str(src), "--energy", "arap", "--mesh", str(bundled("3d/sphere_mesh.obj")),
            "--deformed-cage", str(bundled("3d/sphere_cage_deformed.obj")), "-o", str(out),
            "--steps", "6", "--batch", "64", "--decay-every", "3", "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["energy_after"] <= res["energy_before"] and res["steps"] == 6
    m2 = load_model(out)
    assert m2.meta["finetune"]["energy"] == "arap"
    assert m2.meta["finetune"]["deformed_cage_file"] == "sphere_cage_deformed.obj"
    assert arap_energy(m2, Vd, mesh.V, mesh.F) == pytest.approx(res["energy_after"], rel=1e-5)


def test_cli_finetune_bad_input_exits_2_and_writes_nothing(sphere, tmp_path, capsys):
    cage, mesh, Vd, vs = sphere
    src = tmp_path / "m.vbc"
    VBCModel(vs, SMALL, seed=0).save(src)
    bad = tmp_path / "bad.npy"
    np.save(bad, Vd[:-2])
    out = tmp_path / "m2.vbc"
    base = ["finetune", str(src), "--mesh", str(bundled("3d/sphere_mesh.obj")), "-o", str(out), "-q"]
    assert main(base + ["--deformed-cage", str(bad)]) == 2
    assert main(base + ["--deformed-cage", str(tmp_path / "missing.obj")]) == 2
    err = capsys.readouterr().err
    assert "vertices" in err and "error" in err
    assert not out.exists()
