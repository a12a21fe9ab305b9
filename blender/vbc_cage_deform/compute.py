"""Cage coordinates for the add-on: computed by vbc, in this Python or in another one.

Nothing here imports ``bpy``; vbc is imported only inside :func:`compute_in_process`. Blender's
own Python usually lacks vbc (it needs torch, numba, scipy), so :func:`compute_weights` can run
this same file as a script with a Python that has vbc (``python compute.py JOB.npz RESULT.npz``):
both routes run the same function, exchanging plain arrays in ``.npz`` files (no pickles).

Frames: classical methods (``mvc``, ``harmonic``) are computed in world space. A vbc model file
carries its own cage, so the Blender cage object must be that cage: its world, local, or local
Y-up (how Blender's OBJ importer turns a Y-up file) coordinates must match the model's cage; the
mesh is expressed in the matching frame before the coordinates are evaluated.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

import numpy as np

METHODS = ("mvc", "harmonic", "model")
NEGATIVE_TOL = 1e-9      # weights below -NEGATIVE_TOL count as negative
MATCH_TOL = 1e-4         # cage match for model files, relative to the cage's extent
# file (Y up, -Z forward) -> Blender (Z up): (x, y, z) -> (x, -z, y)
Y_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


class BindError(ValueError):
    """Bad input for binding; the message is one line saying what to do."""


# vbc's messages name its command-line flags; in Blender the same choices are the panel's
BLENDER_HINTS = (("bind with outside='allow' (--outside allow) to bind them anyway",
                  "set Outside vertices to Allow to bind them anyway"),
                 ("outside='allow' (--outside allow)", "Outside vertices: Allow"),
                 ("(--coords mvc, harmonic or lbc)", "(Mean value or Harmonic)"))


def blender_hint(msg: str) -> str:
    """A vbc error message with its command-line advice said in the panel's words."""
    for cli, ui in BLENDER_HINTS:
        msg = msg.replace(cli, ui)
    return msg


def _apply(T, P):
    return P @ T[:3, :3].T + T[:3, 3]


def cap_weights(indptr, indices, data, max_influences):
    """Keep the ``max_influences`` largest weights of each row and renormalize the row to sum 1.

    Returns the new (indptr, indices, data)."""
    if max_influences <= 0:
        return indptr, indices, data
    rows_i, rows_d, ptr = [], [], [0]
    for r in range(len(indptr) - 1):
        s, e = indptr[r], indptr[r + 1]
        idx, w = indices[s:e], data[s:e]
        if len(w) > max_influences:
            keep = np.sort(np.argsort(-w, kind="stable")[:max_influences])
            idx, w = idx[keep], w[keep]
        tot = w.sum()
        rows_i.append(idx)
        rows_d.append(w / tot if tot > 0 else w)
        ptr.append(ptr[-1] + len(w))
    return (np.asarray(ptr, np.int64), np.concatenate(rows_i).astype(np.int64),
            np.concatenate(rows_d).astype(np.float64))


def csr_matmul(indptr, indices, data, V):
    """``W @ V`` for W in CSR arrays (numpy only)."""
    rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    out = np.zeros((len(indptr) - 1, V.shape[1]))
    np.add.at(out, rows, data[:, None] * V[indices])
    return out


def compute_in_process(X, cage_V, cage_F, method, model_path="", frames=None, outside="error",
                       negative="error", max_influences=0):
    """Coordinates of the points X (n, 3, world) w.r.t. the cage (K, 3, world; F (m, 3)).

    Parameters
    ----------
    method : {"mvc", "harmonic", "model"}
        ``model``: a vbc model file (``model_path``) whose cage must be this cage in one of
        ``frames`` (name -> 4x4 frame-to-world matrix; default world only).
    outside : {"error", "allow"}
        Mesh vertices outside the cage: refuse, or bind them anyway.
    negative : {"error", "clamp"}
        Negative weights (MVC in concave cages): refuse (Blender's vertex groups hold 0..1) or set
        them to 0 and renormalize each row.
    max_influences : int
        Keep this many largest weights per vertex (renormalized); 0 keeps all non-zero ones.

    Returns
    -------
    indptr, indices, data : CSR arrays of W (n, K), rows summing to 1, weights in [0, 1]
    info : dict
        method, frame, n_points, n_cage, nnz, seconds, reproduction_error (max |W V - X| relative
        to the cage's extent, after capping / clamping).
    """
    import time

    from vbc.applications.binding import bind
    from vbc.errors import VBCError
    from vbc.geometry.cage import make_cage
    from vbc import registry

    import warnings

    from vbc.errors import VBCWarning

    t0 = time.perf_counter()
    X = np.asarray(X, np.float64)
    cage_V = np.asarray(cage_V, np.float64)
    if X.ndim != 2 or len(X) == 0:
        raise BindError("the mesh has no vertices to bind")
    frames = frames or {"world": np.eye(4)}
    caught = warnings.catch_warnings(record=True)  # vbc's warnings become the operator's
    seen = caught.__enter__()
    warnings.simplefilter("always", VBCWarning)
    try:
        if method == "model":
            if not model_path:
                raise BindError("method 'model' needs a vbc model file (from 'vbc fit')")
            if os.path.isdir(model_path):
                raise BindError(f"{model_path}: is a folder, not a vbc model file (from 'vbc fit')")
            coords = registry.load_method(model_path, "vbc")
            MV = coords.cage.V
            if MV.shape[1] != cage_V.shape[1]:
                raise BindError(f"{os.path.basename(model_path)}: a {MV.shape[1]}D model; a Blender cage needs a "
                                "3D one (fit it on a 3D cage)")
            ext = float(np.ptp(MV, axis=0).max())
            frame = None
            if MV.shape == cage_V.shape:
                for name, T in frames.items():
                    try:
                        Vf = _apply(np.linalg.inv(T), cage_V)
                    except np.linalg.LinAlgError:  # a frame with an axis scaled to 0 holds no cage
                        continue
                    if np.abs(Vf - MV).max() <= MATCH_TOL * ext:
                        frame = name
                        break
            if frame is None:
                raise BindError(f"{os.path.basename(model_path)}: the cage object is not the model's cage "
                                f"({len(cage_V)} vertices here, {len(MV)} in the model, or other positions); "
                                "import the model's cage file and bind to that object")
            Xf = _apply(np.linalg.inv(frames[frame]), X)
        elif method in ("mvc", "harmonic"):
            frame = "world"
            cage = make_cage(cage_V, np.asarray(cage_F, np.int64), name="blender cage")
            coords = registry.build_method(method, cage)
            Xf = X
        else:
            raise BindError(f"method {method!r}: use one of {', '.join(METHODS)}")
        b = bind(coords, Xf, outside=outside)
    except VBCError as e:
        raise BindError(blender_hint(str(e).splitlines()[0])) from None
    finally:
        caught.__exit__(None, None, None)
    notes = [blender_hint(str(w.message).splitlines()[0]) for w in seen if issubclass(w.category, VBCWarning)]
    W = b.W
    indptr, indices, data = W.indptr.astype(np.int64), W.indices.astype(np.int64), W.data.astype(np.float64)
    neg = data < -NEGATIVE_TOL
    if neg.any():
        n_bad = int(len(np.unique(np.repeat(np.arange(W.shape[0]), np.diff(indptr))[neg])))
        if negative != "clamp":
            raise BindError(f"{method}: negative weights at {n_bad} mesh vertices (min {data.min():.3g}; "
                            "the cage is concave); Blender's vertex groups hold 0..1: use harmonic or a "
                            "vbc model, or set Negative weights to Clamp")
        data = np.where(neg, 0.0, data)
    data = np.clip(data, 0.0, None)
    keep = data > 0
    rows = np.repeat(np.arange(W.shape[0]), np.diff(indptr))
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[keep], minlength=W.shape[0]))]).astype(np.int64)
    indices, data = indices[keep], data[keep]
    indptr, indices, data = cap_weights(indptr, indices, data, max_influences if max_influences > 0 else 0)
    sums = np.add.reduceat(data, indptr[:-1]) if len(data) else np.zeros(0)
    if np.any(np.diff(indptr) == 0) or np.any(sums <= 0):
        raise BindError("some mesh vertices got no positive weight; move them inside the cage")
    data = data / np.repeat(sums, np.diff(indptr))
    scale = float(np.ptp(cage_V, axis=0).max())
    rep = float(np.abs(csr_matmul(indptr, indices, data, cage_V) - X).max() / scale)
    info = {"method": method if method != "model" else f"vbc model {os.path.basename(model_path)}",
            "frame": frame, "n_points": int(len(X)), "n_cage": int(len(cage_V)), "nnz": int(len(data)),
            "max_influences": int(np.diff(indptr).max()), "reproduction_error": rep,
            "clamped_vertices": int(n_bad) if neg.any() else 0, "seconds": time.perf_counter() - t0,
            "warnings": list(dict.fromkeys(notes))}
    return indptr, indices, data, info


def vbc_importable() -> bool:
    try:
        import vbc.applications.binding  # noqa: F401
    except Exception:
        return False
    return True


def compute_weights(X, cage_V, cage_F, method, model_path="", frames=None, outside="error",
                    negative="error", max_influences=0, backend="auto", python="", timeout=3600):
    """:func:`compute_in_process` here (``backend="import"``), in another Python that has vbc
    (``"subprocess"``, ``python``: its path), or here if vbc imports, else there (``"auto"``)."""
    kw = dict(model_path=model_path, frames=frames, outside=outside, negative=negative,
              max_influences=max_influences)
    if backend == "import" or (backend == "auto" and vbc_importable()):
        if not vbc_importable():
            raise BindError("vbc is not importable in this Python; set the add-on's Python path to one "
                            "that has vbc or use the subprocess route")
        return compute_in_process(X, cage_V, cage_F, method, **kw)
    if backend not in ("auto", "subprocess"):
        raise BindError(f"backend {backend!r}: use auto, import or subprocess")
    python = python or os.environ.get("VBC_PYTHON") or "python3"
    frames = frames or {"world": np.eye(4)}
    with tempfile.TemporaryDirectory(prefix="vbc_blender_") as tmp:
        job, res = os.path.join(tmp, "job.npz"), os.path.join(tmp, "result.npz")
        meta = {"method": method, "model_path": model_path, "outside": outside, "negative": negative,
                "max_influences": int(max_influences), "frame_names": list(frames)}
        np.savez(job, X=np.asarray(X, np.float64), cage_V=np.asarray(cage_V, np.float64),
                 cage_F=np.asarray(cage_F, np.int64),
                 frames=np.stack([np.asarray(T, np.float64) for T in frames.values()]),
                 meta=np.array(json.dumps(meta)))
        try:
            p = subprocess.run([python, os.path.abspath(__file__), job, res], capture_output=True,
                               text=True, timeout=timeout)
        except FileNotFoundError:
            raise BindError(f"Python {python!r} not found; set the add-on's 'Python with vbc' path") from None
        except OSError as e:  # a folder, or a file that is not executable
            raise BindError(f"{python!r} is not an executable Python ({e.strerror or e}); point the add-on's "
                            "'Python with vbc' at its bin/python") from None
        except subprocess.TimeoutExpired:
            raise BindError(f"binding ran past {timeout} s in {python}") from None
        if p.returncode != 0 or not os.path.exists(res):
            lines = [ln for ln in (p.stderr or "").splitlines() if ln.strip()]
            msg = next((ln[len("vbc: error: "):] for ln in lines if ln.startswith("vbc: error: ")), None)
            if msg is None:
                msg = f"{python} failed (exit {p.returncode}): " + (lines[-1] if lines else "no output")
                if any("No module named 'vbc'" in ln for ln in lines):
                    msg = f"{python} has no vbc; install vbc there or choose another Python"
            raise BindError(msg)
        with np.load(res, allow_pickle=False) as z:
            return (z["indptr"].astype(np.int64), z["indices"].astype(np.int64),
                    z["data"].astype(np.float64), json.loads(str(z["info"][()])))


def _main(argv) -> int:
    """``python compute.py JOB.npz RESULT.npz``: the subprocess route's entry point."""
    if len(argv) != 2:
        print("vbc: error: usage: compute.py JOB.npz RESULT.npz", file=sys.stderr)
        return 2
    try:
        with np.load(argv[0], allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
            frames = dict(zip(meta["frame_names"], z["frames"]))
            out = compute_in_process(z["X"], z["cage_V"], z["cage_F"], meta["method"], meta["model_path"],
                                     frames, meta["outside"], meta["negative"], meta["max_influences"])
    except BindError as e:
        print(f"vbc: error: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        print(f"vbc: error: {sys.executable} has no {e.name}; install vbc there",
              file=sys.stderr)
        return 2
    indptr, indices, data, info = out
    tmp = argv[1] + ".part.npz"
    np.savez(tmp, indptr=indptr, indices=indices, data=data, info=np.array(json.dumps(info)))
    os.replace(tmp, argv[1])
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
