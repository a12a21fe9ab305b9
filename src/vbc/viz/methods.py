"""Coordinate methods for figures and the viewer: by name (mvc, harmonic, lbc) or from model files.

Every method is a :class:`vbc.coordinates.CoordinateFunction`. The classical ones come from
:mod:`vbc.baselines` and VBC models from :func:`vbc.field.model.load_model`, both imported lazily.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence

import numpy as np

from ..coordinates import CoordinateFunction
from ..errors import VBCError
from ..geometry.cage import Cage

# name -> (module, class); each class is constructed as ``cls(cage)``; looked up in
# ``vbc.baselines`` first, then in the module named here
BASELINES: dict[str, tuple[str, str]] = {
    "mvc": ("vbc.baselines.mvc", "MeanValueCoordinates"),
    "harmonic": ("vbc.baselines.harmonic", "HarmonicCoordinates"),
    "lbc": ("vbc.baselines.lbc", "LocalBarycentricCoordinates"),
}

# name -> factory(cage) -> CoordinateFunction; overrides BASELINES (tests and plug-ins)
FACTORIES: dict[str, Callable[[Cage], CoordinateFunction]] = {}


def parse_method_names(spec: str | Sequence[str] | None) -> list[str]:
    """``"mvc,harmonic"`` or ``["mvc", "lbc"]`` -> ``["mvc", "harmonic"]`` (checked, no repeats)."""
    if not spec:
        return []
    items = [spec] if isinstance(spec, str) else list(spec)
    names: list[str] = []
    for item in items:
        for n in item.split(","):
            n = n.strip().lower()
            if not n:
                continue
            if n not in BASELINES and n not in FACTORIES:
                known = ", ".join(sorted(set(BASELINES) | set(FACTORIES)))
                raise VBCError(f"--coords {n}: unknown coordinate method; choose from {known}")
            if n not in names:
                names.append(n)
    return names


def make_method(name: str, cage: Cage) -> CoordinateFunction:
    """Construct the classical coordinate method ``name`` for ``cage``."""
    if name in FACTORIES:
        return FACTORIES[name](cage)
    mod_name, cls_name = BASELINES[name]
    cls, why = None, ""
    for mn in ("vbc.baselines", mod_name):
        try:
            cls = getattr(importlib.import_module(mn), cls_name, None)
        except ImportError as e:
            why = f" ({e})"
        if cls is not None:
            break
    if cls is None:
        raise VBCError(f"--coords {name}: {cls_name} is not available in this build of vbc{why}; "
                       "use another method or a trained model")
    return cls(cage)


def load_model_file(path) -> CoordinateFunction:
    """A trained VBC model file -> CoordinateFunction (imports the field package lazily)."""
    try:
        from ..field.model import load_model
    except ImportError as e:
        raise VBCError(f"{path}: cannot load VBC models in this build ({e}); use --coords mvc|harmonic|lbc")
    return load_model(path)


def resolve_methods(models: Sequence = (), names: Sequence[str] = (), cage_path=None,
                    cage: Cage | None = None) -> tuple[Cage, list[CoordinateFunction]]:
    """The cage and the coordinate methods asked for on a command line.

    Parameters
    ----------
    models : sequence of paths
        VBC model files, each carrying its own cage.
    names : sequence of str
        Classical method names (``mvc``, ``harmonic``, ``lbc``), built for the cage.
    cage_path : path, optional
        The cage file; needed when no model is given.
    cage : Cage, optional
        An already-read cage (instead of ``cage_path``).

    Returns
    -------
    cage : Cage
    methods : list of CoordinateFunction, models first, in the order given.
    """
    from ..geometry.io import read_cage

    loaded = [load_model_file(m) for m in models]
    if cage is None and cage_path is not None:
        cage = read_cage(cage_path)
    if cage is None:
        if not loaded:
            raise VBCError("no coordinates given; pass a MODEL file or --coords mvc|harmonic|lbc --cage CAGE")
        cage = loaded[0].cage
    for m, path in zip(loaded, models):
        if m.cage.n_vertices != cage.n_vertices or m.cage.dim != cage.dim or not np.allclose(
                m.cage.V, cage.V, rtol=1e-6, atol=1e-9 * float(np.ptp(cage.V))):
            raise VBCError(f"{path}: the model was trained on another cage than the one given; "
                           "drop --cage or pass the model's own cage")
    methods = loaded + [make_method(n, cage) for n in names]
    if not methods:
        raise VBCError("no coordinates given; pass a MODEL file or --coords mvc|harmonic|lbc")
    return cage, methods


def method_labels(methods: Sequence[CoordinateFunction]) -> list[str]:
    """Display names, made unique (``tv``, ``tv (2)``)."""
    out: list[str] = []
    for m in methods:
        base = str(getattr(m, "name", type(m).__name__)) or type(m).__name__
        label, k = base, 2
        while label in out:
            label, k = f"{base} ({k})", k + 1
        out.append(label)
    return out


def evaluate_checked(coords: CoordinateFunction, X: np.ndarray, what: str = "points",
                     tol: float = 1e-6) -> np.ndarray:
    """W = coords(X) (n, K) float64 after checking that X is inside and W is finite and well-shaped."""
    from ..coordinates import evaluate
    from ..errors import OutsideError

    try:
        W = np.asarray(evaluate(coords, X, outside="error", tol=tol), dtype=np.float64)
    except OutsideError as e:
        raise OutsideError(f"{what}: {e}", getattr(e, "indices", None))
    K = coords.cage.n_vertices
    if W.shape != (len(X), K):
        raise VBCError(f"{getattr(coords, 'name', 'coordinates')}: returned shape {W.shape}, "
                       f"expected ({len(X)}, {K})")
    if not np.isfinite(W).all():
        raise VBCError(f"{getattr(coords, 'name', 'coordinates')}: returned NaN/inf for some {what}; "
                       "check that they lie strictly inside the cage")
    return W
