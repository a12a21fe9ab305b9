"""The optimizer loop every fit and fine-tuning uses (Adam, step-decayed rate, best-state keeping).

:class:`AdamLoop` is set up once with the parameters, the schedule and an ``evaluate`` function,
then runs steps of a loss closure. **Best-state rule** (the same for every caller): at the
*checkpoints* - the start (step 0), every ``eval_every`` steps and the last step - the loop calls
``evaluate()``, a deterministic measure of the current parameters (the same samples, directions
and formula at every checkpoint, never the noisy training batch); the parameters with the lowest
value are the ones kept; parameters that are not finite are never kept, and stop the loop.
Ctrl-C (KeyboardInterrupt) stops the loop, checks the parameters of the last step taken as one more
checkpoint, and keeps the best too, so the
reported ``best_loss`` is always the value of the parameters actually returned, and ``best_step``
the step they come from.

:func:`flush_denormal` is the context manager the loops run in: Adam on rarely hit hash entries
slows ~10x with denormal floats, and the caller's mode is restored on exit.
"""
from __future__ import annotations

import math
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field

import torch

from ..errors import VBCError, VBCWarning, is_interrupt

EMA_KEEP, EMA_NEW = 0.95, 0.05
"""Smoothing of the displayed / reported training loss: ema = 0.95 ema + 0.05 loss."""


def adam(params, lr: float) -> torch.optim.Adam:
    """``torch.optim.Adam`` with ``fused=True`` when the build supports it (CPU and CUDA in torch
    >= 2.4: one pass over each parameter instead of a chain of elementwise ops; 2.6-3x faster
    on the hash table's 0.5M entries, bench/bench_kernels.md), plain Adam otherwise."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


def flush_denormal_enabled() -> bool:
    """Whether this thread flushes denormal floats to zero (torch has no getter: a denormal
    float32 times 1 is 0 exactly when flushing is on)."""
    return bool((torch.tensor([1e-39], dtype=torch.float32) * 1.0 == 0).item())


@contextmanager
def flush_denormal():
    """Flush denormals to zero inside the block (where the CPU supports it); restore the
    caller's mode on exit, also on an exception."""
    before = flush_denormal_enabled()
    supported = torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if supported:
            torch.set_flush_denormal(before)


@dataclass
class LoopReport:
    """What :meth:`AdamLoop.run` did."""

    steps_done: int
    """Optimizer steps taken (fewer than asked after Ctrl-C)."""
    best_step: int
    """Step whose parameters were kept (0: the starting parameters)."""
    best_loss: float
    """``evaluate()`` of the kept parameters."""
    stopped_by: str
    """'steps' (all steps ran), 'plateau' (the ``stop`` rule fired), 'max_steps' (a loop with a
    ``stop`` rule ran all its steps without it firing), 'interrupt' (Ctrl-C) or 'diverged' (the
    parameters became NaN or infinite: the loop stopped at that checkpoint and kept the best
    finite one)."""
    train_loss: float
    """Moving average of the training loss at the last step taken (nan if none)."""
    seconds: float
    history: list = field(default_factory=list)
    """(step, evaluate()) at every checkpoint reached."""

    @property
    def interrupted(self) -> bool:
        return self.stopped_by == "interrupt"


def warmup_cosine(steps: int, warmup: int = 0, final: float = 0.0):
    """Learning-rate factor for :class:`AdamLoop`: linear from 1/warmup to 1 over the first
    ``warmup`` steps, then a half cosine from 1 down to ``final`` at step ``steps``."""
    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        t = min(1.0, (step - warmup) / max(1, steps - warmup))
        return final + (1 - final) * 0.5 * (1 + math.cos(math.pi * t))
    return factor


@dataclass(frozen=True)
class PlateauRule:
    """Stop rule for :class:`AdamLoop` on its checkpoint values (deterministic, lower is better).

    At a checkpoint of step s >= ``min_steps``: stop when the best value so far is less than
    ``tol`` (relative) below the best value at or before step s - ``window``, i.e. the last
    ``window`` steps improved the kept model by less than ``100 tol`` %."""

    window: int
    tol: float
    min_steps: int

    def __call__(self, history: list) -> bool:
        step = history[-1][0]
        if step < max(self.min_steps, self.window):
            return False
        before = [v for s, v in history if s <= step - self.window]
        if not before:
            return False
        old, now = min(before), min(v for _, v in history)
        return not (old - now > self.tol * abs(old))


class AdamLoop:
    """Adam over ``params`` for ``steps`` steps with a step-decayed learning rate.

    Parameters
    ----------
    params : iterable of tensors, or of param-group dicts (each may carry its own ``lr``)
        What is optimized, and what is saved and restored as "the best state".
    lr : float
        Learning rate (of groups without their own).
    steps : int
        Steps to run.
    evaluate : () -> float
        The deterministic measure of the current parameters used at checkpoints (see the module
        docstring); called without gradients.
    eval_every : int
        Checkpoint period.
    lr_decay, decay_every : float, int
        Multiply every rate by ``lr_decay`` every ``decay_every`` steps.
    desc : str
        Progress bar label (stderr).
    quiet : bool
        No progress bar.
    after_step : (step) -> None, optional
        Called after each optimizer step, before the checkpoint (e.g. ARAP's rotation refits).
    callback : (step, loss) -> None, optional
        Called at the end of each step with its training loss; may raise KeyboardInterrupt.
    schedule : (step) -> float, optional
        Learning-rate factor of step ``step`` (0-based: the factor the first step uses is
        ``schedule(0)``); replaces the step decay when given (see :func:`warmup_cosine`).
    stop : (history) -> bool, optional
        Called after every checkpoint with the (step, evaluate()) list so far; True stops the loop
        ('plateau'). With a rule, running all ``steps`` reports 'max_steps' (see :class:`PlateauRule`).
    """

    def __init__(self, params, lr: float, steps: int, evaluate, eval_every: int, lr_decay: float = 1.0,
                 decay_every: int = 1, desc: str = "optimize", quiet: bool = True, after_step=None,
                 callback=None, schedule=None, stop=None, hint: str = "lr"):
        self.opt = adam(params, lr)
        self.hint = hint  # what to lower when the run diverges (the settings' names, API and CLI)
        if schedule is None:
            self.sched = torch.optim.lr_scheduler.StepLR(self.opt, step_size=max(1, decay_every), gamma=lr_decay)
        else:
            self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, schedule)
        self.params = [p for g in self.opt.param_groups for p in g["params"]]
        self.steps, self.evaluate, self.eval_every = steps, evaluate, max(1, eval_every)
        self.desc, self.quiet = desc, quiet
        self.after_step, self.callback, self.stop = after_step, callback, stop

    @torch.no_grad()
    def _finite(self) -> bool:
        return all(bool(torch.isfinite(p).all()) for p in self.params)

    def _snapshot(self) -> list[torch.Tensor]:
        return [p.detach().clone() for p in self.params]

    @torch.no_grad()
    def _restore(self, state: list[torch.Tensor]) -> None:
        for p, s in zip(self.params, state):
            p.copy_(s)

    def run(self, loss_fn) -> LoopReport:
        """Run the steps; ``loss_fn(step) -> scalar tensor`` (step = 1..steps) builds the loss.

        On return the parameters are those of the best checkpoint (see the module docstring)."""
        from tqdm.auto import tqdm

        t0 = time.perf_counter()
        bar = tqdm(total=self.steps, desc=self.desc, disable=self.quiet or not sys.stderr.isatty(), file=sys.stderr,
                   dynamic_ncols=True, leave=False)  # a log file gets no carriage-return redraws
        best_loss, best_step, best_state = math.inf, 0, None
        history, done, ema = [], 0, None
        stopped_by = "steps" if self.stop is None else "max_steps"

        def checkpoint(step: int) -> bool:
            """Evaluate and maybe keep the current parameters; False if they are not finite (then
            they are never kept, whatever ``evaluate`` says of them)."""
            nonlocal best_loss, best_step, best_state
            finite = self._finite()
            with torch.no_grad():
                value = float(self.evaluate()) if finite else math.inf
            history.append((step, value))
            if best_state is None or (finite and value < best_loss):
                best_loss, best_step, best_state = value, step, self._snapshot()
            bar.set_postfix(best=f"{best_loss:.4g}", refresh=False)
            return finite

        try:
            checkpoint(0)
            for step in range(1, self.steps + 1):
                loss = loss_fn(step)
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                self.opt.step()
                self.sched.step()
                done = step
                if self.after_step is not None:
                    self.after_step(step)
                lv = float(loss.detach())
                ema = lv if ema is None else EMA_KEEP * ema + EMA_NEW * lv
                plateau = False
                if step % self.eval_every == 0 or step == self.steps:
                    if not checkpoint(step):
                        stopped_by = "diverged"
                        break
                    plateau = step < self.steps and self.stop is not None and bool(self.stop(history))
                if self.callback is not None:
                    self.callback(step, lv)
                if step % 10 == 0:
                    bar.set_postfix(loss=f"{ema:.4g}", best=f"{best_loss:.4g}", refresh=False)
                bar.update(1)
                if plateau:
                    stopped_by = "plateau"
                    break
        except (KeyboardInterrupt, SystemError) as e:  # SystemError: Ctrl-C inside a numba kernel
            if not is_interrupt(e):
                raise
            stopped_by = "interrupt"
            if history and done > history[-1][0]:  # the steps since the last checkpoint count too
                try:
                    checkpoint(done)
                except (KeyboardInterrupt, SystemError) as e2:  # a second Ctrl-C: keep what the checkpoints kept
                    if not is_interrupt(e2):
                        raise
        finally:
            bar.close()
        if best_state is not None:
            self._restore(best_state)
        else:  # interrupted during the first evaluation: the parameters are untouched
            best_loss = math.nan
        if stopped_by == "diverged":  # said here, once, for the API and the CLI alike
            if best_step == 0:
                raise VBCError(f"training diverged: the parameters became NaN or infinite by step {done} and no "
                               f"checkpoint improved on the start; lower {self.hint}")
            warnings.warn(VBCWarning(f"training diverged at step {done} (NaN or infinite parameters); kept the "
                                     f"parameters of step {best_step}, the best finite checkpoint; a lower "
                                     f"{self.hint} may do better"), stacklevel=2)
        return LoopReport(steps_done=done, best_step=best_step, best_loss=best_loss, stopped_by=stopped_by,
                          train_loss=math.nan if ema is None else ema, seconds=time.perf_counter() - t0,
                          history=history)
