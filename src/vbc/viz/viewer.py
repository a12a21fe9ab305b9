"""The interactive viewer of ``vbc view``: a local web page (three.js) served from this process.

The server sends the scene once, in two parts: ``GET /api/scene`` is small JSON (the cage, shapes,
ranges, and where each heavy array lies in the binary part), ``GET /api/scene.bin`` the heavy arrays
as little-endian typed arrays: the mesh (vertices float32, faces uint32) and, for every method, the
weights ``W = coords(mesh.V)`` as CSR (indptr, indices int32; data float64, so the page's
deformation matches Python's to rounding). The page deforms the mesh itself (``mesh' = W @ cage'``)
so dragging cage vertices is live. ``POST /api/deform`` returns Python's ``W @ cage'`` for checks.
``POST /api/export.glb`` returns the current binding as a skinned binary glTF, written by vbc's own
exporter (:mod:`vbc.applications.export`: one translation-only joint per cage vertex, the weights
capped to 4 / 8 / any number of influences or all of them, optionally the page's cage pose as a
one-frame joint animation), and reports what the cap costs on that pose in an ``X-VBC-Export`` header.

The server binds 127.0.0.1 by default and serves only its own static files. On loopback it answers
only requests whose ``Host`` header names a loopback address or the bound host (no DNS rebinding).
Off loopback (``--host 0.0.0.0``) it makes a random token, as Jupyter does, and answers only requests
that carry it: ``?token=`` in the printed URL, ``Authorization: token ...``, or the cookie the page
gets when it is loaded with the token (so its own imports and fetches carry it). A malformed request
gets 400 and a one-line JSON ``{"error": ...}``; the server goes on serving.
"""
from __future__ import annotations

import errno
import hmac
import ipaddress
import json
import secrets
import socket
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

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
TOKEN_BYTES = 32  # secrets.token_urlsafe: 43 characters
MAX_BODY_BASE, MAX_BODY_PER_NUMBER = 4096, 64  # a deform body: bytes + bytes per cage coordinate
DEFORM_BODY = '{"method": NAME, "cage": [[x, y(, z)], ...]}'
EXPORT_BODY = ('{"method": NAME, "max_influences": N or null (all), "cage": [[x, y(, z)], ...] (optional pose), '
               '"negative": "error" or "clamp" (optional)}')
GLB_TYPE = "model/gltf-binary"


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
    name : str
        The mesh's name (file stem): the exported mesh's name and the download's file name.
    """

    cage: Cage
    mesh: Mesh
    weights: dict[str, np.ndarray]
    cage_target: np.ndarray | None = None
    name: str = "mesh"
    _payload: tuple[bytes, bytes] | None = field(default=None, repr=False)

    def deform(self, method: str, cage_V) -> np.ndarray:
        """``W[method] @ cage_V`` (n, d)."""
        if method not in self.weights:
            raise VBCError(f"unknown method {method[:80]!r}; the viewer has {', '.join(self.weights)}")
        Vc = self.cage.with_vertices(np.asarray(cage_V, dtype=np.float64))
        return self.weights[method] @ Vc

    def export_glb(self, method: str, max_influences: int | None = None, cage_V=None,
                   negative: str = "error") -> tuple[bytes, dict]:
        """The binding of ``method`` as a skinned .glb, written by :func:`vbc.applications.export.glb_bytes`.

        Parameters
        ----------
        method : a name of :attr:`weights`
        max_influences : int >= 1, optional
            Keep this many weights per vertex (:func:`~vbc.applications.export.cap_influences`);
            None writes every non-zero weight.
        cage_V : (K, d) array, optional
            A cage pose (the page's current cage) stored as a one-frame joint animation; the capped
            error is measured on it.
        negative : {"error", "clamp"}
            Negative weights (glTF forbids them): refuse, or set them to 0 and renormalize
            (:func:`~vbc.applications.export.skin_weights`).

        Returns
        -------
        (glb bytes, report): ``report`` has ``method``, ``max_influences`` (the cap asked for or None),
        ``influences`` (the largest count written), ``n_vertices``, ``n_joints``, ``posed`` and, when
        capped, ``dropped_weight`` (mean, max) and, with a pose, ``error`` (max, mean relative to the
        mesh's bounding-box diagonal: :func:`~vbc.applications.export.capped_error`; it includes the
        clamping), and, when clamped, ``clamped`` (vertices, weights, min; max, mean on the pose).
        """
        from ..applications.export import SkinnedMesh, glb_bytes, skin_weights

        if method not in self.weights:
            raise VBCError(f"unknown method {method[:80]!r}; the viewer has {', '.join(self.weights)}")
        if max_influences is not None and (isinstance(max_influences, bool) or not isinstance(max_influences, int)
                                           or max_influences < 1):
            raise VBCError(f"max_influences {max_influences!r}: give a whole number >= 1, or null for all weights")
        if negative not in ("error", "clamp"):
            raise VBCError(f"negative {str(negative)[:40]!r}: use \"error\" or \"clamp\" (glTF forbids negative weights)")
        P = None if cage_V is None else self.cage.with_vertices(np.asarray(cage_V, dtype=np.float64))
        W, changes = skin_weights(self.weights[method], self.mesh.V, self.cage.V, ".glb", negative=negative,
                                  max_influences=max_influences, poses=[] if P is None else [P], method=method,
                                  clamp_hint="tick 'clamp negative weights'")
        report = {"method": method, "max_influences": max_influences, "n_vertices": int(W.shape[0]),
                  "n_joints": int(W.shape[1]), "posed": P is not None}
        if "capped" in changes:
            report["dropped_weight"] = changes["capped"]["dropped_weight"]
            if P is not None:
                report["error"] = {"max": changes["capped"]["max"], "mean": changes["capped"]["mean"]}
        if "clamped" in changes:
            report["clamped"] = changes["clamped"]
        sm = SkinnedMesh(V=self.mesh.V, F=self.mesh.F, W=W, cage_V=self.cage.V,
                         frames=None if P is None else P[None], name=self.name,
                         meta={"method": method, "max_influences": max_influences})
        report["influences"] = sm.max_influences
        return glb_bytes(sm), report

    def export_filename(self, method: str, max_influences: int | None) -> str:
        """``<mesh>-<method>-<N or all>.glb`` with only ``[A-Za-z0-9._-]`` kept."""
        raw = f"{self.name}-{method}-{'all' if max_influences is None else max_influences}"
        return "".join(c if c.isalnum() and c.isascii() or c in "._-" else "_" for c in raw)[:120] + ".glb"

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
                progress=None, name: str = "mesh") -> Scene:
    """Evaluate every method at the mesh vertices (checked: inside the cage, finite).

    ``progress``, if given, is called with each method's label after it is evaluated; ``name`` names
    the mesh in exported files.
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
    return Scene(cage=cage, mesh=mesh, weights=weights, cage_target=tgt, name=name)


def _static_bytes(name: str) -> bytes:
    return resources.files("vbc.viz").joinpath("static", name).read_bytes()


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address, IPv6 with or without brackets) is this machine only."""
    h = host.strip().lower()
    if h in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(h.strip("[]")).is_loopback
    except ValueError:
        return False


def _json_object(body: bytes, shape: str) -> dict:
    """The JSON object in ``body``; VBCError (one line, ending 'send <shape>') otherwise."""
    try:
        req = json.loads(body)
    except RecursionError:
        raise VBCError(f"the JSON body is nested too deeply; send {shape}") from None
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError, too many digits
        why = ("a number has more digits than Python converts" if "int_max_str_digits" in str(e)
               else str(e).splitlines()[0])
        raise VBCError(f"the body is not JSON ({why}); send {shape}") from None
    if not isinstance(req, dict):
        raise VBCError(f"the JSON body must be an object; send {shape}")
    if not isinstance(req.get("method"), str):
        raise VBCError(f"'method' must be a method name (a string); send {shape}")
    return req


def _check_cage_list(cage, shape: str) -> list:
    number = (int, float)
    if not (isinstance(cage, list) and all(
            isinstance(p, list) and all(isinstance(c, number) and not isinstance(c, bool) for c in p)
            for p in cage) and len({len(p) for p in cage}) <= 1):
        raise VBCError("'cage' must be a list of vertices, each a list of the same count of numbers; "
                       f"send {shape}")
    try:
        return [[float(c) for c in p] for p in cage]
    except OverflowError:  # a JSON integer beyond float range (e.g. 400 digits)
        raise VBCError(f"'cage' has a number beyond the float range; send {shape}") from None


def parse_deform_request(body: bytes) -> tuple[str, list]:
    """``(method, cage)`` from the JSON body of ``POST /api/deform``; VBCError (one line) if malformed.

    The body must be an object ``{"method": str, "cage": [[x, y(, z)], ...]}`` (numbers only); the
    cage's shape and values are checked by :meth:`Scene.deform`.
    """
    req = _json_object(body, DEFORM_BODY)
    return req["method"], _check_cage_list(req.get("cage"), DEFORM_BODY)


def parse_export_request(body: bytes) -> tuple[str, int | None, list | None, str]:
    """``(method, max_influences, cage, negative)`` from the JSON body of ``POST /api/export.glb``.

    ``{"method": str, "max_influences": int >= 1 | null | "all", "cage": [[x, y(, z)], ...],
    "negative": "error" | "clamp"}``; the cage (a pose) and ``negative`` (default "error") are
    optional. VBCError (one line) if malformed; the cage's shape and values are checked by
    :meth:`Scene.export_glb`.
    """
    req = _json_object(body, EXPORT_BODY)
    cap = req.get("max_influences")
    if cap == "all":
        cap = None
    if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
        raise VBCError(f"'max_influences' {repr(cap)[:40]}: give a whole number >= 1, or null / \"all\" for every "
                       f"weight; send {EXPORT_BODY}")
    negative = req.get("negative", "error")
    if negative not in ("error", "clamp"):
        raise VBCError(f"'negative' {repr(negative)[:40]}: give \"error\" or \"clamp\"; send {EXPORT_BODY}")
    cage = req.get("cage")
    return req["method"], cap, None if cage is None else _check_cage_list(cage, EXPORT_BODY), negative


class _Handler(BaseHTTPRequestHandler):
    server_version = "vbc-viewer"
    protocol_version = "HTTP/1.1"
    timeout = 60  # seconds a client may stall mid-request before its connection is closed
    server: "_Server"

    def log_message(self, fmt, *args):  # quiet; errors go through send_error
        if self.server.verbose:
            super().log_message(fmt, *args)

    def _host_ok(self) -> bool:
        host = (self.headers.get("Host") or "").strip().lower()
        if host.startswith("["):
            name = host.split("]")[0] + "]"
        else:
            name = host.rsplit(":", 1)[0] if ":" in host else host
        return name in LOOPBACK_NAMES or name == self.server.bound_host

    def _offered_tokens(self) -> list[str]:
        """Tokens this request carries: ``?token=``, ``Authorization: token ...``, the page's cookie."""
        got = parse_qs(urlsplit(self.path).query).get("token", [])
        scheme, _, value = (self.headers.get("Authorization") or "").strip().partition(" ")
        if scheme.lower() in ("token", "bearer"):
            got.append(value.strip())
        # each Cookie header split by hand: SimpleCookie drops them all if any one (another site's on
        # this host: cookies ignore the port) is not to its taste, spaces or JSON in a value
        for header in self.headers.get_all("Cookie") or ():
            for part in header.split(";"):
                name, eq, value = part.strip().partition("=")
                if eq and name.strip() == self.server.cookie_name:
                    got.append(value.strip().strip('"'))
        return got

    def _refusal(self) -> str | None:
        """Why this request is refused (the 403 message), or None if it may pass.

        With a token (off loopback) the token is the access control and the Host header is not looked
        at; without one only Host headers naming a loopback address or the bound host pass (no DNS
        rebinding).
        """
        token = self.server.token
        if token is None:
            if not (self.headers.get("Host") or "").strip():
                return "the request has no Host header; send one naming this viewer (localhost:PORT)"
            return None if self._host_ok() else "this viewer answers localhost only"
        want = token.encode()
        if any(hmac.compare_digest(t.encode("utf-8", "replace"), want) for t in self._offered_tokens()):
            return None
        return "this viewer needs its token: open the URL that vbc view printed (.../?token=...)"

    def _send(self, status: int, body: bytes, ctype: str, headers: Sequence[tuple[str, str]] = ()) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")  # the token stays out of Referer headers
        for k, v in headers:
            self.send_header(k, v)
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj, headers: Sequence[tuple[str, str]] = ()) -> None:
        self._send(status, json.dumps(obj, separators=(",", ":")).encode(), "application/json", headers)

    def do_GET(self):
        why = self._refusal()
        if why:
            return self._json(HTTPStatus.FORBIDDEN, {"error": why})
        path = urlsplit(self.path).path
        if path in ("/", "/index.html"):
            # the page's own requests (module imports, fetches) then carry the token as a cookie
            cookie = () if self.server.token is None else (
                ("Set-Cookie", f"{self.server.cookie_name}={self.server.token}; Path=/; HttpOnly; "
                               "SameSite=Strict"),)
            return self._send(200, _static_bytes("index.html"), STATIC_FILES["index.html"], cookie)
        if path.startswith("/static/") and path[8:] in STATIC_FILES:
            name = path[8:]
            return self._send(200, _static_bytes(name), STATIC_FILES[name])
        if path.startswith("/api/") and self.server.scene is None:
            return self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": "the scene is still being computed"})
        if path == "/api/scene":
            return self._send(200, self.server.scene.payload()[0], "application/json")
        if path == "/api/scene.bin":
            return self._send(200, self.server.scene.payload()[1], "application/octet-stream")
        if path == "/api/health":
            return self._json(200, {"ok": True})
        return self._json(HTTPStatus.NOT_FOUND, {"error": f"no such page {path}"})

    do_HEAD = do_GET

    def _bad_request(self, message: str) -> None:
        self._json(HTTPStatus.BAD_REQUEST, {"error": message})

    def send_error(self, code, message=None, explain=None):
        """Protocol-level errors (a malformed request line, an unknown method, a too long URL or
        header, an unsupported HTTP version) as one JSON line too; Python's default is an HTML page.
        An unknown method is a 405 naming the methods served."""
        self.close_connection = True
        if getattr(self, "request_version", None) in (None, "HTTP/0.9"):
            self.request_version = "HTTP/1.0"  # a status line even for a request line we could not read
        headers: tuple = ()
        if code == HTTPStatus.NOT_IMPLEMENTED:  # BaseHTTPRequestHandler's answer to an unknown method
            code = HTTPStatus.METHOD_NOT_ALLOWED
            message = f"method {str(self.command)[:40]!r} is not served; use GET, HEAD or POST"
            headers = (("Allow", "GET, HEAD, POST"),)
        try:
            phrase = HTTPStatus(code).phrase
        except ValueError:
            phrase = "error"
        line = " ".join(str(message or phrase).split())[:300]
        self._json(int(code), {"error": line}, headers)

    def do_POST(self):
        why = self._refusal()
        if why:
            self.close_connection = True  # the body is not read
            return self._json(HTTPStatus.FORBIDDEN, {"error": why})
        path = urlsplit(self.path).path
        if path not in ("/api/deform", "/api/export.glb"):
            self.close_connection = True
            return self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path}"})
        shape = DEFORM_BODY if path == "/api/deform" else EXPORT_BODY
        scene = self.server.scene
        if scene is None:
            self.close_connection = True
            return self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": "the scene is still being computed"})
        limit = MAX_BODY_BASE + MAX_BODY_PER_NUMBER * scene.cage.V.size
        if self.headers.get("Transfer-Encoding"):
            self.close_connection = True
            return self._bad_request(f"Transfer-Encoding {self.headers['Transfer-Encoding'][:40]!r}: chunked or "
                                     f"encoded bodies are not read; send a Content-Length and {shape}")
        if len(self.headers.get_all("Content-Length") or ()) > 1:
            self.close_connection = True
            return self._bad_request("the request has more than one Content-Length header; send one")
        length = (self.headers.get("Content-Length") or "").strip()
        if not (length.isascii() and length.isdigit() and 0 < int(length) <= limit):  # "²".isdigit()
            self.close_connection = True
            return self._bad_request(f"Content-Length {length or 'missing'}: send a JSON body of 1 to "
                                     f"{limit} bytes, {shape}")
        try:
            body = self.rfile.read(int(length))
        except TimeoutError:
            self.close_connection = True
            return self._bad_request(f"the body did not arrive within {self.timeout} s")
        try:
            if path == "/api/deform":
                V = scene.deform(*parse_deform_request(body))
            else:
                method, cap, cage, negative = parse_export_request(body)
                glb, report = scene.export_glb(method, cap, cage, negative)
        except VBCError as e:
            return self._bad_request(str(e).splitlines()[0])
        if path == "/api/deform":
            return self._json(200, {"V": V.tolist()})
        fname = scene.export_filename(method, cap)
        return self._send(200, glb, GLB_TYPE, (
            ("Content-Disposition", f'attachment; filename="{fname}"'),
            ("X-VBC-Export", json.dumps(report, separators=(",", ":")))))


class _Server(ThreadingHTTPServer):
    """The HTTP server: its scene, its token (None on loopback) and one-line error reports."""

    daemon_threads = True

    def __init__(self, address, scene: Scene | None, token: str | None, verbose: bool):
        if ":" in address[0]:  # an IPv6 address (::1, ::)
            self.address_family = socket.AF_INET6
        super().__init__(address, _Handler)
        self.scene, self.token, self.verbose = scene, token, verbose
        self.bound_host = address[0].lower()
        self.cookie_name = f"vbc-viewer-token-{self.server_address[1]}"  # cookies ignore the port

    def handle_error(self, request, client_address):
        """A request that failed past its handler (the client hung up, ...): one line, no traceback."""
        e = sys.exc_info()[1]
        if self.verbose or not isinstance(e, (ConnectionError, TimeoutError)):
            print(f"vbc view: request from {client_address[0]} failed: {type(e).__name__}: {e}",
                  file=sys.stderr)


class ViewerServer:
    """An HTTP server for one :class:`Scene`.

    Parameters
    ----------
    scene : Scene or None
        None: bind the port now and give the scene later (:meth:`set_scene`).
    host : str
        Interface to bind; 127.0.0.1 by default (loopback only).
    port : int
        0 picks a free port; see :attr:`url`.
    require_token : bool, optional
        Accept only requests that carry :attr:`token` (``?token=``, ``Authorization: token ...`` or
        the cookie the page gets on its first load). Default: exactly when ``host`` is not loopback.
        With a token the ``Host`` header is not checked; without one it must name a loopback address
        or ``host``.

    Attributes
    ----------
    token : str or None
        A fresh random token (``secrets.token_urlsafe``), None when not required.

    Examples
    --------
    >>> srv = ViewerServer(scene, port=0)   # doctest: +SKIP
    >>> srv.start(); print(srv.url); srv.stop()   # doctest: +SKIP
    """

    def __init__(self, scene: Scene | None, host: str = "127.0.0.1", port: int = 8765, verbose: bool = False,
                 require_token: bool | None = None):
        given = host
        host = host.strip()
        if host.startswith("[") and host.endswith("]"):  # "[::1]" as in a URL: the address itself
            host = host[1:-1]
        if not host:
            raise VBCError("--host '': give an address of this machine, e.g. 127.0.0.1 (default), ::1, or 0.0.0.0 "
                           "for every interface")
        if require_token is None:
            require_token = not is_loopback(host)
        self.token = secrets.token_urlsafe(TOKEN_BYTES) if require_token else None
        try:
            self.httpd = _Server((host, port), scene, self.token, verbose)
        except socket.gaierror as e:
            raise VBCError(f"--host {given}: not an address of this machine ({e.strerror or e}); give an IPv4 "
                           "or IPv6 address or name, e.g. 127.0.0.1 (default), ::1 or 0.0.0.0") from None
        except OSError as e:
            fix = ("pick another --port (0 = any free port)" if e.errno in (errno.EADDRINUSE, errno.EACCES)
                   else "give an address of this machine as --host (127.0.0.1, ::1, 0.0.0.0)")
            raise VBCError(f"cannot listen on {given}:{port} ({e.strerror or e}); {fix}") from None
        self.host = host
        self.port = int(self.httpd.server_address[1])
        self._thread: threading.Thread | None = None
        if scene is not None:
            self.set_scene(scene)

    def set_scene(self, scene: Scene) -> None:
        """Show ``scene`` (its payload built now, before the first request). A server made with no
        scene holds its port while the scene is computed (``vbc view`` binds first, so a port in
        use is refused before minutes of binding) and answers its API with 503 until then."""
        scene.payload()
        self.httpd.scene = scene

    @property
    def url(self) -> str:
        """The page's address, with ``?token=`` when one is required; a wildcard host (0.0.0.0, ::)
        is written as this machine's name."""
        h = socket.gethostname() if self.host in ("", "0.0.0.0", "::") else self.host
        h = f"[{h}]" if ":" in h else h
        return f"http://{h}:{self.port}/" + ("" if self.token is None else f"?token={self.token}")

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
