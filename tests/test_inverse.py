"""Inverse deformation (paper §5.5, eq. 20): the Laplacian, the energy, and that inversion recovers
a target made by deforming the cage itself (cage-only and jointly with the coordinates)."""
import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from vbc.demo import bundled
from vbc.energies.inverse import (inverse_deformation_energy, sample_surface, surface_area,
                                  vertex_laplacian)
from vbc.errors import VBCError
from vbc.field.model import VBCModel, load_model
from vbc.geometry import read_cage, read_mesh, write_mesh
from vbc.simplices import build_virtual_simplices
from vbc.training import InverseConfig, invert_deformation

from .conftest import check_coordinates, error_line, run_cli, small_config


@pytest.fixture(scope="module")
def sphere():
    cage = read_cage(bundled("3d/sphere_cage.obj"))
    mesh = read_mesh(bundled("3d/sphere_mesh.obj"))
    vs = build_virtual_simplices(cage, mesh.V, seed=0, coverage_samples=2000)
    rng = np.random.default_rng(7)
    c, ext = cage.V.mean(0), np.ptp(cage.V, axis=0).max()
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    V_true = 1.2 * (cage.V - c) @ R.T + c + 0.1 * ext + 0.05 * ext * rng.standard_normal(cage.V.shape)
    return cage, mesh, vs, V_true


def test_vertex_laplacian_norm_is_mean_curvature_on_a_sphere(sphere):
    _, mesh, _, _ = sphere
    X = mesh.V - mesh.V.mean(0)
    r = np.linalg.norm(X, axis=1).mean()
    lap = np.linalg.norm(vertex_laplacian(X, mesh.F) @ X, axis=1)
    assert np.median(lap) == pytest.approx(2 / r, rel=0.1)  # |Delta x| = 2H = 2/r
    assert np.abs(vertex_laplacian(X, mesh.F) @ np.ones(len(X))).max() < 1e-9  # constants -> 0


def test_surface_samples_are_area_uniform(sphere, rng):
    _, mesh, _, _ = sphere
    face, bary = sample_surface(mesh.V, mesh.F, 20000, rng)
    assert np.allclose(bary.sum(1), 1) and bary.min() >= 0
    a = np.linalg.norm(np.cross(*(mesh.V[mesh.F[:, k]] - mesh.V[mesh.F[:, 0]] for k in (1, 2))), axis=1) / 2
    assert surface_area(mesh.V, mesh.F) == pytest.approx(a.sum())
    big = a > np.median(a)
    assert np.isin(face, np.flatnonzero(big)).mean() == pytest.approx(a[big].sum() / a.sum(), abs=0.02)


def test_inverse_energy_vanishes_at_the_target_and_grows_with_the_distance():
    t = torch.randn(100, 3, dtype=torch.float64)
    lap = torch.rand(100, dtype=torch.float64)
    assert float(inverse_deformation_energy(t, t, lap, lap, area=2.0)) == 0.0
    e = float(inverse_deformation_energy(t + torch.tensor([0.1, 0, 0]), t, lap, lap + 1, area=2.0, lam=1e-4))
    assert e == pytest.approx(2.0 * 0.1 + 1e-4)


def test_cage_only_inversion_recovers_the_cage_that_made_the_target(sphere):
    cage, mesh, vs, V_true = sphere
    model = VBCModel(vs, small_config(), seed=0)
    T = model(mesh.V) @ V_true
    _, Vd, rep = invert_deformation(model, mesh.V, mesh.F, T, cage_only=True, global_steps=50,
                                    cage_steps=100, n_samples=4000)
    ext = np.ptp(cage.V, axis=0).max()
    assert np.abs(Vd - V_true).max() < 5e-3 * ext
    st = rep.stages
    # not exactly 0: eq. 20 compares phi at surface samples with the *linearly interpolated* target
    assert st["cage"]["vertex_error"] < 3e-3 * st["rest"]["vertex_error"]
    assert st["global"]["vertex_error"] < 0.5 * st["rest"]["vertex_error"]
    assert rep.energy_after < 0.01 * rep.energy_before


def test_joint_inversion_fits_the_target_and_keeps_constraints(sphere):
    cage, mesh, vs, V_true = sphere
    model = VBCModel(vs, small_config(), seed=0)
    T = model(mesh.V) @ V_true
    model = VBCModel(vs, small_config(), seed=1)  # a different field: the target is not exactly reachable at once
    model, Vd, rep = invert_deformation(model, mesh.V, mesh.F, T, steps=10, global_steps=30, cage_steps=60,
                                        batch=256, lap_batch=16, n_samples=3000, eval_every=10)
    err = np.linalg.norm(model(mesh.V) @ Vd - T, axis=1).mean()
    assert err == pytest.approx(rep.vertex_error, rel=1e-4)
    assert err < 0.05 * rep.stages["rest"]["vertex_error"]
    assert rep.stages["joint"]["vertex_error"] <= 1.5 * rep.stages["cage"]["vertex_error"]
    joint = [e for stage, _, e in rep.history if stage == "joint"]
    assert rep.energy_after == min(joint) and rep.history[0][:2] == ("global", 0)
    check_coordinates(model(mesh.V), cage.V, mesh.V, tol=1e-5, nonneg_tol=1e-7)
    assert model.meta["finetune"]["energy"] == "inverse"


def test_inversion_rejects_a_target_with_another_vertex_count(sphere):
    cage, mesh, vs, _ = sphere
    with pytest.raises(VBCError, match="vertices"):
        invert_deformation(VBCModel(vs, small_config(), seed=0), mesh.V, mesh.F, mesh.V[:-1], global_steps=1)


def test_inversion_interrupted_in_the_cage_stage_keeps_its_best_and_skips_the_joint_stage(sphere):
    cage, mesh, vs, V_true = sphere
    model = VBCModel(vs, small_config(), seed=0)
    T = model(mesh.V) @ V_true
    calls = []

    def stop(step, loss):
        calls.append(step)
        if len(calls) == 30 + 7:  # step 7 of the cage stage, after 30 global steps
            raise KeyboardInterrupt

    before = {k: v.clone() for k, v in model.state_dict().items()}
    model, Vd, rep = invert_deformation(model, mesh.V, mesh.F, T, global_steps=30, cage_steps=60, steps=10,
                                        n_samples=3000, callback=stop)
    assert rep.interrupted and list(rep.stages) == ["rest", "global", "cage"]
    assert rep.steps_done == 37 and rep.stages["cage"]["steps_done"] == 7
    cage_hist = [(s, e) for stage, s, e in rep.history if stage == "cage"]
    assert [s for s, _ in cage_hist] == list(range(8))  # field fixed: measured after every step
    assert rep.energy_after == min(e for _, e in cage_hist) == dict(cage_hist)[rep.best_step]
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())  # joint stage never ran
    assert np.isfinite(Vd).all() and Vd.shape == cage.V.shape


def test_inverse_settings_are_validated():
    assert InverseConfig().lam == 1e-4 and InverseConfig().steps == 2400
    for bad in (dict(batch=0), dict(steps=-1), dict(lr_net=0.0), dict(lam=float("nan")), dict(n_samples=0)):
        with pytest.raises(VBCError):
            InverseConfig().with_overrides(**bad)


def test_cli_invert(sphere, tmp_path, capsys):
    cage, mesh, vs, V_true = sphere
    model = VBCModel(vs, small_config(), seed=0)
    src = tmp_path / "m.vbc"
    model.save(src)
    tgt = tmp_path / "target.obj"
    write_mesh(tgt, model(mesh.V) @ V_true, mesh.F)
    msh = str(bundled("3d/sphere_mesh.obj"))
    cage_out = tmp_path / "cage2.obj"
    rc, out, _ = run_cli(["invert", src, "--mesh", msh, "--target", tgt, "--cage-out", cage_out,
                          "--cage-only", "--global-steps", "30", "--cage-steps", "60", "--samples", "3000", "--json"],
                         capsys)
    res = json.loads(out)
    assert rc == 0 and res["mode"] == "cage-only"
    assert res["vertex_error"] < 3e-3 * res["vertex_error_before"]
    V2 = read_mesh(cage_out).V
    assert V2.shape == cage.V.shape and np.abs(V2 - V_true).max() < 5e-3 * np.ptp(cage.V, axis=0).max()
    out = tmp_path / "m2.vbc"
    rc, _, _ = run_cli(["invert", src, "--mesh", msh, "--target", tgt, "--cage-out", cage_out,
                        "-o", out, "--steps", "3", "--global-steps", "10", "--cage-steps", "20",
                        "--batch", "128", "--samples", "2000", "-q"], capsys)
    assert rc == 0 and load_model(out).meta["finetune"]["energy"] == "inverse"
    # bad input: no -o in joint mode, wrong target size, missing file -> exit 2, nothing written
    bad = tmp_path / "bad.obj"
    write_mesh(bad, mesh.V[:100], mesh.F[(mesh.F < 100).all(1)])
    c3 = tmp_path / "c3.obj"
    (tmp_path / "d.vbc").mkdir()
    base = ["invert", str(src), "--mesh", msh, "--cage-out", str(c3), "--samples", "500", "--global-steps", "2",
            "--cage-steps", "2", "-q"]
    for extra, what in ((["--target", tgt], "-o MODEL2"), (["--target", bad, "--cage-only"], "vertices"),
                        (["--target", tmp_path / "nope.obj", "--cage-only"], "nope.obj"),
                        (["--target", tgt, "--cage-only", "--cage-out", tmp_path / "c.txt"], "c.txt"),
                        (["--target", tgt, "--cage-only", "--batch", "0"], "--batch"),
                        (["--target", tgt, "--cage-only", "--seed", "-2"], "seed"),
                        (["--target", tgt, "-o", tmp_path / "d.vbc", "--cage-only"], "directory"),
                        (["--target", tgt, "--cage-only", "--samples", str(10**20)], "in 1..10,000,000"),
                        (["--target", tgt, "--cage-only", "--samples", str(2**31)], "in 1..10,000,000")):
        rc, _, err = run_cli(base + extra, capsys)
        assert rc == 2 and what in error_line(err)
    assert not c3.exists()


def test_cli_invert_writes_its_model_and_cage_together_or_neither(sphere, tmp_path, capsys, monkeypatch):
    """The cage was written before the model, so a full disk left a cage beside no model."""
    import vbc.geometry.io as vio
    from vbc.errors import VBCError

    cage, mesh, vs, V_true = sphere
    src = tmp_path / "m.vbc"
    VBCModel(vs, small_config(), seed=0).save(src)
    tgt = tmp_path / "target.obj"
    write_mesh(tgt, mesh.V * 1.05, mesh.F)

    def full(*a, **k):
        raise VBCError("cage2.obj: writing failed (No space left on device); nothing was written")

    monkeypatch.setattr(vio, "write_mesh", full)
    out, c2 = tmp_path / "m2.vbc", tmp_path / "cage2.obj"
    rc, _, err = run_cli(["invert", src, "--mesh", bundled("3d/sphere_mesh.obj"), "--target", tgt, "--cage-out", c2,
                          "-o", out, "--steps", "2", "--global-steps", "2", "--cage-steps", "2", "--batch", "64",
                          "--samples", "500", "-q"], capsys)
    assert rc == 2 and "No space left" in error_line(err)
    assert not out.exists() and not c2.exists() and not list(tmp_path.glob(".m2.vbc*"))
