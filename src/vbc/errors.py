"""Errors raised on bad input.

Every error a user can cause is a :class:`VBCError` (a ``ValueError``) whose message is one line
saying what is wrong and how to fix it. The CLI prints that line and exits with code 2.
"""
from __future__ import annotations


class VBCWarning(UserWarning):
    """Input that was accepted after a change the user should know about (one line, e.g. a
    repeated closing vertex dropped). The CLI prints it as ``vbc: warning: ...``."""


class VBCError(ValueError):
    """Bad input: an unreadable file, an invalid cage, points outside the cage, ..."""


class CageError(VBCError):
    """The cage is not a simple polygon / closed manifold triangle mesh."""


class MeshError(VBCError):
    """An interior mesh or points file cannot be used."""


class OutsideError(VBCError):
    """Query points lie outside the cage.

    Attributes
    ----------
    indices : (n,) int numpy array
        Indices of the offending points.
    """

    def __init__(self, message: str, indices=None):
        super().__init__(message)
        self.indices = indices


class ModelFileError(VBCError):
    """A model or binding file is corrupt, foreign or from a newer version."""


def is_interrupt(e: BaseException) -> bool:
    """``e`` is a KeyboardInterrupt, or was raised from one: numba's dispatcher turns a Ctrl-C
    that arrives while a compiled kernel runs into "SystemError: ... returned a result with an
    exception set", with the KeyboardInterrupt as its context."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
