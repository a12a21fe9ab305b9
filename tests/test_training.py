"""Training: the optimizer loop's best-state rule and Ctrl-C, presets as data, no global state
changed, fit flags validated; a few steps lower the energy and keep the constraints; CLI fit/eval."""
import copy
import importlib
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

import vbc
from vbc.demo import bundled
from vbc.errors import VBCError
from vbc.field.model import VBCModel, load_model
from vbc.geometry import sample_inside
from vbc.simplices import build_virtual_simplices
from vbc.training import PRESETS, AdamLoop, Preset, TrainConfig, get_preset, measure_energy, train
from vbc.training.optim import flush_denormal, flush_denormal_enabled
from vbc.training.presets import describe_default

from .conftest import L_SHAPE, check_coordinates, error_line, run_cli, small_config, write_obj


@pytest.fixture(scope="module")
def l_simplices():
    from vbc.geometry import make_cage

    from .conftest import L_SHAPE

    return build_virtual_simplices(make_cage(L_SHAPE), coverage_samples=1000)


# --------------------------------------------------------------------------- the loop
def _toy_loop(steps, callback=None, eval_every=5):
    """Adam on (p - 3)^2 from p = 0, lr 0.1; checkpoints measure |p - 1| (lowest where p passes 1)."""
    p = torch.nn.Parameter(torch.zeros(()))
    seen = {0: 0.0}

    def cb(step, loss):
        seen[step] = float(p.detach())
        if callback:
            callback(step, loss)

    loop = AdamLoop([p], 0.1, steps, lambda: abs(float(p) - 1.0), eval_every, callback=cb)
    return p, loop.run(lambda step: (p - 3.0) ** 2), seen


def test_loop_keeps_the_checkpoint_with_the_lowest_evaluation():
    p, rep, seen = _toy_loop(60)
    assert rep.stopped_by == "steps" and rep.steps_done == 60
    steps = [s for s, _ in rep.history]
    assert steps == [0] + list(range(5, 61, 5))
    expect = min(steps, key=lambda s: abs(seen[s] - 1.0))
    assert 0 < expect < 60  # p overshoots 1 on its way to 3: the best state is in the middle
    assert rep.best_step == expect
    assert float(p.detach()) == seen[expect] and rep.best_loss == pytest.approx(abs(seen[expect] - 1.0))


def test_loop_interrupt_checks_the_last_step_and_keeps_the_best():
    def stop(step, loss):
        if step == 7:
            raise KeyboardInterrupt

    p, rep, seen = _toy_loop(60, stop)
    assert rep.stopped_by == "interrupt" and rep.interrupted and rep.steps_done == 7
    assert [s for s, _ in rep.history] == [0, 5, 7]  # the steps since the last checkpoint count too
    expect = min((0, 5, 7), key=lambda s: abs(seen[s] - 1.0))
    assert expect > 0 and rep.best_step == expect and float(p.detach()) == seen[expect]
    assert rep.best_loss == pytest.approx(abs(seen[expect] - 1.0))


def test_loop_keeps_the_best_when_ctrl_c_lands_inside_a_numba_kernel():
    def stop(step, loss):  # numba's dispatcher raises this when Ctrl-C arrives during a kernel
        if step == 7:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as e:
                raise SystemError("CPUDispatcher(<function mix_forward>) returned a result with an exception set") from e

    p, rep, seen = _toy_loop(60, stop)
    assert rep.stopped_by == "interrupt" and rep.steps_done == 7 and rep.best_step in (0, 5, 7)

    def bug(step, loss):
        if step == 7:
            raise SystemError("a real bug")

    with pytest.raises(SystemError, match="a real bug"):
        _toy_loop(60, bug)


def test_loop_stops_on_non_finite_parameters_and_keeps_the_best_finite_ones():
    p = torch.nn.Parameter(torch.zeros(()))
    seen = {}

    def loss(step):  # from step 8 the gradient is NaN, and so is p after Adam's step
        return (p - 3.0) ** 2 if step < 8 else p * float("nan")

    loop = AdamLoop([p], 0.1, 60, lambda: 0.0 if not torch.isfinite(p) else abs(float(p) - 1.0), 5,
                    callback=lambda step, _: seen.setdefault(step, float(p.detach())))
    from vbc.errors import VBCWarning

    with pytest.warns(VBCWarning, match="training diverged at step 10 .* kept the parameters of step 5"):
        rep = loop.run(loss)  # said by the loop, for the API as for the CLI
    assert rep.stopped_by == "diverged" and rep.steps_done == 10
    assert [s for s, _ in rep.history] == [0, 5, 10] and rep.history[-1][1] == float("inf")
    assert rep.best_step == 5 and float(p.detach()) == seen[5]  # an evaluate() of 0 for NaN is not believed


@pytest.mark.parametrize("before", [False, True])
def test_flush_denormal_context_restores_the_callers_mode(before):
    torch.set_flush_denormal(before)
    try:
        assert flush_denormal_enabled() == before
        with flush_denormal():
            assert flush_denormal_enabled()
        assert flush_denormal_enabled() == before
        with pytest.raises(RuntimeError), flush_denormal():
            raise RuntimeError
        assert flush_denormal_enabled() == before
    finally:
        torch.set_flush_denormal(False)


# --------------------------------------------------------------------------- fit
@pytest.mark.parametrize("energy", ["tv", "wtv", "dirichlet"])
def test_few_steps_lower_the_energy_and_keep_constraints(l_cage, energy, rng):
    vs = build_virtual_simplices(l_cage, coverage_samples=2000)
    m = VBCModel(vs, small_config(), seed=0)
    tc = TrainConfig(steps=60, batch=1000, lr=1e-2)
    e0 = measure_energy(m, energy, tc, n=4000)
    rep = train(m, energy, tc, seed=0)
    e1 = measure_energy(m, energy, tc, n=4000)  # other samples and directions than the checkpoints'
    assert rep.steps_done == 60 and e1 < e0
    X = l_cage.norm.from_unit(sample_inside(l_cage, 1000, rng))
    check_coordinates(m(X), l_cage.V, X, tol=1e-5, nonneg_tol=1e-6)


def test_3d_fit_runs(cube_cage):
    vs = build_virtual_simplices(cube_cage, coverage_samples=1000)
    m = VBCModel(vs, small_config(), seed=0)
    rep = train(m, "tv", TrainConfig(steps=5, batch=300, lr=1e-2, r=8e-3, delta=1000.0), seed=0)
    assert rep.steps_done == 5 and np.isfinite(rep.final_loss) and np.isfinite(rep.best_loss)


def test_training_is_seeded(l_simplices):
    out = []
    for _ in range(2):
        m = VBCModel(l_simplices, small_config(), seed=3)
        out.append(train(m, "tv", TrainConfig(steps=10, batch=500), seed=3).final_loss)
    assert out[0] == out[1]


def test_interrupted_fit_reports_the_loss_and_step_of_the_model_it_keeps(l_simplices):
    """Ctrl-C at step 25 (checkpoints every 10, and one at the interrupt): the model returned is the one of best_step, and
    best_loss is its checkpoint energy - the same as a fresh run of best_step steps reaches."""
    tc = TrainConfig(steps=40, batch=500, lr=1e-2, eval_every=10)
    m = VBCModel(l_simplices, small_config(), seed=0)
    states = {0: copy.deepcopy(m.state_dict())}

    def cb(step, loss):
        states[step] = copy.deepcopy(m.state_dict())
        if step == 25:
            raise KeyboardInterrupt

    rep = train(m, "tv", tc, seed=0, callback=cb)
    assert rep.interrupted and rep.steps_done == 25 and [s for s, _ in rep.history] == [0, 10, 20, 25]
    assert rep.best_loss == min(v for _, v in rep.history) == dict(rep.history)[rep.best_step]
    kept = states[rep.best_step]
    assert all(torch.equal(v, kept[k]) for k, v in m.state_dict().items())
    if rep.best_step:
        fresh = VBCModel(l_simplices, small_config(), seed=0)
        again = train(fresh, "tv", replace(tc, steps=rep.best_step), seed=0)
        assert again.history[-1] == (rep.best_step, rep.best_loss)


def test_fit_leaves_the_global_rng_and_denormal_mode_as_they_were(l_cage):
    for flush in (False, True):
        torch.set_flush_denormal(flush)
        torch.manual_seed(1234)
        state = torch.get_rng_state()
        try:
            vbc.fit(l_cage, preset=replace(get_preset("fast"), field=small_config()), steps=3, batch=200, seed=5)
            assert torch.equal(torch.get_rng_state(), state)
            assert flush_denormal_enabled() == flush
        finally:
            torch.set_flush_denormal(False)


# --------------------------------------------------------------------------- presets
def test_presets_are_a_table_looked_up_by_name(l_cage):
    assert set(PRESETS) == {"fast", "quality", "warm", "paper"}
    for name, ps in PRESETS.items():
        assert get_preset(name) is ps and ps.name == name and get_preset(ps) is ps
        assert ps.train(2) is ps.train2d and ps.train(3) is ps.train3d
    paper = get_preset("paper")
    assert (paper.train2d.steps, paper.train2d.batch, paper.train2d.lr) == (2000, 3000, 1e-3)  # Table 1
    assert (paper.train3d.steps, paper.train3d.batch, paper.train3d.lr) == (3000, 2000, 5e-4)
    assert (paper.arap.steps, paper.arap.lr_net, paper.arap.refit_every) == (1200, 1e-3, 0)
    fast, quality = get_preset("fast"), get_preset("quality")
    assert quality.field == fast.field and quality.arap == fast.arap
    for dim in (2, 3):  # the batch/step trade-off: a third of the batch, every step count x3
        f, q = fast.train(dim), quality.train(dim)
        assert q.batch * 3 in (f.batch, f.batch + 100) and q.lr == f.lr and q.stop == "plateau"
        assert (q.steps, q.plateau_window, q.min_steps, q.warmup, q.eval_every) == tuple(
            3 * v for v in (f.steps, f.plateau_window, f.min_steps, f.warmup, f.eval_every))
    assert (quality.max_per_vertex(2), quality.max_per_vertex(3), fast.max_per_vertex(3)) == (None, 480, None)
    warm = get_preset("warm")  # 2D: the recipe of bench_levers_2d_recipe; 3D: fast
    w = warm.train2d
    assert (w.warm_start, w.warm_steps, w.warm_batch, w.steps, w.batch, w.stop) == ("harmonic", 300, 1000, 130, 8000,
                                                                                     "fixed")
    assert w.lr == 3 * fast.train2d.lr and warm.train3d == fast.train3d and warm.field == fast.field
    with pytest.raises(AttributeError):
        paper.train2d.steps = 5  # frozen
    with pytest.raises(VBCError, match="unknown preset"):
        get_preset("slow")
    with pytest.raises(TypeError):
        vbc.fit(l_cage, preset_name="fast")  # no alias
    custom = Preset("tiny", "test", small_config(), TrainConfig(steps=2, batch=100), TrainConfig(steps=2, batch=100),
                    paper.arap)
    m = vbc.fit(l_cage, preset=custom)
    assert m.meta["preset"] == "tiny" and m.meta["train"]["steps"] == 2 and m.report.steps_done == 2


def test_cli_help_reads_its_defaults_from_the_preset_table(capsys, monkeypatch):
    import vbc.training.presets as presets

    fake = {n: replace(p, train2d=replace(p.train2d, steps=1234 + i), arap=replace(p.arap, lr_net=0.0421 + i))
            for i, (n, p) in enumerate(PRESETS.items())}
    monkeypatch.setattr(presets, "PRESETS", fake)
    assert describe_default("steps").startswith("fast: 1234 (2D)")
    for cmd, num in (("fit", "1234"), ("finetune", "0.0421")):
        with pytest.raises(SystemExit):
            run_cli([cmd, "--help"], capsys)
        assert num in " ".join(capsys.readouterr().out.split())


# --------------------------------------------------------------------------- CLI
def test_cli_fit_then_eval(tmp_path, capsys):
    model = tmp_path / "g.vbc"
    rc, out, _ = run_cli(["fit", bundled("2d/gingerbread_cage.txt"), "--steps", "5", "--batch", "500",
                          "-o", model, "--json"], capsys)
    res = json.loads(out)
    assert rc == 0 and res["steps_done"] == 5 and res["stopped_by"] == "steps" and model.exists()
    m = load_model(model)
    assert m.meta["steps_done"] == 5 and m.meta["best_step"] == res["best_step"]
    pts = tmp_path / "p.npy"
    X = m.cage.norm.from_unit(sample_inside(m.cage, 100, np.random.default_rng(0)))
    np.save(pts, np.vstack([X, [[1e4, 1e4]]]))
    Wp = tmp_path / "W.npy"
    rc, _, err = run_cli(["eval", model, pts, "-o", Wp, "-q"], capsys)
    assert rc == 2 and "outside" in error_line(err) and not Wp.exists()
    rc, _, _ = run_cli(["eval", model, pts, "-o", Wp, "--outside", "nan", "-q"], capsys)
    W = np.load(Wp)
    assert rc == 0 and W.shape == (101, 20) and W.dtype == np.float32
    assert np.isnan(W[-1]).all() and np.allclose(W[:-1].sum(1), 1, atol=1e-5)


def test_cli_fit_interrupted_saves_the_kept_model_and_exits_130(tmp_path, capsys, monkeypatch):
    fitmod = importlib.import_module("vbc.training.fit")  # the package's `fit` is the function

    class StopAt7(AdamLoop):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.eval_every, self.callback = 3, self._stop

        @staticmethod
        def _stop(step, loss):
            if step == 7:
                raise KeyboardInterrupt

    monkeypatch.setattr(fitmod, "AdamLoop", StopAt7)
    out = tmp_path / "m.vbc"
    rc, stdout, _ = run_cli(["fit", bundled("2d/gingerbread_cage.txt"), "--batch", "300", "-o", out, "--json"],
                            capsys)
    res = json.loads(stdout)
    assert rc == 130 and out.exists()
    assert res["stopped_by"] == "interrupt" and res["steps_done"] == 7 and res["best_step"] in (0, 3, 6, 7)
    m = load_model(out)
    assert m.meta["steps_done"] == 7 and m.meta["best_step"] == res["best_step"] and math.isfinite(res["loss"])


@pytest.mark.parametrize("flags,what", [
    (["--batch", "100000000"], "batch"), (["--batch", "0"], "batch"), (["--seed", "-1"], "seed"),
    (["--steps", "0"], "steps"), (["--steps", "-3"], "steps"), (["--lr", "0"], "lr"), (["--lr=-1e-3"], "lr"),
    (["--lr", "nan"], "lr"), (["--lr", "inf"], "lr")])
def test_cli_fit_rejects_bad_flags_before_any_work(flags, what, tmp_path, capsys, monkeypatch):
    import vbc.geometry.io as io

    monkeypatch.setattr(io, "read_cage", lambda *a, **k: pytest.fail("work started"))
    out = tmp_path / "m.vbc"
    rc, _, err = run_cli(["fit", bundled("2d/gingerbread_cage.txt"), *flags, "-o", out], capsys)
    line = error_line(err)
    assert rc == 2 and what in line and f"--{what}" in line and not out.exists()
    assert not list(tmp_path.iterdir())


def test_cli_fit_rejects_bad_output_and_device_before_training(tmp_path, capsys, monkeypatch):
    fitmod = importlib.import_module("vbc.training.fit")  # the package's `fit` is the function

    monkeypatch.setattr(fitmod, "fit", lambda *a, **k: pytest.fail("training started"))
    cage = bundled("2d/gingerbread_cage.txt")
    (tmp_path / "d.vbc").mkdir()
    for o in (tmp_path / "nodir" / "m.vbc", tmp_path / "m.txt", tmp_path / "d.vbc"):
        rc, _, err = run_cli(["fit", cage, "-o", o], capsys)
        assert rc == 2 and error_line(err)
    if not torch.cuda.is_available():
        rc, _, err = run_cli(["fit", cage, "--device", "cuda", "-o", tmp_path / "m.vbc"], capsys)
        assert rc == 2 and "cuda" in error_line(err)
    assert [p.name for p in tmp_path.iterdir()] == ["d.vbc"]


def test_cli_fit_max_per_vertex_sets_the_simplex_budget(tmp_path, capsys):
    cage = bundled("2d/gingerbread_cage.txt")
    counts = {}
    for mp in ("4", "28"):
        model = tmp_path / f"g{mp}.vbc"
        rc, out, _ = run_cli(["fit", cage, "--steps", "2", "--batch", "300", "--max-per-vertex", mp, "-o", model,
                              "--json"], capsys)
        assert rc == 0
        counts[mp] = json.loads(out)["simplices"]
        m = load_model(model)
        assert m.vs.stats.max_per_vertex == int(mp) and len(m.simplices) == counts[mp]
    assert counts["4"] < counts["28"]
    rc, _, err = run_cli(["fit", cage, "--max-per-vertex", "0", "-o", tmp_path / "bad.vbc"], capsys)
    assert rc == 2 and "--max-per-vertex" in error_line(err) and not (tmp_path / "bad.vbc").exists()


def test_quality_preset_builds_its_simplex_budget_in_3d(tmp_path, capsys, cube_cage):
    """--preset quality keeps 480 simplices per vertex in 3D (a flag overrides it), the paper's M_p in 2D."""
    model = vbc.fit(cube_cage, preset="quality", steps=1, batch=200)
    assert model.vs.stats.max_per_vertex == 480 and model.meta["preset"] == "quality"
    assert vbc.fit(cube_cage, preset="quality", steps=1, batch=200, max_per_vertex=3).vs.stats.max_per_vertex == 3
    cage = tmp_path / "cube.obj"
    write_obj(cage, cube_cage.V, cube_cage.F)
    rc, out, _ = run_cli(["fit", cage, "--preset", "quality", "--steps", "1", "--batch", "200", "-o",
                          tmp_path / "q.vbc", "--json"], capsys)
    assert rc == 0 and load_model(tmp_path / "q.vbc").vs.stats.max_per_vertex == 480
    rc, out, _ = run_cli(["fit", bundled("2d/gingerbread_cage.txt"), "--preset", "quality", "--steps", "1",
                          "--batch", "200", "-o", tmp_path / "q2.vbc", "--json"], capsys)
    assert rc == 0 and load_model(tmp_path / "q2.vbc").vs.stats.max_per_vertex == 28


@pytest.mark.parametrize("mode", ["float64 default", "no_grad", "inference_mode"])
def test_fit_and_call_under_the_callers_torch_settings(l_cage, mode):
    """A caller's float64 default dtype, no_grad or inference_mode neither breaks a fit or a call
    nor is changed by them."""
    import contextlib

    ctx = {"no_grad": torch.no_grad, "inference_mode": torch.inference_mode}.get(mode, contextlib.nullcontext)
    before = torch.get_default_dtype()
    if mode == "float64 default":
        torch.set_default_dtype(torch.float64)
    try:
        with ctx():
            m = vbc.fit(l_cage, steps=3, batch=200, seed=0)
            W = m(np.array([[0.5, 0.5], [0.25, 0.75]]))
            state = (torch.get_default_dtype(), torch.is_grad_enabled())
        assert state == ((torch.float64 if mode == "float64 default" else before), mode == "float64 default")
    finally:
        torch.set_default_dtype(before)
    assert all(p.dtype == torch.float32 for p in m.parameters())
    assert np.allclose(W.sum(1), 1) and (W >= 0).all()


def test_pool_size_follows_the_fits_sample_evaluations():
    """One pool sample per POOL_VISITS evaluations (steps x batch), at most tc.pool, at least
    100,000 and 20 batches; the default presets draw 300,000, a short run what it always drew."""
    from vbc.training.fit import POOL_VISITS, pool_size_of

    fast = get_preset("fast")
    assert [pool_size_of(fast.train(d)) for d in (2, 3)] == [300_000, 300_000]
    assert pool_size_of(fast.train2d.with_overrides(steps=30)) == 100_000
    assert pool_size_of(TrainConfig(steps=10, batch=8000)) == 160_000  # 20 batches
    tc = TrainConfig(steps=1000, batch=2000, pool=10**7)
    assert pool_size_of(tc) == 1000 * 2000 // POOL_VISITS
    assert pool_size_of(get_preset("paper").train2d) == 100_000  # the paper preset keeps its pool
    with pytest.raises(VBCError, match="pool"):
        TrainConfig(pool=0)


def test_cli_eval_warns_when_float32_weights_cannot_reproduce_a_far_cage(tmp_path, capsys):
    """The L-shape 1e5 of its sizes from the origin: `vbc eval` says float32 is too coarse there
    (and names --dtype float64, which writes without the warning)."""
    cage = tmp_path / "far.txt"
    np.savetxt(cage, L_SHAPE + 1e5)
    model = tmp_path / "far.vbc"
    assert run_cli(["fit", cage, "--steps", "2", "--batch", "300", "-o", model, "-q"], capsys)[0] == 0
    pts = tmp_path / "p.npy"
    np.save(pts, np.array([[0.5, 0.5]]) + 1e5)
    for flags, warned in (([], True), (["--dtype", "float64"], False)):
        rc, _, err = run_cli(["eval", model, pts, "-o", tmp_path / "W.npy", "-q", *flags], capsys)
        assert rc == 0 and ("float32 weights W V - x may be off" in err) == warned, err
        assert ("--dtype float64" in err) == warned


_SEEDED_FIT = """
import hashlib, sys
from vbc.demo import bundled
from vbc.field.model import VBCModel
from vbc.geometry import read_cage
from vbc.simplices import build_virtual_simplices
from vbc.training import get_preset, train

cage = read_cage(bundled("2d/gingerbread_cage.txt"))
ps = get_preset("fast")
model = VBCModel(build_virtual_simplices(cage, seed=0), ps.field, seed=0)
train(model, "tv", ps.train(2).with_overrides(steps=int(sys.argv[1]), stop="fixed"), seed=0)
h = hashlib.sha256()
for p in model.parameters():
    h.update(p.detach().numpy().tobytes())
print(h.hexdigest())
"""


def test_a_seeded_fit_is_the_same_whether_its_kernels_compile_or_load(tmp_path):
    """The first run after an install compiles the numba kernels, later runs load them from the
    cache; with full fast-math the two were optimized differently (vbc.kernel_flags) and a seed
    gave two models (on this cage after 10 steps; an L-shaped one did not show it)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    runs = [subprocess.run([sys.executable, "-c", _SEEDED_FIT, "10"], env=env, capture_output=True, text=True,
                           timeout=600) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), [r.stderr[-2000:] for r in runs]
    compiled, cached = (r.stdout.split()[-1] for r in runs)
    assert any((tmp_path / "numba-cache").rglob("*.nbi")), "the first run wrote no kernel cache"
    assert compiled == cached


def test_a_fit_that_diverges_from_the_start_is_an_error_in_the_api_too():
    """vbc.fit returned the untrained model without a word; the CLI alone refused it."""
    import vbc
    from vbc.errors import VBCError

    with pytest.raises(VBCError, match=r"training diverged: .* no checkpoint improved on the start; lower lr \(--lr\)"):
        vbc.fit(vbc.make_cage([[0, 0], [1, 0], [1, 1], [0, 1]]), steps=3, batch=64, lr=1e300)
