"""The interactive viewer of ``vbc view``: a local web page (three.js) served from this process.

The server sends the scene once, in two parts: ``GET /api/scene`` is small JSON (the cage, shapes,
ranges, and where each heavy array lies in the binary part), ``GET /api/scene.bin`` the heavy arrays
as little-endian typed arrays: the mesh (vertices float32, faces uint32) and, for every method, the
weights ``W = coords(mesh.V)`` as CSR (indptr, indices int32; data float64, so the page's
deformation matches Python's to rounding). The page deforms the mesh itself (``mesh' = W @ cage'``)
so dragging cage vertices is live. ``POST /api/deform`` returns Python's ``W @ cage'`` for checks.

The server binds 127.0.0.1 by default, serves only its own static files and answers only requests
whose ``Host`` header names a loopback address or the bound host (no DNS rebinding).
"""
from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

import numpy as np

from ..coordinates import CoordinateFunction
from ..errors import VBCError
from ..geometry.cage import Cage
from ..geometry.io import Mesh
from .methods import evaluate_checked, method_labels

STATIC_FILES = {
    "index.html": "text/html; charset=utf-8",
    "viewer.js": "text/javascript; charset=utf-8",
    "vbc-three.min.js": "text/javascript; charset=utf-8",
    "LICENSE-three.js.txt": "text/plain; charset=utf-8",
}
LOOPBACK_NAMES = {"127.0.0.1", "localhost", "::1", "[::1]"}
MAX_BODY = 16 << 20


@dataclass
class Scene:
    """What the viewer shows: a cage, an interior mesh and the weights of each method.

    Attributes
    ----------
    cage : Cage
    mesh : Mesh
        ``mesh.V`` (n, d) with d = cage.dim.
    weights : dict name -> (n, K) float64 array
        ``W = coords(mesh.V)`` per method, in display order.
    cage_target : (K, d) float64 array, optional
        A deformed cage the page can jump to.
    """

    cage: Cage
    mesh: Mesh
    weights: dict[str, np.ndarray]
    cage_target: np.ndarray | None = None
    _payload: tuple[bytes, bytes] | None = field(default=None, repr=False)

    def deform(self, method: str, cage_V) -> np.ndarray:
        """``W[method] @ cage_V`` (n, d)."""
        if method not in self.weights:
            raise VBCError(f"unknown method {method!r}; the viewer has {', '.join(self.weights)}")
        Vc = self.cage.with_vertices(np.asarray(cage_V, dtype=np.float64))
        return self.weights[method] @ Vc

    def payload(self) -> tuple[bytes, bytes]:
        """The scene as the page reads it: ``(meta, blob)``, built once.

        ``meta`` is JSON; every heavy array in it is a reference ``{"offset", "dtype", "shape"}``
        into ``blob`` (offsets multiples of 8, so the page can view the bytes in place as a typed
        array): ``mesh.V`` (n, d) float32, ``mesh.F`` (m, 3) uint32 and, per method, ``indptr``
        (n+1,) int32, ``indices`` (nnz,) int32 and ``data`` (nnz,) float64 of W in CSR form with
        sorted column indices. ``meta["bytes"]`` is ``len(blob)``.
        """
        if self._payload is None:
            import scipy.sparse as sp

            parts: list[bytes] = []
            size = 0

            def put(a, dtype: str) -> dict:
                nonlocal size
                b = np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()
                ref = {"offset": size, "dtype": dtype, "shape": list(np.shape(a))}
                b += bytes(-len(b) % 8)
                parts.append(b)
                size += len(b)
                return ref

            methods = []
            for name, W in self.weights.items():
                A = sp.csr_matrix(W)
                A.sort_indices()
                methods.append({"name": name, "n": int(W.shape[0]), "K": int(W.shape[1]),
                                "nnz": int(A.nnz), "min": float(W.min()), "max": float(W.max()),
                                "indptr": put(A.indptr, "int32"), "indices": put(A.indices, "int32"),
                                "data": put(A.data, "float64")})
            meta = {
                "dim": self.cage.dim,
                "cage": {"V": self.cage.V.tolist(), "F": self.cage.F.tolist(),
                         "E": self.cage.edges().tolist()},
                "mesh": {"V": put(self.mesh.V, "float32"), "F": put(self.mesh.F, "uint32")},
                "methods": methods,
                "cage_target": None if self.cage_target is None else self.cage_target.tolist(),
                "bytes": size,
            }
            self._payload = json.dumps(meta, separators=(",", ":")).encode(), b"".join(parts)
        return self._payload


def build_scene(methods: Sequence[CoordinateFunction], mesh: Mesh, cage_target=None,
                progress=None) -> Scene:
    """Evaluate every method at the mesh vertices (checked: inside the cage, finite).

    ``progress``, if given, is called with each method's label after it is evaluated.
    """
    if not methods:
        raise VBCError("no coordinate method for the viewer")
    cage = methods[0].cage
    if mesh.V.shape[1] != cage.dim:
        raise VBCError(f"the mesh is {mesh.V.shape[1]}D but the cage is {cage.dim}D; pass a mesh of the cage")
    weights = {}
    for lab, m in zip(method_labels(methods), methods):
        weights[lab] = evaluate_checked(m, mesh.V, "mesh vertices")
        if progress:
            progress(lab)
    tgt = None if cage_target is None else cage.with_vertices(cage_target)
    return Scene(cage=cage, mesh=mesh, weights=weights, cage_target=tgt)


def _static_bytes(name: str) -> bytes:
    return resources.files("vbc.viz").joinpath("static", name).read_bytes()


class _Handler(BaseHTTPRequestHandler):
    server_version = "vbc-viewer"
    protocol_version = "HTTP/1.1"

    def log_message(self, fmt, *args):  # quiet; errors go through send_error
        if self.server.verbose:  # type: ignore[attr-defined]
            super().log_message(fmt, *args)

    def _host_ok(self) -> bool:
        host = (self.headers.get("Host") or "").strip().lower()
        if host.startswith("["):
            name = host.split("]")[0] + "]"
        else:
            name = host.rsplit(":", 1)[0] if ":" in host else host
        return name in LOOPBACK_NAMES or name == self.server.bound_host  # type: ignore[attr-defined]

    def _send(self, status: int, body: bytes, ctype: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj) -> None:
        self._send(status, json.dumps(obj, separators=(",", ":")).encode(), "application/json")

    def do_GET(self):
        if not self._host_ok():
            return self._json(HTTPStatus.FORBIDDEN, {"error": "this viewer answers localhost only"})
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            return self._send(200, _static_bytes("index.html"), STATIC_FILES["index.html"])
        if path.startswith("/static/") and path[8:] in STATIC_FILES:
            name = path[8:]
            return self._send(200, _static_bytes(name), STATIC_FILES[name])
        if path == "/api/scene":
            return self._send(200, self.server.scene.payload()[0], "application/json")  # type: ignore
        if path == "/api/scene.bin":
            return self._send(200, self.server.scene.payload()[1], "application/octet-stream")  # type: ignore
        if path == "/api/health":
            return self._json(200, {"ok": True})
        return self._json(HTTPStatus.NOT_FOUND, {"error": f"no such page {path}"})

    do_HEAD = do_GET

    def do_POST(self):
        if not self._host_ok():
            return self._json(HTTPStatus.FORBIDDEN, {"error": "this viewer answers localhost only"})
        if self.path.split("?", 1)[0] != "/api/deform":
            return self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path}"})
        try:
            n = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            n = -1
        if not 0 < n <= MAX_BODY:
            return self._json(HTTPStatus.BAD_REQUEST, {"error": "send a JSON body {method, cage}"})
        try:
            req = json.loads(self.rfile.read(n))
            V = self.server.scene.deform(str(req["method"]), req["cage"])  # type: ignore
        except (ValueError, KeyError, TypeError) as e:
            return self._json(HTTPStatus.BAD_REQUEST, {"error": str(e).splitlines()[0] if str(e) else
                                                       type(e).__name__})
        return self._json(200, {"V": V.tolist()})


class ViewerServer:
    """An HTTP server for one :class:`Scene`.

    Parameters
    ----------
    scene : Scene
    host : str
        Interface to bind; 127.0.0.1 by default (loopback only).
    port : int
        0 picks a free port; see :attr:`url`.

    Examples
    --------
    >>> srv = ViewerServer(scene, port=0)   # doctest: +SKIP
    >>> srv.start(); print(srv.url); srv.stop()   # doctest: +SKIP
    """

    def __init__(self, scene: Scene, host: str = "127.0.0.1", port: int = 8765, verbose: bool = False):
        try:
            self.httpd = ThreadingHTTPServer((host, port), _Handler)
        except OSError as e:
            raise VBCError(f"cannot listen on {host}:{port} ({e.strerror or e}); pick another --port "
                           "(0 = any free port)")
        self.httpd.daemon_threads = True
        self.httpd.scene = scene  # type: ignore[attr-defined]
        self.httpd.verbose = verbose  # type: ignore[attr-defined]
        self.httpd.bound_host = host.lower()  # type: ignore[attr-defined]
        self.host = host
        self.port = int(self.httpd.server_address[1])
        self._thread: threading.Thread | None = None
        scene.payload()  # build once before the first request

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.port}/"

    def serve_forever(self) -> None:
        """Serve until :meth:`stop` (from another thread) or KeyboardInterrupt; then close."""
        try:
            self.httpd.serve_forever(poll_interval=0.2)
        finally:
            self.httpd.server_close()

    def start(self) -> "ViewerServer":
        """Serve in a background (daemon) thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="vbc-viewer", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self.httpd.shutdown()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self.httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *a):
        self.stop()
