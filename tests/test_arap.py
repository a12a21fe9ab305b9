"""ARAP fine-tuning (paper §5.4): rotation maps, best-fit rotations, the Monte Carlo estimator, and
that fine-tuning lowers vbc.metrics.arap_energy (below MVC's on the same deformed cage) while the
coordinates stay barycentric."""
import json

import numpy as np
import pytest
import torch

from vbc.baselines import MeanValueCoordinates
from vbc.demo import bundled
from vbc.energies.arap import (arap_edge_energy, best_fit_rotations, mesh_arap_energy, mesh_edges,
                               rotation_matrices, rotation_params, so3_exp)
from vbc.errors import VBCError
from vbc.field.model import VBCModel, load_model
from vbc.geometry import read_cage, read_mesh
from vbc.geometry.io import read_deformed_cage
from vbc.metrics import arap_energy
from vbc.simplices import build_virtual_simplices
from vbc.training import PRESETS, ArapConfig, finetune_arap

from .conftest import check_coordinates, check_lagrange, error_line, run_cli, small_config

# the fast preset's rates, rotations refit every 5 steps: 20 steps reach below MVC on the sphere
QUICK = dict(steps=20, batch=128, decay_every=5, refit_every=5)


@pytest.fixture(scope="module")
def sphere():
    cage = read_cage(bundled("3d/sphere_cage.obj"))
    mesh = read_mesh(bundled("3d/sphere_mesh.obj"))
    Vd = read_deformed_cage(bundled("3d/sphere_cage_deformed.obj"), cage)
    vs = build_virtual_simplices(cage, mesh.V, seed=0, coverage_samples=2000)
    return cage, mesh, Vd, vs


def _check_valid(model, X):
    check_coordinates(model(X), model.cage.V, X, tol=1e-5, nonneg_tol=1e-7)
    check_lagrange(model(model.cage.V), tol=1e-5)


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


def test_mesh_arap_energy_matches_the_per_edge_formula(sphere, rng):
    _, mesh, _, _ = sphere
    X = mesh.V
    Xd = X * [1.3, 0.8, 1.0] + 0.05 * np.sin(4 * X)
    ptr, nbr = mesh_edges(mesh.F, len(X))
    R = best_fit_rotations(X, Xd, ptr, nbr)
    E = np.unique(np.sort(np.concatenate([mesh.F[:, [0, 1]], mesh.F[:, [1, 2]], mesh.F[:, [0, 2]]]), 1), axis=0)
    per = np.zeros(len(X))
    deg = np.zeros(len(X))
    for a, b in np.concatenate([E, E[:, ::-1]]):
        per[a] += (((Xd[a] - Xd[b]) - R[a] @ (X[a] - X[b])) ** 2).sum()
        deg[a] += 1
    assert mesh_arap_energy(X, Xd, ptr, nbr) == pytest.approx((per / deg).mean(), rel=1e-12)
    Rz = np.repeat(np.eye(3)[None], len(X), 0)  # other rotations than the best fit: more energy
    assert mesh_arap_energy(X, Xd, ptr, nbr, Rz) > mesh_arap_energy(X, Xd, ptr, nbr)


def test_finetune_arap_3d_goes_below_mvc_and_keeps_constraints(sphere):
    cage, mesh, Vd, vs = sphere
    e_mvc = arap_energy(MeanValueCoordinates(cage), Vd, mesh.V, mesh.F)
    model = VBCModel(vs, small_config(), seed=0, meta={"preset": "fast"})
    e0 = arap_energy(model, Vd, mesh.V, mesh.F)
    assert e0 > 2 * e_mvc  # the untrained field starts far above the peer method
    model, rep = finetune_arap(model, mesh.V, mesh.F, Vd, seed=0, **QUICK)
    e1 = arap_energy(model, Vd, mesh.V, mesh.F)
    assert rep.energy_before == pytest.approx(e0, rel=1e-5)
    assert rep.energy_after == pytest.approx(e1, rel=1e-5)
    assert e1 < e_mvc
    _check_valid(model, mesh.V)
    assert model.meta["finetune"]["energy"] == "arap"
    assert np.allclose(model.meta["finetune"]["deformed_cage"], Vd, atol=1e-8)


def test_finetune_arap_2d_triangle_mesh():
    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    mesh = read_mesh(bundled("2d/gingerbread_mesh.obj"))
    vs = build_virtual_simplices(cage, mesh.V, seed=0, coverage_samples=2000)
    model = VBCModel(vs, small_config(), seed=0)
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
    assert arap_energy(model, Vd, mesh.V, mesh.F) == pytest.approx(rep.energy_after, rel=1e-5)
    _check_valid(model, mesh.V)


def test_finetune_settings_follow_the_models_preset(sphere):
    """'paper' models get the paper's settings, 'fast' (and unknown) ones the fast preset's."""
    cage, mesh, Vd, vs = sphere
    assert PRESETS["paper"].arap == ArapConfig()  # the paper's settings are the class defaults
    paper = VBCModel(vs, small_config(), seed=0, meta={"preset": "paper"})
    _, rep = finetune_arap(paper, mesh.V, mesh.F, Vd, steps=4, batch=64, seed=0)
    assert rep.settings == ArapConfig(steps=4, batch=64)
    other = VBCModel(vs, small_config(), seed=0, meta={"preset": "custom"})
    _, rep = finetune_arap(other, mesh.V, mesh.F, Vd, steps=2, seed=0)
    assert rep.settings == PRESETS["fast"].arap.with_overrides(steps=2)


def test_finetune_arap_interrupt_keeps_the_best_checkpoint(sphere):
    cage, mesh, Vd, vs = sphere
    model = VBCModel(vs, small_config(), seed=0, meta={"preset": "fast"})

    def stop(step, loss):
        if step == 12:
            raise KeyboardInterrupt

    model, rep = finetune_arap(model, mesh.V, mesh.F, Vd, seed=0, callback=stop, **QUICK)
    assert rep.interrupted and rep.steps_done == 12 and [s for s, _ in rep.history] == [0, 5, 10, 12]
    assert rep.energy_after == min(e for _, e in rep.history) == dict(rep.history)[rep.best_step]
    assert arap_energy(model, Vd, mesh.V, mesh.F) == pytest.approx(rep.energy_after, rel=1e-5)


def test_finetune_arap_rejects_a_cage_of_the_wrong_size_and_bad_settings(sphere):
    cage, mesh, Vd, vs = sphere
    with pytest.raises(VBCError, match="vertices"):
        finetune_arap(VBCModel(vs, small_config(), seed=0), mesh.V, mesh.F, Vd[:-1], steps=1)
    for bad in (dict(steps=0), dict(lr_net=float("nan")), dict(batch=10 ** 9), dict(refit_every=-1)):
        with pytest.raises(VBCError):
            finetune_arap(VBCModel(vs, small_config(), seed=0), mesh.V, mesh.F, Vd, **bad)


def test_cli_finetune_writes_a_tuned_model_below_mvc(sphere, tmp_path, capsys):
    cage, mesh, Vd, vs = sphere
    src = tmp_path / "m.vbc"
    VBCModel(vs, small_config(), seed=0, meta={"preset": "fast"}).save(src)
    out = tmp_path / "m2.vbc"
    args = ["finetune", src, "--energy", "arap", "--mesh", bundled("3d/sphere_mesh.obj"),
            "--deformed-cage", bundled("3d/sphere_cage_deformed.obj"), "-o", out,
            "--steps", "20", "--batch", "128", "--decay-every", "5", "--refit-every", "5", "--json"]
    rc, stdout, _ = run_cli(args, capsys)
    res = json.loads(stdout)
    assert rc == 0 and res["steps_done"] == 20 and res["stopped_by"] == "steps"
    m2 = load_model(out)
    assert m2.meta["finetune"]["energy"] == "arap"
    assert m2.meta["finetune"]["deformed_cage_file"] == "sphere_cage_deformed.obj"
    e = arap_energy(m2, Vd, mesh.V, mesh.F)  # measured independently of the fine-tuning's bookkeeping
    assert e == pytest.approx(res["energy_after"], rel=1e-5)
    assert e < arap_energy(MeanValueCoordinates(cage), Vd, mesh.V, mesh.F)


def test_cli_finetune_bad_input_exits_2_and_writes_nothing(sphere, tmp_path, capsys):
    cage, mesh, Vd, vs = sphere
    src = tmp_path / "m.vbc"
    VBCModel(vs, small_config(), seed=0).save(src)
    bad = tmp_path / "bad.npy"
    np.save(bad, Vd[:-2])
    out = tmp_path / "m2.vbc"
    good = bundled("3d/sphere_cage_deformed.obj")
    base = ["finetune", src, "--mesh", bundled("3d/sphere_mesh.obj"), "-o", out, "-q"]
    for extra, what in (([ "--deformed-cage", bad], "vertices"), (["--deformed-cage", tmp_path / "missing.obj"], ""),
                        (["--deformed-cage", good, "--steps", "0"], "--steps"),
                        (["--deformed-cage", good, "--lr", "nan"], "--lr"),
                        (["--deformed-cage", good, "--seed", "-1"], "seed")):
        rc, _, err = run_cli(base + extra, capsys)
        assert rc == 2 and what in error_line(err)
    (tmp_path / "dir.vbc").mkdir()
    rc, _, err = run_cli(base[:-3] + ["-o", tmp_path / "dir.vbc", "--deformed-cage", good], capsys)
    assert rc == 2 and "directory" in error_line(err)
    assert not out.exists()
