"""Named presets: one table of frozen dataclasses, looked up by name.

A preset fixes the field's architecture, the fit's settings in 2D and 3D and the ARAP fine-tuning
settings for models fit with it. ``vbc fit --help`` and ``vbc finetune --help`` read their
defaults from :data:`PRESETS`.

- ``paper``: Table 1 and §6.1 exactly (16 x 4 hash grid with 2^19 entries, 5 x 256 MLP, dense head;
  the paper's ARAP fine-tuning).
- ``quality``: the ``fast`` field and stop rule with the batch/step trade-off (a third of the
  batch, three times the steps of every part of the rule) and, in 3D, M_p = 480 simplices per
  vertex: about 3x the time of ``fast`` on the horse, for lower energies where the default's
  simplices limit the field (the armadillo: sampled TV 1.247x -> 1.002x LBC's, Dirichlet 1.584x
  -> 0.875x harmonic's; both pass 1.02x in less time than LBC needs; bench/bench_convergence.md).
- ``warm``: in 2D, a harmonic warm start (300 regression steps of 1,000 samples) and then a fixed
  130 steps of 8,000 samples at three times the ``fast`` rate. Made for the Dirichlet energy, in
  about LBC's set-up time: woody 1.026x harmonic coordinates' Dirichlet energy in 1.02x LBC's
  time, gecko 1.024x in 1.09x (medians of five repeats, bench/bench_levers_2d_recipe.md; on the
  ruler before it had a stream of its own, which read VBC low, 1.015 / 1.013 in 0.97x), where
  ``fast`` ends lower (1.00x) in 3.2-3.6x LBC's time (bench/bench_convergence.md). With TV it
  stops short of ``fast``. In 3D it is ``fast`` (not measured there).
- ``fast`` (the default), each choice measured with the ruler used for every method (vbc.metrics:
  P1 on a fine reference mesh; woody, 2000 steps; bench/fit_sweep.md, previous default TV 8.39):

  - one random finite-difference direction per sample: 2 field evaluations (and the centre for
    samples within h of the boundary) instead of 2d (+ centre), and lower TV than all-axes
    differences (7.90 vs 8.88 at h = 0.025);
  - a finer spacing h: a central difference at spacing h cannot see detail finer than h, which the
    optimizer then leaves rough (TV 7.90 / 7.20 / 7.06 / 7.07 at h = 0.025 / 0.01 / 0.005 /
    0.0025; Dirichlet 56.5 / - / 34.8 / 33.0);
  - a hash grid that stops at resolution 64 (8 levels): finer levels only add detail below h
    (TV 7.51 with 16 levels up to 2048 at h = 0.01, 7.20 with 8 up to 64);
  - a smoothing radius r ten times below the paper's: samples within r of the cage boundary are
    dropped, so that band is never trained and the random field there holds most of the excess
    energy (woody Dirichlet 33.0, 12.5 of it within 0.005 of the boundary; with r = 5e-4: 26.0,
    of it 3.65; harmonic coordinates: 24.19). The indicator's logistic is r / delta wide, so the
    smaller r costs nothing elsewhere;
  - time to quality (bench/bench_convergence.md): a 10x rate (1e-2 2D, 5e-3 3D) with 50 warm-up
    steps and a cosine decay to 1% over at most 1,200 (2D) / 1,500 (3D) steps, stopped earlier by
    the plateau rule (the kept energy improved by < 0.5% over the last 300 steps, not before step
    400), replaces a constant 1e-3 / 5e-4 for a fixed 2,000 / 3,000 steps (sampled-ruler TV: woody
    6.61 after 1,150 steps, gecko 6.70 after 1,050, against 6.79 / 6.79 after 2,000 in
    bench/bench_baselines.md, a separate run);
  - a pool of 300,000 samples instead of 100,000: the field overfits the pool's recurring stencils
    (after the default fit with 100,000, fresh samples' energy was 1.9-8.4% (TV) and 5.2-29%
    (Dirichlet) above the pool's own); with 300,000 the ruler's energies are 0.5-3.4% (TV) and
    0.9-10.8% (Dirichlet) lower, at 0.95-1.5x the time per step (more stencils to locate, most in
    3D; bench/bench_pool.md, woody, gecko, horse, armadillo);
  - ARAP fine-tuning: the paper's rates are for its 5 x 256 MLP and 2^19 table; on this field they
    left the armadillo's ARAP energy above MVC's on every deformed cage. A 30x network rate,
    rotations reset to their best fit every 25 steps and three times the steps reach below MVC
    (bench/finetune_sweep.md, bench/bench_arap.md), and 4,096 vertices per step instead of 1,024:
    after the flat-part rule the armadillo's cage 9 ended above MVC with 1,024 (3.65e-6 against
    3.26e-6), with 4,096 below it (2.93e-6) at 1.6x the time; more steps did not (3.60e-6 with
    6,000; bench/finetune_sweep_hard.md).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from ..errors import VBCError
from ..field.config import FieldConfig
from .config import ArapConfig, TrainConfig


@dataclass(frozen=True)
class Preset:
    """A named set of settings (see the module docstring for each preset's reasons)."""

    name: str
    """Key in :data:`PRESETS`; stored in a fitted model's ``meta['preset']``."""
    summary: str
    """One line for ``--help``."""
    field: FieldConfig
    """Architecture of the neural field."""
    train2d: TrainConfig
    """Fit settings for 2D cages."""
    train3d: TrainConfig
    """Fit settings for 3D cages."""
    arap: ArapConfig
    """ARAP fine-tuning settings for models fit with this preset."""
    max_per_vertex3d: int | None = None
    """M_p of the virtual simplices of 3D cages (None: the paper's 80); 2D keeps the paper's 28
    (twice as many changed woody's and gecko's TV by < 1%, bench/bench_floor_2d.md)."""

    def train(self, dim: int) -> TrainConfig:
        """The fit settings for a ``dim``-dimensional cage."""
        return self.train2d if dim == 2 else self.train3d

    def max_per_vertex(self, dim: int) -> int | None:
        """M_p of the simplices this preset builds (None: the paper's Table 1 value)."""
        return self.max_per_vertex3d if dim == 3 else None


_FAST_STOP = dict(schedule="cosine", warmup=50, lr_final=0.01, stop="plateau", plateau_window=300,
                  plateau_tol=0.005, min_steps=400)
"""The default preset's rate schedule and stop rule (bench/bench_convergence.md)."""

_FAST_FIELD = FieldConfig(levels=8, features=2, log2_table=15, max_resolution=64, hidden=64, layers=2, head="sparse")
_FAST_POOL = 300_000
"""Samples in the default fit's pool (bench/bench_pool.md: 100,000 before)."""
_FAST_2D = TrainConfig(steps=1200, batch=3000, pool=_FAST_POOL, lr=1e-2, delta=3000.0, r=5e-4, h=2.5e-3, fd="random",
                       **_FAST_STOP)
_FAST_3D = TrainConfig(steps=1500, batch=2000, pool=_FAST_POOL, lr=5e-3, delta=1000.0, r=8e-4, h=5e-3, fd="random",
                       **_FAST_STOP)
_FAST_ARAP = ArapConfig(steps=3600, batch=4096, lr_net=3e-2, decay_every=450, refit_every=25)


_WARM_2D = replace(_FAST_2D, warm_start="harmonic", warm_steps=300, warm_batch=1000, steps=130, batch=8000,
                   lr=3 * _FAST_2D.lr, warmup=130 // 8, stop="fixed")
"""The nearest 2D Dirichlet recipe of bench/bench_levers_2d_recipe.md, as a preset."""


def _longer(tc: TrainConfig, batch: int) -> TrainConfig:
    """The batch/step trade-off of the 'quality' preset: a smaller batch, and the step counts of
    the stop rule (most steps, window, minimum, warm-up, checkpoint period) three times longer."""
    return replace(tc, batch=batch, steps=3 * tc.steps, plateau_window=3 * tc.plateau_window,
                   min_steps=3 * tc.min_steps, warmup=3 * tc.warmup, eval_every=3 * tc.eval_every)


PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset(name="fast", summary="small field, random-direction differences, finer h (bench/fit_sweep.md)",
           field=_FAST_FIELD, train2d=_FAST_2D, train3d=_FAST_3D, arap=_FAST_ARAP),
    Preset(name="quality", summary="the fast field, 3x the steps at a third of the batch, 480 simplices per vertex "
                                   "in 3D (bench/bench_convergence.md)",
           field=_FAST_FIELD, train2d=_longer(_FAST_2D, 1000), train3d=_longer(_FAST_3D, 700), arap=_FAST_ARAP,
           max_per_vertex3d=480),
    Preset(name="warm", summary="2D: harmonic warm start, then 130 steps of 8,000 samples at 3x the rate, for "
                                "Dirichlet (bench/bench_levers_2d_recipe.md); 3D: as fast",
           field=_FAST_FIELD, train2d=_WARM_2D, train3d=_FAST_3D, arap=_FAST_ARAP),
    Preset(name="paper", summary="Table 1 of the paper and its 5 x 256 network",
           field=FieldConfig(levels=16, features=4, log2_table=19, hidden=256, layers=5, head="dense"),
           train2d=TrainConfig(steps=2000, batch=3000, lr=1e-3, delta=3000.0, r=5e-3),
           train3d=TrainConfig(steps=3000, batch=2000, lr=5e-4, delta=1000.0, r=8e-3),
           arap=ArapConfig()),
)}

DEFAULT_PRESET = "fast"


def get_preset(preset: str | Preset) -> Preset:
    """The preset named ``preset`` (a :class:`Preset` is returned as is)."""
    if isinstance(preset, Preset):
        return preset
    if not isinstance(preset, str) or preset not in PRESETS:
        raise VBCError(f"unknown preset {preset!r}; use one of {', '.join(PRESETS)}")
    return PRESETS[preset]


def preset_of_model(meta: dict) -> Preset:
    """The preset a model was fit with (``meta['preset']``); the default for unknown names."""
    return PRESETS.get(meta.get("preset"), PRESETS[DEFAULT_PRESET])


def describe_default(setting: str, part: str = "train") -> str:
    """Each preset's value of one setting, for ``--help``: e.g. ``describe_default('steps')`` ->
    "fast: 2000 (2D), 3000 (3D); paper: 2000 (2D), 3000 (3D)"; one value if all agree.
    ``part``: 'train' (the fit) or 'arap' (ARAP fine-tuning)."""
    out = {}
    for p in PRESETS.values():
        if part == "arap":
            out[p.name] = f"{getattr(p.arap, setting):g}"
            continue
        v2, v3 = getattr(p.train2d, setting), getattr(p.train3d, setting)
        out[p.name] = f"{v2:g}" if v2 == v3 else f"{v2:g} (2D), {v3:g} (3D)"
    if len(set(out.values())) == 1:
        return next(iter(out.values()))
    return "; ".join(f"{k}: {v}" for k, v in out.items())


def describe_stop(preset: str = DEFAULT_PRESET) -> str:
    """The stop rule of a preset's fit, for ``--help`` (argparse-escaped): e.g. "fast: at most
    2000 (2D) / 3000 (3D) steps, stop once the kept energy improved by less than 0.5%% over the
    last 500 steps (not before step 500)"."""
    p = PRESETS[preset]
    a, b = p.train2d, p.train3d
    most = f"{a.steps}" if a.steps == b.steps else f"{a.steps} (2D) / {b.steps} (3D)"
    if a.stop != "plateau":
        return f"{preset}: {most} steps"
    return (f"{preset}: at most {most} steps, stop once the kept energy improved by less than "
            f"{100 * a.plateau_tol:g}%% over the last {a.plateau_window} steps (not before step {a.min_steps})")
