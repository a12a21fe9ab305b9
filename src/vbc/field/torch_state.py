"""The torch settings vbc's networks are built and run under, whatever the caller's.

A caller may have set ``torch.set_default_dtype(torch.float64)`` or be inside ``torch.no_grad()``
or ``torch.inference_mode()``. Parameters made under a float64 default would not match the
float32 inputs, and a fit cannot take gradients with autograd turned off. So the public entry
points run under :func:`torch_defaults`, and the caller's settings come back on exit.
"""
from __future__ import annotations

import functools
from contextlib import contextmanager

import torch


@contextmanager
def torch_defaults(grad: bool = True):
    """float32 default dtype and (with ``grad``) autograd on, outside inference mode, inside the
    block; the caller's default dtype and grad mode are restored on exit, also on an exception."""
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    try:
        if grad:
            with torch.inference_mode(False), torch.enable_grad():
                yield
        else:
            yield
    finally:
        torch.set_default_dtype(before)


def with_torch_defaults(fn=None, *, grad: bool = True):
    """Decorator form of :func:`torch_defaults`."""
    if fn is None:
        return functools.partial(with_torch_defaults, grad=grad)

    @functools.wraps(fn)
    def wrapped(*a, **kw):
        with torch_defaults(grad):
            return fn(*a, **kw)
    return wrapped


def torch_device(device) -> torch.device:
    """``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"`` or a :class:`torch.device` -> a usable
    torch.device, else a :class:`vbc.errors.VBCError` saying what to use (vbc runs on the CPU and
    on CUDA GPUs only)."""
    from ..errors import VBCError

    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = device if isinstance(device, torch.device) else torch.device(str(device))
    except (RuntimeError, TypeError, ValueError):
        raise VBCError(f"unknown device {device!r}; use cpu, cuda, cuda:N or auto")
    if not isinstance(device, (str, torch.device)) or dev.type not in ("cpu", "cuda") \
            or (dev.type == "cpu" and dev.index not in (None, 0)):
        raise VBCError(f"unsupported device {device!r}; use cpu, cuda, cuda:N or auto")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise VBCError(f"device {device!r} was asked for but no CUDA GPU is available; use cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise VBCError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s); "
                           f"use cuda:0 .. cuda:{torch.cuda.device_count() - 1}")
    return dev
