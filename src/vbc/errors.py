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
    template : str or None
        The message with ``{first}`` where it lists the first ten indices (made by
        :meth:`listing`), so that :meth:`shifted` can renumber them; None for a plain message.
    """

    FIRST = "{first}"

    def __init__(self, message: str, indices=None, template: str | None = None):
        super().__init__(message)
        self.indices = indices
        self.template = template

    @classmethod
    def listing(cls, template: str, indices) -> OutsideError:
        """The error whose message is ``template`` with :data:`FIRST` replaced by the first ten
        ``indices`` as a list (``[3, 7]``)."""
        import numpy as np

        idx = np.asarray(indices).ravel()
        return cls(template.replace(cls.FIRST, str(idx[:10].tolist())), idx, template)

    def prefixed(self, prefix: str) -> OutsideError:
        """The same error with ``prefix`` before its message."""
        if self.template is None:
            return OutsideError(prefix + str(self), self.indices)
        return OutsideError.listing(prefix + self.template, self.indices)

    def shifted(self, start: int, stop: int) -> OutsideError:
        """The error of a method called on the points X[start:stop], renumbered as indices in X
        (``among points start-(stop-1): ...``). A plain message cannot be renumbered, so it says
        where its own indices count from."""
        import numpy as np

        new = np.asarray(self.indices).ravel() + start
        where = f"among points {start}-{stop - 1}"
        if self.template is None:
            return OutsideError(f"{where} (the indices below count from point {start}): {self}", new)
        return OutsideError.listing(f"{where}: {self.template}", new)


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
