"""The coordinate methods by name: one table that every command and figure reads.

``METHODS`` maps a name to a :class:`Method`: how to build it for a cage (classical methods:
``mvc``, ``harmonic``, ``lbc``) or how to load it from a file (``vbc``: a trained model), and which
cages it supports. Every method gives a :class:`vbc.coordinates.CoordinateFunction`.

Plug-ins and tests add methods with :func:`register` (or, scoped, ``monkeypatch.setitem(METHODS,
name, Method(...))``).

Examples
--------
>>> from vbc.registry import build_method
>>> coords = build_method("harmonic", cage, h=0.05)   # doctest: +SKIP
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import VBCError

if TYPE_CHECKING:  # the CLI reads this table at start-up: keep its imports light
    from .coordinates import CoordinateFunction
    from .geometry.cage import Cage


@dataclass(frozen=True)
class Method:
    """One coordinate method.

    Attributes
    ----------
    name : str
        The name on the command line (``--coords NAME``).
    build : callable, optional
        ``build(cage, **options) -> CoordinateFunction`` for methods computed from the cage alone;
        None for methods that need a trained file (``load``).
    load : callable, optional
        ``load(path, device) -> CoordinateFunction`` for methods stored in a file.
    dims : tuple of int
        Cage dimensions supported (2: polygons with holes and islands, 3: triangle meshes).
    domains3d : tuple of str
        3D cage kinds supported: 'closed-mesh', 'winding' (open or unclean meshes), 'hull'
        (point clouds), 'mesh' (a separate domain mesh, ``--domain MESH``).
    options : tuple of str
        Keyword options ``build`` takes (e.g. ``h``, ``mesh``); other options are not passed.
    summary : str
        One line for help texts.
    outside : bool
        Defined outside the cage too (``bind(..., outside="allow")`` gives it meaning): true for
        the classical methods; false for VBC, whose coordinates exist only in its simplices.
    """

    name: str
    build: Callable[..., CoordinateFunction] | None = None
    load: Callable[..., CoordinateFunction] | None = None
    dims: tuple[int, ...] = (2, 3)
    options: tuple[str, ...] = ()
    summary: str = ""
    domains3d: tuple[str, ...] = ("closed-mesh", "winding", "hull")
    """3D cage kinds (``Cage.domain``) the method is defined on."""
    outside: bool = True


def _mvc(cage, **kw):
    from .baselines.mvc import MeanValueCoordinates

    return MeanValueCoordinates(cage, **kw)


def _harmonic(cage, **kw):
    from .baselines.harmonic import HarmonicCoordinates

    return HarmonicCoordinates(cage, **kw)


def _lbc(cage, **kw):
    from .baselines.lbc import LocalBarycentricCoordinates

    return LocalBarycentricCoordinates(cage, **kw)


def _vbc(path, device="cpu"):
    from .field.model import load_model

    return load_model(path, device=device)


METHODS: dict[str, Method] = {
    # Ju et al.'s 3D MVC needs a closed, consistently oriented surface; harmonic / LBC run on a
    # tetrahedralization of the domain (TetGen for clean closed cages, a winding-number-carved
    # Delaunay mesh for the others, see vbc.baselines.meshing). None of them is built for a separate
    # domain mesh (--domain MESH): their boundary conditions live on cage faces, and a domain
    # mesh's boundary is not made of them (VBC needs only simplices of cage vertices inside it)
    "mvc": Method("mvc", build=_mvc, summary="mean value coordinates (closed form; negative in concave cages)",
                  domains3d=("closed-mesh",)),
    "harmonic": Method("harmonic", build=_harmonic, options=("h", "mesh"),
                       domains3d=("closed-mesh", "winding", "hull"),
                       summary="harmonic coordinates (Laplace equation on an interior mesh)"),
    "lbc": Method("lbc", build=_lbc, options=("h", "mesh"), domains3d=("closed-mesh", "winding", "hull"),
                  summary="local barycentric coordinates (minimal total variation on an interior mesh)"),
    "vbc": Method("vbc", load=_vbc, domains3d=("closed-mesh", "winding", "hull", "mesh"), outside=False,
                  summary="variational barycentric coordinates: a model file from 'vbc fit'"),
}


def register(method: Method) -> Method:
    """Add (or replace) a method in :data:`METHODS`; returns it."""
    if method.build is None and method.load is None:
        raise VBCError(f"method {method.name!r} needs a build or a load function")
    METHODS[method.name] = method
    return method


def method_names() -> list[str]:
    """Names of the methods built from a cage alone (``--coords`` choices), sorted."""
    return sorted(n for n, m in METHODS.items() if m.build is not None)


def get_method(name: str, flag: str = "--coords") -> Method:
    """The :class:`Method` called ``name`` (case-insensitive), or a :class:`VBCError` listing the
    known names (its message begins with ``flag``, the command-line option that gave the name)."""
    m = METHODS.get(str(name).strip().lower())
    if m is None:
        raise VBCError(f"{flag} {name}: unknown coordinate method; choose from {', '.join(method_names())}")
    return m


def defined_outside(coords) -> bool:
    """Whether ``coords`` (a CoordinateFunction) has coordinates outside its cage: its method's
    :attr:`Method.outside`, by its ``name``; True for a method not in the table."""
    m = METHODS.get(str(getattr(coords, "name", "")).strip().lower())
    return True if m is None else m.outside


def parse_method_names(spec: str | Sequence[str] | None, flag: str = "--coords") -> list[str]:
    """``"mvc,harmonic"`` or ``["mvc", "lbc"]`` -> ``["mvc", "harmonic"]`` (checked, no repeats).

    ``flag`` is the command-line option the names came from; error messages begin with it."""
    if not spec:
        return []
    items = [spec] if isinstance(spec, str) else list(spec)
    names: list[str] = []
    for item in items:
        for n in item.split(","):
            n = n.strip().lower()
            if n and n not in names:
                if get_method(n, flag).build is None:
                    raise VBCError(f"{flag} {n}: needs a trained model file, not a name; "
                                   f"choose from {', '.join(method_names())}")
                names.append(n)
    if not names:
        raise VBCError(f"{flag} {','.join(items)!r} names no method; choose from {', '.join(method_names())}")
    return names


def build_method(name: str, cage: Cage, flag: str = "--coords", **options) -> CoordinateFunction:
    """Build the method ``name`` for ``cage``.

    ``options`` (e.g. ``h=0.05``, ``mesh=InteriorMesh``) are passed if the method takes them and
    they are not None; a method that does not take an option ignores it. ``flag`` is the
    command-line option that named the method; error messages begin with it.
    """
    m = get_method(name, flag)
    from .geometry.cage import Cage

    if not isinstance(cage, Cage):
        raise VBCError(f"build_method needs a Cage (vbc.read_cage(path) or vbc.make_cage(V, F)), "
                       f"got {type(cage).__name__}")
    if m.build is None:
        raise VBCError(f"{name}: needs a trained model file (run 'vbc fit'); it cannot be built from a cage")
    if cage.dim not in m.dims:
        raise VBCError(f"{flag} {name}: supports {' and '.join(f'{d}D' for d in m.dims)} cages, "
                       f"not this {cage.dim}D one")
    if cage.dim == 3 and cage.domain not in m.domains3d:
        ok = sorted(n for n, x in METHODS.items() if 3 in x.dims and cage.domain in x.domains3d)
        what = {"winding": "an open or unclean mesh", "hull": "a point cloud's convex hull",
                "mesh": "the inside of a separate domain mesh"}.get(cage.domain, "this cage kind")
        raise VBCError(f"{flag} {name}: not defined on a {cage.domain!r} 3D domain ({what}); methods for "
                       f"this cage: {', '.join(ok)}")
    kw = {k: v for k, v in options.items() if k in m.options and v is not None}
    return m.build(cage, **kw)


def load_method(path, name: str = "vbc", device="cpu") -> CoordinateFunction:
    """Load a stored coordinate method (default: a VBC model file)."""
    m = get_method(name)
    if m.load is None:
        raise VBCError(f"{name}: is built from a cage, not loaded from a file")
    return m.load(path, device=device)


def check_same_cage(coords: CoordinateFunction, cage: Cage, what) -> None:
    """Refuse a loaded method whose cage is not ``cage`` (vertex count, dimension, positions)."""
    c = coords.cage
    if c.n_vertices != cage.n_vertices or c.dim != cage.dim or not np.allclose(
            c.V, cage.V, rtol=1e-6, atol=1e-9 * float(np.ptp(cage.V))):
        raise VBCError(f"{what}: the model was trained on another cage ({c.n_vertices} vertices, {c.dim}D) "
                       f"than the one given ({cage.n_vertices} vertices, {cage.dim}D); pass the model's own cage")


def resolve_methods(models: Sequence = (), names: Sequence[str] = (), cage_path=None,
                    cage: Cage | None = None) -> tuple[Cage, list[CoordinateFunction]]:
    """The cage and the coordinate methods asked for on a command line.

    Parameters
    ----------
    models : sequence of paths
        VBC model files, each carrying its own cage.
    names : sequence of str
        Names of methods built from the cage (``mvc``, ``harmonic``, ``lbc``, ...).
    cage_path : path, optional
        The cage file; needed when no model is given.
    cage : Cage, optional
        An already-read cage (instead of ``cage_path``).

    Returns
    -------
    cage : Cage
    methods : list of CoordinateFunction, models first, in the order given.
    """
    from .geometry.io import read_cage

    loaded = [load_method(m) for m in models]
    if cage is None and cage_path is not None:
        cage = read_cage(cage_path)
    if cage is None:
        if not loaded and names:
            raise VBCError(f"--coords {','.join(names)}: needs the cage; add --cage CAGE (or pass a MODEL "
                           "file, whose cage is used)")
        if not loaded:
            raise VBCError("no coordinates given; pass a MODEL file or --coords mvc|harmonic|lbc --cage CAGE")
        cage = loaded[0].cage
    for m, path in zip(loaded, models):
        check_same_cage(m, cage, path)
    methods = loaded + [build_method(n, cage) for n in names]
    if not methods:
        raise VBCError("no coordinates given; pass a MODEL file or --coords mvc|harmonic|lbc")
    return cage, methods
