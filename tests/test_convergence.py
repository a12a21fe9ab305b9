"""The fit's stop rule: the plateau rule stops on a flat energy and runs to the most steps on a falling
one, ``--steps`` forces the count, the reason reaches the report, the model file and ``--json``; the
warm-up + cosine schedule, the harmonic warm start and its batch, the preset 'warm'."""
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from vbc.demo import bundled
from vbc.errors import VBCError
from vbc.field.model import VBCModel, load_model
from vbc.geometry import make_cage, sample_inside
from vbc.simplices import build_virtual_simplices
from vbc.training import AdamLoop, TrainConfig, get_preset, train
from vbc.training.fit import fit
from vbc.training.optim import PlateauRule, warmup_cosine

from .conftest import L_SHAPE, check_coordinates, run_cli, small_config


def _loop(energy, steps=400, rule=PlateauRule(window=50, tol=0.01, min_steps=100), eval_every=10):
    """AdamLoop on a dummy parameter whose checkpoint value is ``energy(step)``."""
    p = torch.nn.Parameter(torch.zeros(()))
    state = {"step": 0}

    def cb(step, loss):
        state["step"] = step

    loop = AdamLoop([p], 0.1, steps, lambda: energy(state["step"]), eval_every, callback=cb, stop=rule)
    return loop.run(lambda step: (p - 1.0) ** 2)


def test_plateau_rule_stops_on_a_flat_energy_after_min_steps():
    # checkpoint values are measured before the callback records the step: the value at step s is
    # energy(s - 1); flat from the start -> the rule fires at the first checkpoint >= min_steps
    rep = _loop(lambda s: 5.0)
    assert rep.stopped_by == "plateau" and rep.steps_done == 100


def test_plateau_rule_stops_once_a_falling_energy_flattens():
    rep = _loop(lambda s: 1.0 + max(0, 200 - s) / 100)  # falls 1% per step until step 200, then flat
    assert rep.stopped_by == "plateau"
    assert 200 < rep.steps_done <= 200 + 50 + 10  # one window of flat energy (+ a checkpoint)


def test_plateau_rule_runs_to_the_most_steps_on_a_falling_energy():
    rep = _loop(lambda s: 10.0 * 0.999 ** s)  # -4.9% per 50 steps, always above the 1% threshold
    assert rep.stopped_by == "max_steps" and rep.steps_done == 400


def test_plateau_rule_compares_the_kept_value_not_the_noise():
    # a value that jumps up and down by 10% but whose minimum never improves is a plateau
    rep = _loop(lambda s: 2.0 + 0.2 * ((s // 10) % 2))
    assert rep.stopped_by == "plateau" and rep.steps_done == 100


def test_loop_without_a_rule_reports_steps():
    rep = _loop(lambda s: 5.0, rule=None, steps=30)
    assert rep.stopped_by == "steps" and rep.steps_done == 30


def test_warmup_cosine_rises_linearly_then_falls_to_the_final_rate():
    f = warmup_cosine(100, warmup=10, final=0.05)
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0)
    assert f(10) == pytest.approx(1.0) and f(55) == pytest.approx(0.05 + 0.95 * 0.5)
    assert f(100) == pytest.approx(0.05) and f(200) == pytest.approx(0.05)
    vals = [f(s) for s in range(10, 101)]
    assert all(a >= b for a, b in zip(vals, vals[1:]))


@pytest.mark.parametrize("kw,what", [({"stop": "never"}, "stop"), ({"schedule": "linear"}, "schedule"),
                                     ({"warm_start": "mvc"}, "warm_start"), ({"plateau_window": 0}, "plateau_window"),
                                     ({"plateau_tol": -1.0}, "plateau_tol"), ({"warmup": -1}, "warmup")])
def test_train_config_rejects_bad_stop_and_schedule_settings(kw, what):
    with pytest.raises(VBCError, match=what):
        TrainConfig(**kw)


@pytest.fixture(scope="module")
def l_cage():
    return make_cage(L_SHAPE)


@pytest.fixture(scope="module")
def l_simplices(l_cage):
    return build_virtual_simplices(l_cage, coverage_samples=1000)


def test_fit_on_the_plateau_rule_stops_early_and_says_so(l_simplices):
    # lr 0: the energy cannot move, so the rule fires at min_steps
    tc = TrainConfig(steps=200, batch=100, lr=1e-12, stop="plateau", plateau_window=10, min_steps=20, eval_every=10)
    m = VBCModel(l_simplices, small_config(), seed=0)
    rep = train(m, "tv", tc, seed=0, pool_size=2000)
    assert rep.stopped_by == "plateau" and rep.steps_done == 20


def test_fit_steps_forces_the_count_over_the_presets_plateau_rule(l_cage, l_simplices, monkeypatch):
    ps = get_preset("fast")
    tiny = replace(ps, field=small_config(), train2d=replace(ps.train2d, batch=100, lr=1e-12, min_steps=20,
                                                             plateau_window=10, eval_every=10, steps=100,
                                                             stop="plateau"))
    m = fit(l_cage, preset=tiny, simplices=l_simplices)
    assert m.report.stopped_by == "plateau" and m.report.steps_done == 20 and m.meta["stopped_by"] == "plateau"
    m = fit(l_cage, preset=tiny, simplices=l_simplices, steps=25)
    assert m.report.stopped_by == "steps" and m.report.steps_done == 25


def test_harmonic_warm_start_brings_the_field_near_harmonic_coordinates(l_cage, l_simplices):
    from vbc.baselines import HarmonicCoordinates
    from vbc.geometry import sample_inside
    import numpy as np

    X = sample_inside(l_cage, 500, np.random.default_rng(1), min_boundary_dist=0.02)
    H = HarmonicCoordinates(l_cage)(X)
    tc = TrainConfig(steps=1, batch=300, lr=2e-2, warm_start="harmonic", warm_steps=60)
    m0 = VBCModel(l_simplices, small_config(), seed=0)
    before = float(((m0(X) - H) ** 2).sum(1).mean())
    m = VBCModel(l_simplices, small_config(), seed=0)
    rep = train(m, "tv", tc, seed=0, pool_size=5000)
    m.eval()
    after = float(((m(X) - H) ** 2).sum(1).mean())
    assert rep.warm_steps == 60 and 0 < rep.warm_seconds <= rep.seconds
    assert after < 0.9 * before  # the mixture cannot represent every function: closer, not equal


def _fit_json(flags: list, out, capsys) -> tuple[int, dict]:
    """``vbc fit`` of the bundled gingerbread cage with ``flags`` and --json: (exit code, report)."""
    rc, stdout, _ = run_cli(["fit", bundled("2d/gingerbread_cage.txt"), *flags, "-o", out, "--json"], capsys)
    return rc, json.loads(stdout)


@pytest.mark.parametrize("bad", [0, -5, 10 ** 9, 2.5])
def test_warm_batch_is_validated(bad):
    with pytest.raises(VBCError, match="warm_batch"):
        TrainConfig(warm_start="harmonic", warm_batch=bad)


def test_the_warm_start_regresses_on_batches_of_warm_batch(l_simplices):
    """warm_batch = batch is the same fit as no warm_batch; another size is another fit."""
    base = TrainConfig(steps=3, batch=400, lr=1e-2, warm_start="harmonic", warm_steps=6)
    runs = []
    for wb in (None, 400, 150):
        m = VBCModel(l_simplices, small_config(), seed=2)
        rep = train(m, "dirichlet", replace(base, warm_batch=wb), seed=2)
        assert rep.warm_steps == 6
        runs.append([p.detach().clone() for p in m.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(runs[0], runs[1]))
    assert not all(torch.equal(a, b) for a, b in zip(runs[0], runs[2]))


def test_cli_fit_with_the_warm_preset(tmp_path, capsys):
    model = tmp_path / "w.vbc"
    rc, rep = _fit_json(["--preset", "warm", "--energy", "dirichlet"], model, capsys)
    assert rc == 0 and rep["stopped_by"] == "steps" and rep["steps_done"] == 130
    assert rep["warm_steps"] == 300
    m = load_model(model)
    assert m.meta["preset"] == "warm" and m.meta["train"]["warm_batch"] == 1000
    X = sample_inside(m.cage, 300, np.random.default_rng(0), unit=False)
    check_coordinates(m(X), m.cage.V, X)


def test_cli_fit_json_and_text_carry_the_stop_reason(tmp_path, capsys):
    out = tmp_path / "m.vbc"
    rc, res = _fit_json(["--steps", "4", "--batch", "300"], out, capsys)
    assert rc == 0 and res["stopped_by"] == "steps" and res["steps_done"] == 4
    assert load_model(out).meta["stopped_by"] == "steps"
    rc, stdout, _ = run_cli(["fit", bundled("2d/gingerbread_cage.txt"), "--steps", "3", "--batch", "300",
                             "-o", out], capsys)
    assert rc == 0 and "3 steps" in stdout and "stopped by the step count" in stdout


def test_cli_fit_help_states_the_plateau_rule(capsys):
    from vbc.training.presets import PRESETS

    with pytest.raises(SystemExit):
        run_cli(["fit", "--help"], capsys)
    text = " ".join(capsys.readouterr().out.split())
    tc = PRESETS["fast"].train2d
    assert tc.stop == "plateau" and f"{100 * tc.plateau_tol:g}%" in text and f"last {tc.plateau_window} steps" in text
    assert not math.isnan(tc.plateau_tol)
