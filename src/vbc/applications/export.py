"""Skinned-mesh export: a bound mesh as a glTF 2.0 skin or a UsdSkel skeleton, exactly.

Coordinates reproduce linear functions, so one translation-only joint per cage vertex, at the
vertex's rest position, with the coordinates as skin weights deforms the mesh exactly like the cage:
posing joint j at v'_j gives ``sum_j W_ij v'_j`` (linear blend skinning of pure translations).

* Joint j is cage vertex j (cage-file order), directly under an identity skeleton root; its rest
  translation is the vertex position. The mesh keeps its file's vertex order.
* glTF (``.glb`` / ``.gltf``): every non-zero weight, over as many ``JOINTS_n`` / ``WEIGHTS_n``
  sets (4 influences each) as the vertex with the most influences needs; ``inverseBindMatrices``;
  keyframed cages become joint ``translation`` channels (LINEAR).
* USD (``.usd`` / ``.usda`` / ``.usdc``, needs ``usd-core``): ``SkelRoot`` > ``Skeleton`` (rest and
  bind transforms) + ``Mesh`` with ``primvars:skel:jointIndices`` / ``jointWeights`` (elementSize =
  the largest influence count) + ``SkelAnimation`` with time-sampled joint translations.
* glTF forbids negative skin weights (MVC has them in concave cages): :func:`skin_weights` refuses
  them for glTF unless asked to clamp them (:func:`clamp_negative`: 0 and renormalized, its cost
  measured like capping's); USD keeps them. Every file gets ``metersPerUnit`` / glTF's meters.
* :func:`cap_influences` keeps the N largest weights per vertex (engines take 4) and renormalizes;
  :func:`capped_error` measures what that costs on given poses. The file keeps the exact rest
  vertices, so a capped skin shows ``x + W_cap (V' - V)``: exact at rest, off by
  ``(W_cap - W)(V' - V)`` when posed.

The glTF writer is numpy + json, not a glTF library: a binary glTF is one JSON header and one
buffer, and writing it directly keeps exporting dependency-free while the tests read the files
back with readers that are not ours (pygltflib, trimesh), so they check the writer independently.
2D meshes are exported in the plane z = 0.
"""
from __future__ import annotations

import base64
import json
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import VBCError, VBCWarning

GLTF_EXTS = (".glb", ".gltf")
USD_EXTS = (".usd", ".usda", ".usdc")
EXPORT_EXTS = GLTF_EXTS + USD_EXTS
INFLUENCES_PER_SET = 4  # glTF: JOINTS_n / WEIGHTS_n are VEC4
ROOT_NAME = "cage_root"


def joint_name(j: int) -> str:
    """Name of the joint of cage vertex j (file order)."""
    return f"cage_{j}"


# --------------------------------------------------------------------------- weights
def sparse_weights(W) -> sp.csr_matrix:
    """W (n, K) dense or sparse as a sorted float64 CSR without explicit zeros."""
    W = sp.csr_matrix(W, dtype=np.float64)
    W.sum_duplicates()
    W.eliminate_zeros()
    W.sort_indices()
    return W


def influence_counts(W, threshold: float = 0.0) -> np.ndarray:
    """(n,) number of weights per vertex with ``|w| > threshold``."""
    W = sparse_weights(W)
    B = sp.csr_matrix(((np.abs(W.data) > threshold).astype(np.int64), W.indices, W.indptr), shape=W.shape)
    return np.asarray(B.sum(axis=1)).ravel().astype(np.int64)


def cap_influences(W, n: int) -> sp.csr_matrix:
    """Keep the ``n`` largest weights (by magnitude) of each vertex and renormalize them to sum 1.

    Parameters
    ----------
    W : (n_points, K) array or sparse matrix
        Coordinates (rows sum to 1; may hold negative weights, e.g. MVC in concave cages).
    n : int >= 1
        Influences kept per vertex.

    Returns
    -------
    (n_points, K) scipy.sparse.csr_matrix, float64
        Rows with at most ``n`` entries, each summing to 1. A row whose kept weights sum to
        (almost) zero keeps its largest weight alone, at 1.
    """
    n = int(n)
    if n < 1:
        raise VBCError(f"--max-influences {n}: keep at least 1 influence per vertex")
    W = sparse_weights(W)
    counts = np.diff(W.indptr)
    if counts.max(initial=0) <= n:
        return W
    rows, cols, vals = [], [], []
    chunk = max(1, 4_000_000 // max(1, W.shape[1]))
    for s in range(0, W.shape[0], chunk):
        D = W[s:s + chunk].toarray()
        k = min(n, D.shape[1])
        idx = np.argpartition(-np.abs(D), k - 1, axis=1)[:, :k]
        v = np.take_along_axis(D, idx, 1)
        tot = v.sum(1, keepdims=True)
        bad = np.abs(tot[:, 0]) < 1e-9
        if bad.any():  # the kept weights cancel: keep the largest one only
            top = np.argmax(v[bad], axis=1)
            v[bad] = 0.0
            v[bad, top] = 1.0
            tot[bad] = 1.0
        v = v / tot
        rows.append(np.repeat(np.arange(s, s + len(D)), k))
        cols.append(idx.ravel())
        vals.append(v.ravel())
    out = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=W.shape)
    return sparse_weights(out)


def capped_error(W, W_capped, X, cage_V, poses, per_vertex: bool = False) -> dict:
    """What capping the weights costs on the cage poses ``poses``.

    A skinned mesh shows ``x + W_capped (P - V)`` at pose P (rest vertices x, rest cage V:
    translation-only joints move each vertex by the blended joint displacements), while the cage
    deformation is ``W P = x + W (P - V)``. The error is the distance between the two,
    ``|(W_capped - W)(P - V)|`` per vertex (zero at rest), relative to the bounding-box diagonal of x.

    Parameters
    ----------
    W, W_capped : (n, K) arrays or sparse matrices; X : (n, d) rest vertices; cage_V : (K, d) rest
    cage; poses : sequence of (K, d) deformed cages; per_vertex : also return the errors themselves.

    Returns
    -------
    dict: ``max`` (over poses and vertices), ``mean`` (over both), ``per_pose`` ([{"max", "mean"}]),
    and ``dropped_weight`` ({"max", "mean"} of the per-vertex sum of |weights| dropped; pose-free);
    with ``per_vertex``, ``vertex``: (n_poses, n) float64 array of the relative errors.
    """
    W, Wc = sparse_weights(W), sparse_weights(W_capped)
    X = np.asarray(X, dtype=np.float64)
    V = np.asarray(cage_V, dtype=np.float64)
    diag = float(np.linalg.norm(np.ptp(X, axis=0))) or 1.0
    D = Wc - W
    per, errs = [], []
    for P in poses:
        d = np.linalg.norm(D @ (np.asarray(P, dtype=np.float64) - V), axis=1) / diag
        per.append({"max": float(d.max(initial=0.0)), "mean": float(d.mean()) if len(d) else 0.0})
        if per_vertex:
            errs.append(d)
    # weight mass dropped: sum |w| over entries of W that W_capped does not keep
    kept = sp.csr_matrix((np.ones(Wc.nnz), Wc.indices, Wc.indptr), shape=Wc.shape)
    dropped = abs(W) - abs(W).multiply(kept)
    dm = np.asarray(dropped.sum(axis=1)).ravel()
    out = {"max": max((p["max"] for p in per), default=0.0),
           "mean": float(np.mean([p["mean"] for p in per])) if per else 0.0, "per_pose": per,
           "dropped_weight": {"max": float(dm.max(initial=0.0)), "mean": float(dm.mean()) if len(dm) else 0.0}}
    if per_vertex:
        out["vertex"] = np.array(errs).reshape(len(per), W.shape[0])
    return out


# Weights above -NEGATIVE_TOL are solver round-off, not a coordinate's sign (an iterative solver's
# residual in weights made elsewhere: vbc's LBC returned -4e-6 on the bishop before its weights
# were made exactly non-negative), MVC in a concave cage gives -1e-3 to -0.1.
NEGATIVE_TOL = 1e-5
NEGATIVE_MODES = ("error", "clamp", "keep")


def negative_weights(W, tol: float = NEGATIVE_TOL) -> dict:
    """How many weights of W lie below ``-tol``: ``{"weights", "vertices", "min"}`` (min over all of W)."""
    W = sparse_weights(W)
    bad = W.data < -tol
    rows = np.repeat(np.arange(W.shape[0]), np.diff(W.indptr))
    return {"weights": int(bad.sum()), "vertices": int(len(np.unique(rows[bad]))),
            "min": float(W.data.min(initial=0.0))}


def clamp_negative(W) -> sp.csr_matrix:
    """W with every negative weight set to 0 and each row renormalized to sum 1.

    Parameters
    ----------
    W : (n, K) array or sparse matrix, rows summing to 1.

    Returns
    -------
    (n, K) scipy.sparse.csr_matrix, float64, non-negative, rows summing to 1. Clamping loses linear
    precision (``W V = x``) where it changes a row; :func:`capped_error` measures what that costs.

    Raises
    ------
    VBCError if a row has no positive weight.
    """
    W = sparse_weights(W).copy()  # sparse_weights may return the caller's own CSR matrix
    W.data[W.data < 0] = 0.0
    W.eliminate_zeros()
    tot = np.asarray(W.sum(axis=1)).ravel()
    if (tot <= 0).any():
        raise VBCError(f"mesh vertex {int(np.flatnonzero(tot <= 0)[0])} has no positive weight to keep "
                       "after clamping; use coordinates that are non-negative there (a vbc model)")
    return sparse_weights(sp.diags(1.0 / tot) @ W)


def negative_mode(fmt: str, negative: str | None = None) -> str:
    """The negative-weights mode for a file of format ``fmt`` (an extension): ``negative``, or by
    default "error" for glTF and "keep" for USD; a VBCError for an unknown mode and for "keep" with
    glTF, which forbids negative skin weights."""
    gltf = str(fmt).lower() in GLTF_EXTS
    negative = negative or ("error" if gltf else "keep")
    if negative not in NEGATIVE_MODES:
        raise VBCError(f"negative {str(negative)[:40]!r}: use one of {', '.join(NEGATIVE_MODES)}")
    if negative == "keep" and gltf:
        raise VBCError("negative 'keep' (--negative keep) would write negative skin weights, which glTF "
                       "forbids: keep them in a .usd / .usdc file, or use error or clamp")
    return negative


def skin_weights(W, X, cage_V, fmt: str, negative: str | None = None, max_influences: int | None = None,
                 poses=(), method: str = "these coordinates",
                 clamp_hint: str = "pass --negative clamp") -> tuple[sp.csr_matrix, dict]:
    """The weights a skinned file of format ``fmt`` stores for the coordinates W, and what they cost.

    glTF forbids negative skin weights (its validator reports each one as an error); USD allows them.

    Parameters
    ----------
    W : (n, K) coordinates; X : (n, d) rest mesh vertices; cage_V : (K, d) rest cage.
    fmt : a file extension (``.glb``, ``.gltf``, ``.usd``, ``.usda``, ``.usdc``).
    negative : {"error", "clamp", "keep"}, optional
        Weights below ``-NEGATIVE_TOL`` (MVC in a concave cage): refuse them (the default for glTF),
        set them to 0 and renormalize (:func:`clamp_negative`), or keep them (the default for USD;
        refused for glTF). Weights in ``[-NEGATIVE_TOL, 0)`` are set to 0 for glTF in every mode.
    max_influences : int, optional
        Keep this many weights per vertex (:func:`cap_influences`, after clamping).
    poses : sequence of (K, d) cages the changes' deformation error is measured on.
    method : the coordinates' name, for messages; clamp_hint : how the caller asks to clamp.

    Returns
    -------
    (W_file, report): W_file (n, K) CSR; ``report`` has ``clamped`` when negative weights were set to
    0 (``vertices``, ``weights``, ``min``, and ``max`` / ``mean`` errors on ``poses`` or None without
    them) and ``capped`` when capped (``cap``, ``max``, ``mean``, ``per_pose``, ``dropped_weight``;
    measured against W, so it includes the clamping).
    """
    from ..training.config import check_int

    gltf = str(fmt).lower() in GLTF_EXTS
    negative = negative_mode(fmt, negative)
    if max_influences is not None:
        check_int("max_influences", max_influences, 1, flag="max_influences (--max-influences)")
    W = sparse_weights(W)
    P = [np.asarray(p, dtype=np.float64) for p in poses]
    report: dict = {}
    neg = negative_weights(W)
    Wf = W
    if neg["weights"]:
        what = (f"{method}: {neg['weights']} negative weights at {neg['vertices']} mesh vertices "
                f"(min {neg['min']:.3g})")
        if negative == "error":
            why = ("glTF forbids negative skin weights: export .usd / .usdc (which keeps them)" if gltf else
                   "--negative error refuses them: keep them (--negative keep, which USD allows)")
            raise VBCError(f"{what}; {why}, use coordinates that are non-negative (a vbc model, harmonic), or "
                           f"{clamp_hint} (sets them to 0 and renormalizes; inexact when posed)")
        if negative == "clamp":
            Wf = clamp_negative(W)
            err = capped_error(W, Wf, X, cage_V, P)
            report["clamped"] = {**neg, "max": err["max"] if P else None, "mean": err["mean"] if P else None}
    if gltf and (Wf.data < 0).any():
        Wf = clamp_negative(Wf)  # round-off negatives only (above -NEGATIVE_TOL)
    if max_influences is not None:
        Wc = cap_influences(Wf, max_influences)
        err = capped_error(W, Wc, X, cage_V, P)
        report["capped"] = {"cap": int(max_influences), "max": err["max"] if P else None,
                            "mean": err["mean"] if P else None, "per_pose": err["per_pose"],
                            "dropped_weight": err["dropped_weight"]}
        Wf = Wc
    return Wf, report


def skinned_points(W, X, cage_V, P) -> np.ndarray:
    """What a skinned mesh with translation-only joints shows at the cage pose P: ``X + W (P - V)``.

    Each vertex moves by the blend of its joints' displacements from their rest positions (the
    cage vertices V). For coordinates (``W V = X``) this is the cage deformation ``W P``; for capped
    weights (:func:`cap_influences`, which lose linear precision) it is what engines show, and the
    rest pose stays exact.

    Parameters
    ----------
    W : (n, K) array or sparse matrix; X : (n, d) rest vertices; cage_V, P : (K, d) rest and posed cage.

    Returns
    -------
    (n, d) float64 array.
    """
    P = np.asarray(P, dtype=np.float64)
    return np.asarray(X, dtype=np.float64) + sparse_weights(W) @ (P - np.asarray(cage_V, dtype=np.float64))


def padded_influences(W) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex joint indices and weights, padded to the largest count E: (n, E) int64 and
    (n, E) float64, largest magnitude first; padding is joint 0 with weight 0."""
    W = sparse_weights(W)
    n = W.shape[0]
    counts = np.diff(W.indptr)
    E = max(1, int(counts.max(initial=0)))
    J = np.zeros((n, E), dtype=np.int64)
    Wt = np.zeros((n, E), dtype=np.float64)
    row = np.repeat(np.arange(n), counts)
    # order inside each row: largest |w| first
    order = np.lexsort((-np.abs(W.data), row))
    pos = np.arange(W.nnz) - np.repeat(W.indptr[:-1], counts)
    J[row, pos] = W.indices[order]
    Wt[row, pos] = W.data[order]
    return J, Wt


# --------------------------------------------------------------------------- what is exported
@dataclass
class SkinnedMesh:
    """A mesh bound to a cage, ready to write as a skinned mesh.

    Attributes
    ----------
    V : (n, 3) float64 rest vertices (2D meshes get z = 0), file order.
    F : (m, 3) int64 triangles.
    W : (n, K) CSR skin weights (the coordinates, possibly capped).
    cage_V : (K, 3) float64 rest cage vertices = joint rest translations.
    frames : (T, K, 3) float64 cage poses (joint translations) per frame, or None.
    fps : frames per second of ``frames``.
    polygons : the mesh file's own faces (:class:`vbc.geometry.io.Polygons`), or None: USD
        writes them; glTF, triangles only, writes F.
    """

    V: np.ndarray
    F: np.ndarray
    W: sp.csr_matrix
    cage_V: np.ndarray
    frames: np.ndarray | None = None
    fps: float = 24.0
    name: str = "mesh"
    meta: dict = field(default_factory=dict)
    polygons: object = None

    def __post_init__(self):
        self.V = _as3d(self.V)
        self.cage_V = _as3d(self.cage_V)
        self.F = np.ascontiguousarray(self.F, dtype=np.int64)
        self.W = sparse_weights(self.W)
        if self.frames is not None:
            self.frames = np.stack([_as3d(c) for c in self.frames])
        n, K = self.W.shape
        if len(self.V) != n or len(self.cage_V) != K:
            raise VBCError(f"inconsistent skinned mesh: W {self.W.shape}, mesh {len(self.V)} vertices, "
                           f"cage {len(self.cage_V)} vertices")
        if self.frames is not None and self.frames.shape[1] != K:
            raise VBCError(f"the animation has {self.frames.shape[1]} cage vertices, the cage {K}")
        if not np.isfinite(self.fps) or self.fps <= 0:
            raise VBCError(f"--fps {self.fps}: give a positive frame rate")

    @property
    def max_influences(self) -> int:
        return int(np.diff(self.W.indptr).max(initial=0))

    def deform(self, P) -> np.ndarray:
        """What the skinned mesh shows at the cage pose P (K, 3): :func:`skinned_points`."""
        return skinned_points(self.W, self.V, self.cage_V, _as3d(P))


def _as3d(A) -> np.ndarray:
    A = np.asarray(A, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] not in (2, 3):
        raise VBCError(f"expected an (n, 2) or (n, 3) array, got shape {A.shape}")
    if A.shape[1] == 2:
        A = np.concatenate([A, np.zeros((len(A), 1))], axis=1)
    return np.ascontiguousarray(A)


def check_export_path(path) -> Path:
    """``path`` as a Path if its extension is an export format (and usd-core imports for USD)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in EXPORT_EXTS:
        raise VBCError(f"{path}: unknown export format {path.suffix or '(none)'!r}; use "
                       f"{', '.join(EXPORT_EXTS[:-1])} or {EXPORT_EXTS[-1]}")
    if ext in USD_EXTS:
        import_pxr()
    return path


def write_skinned(path, sm: SkinnedMesh) -> Path:
    """Write ``sm`` as .glb / .gltf / .usd / .usda / .usdc (chosen by the extension), atomically."""
    path = check_export_path(path)
    if path.suffix.lower() in GLTF_EXTS:
        write_gltf(path, sm)
    else:
        write_usd_skel(path, sm)
    return path


# --------------------------------------------------------------------------- glTF
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


class _GltfBuffer:
    """One binary buffer with 4-byte aligned views and the accessors pointing at them."""

    def __init__(self):
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, arr: np.ndarray, ctype: int, atype: str, target: int | None = None,
            minmax: bool = False) -> int:
        data = np.ascontiguousarray(arr).tobytes()
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.chunks.append(data)
        self.size += len(data)
        pad = (-self.size) % 4
        if pad:
            self.chunks.append(b"\0" * pad)
            self.size += pad
        self.views.append(view)
        n = arr.shape[0]
        acc = {"bufferView": len(self.views) - 1, "componentType": ctype, "count": int(n), "type": atype}
        if minmax:
            a2 = arr.reshape(n, -1)
            acc["min"] = [float(x) for x in a2.min(0)]
            acc["max"] = [float(x) for x in a2.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.chunks)


def gltf_document(sm: SkinnedMesh) -> tuple[dict, bytes]:
    """The glTF JSON (without ``buffers[0].uri``) and the binary buffer of ``sm``."""
    from .. import __version__

    K = sm.W.shape[1]
    if (sm.W.data < 0).any():
        raise VBCError(f"{int((sm.W.data < 0).sum())} negative skin weights: glTF forbids them; pass the "
                       "weights through vbc.applications.export.skin_weights (or clamp_negative) first")
    if K > 65535:
        raise VBCError(f"a {K}-vertex cage has more joints than glTF's 16-bit joint indices allow (65535)")
    buf = _GltfBuffer()
    V32 = sm.V.astype(np.float32)
    pos = buf.add(V32, _FLOAT, "VEC3", _ARRAY_BUFFER, minmax=True)
    idx = buf.add(sm.F.astype(np.uint32).reshape(-1), _UINT, "SCALAR", _ELEMENT_ARRAY_BUFFER)
    J, Wt = padded_influences(sm.W)
    n_sets = -(-J.shape[1] // INFLUENCES_PER_SET)
    width = n_sets * INFLUENCES_PER_SET
    J = np.pad(J, ((0, 0), (0, width - J.shape[1])))
    Wt = np.pad(Wt, ((0, 0), (0, width - Wt.shape[1])))
    jtype, jdt = (_UBYTE, np.uint8) if K <= 256 else (_USHORT, np.uint16)
    attrs = {"POSITION": pos}
    for s in range(n_sets):
        sl = slice(INFLUENCES_PER_SET * s, INFLUENCES_PER_SET * (s + 1))
        attrs[f"JOINTS_{s}"] = buf.add(J[:, sl].astype(jdt), jtype, "VEC4", _ARRAY_BUFFER)
        attrs[f"WEIGHTS_{s}"] = buf.add(Wt[:, sl].astype(np.float32), _FLOAT, "VEC4", _ARRAY_BUFFER)
    # inverse bind matrices: translation by -v_j, column-major
    ibm = np.tile(np.eye(4, dtype=np.float32), (K, 1, 1))
    ibm[:, :3, 3] = -sm.cage_V.astype(np.float32)
    ibm_acc = buf.add(np.ascontiguousarray(ibm.transpose(0, 2, 1)).reshape(K, 16), _FLOAT, "MAT4")
    root = 1
    joint_nodes = list(range(2, 2 + K))
    nodes = [{"name": sm.name, "mesh": 0, "skin": 0},
             {"name": ROOT_NAME, "children": joint_nodes}]
    nodes += [{"name": joint_name(j), "translation": [float(x) for x in sm.cage_V[j].astype(np.float32)]}
              for j in range(K)]
    doc = {
        "asset": {"version": "2.0", "generator": f"vbc {__version__} (vbc export)"},
        "scene": 0,
        "scenes": [{"nodes": [0, root]}],
        "nodes": nodes,
        "meshes": [{"name": sm.name, "primitives": [{"attributes": attrs, "indices": idx, "mode": 4}]}],
        "skins": [{"name": "cage", "joints": joint_nodes, "skeleton": root, "inverseBindMatrices": ibm_acc}],
        "extras": {"vbc": {"joints": "one translation-only joint per cage vertex, file order", **sm.meta}},
    }
    if sm.frames is not None and len(sm.frames):
        T = len(sm.frames)
        t = (np.arange(T, dtype=np.float64) / sm.fps).astype(np.float32)
        t_acc = buf.add(t, _FLOAT, "SCALAR", minmax=True)
        samplers, channels = [], []
        frames32 = sm.frames.astype(np.float32)
        for j in range(K):
            out = buf.add(np.ascontiguousarray(frames32[:, j]), _FLOAT, "VEC3")
            samplers.append({"input": t_acc, "output": out, "interpolation": "LINEAR"})
            channels.append({"sampler": j, "target": {"node": joint_nodes[j], "path": "translation"}})
        doc["animations"] = [{"name": "cage", "samplers": samplers, "channels": channels}]
    doc["bufferViews"] = buf.views
    doc["accessors"] = buf.accessors
    data = buf.bytes()
    doc["buffers"] = [{"byteLength": len(data)}]
    return doc, data


def glb_bytes(sm: SkinnedMesh) -> bytes:
    """``sm`` as one binary glTF (.glb) file's bytes: the 12-byte header, the JSON chunk, the BIN chunk."""
    doc, data = gltf_document(sm)
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    data += b"\0" * ((-len(data)) % 4)
    total = 12 + 8 + len(js) + 8 + len(data)
    return b"".join([struct.pack("<III", 0x46546C67, 2, total), struct.pack("<II", len(js), 0x4E4F534A), js,
                     struct.pack("<II", len(data), 0x004E4942), data])


def warn_negative_weights(name: str, sm: SkinnedMesh, stacklevel: int = 3) -> None:
    """One VBCWarning if ``sm`` has negative skin weights (USD keeps them; some importers do not)."""
    if (sm.W.data < 0).any():
        import warnings

        warnings.warn(f"{name}: {int((sm.W.data < 0).sum())} negative skin weights kept (these coordinates "
                      "are not non-negative); engines with float weights apply them, importers whose "
                      "weights hold 0..1 (Blender's vertex groups) clamp them", VBCWarning, stacklevel=stacklevel)


def write_gltf(path, sm: SkinnedMesh) -> None:
    """Binary glTF (.glb) or JSON glTF with the buffer embedded as a data URI (.gltf), atomically."""
    from ..geometry.io import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gltf":
            doc, data = gltf_document(sm)
            doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                        + base64.b64encode(data).decode("ascii"))
            tmp.write_text(json.dumps(doc, separators=(",", ":")))
        else:
            tmp.write_bytes(glb_bytes(sm))


# --------------------------------------------------------------------------- USD
def import_pxr():
    """``pxr`` (usd-core), or a VBCError saying how to install it."""
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
    except ImportError:
        raise VBCError("writing USD needs usd-core: pip install 'vbc[export]' (or pip install usd-core), "
                       "or export .glb instead") from None
    return Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt


def _usd_export(path, stage) -> None:
    """Export an in-memory stage to ``path`` atomically (format from the extension; .usd = crate)."""
    from ..geometry.io import atomic_path

    from pxr import Tf

    with atomic_path(path) as tmp:
        try:
            ok = stage.GetRootLayer().Export(str(tmp))
        except Tf.ErrorException as e:  # a full disk, an I/O error: as atomic_path reports an OSError
            found = re.findall(r"Error occurred writing file: ([^'\n]+)", str(e))
            why = found[-1].strip().rstrip(".") if found else (str(e).strip().splitlines() or ["USD error"])[-1][:120]
            raise OSError(0, why) from None
        if not ok:
            raise VBCError(f"{path}: USD could not write the file")


def _usd_mesh(stage, UsdGeom, Vt, prim_path, V, F, polygons=None):
    """A UsdGeom.Mesh of the triangles F, or of ``polygons`` (a mesh file's quads and n-gons,
    which USD holds as they are)."""
    mesh = UsdGeom.Mesh.Define(stage, prim_path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(V.astype(np.float32)))
    counts, corners = (np.full(len(F), 3), F.ravel()) if polygons is None else (polygons.counts, polygons.corners)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(corners.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return mesh


def _new_stage(Usd, UsdGeom, fps: float | None = None, n_frames: int = 0):
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    # the file's units are taken as meters, as glTF does; without the metadata USD's validator
    # reports an error and readers assume centimeters
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
    if fps is not None and n_frames:
        stage.SetTimeCodesPerSecond(float(fps))
        stage.SetFramesPerSecond(float(fps))
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(n_frames - 1)
    return stage


def write_usd_skel(path, sm: SkinnedMesh) -> None:
    """UsdSkel: /Root (SkelRoot) > Skeleton (K root joints = the skeleton root's children, rest =
    bind = translation by v_j), Mesh (jointIndices / jointWeights, elementSize = the largest
    influence count) and, with frames, Animation (translations at time codes 0..T-1)."""
    Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = import_pxr()
    warn_negative_weights(Path(path).name, sm)
    K = sm.W.shape[1]
    T = 0 if sm.frames is None else len(sm.frames)
    stage = _new_stage(Usd, UsdGeom, sm.fps, T)
    root = UsdSkel.Root.Define(stage, "/Root")
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, "/Root/Skeleton")
    names = [joint_name(j) for j in range(K)]
    skel.CreateJointsAttr(Vt.TokenArray(names))
    rest = np.tile(np.eye(4), (K, 1, 1))
    rest[:, 3, :3] = sm.cage_V  # USD matrices act on row vectors: translation in the last row
    mats = Vt.Matrix4dArray.FromNumpy(rest)
    skel.CreateRestTransformsAttr(mats)
    skel.CreateBindTransformsAttr(mats)
    mesh = _usd_mesh(stage, UsdGeom, Vt, "/Root/Mesh", sm.V, sm.F, sm.polygons)
    J, Wt = padded_influences(sm.W)
    E = J.shape[1]
    mb = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    mb.CreateSkeletonRel().SetTargets([skel.GetPath()])
    mb.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    mb.CreateJointIndicesPrimvar(False, E).Set(Vt.IntArray.FromNumpy(J.astype(np.int32).ravel()))
    mb.CreateJointWeightsPrimvar(False, E).Set(Vt.FloatArray.FromNumpy(Wt.astype(np.float32).ravel()))
    if T:
        anim = UsdSkel.Animation.Define(stage, "/Root/Skeleton/Animation")
        anim.CreateJointsAttr(Vt.TokenArray(names))
        anim.CreateRotationsAttr(Vt.QuatfArray([Gf.Quatf(1.0)] * K))
        anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * K))
        tr = anim.CreateTranslationsAttr()
        for i, P in enumerate(sm.frames):
            tr.Set(Vt.Vec3fArray.FromNumpy(P.astype(np.float32)), Usd.TimeCode(i))
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    root.GetPrim().SetCustomDataByKey("vbc", json.dumps(sm.meta, default=float))
    _usd_export(path, stage)


def write_usd_points(path, frames, F, fps: float = 24.0, polygons=None) -> None:
    """A point cache as USD: one Mesh whose ``points`` are time-sampled at time codes 0..T-1.

    ``frames`` (T of (n, d)) is read once, a frame at a time; usd-core keeps the samples (float32)
    in its layer until the file is written.
    """
    from .animate import sized

    Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = import_pxr()
    frames = sized(frames)
    if not len(frames):
        raise VBCError("no frames to write")
    F = np.asarray(F, dtype=np.int64)
    stage = _new_stage(Usd, UsdGeom, fps, len(frames))
    xf = UsdGeom.Xform.Define(stage, "/Root")
    stage.SetDefaultPrim(xf.GetPrim())
    mesh = pts = None
    for i, V in enumerate(_float32_frames(frames)):
        if mesh is None:
            if polygons is not None:
                from ..geometry.io import Polygons

                polygons = Polygons.check(polygons, len(V), f"{Path(path).name}: polygons")
            mesh = _usd_mesh(stage, UsdGeom, Vt, "/Root/Mesh", V, F, polygons)
            pts = mesh.GetPointsAttr()
        pts.Set(Vt.Vec3fArray.FromNumpy(V), Usd.TimeCode(i))
    _usd_export(path, stage)


def _float32_frames(frames) -> Iterator[np.ndarray]:
    """Each frame as (n, 3) float32 (2D gets z = 0), read one at a time; VBCError on a frame with
    another point count than the first or a coordinate that is not finite in float32."""
    n = None
    for i, V in enumerate(frames):
        with np.errstate(over="ignore", invalid="ignore"):  # beyond float32 becomes inf: refused below
            A = _as3d(V).astype("<f4")
        if n is None:
            n = len(A)
        elif len(A) != n:
            raise VBCError(f"frame {i} has {len(A)} points, frame 0 {n}: every frame has the mesh's points")
        if not np.isfinite(A).all():
            raise VBCError(f"frame {i} contains NaN or infinite coordinates (or beyond float32's range); "
                           "nothing was written")
        yield A


# --------------------------------------------------------------------------- PC2
PC2_MAGIC = b"POINTCACHE2\0"


def write_pc2(path, frames, start_frame: float = 0.0, sample_rate: float = 1.0) -> None:
    """A point cache in PC2 (the format of Blender's Mesh Cache modifier), atomically.

    Header: ``b"POINTCACHE2\\0"``, int32 version 1, int32 points, float32 start frame, float32
    sample rate (frames between samples), int32 samples; then float32 x y z per point per sample.
    ``frames`` (T of (n, d)) is read once and written a frame at a time (a sized iterable, such as
    :class:`vbc.applications.animate.DeformedFrames`, holds one frame in memory).
    """
    from ..geometry.io import atomic_path
    from .animate import sized

    frames = sized(frames)
    T = len(frames)
    if not T:
        raise VBCError("no frames to write")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            written = 0
            for A in _float32_frames(frames):
                if not written:
                    fh.write(PC2_MAGIC)
                    fh.write(struct.pack("<iiffi", 1, len(A), float(start_frame), float(sample_rate), T))
                fh.write(A.tobytes())
                written += 1
            if written != T:
                raise VBCError(f"{written} frames came of the {T} announced; nothing was written")


# --------------------------------------------------------------------------- one call
def export_binding(path, binding, F, frames=None, fps: float = 24.0, max_influences: int | None = None,
                   poses=None, name: str = "mesh", negative: str | None = None, polygons=None) -> dict:
    """Write a bound mesh as a skinned mesh and report what was written.

    Parameters
    ----------
    path : .glb / .gltf / .usd / .usda / .usdc
    binding : vbc.applications.Binding
        The mesh vertices' coordinates (file order) and the rest cage.
    F : (m, 3) int array
        The mesh's triangles.
    frames : (T, K, d) array, optional
        Cage poses per frame (joint translations), e.g. from :func:`vbc.applications.inbetween`.
    fps : float
        Frame rate of ``frames``.
    max_influences : int, optional
        Keep this many weights per vertex (:func:`cap_influences`) and report the deformation error
        on each of ``poses`` (:func:`capped_error`; the rest pose is exact by construction).
    poses : sequence of (K, d) arrays, optional
        Cages the capped error is measured on (the keyframes); without them only the dropped
        weight is reported.
    negative : {"error", "clamp", "keep"}, optional
        Negative weights: see :func:`skin_weights` (glTF refuses them unless clamped; USD keeps them).
    polygons : vbc.geometry.io.Polygons, optional
        The mesh file's own faces (``Mesh.polygons``): USD writes them instead of F.

    Returns
    -------
    dict with ``out``, ``n_vertices``, ``n_joints``, ``max_influences`` (largest count written),
    ``weight_sets`` (glTF sets of 4), ``frames``, ``negative_weights`` (written), and, when clamped
    or capped, ``clamped`` / ``capped`` (:func:`skin_weights`).
    """
    from ..geometry.cage import check_triangles
    from .animate import check_fps

    path = check_export_path(path)  # before capping
    F = check_triangles(F, binding.n_points, "export faces")
    if polygons is not None:
        from ..geometry.io import Polygons

        polygons = Polygons.check(polygons, binding.n_points, "export polygons")
    check_fps(fps)
    if frames is not None and len(frames) == 0:
        raise VBCError("frames: no cages given; pass (T, K, d) cages or None")
    for Vc in [*(() if frames is None else frames), *(poses or ())]:
        binding.check_cage(Vc)  # count, dimension, dtype, finite, as every pose of the cage
    W = binding.W
    report = {"out": str(path), "method": binding.method, "n_vertices": binding.n_points,
              "n_joints": binding.n_cage, "influences_full": int(np.diff(W.indptr).max(initial=0))}
    W, changes = skin_weights(W, binding.X, binding.cage_V, path.suffix, negative=negative,
                              max_influences=max_influences, poses=poses or (), method=binding.method)
    report.update(changes)
    meta = {"method": binding.method, "max_influences": None if max_influences is None else int(max_influences)}
    if "clamped" in changes:
        meta["negative_weights"] = "clamped"
    sm = SkinnedMesh(V=binding.X, F=F, W=W, cage_V=binding.cage_V, frames=frames, fps=fps, name=name, meta=meta,
                     polygons=polygons)
    write_skinned(path, sm)
    report.update(max_influences=sm.max_influences,
                  weight_sets=-(-max(1, sm.max_influences) // INFLUENCES_PER_SET),
                  frames=0 if frames is None else len(sm.frames),
                  negative_weights=int((sm.W.data < 0).sum()))
    return report
