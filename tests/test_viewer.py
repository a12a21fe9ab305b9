"""The interactive viewer: scene, HTTP server, ``vbc view`` process, and an end-to-end drag in Chromium."""
from __future__ import annotations

import contextlib
import http.client
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from .viz_doubles import PolygonMVC, TetBarycentric, tet_cage, tet_inner_mesh

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "src" / "vbc" / "data"
SCREENSHOT_DIR = os.environ.get("VBC_SCREENSHOT_DIR")  # optional: also keep the e2e screenshot here


def _gingerbread():
    from vbc.geometry import read_cage, read_mesh

    cage = read_cage(DATA / "2d" / "gingerbread_cage.txt")
    return cage, read_mesh(DATA / "2d" / "gingerbread_mesh.obj")


@pytest.fixture
def scene2d():
    from vbc.viz.viewer import build_scene

    cage, mesh = _gingerbread()
    return build_scene([PolygonMVC(cage)], mesh)


@pytest.fixture
def server2d(scene2d):
    from vbc.viz.viewer import ViewerServer

    srv = ViewerServer(scene2d, port=0).start()
    yield srv
    srv.stop()


def _get(url, host=None, timeout=5.0):
    req = urllib.request.Request(url, headers={"Host": host} if host else {})
    with urllib.request.urlopen(req, timeout=timeout) as r:
        return r.status, r.headers.get("Content-Type"), r.read()


def _post(url, obj, timeout=5.0):
    req = urllib.request.Request(url, data=json.dumps(obj).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=timeout) as r:
        return json.loads(r.read())


def _request(srv, method, path, body=None, headers=None):
    """One raw request to ``srv`` (any headers, any body bytes): ``(status, headers, body)``."""
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5.0)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        r = conn.getresponse()
        return r.status, r.headers, r.read()
    finally:
        conn.close()


def _read_payload(meta: bytes, blob: bytes):
    """Parse the scene as viewer.js does: JSON whose array references are views into the blob."""
    obj = json.loads(meta)
    assert obj["bytes"] == len(blob)

    def arr(ref):
        assert ref["offset"] % 8 == 0  # a Float64Array view needs it
        return np.frombuffer(blob, dtype=np.dtype(ref["dtype"]).newbyteorder("<"), offset=ref["offset"],
                             count=int(np.prod(ref["shape"]))).reshape(ref["shape"])

    obj["mesh"] = {k: arr(v) for k, v in obj["mesh"].items()}
    for m in obj["methods"]:
        for k in ("indptr", "indices", "data"):
            m[k] = arr(m[k])
    return obj


def test_scene_payload_round_trips_W_exactly_and_the_mesh_to_float32(scene2d):
    """The binary W the page reads rebuilds the dense W exactly, and W @ cage = mesh (linear precision)."""
    import scipy.sparse as sp

    obj = _read_payload(*scene2d.payload())
    m = obj["methods"][0]
    assert m["data"].dtype == np.float64 and m["indices"].dtype == m["indptr"].dtype == np.int32
    W = sp.csr_matrix((m["data"], m["indices"], m["indptr"]), shape=(m["n"], m["K"]))
    assert m["nnz"] == W.nnz and W.has_sorted_indices
    np.testing.assert_array_equal(W.toarray(), scene2d.weights[m["name"]])
    V = obj["mesh"]["V"]
    assert V.dtype == np.float32 and V.shape == scene2d.mesh.V.shape
    np.testing.assert_allclose(V, scene2d.mesh.V, rtol=2.0**-24, atol=0)  # float32 rounding
    np.testing.assert_array_equal(obj["mesh"]["F"], scene2d.mesh.F)
    np.testing.assert_allclose(W @ np.array(obj["cage"]["V"]), scene2d.mesh.V, atol=1e-9)
    assert obj["dim"] == 2 and len(obj["cage"]["E"]) == 20
    assert scene2d.payload() is scene2d.payload()  # built once


def test_scene_payload_is_12_bytes_per_nonzero_plus_the_mesh_and_under_half_the_json():
    """20k points in a tetrahedron: the blob is what its format says (8 + 4 bytes per nonzero, 4 per
    row, float32 V, uint32 F, < 8 bytes padding per array), the JSON part stays small, and the whole
    is under half of the same CSR arrays, V and F written as JSON text (the old format)."""
    import scipy.sparse as sp

    from vbc.geometry.io import Mesh
    from vbc.viz.viewer import Scene

    rng = np.random.default_rng(0)
    cage, n, m = tet_cage(), 20_000, 40_000
    B = rng.dirichlet(np.ones(4), size=n)  # (n, 4) barycentric coordinates, dense
    mesh = Mesh(V=B @ cage.V, F=rng.integers(0, n, size=(m, 3)))
    meta, blob = Scene(cage=cage, mesh=mesh, weights={"tet": B}).payload()
    assert len(blob) <= 12 * B.size + 4 * (n + 1) + 4 * 3 * n + 4 * 3 * m + 5 * 7
    assert len(meta) < 1000
    A = sp.csr_matrix(B)
    as_json = len(json.dumps({"indptr": A.indptr.tolist(), "indices": A.indices.tolist(),
                              "data": A.data.tolist(), "V": mesh.V.tolist(), "F": mesh.F.tolist()}))
    assert len(meta) + len(blob) < 0.5 * as_json


def test_server_serves_page_static_and_api_on_localhost_and_stops(server2d, scene2d):
    assert server2d.url.startswith("http://127.0.0.1:")
    st, ct, body = _get(server2d.url)
    assert st == 200 and ct.startswith("text/html") and b"viewer.js" in body
    for name in ("viewer.js", "vbc-three.min.js", "LICENSE-three.js.txt"):
        st, _, body = _get(server2d.url + "static/" + name)
        assert st == 200 and len(body) > 100
    _, ct, meta = _get(server2d.url + "api/scene")
    assert ct == "application/json" and meta == scene2d.payload()[0]
    _, ct, blob = _get(server2d.url + "api/scene.bin")
    assert ct == "application/octet-stream" and blob == scene2d.payload()[1]
    # the deform endpoint is W @ cage'
    rng = np.random.default_rng(0)
    V2 = scene2d.cage.V + rng.normal(scale=5.0, size=scene2d.cage.V.shape)
    name = next(iter(scene2d.weights))
    got = np.array(_post(server2d.url + "api/deform", {"method": name, "cage": V2.tolist()})["V"])
    np.testing.assert_allclose(got, scene2d.weights[name] @ V2, rtol=0, atol=1e-12)
    with pytest.raises(urllib.error.HTTPError) as e:
        _post(server2d.url + "api/deform", {"method": name, "cage": V2[:3].tolist()})
    assert e.value.code == 400
    with pytest.raises(urllib.error.HTTPError) as e:
        _get(server2d.url + "static/../viewer.py")
    assert e.value.code == 404
    for page in ("api/scene", "api/scene.bin"):
        with pytest.raises(urllib.error.HTTPError) as e:  # DNS-rebinding guard
            _get(server2d.url + page, host="evil.example:80")
        assert e.value.code == 403
    url = server2d.url
    server2d.stop()
    with pytest.raises(OSError):
        _get(url, timeout=1.0)
    server2d.stop = lambda: None  # fixture teardown: already stopped


def test_host_is_loopback_only_for_this_machine():
    from vbc.viz.viewer import is_loopback

    for h in ("127.0.0.1", "127.0.0.2", "localhost", "LocalHost", "::1", "[::1]"):
        assert is_loopback(h), h
    for h in ("0.0.0.0", "", "192.168.1.5", "10.0.0.1", "example.org", "::", "127.0.0.1.example.org"):
        assert not is_loopback(h), h


@pytest.fixture
def network_server(scene2d):
    """A server in network mode (token required), bound to 127.0.0.1 so nothing else can reach it."""
    from vbc.viz.viewer import ViewerServer

    with ViewerServer(scene2d, port=0, require_token=True) as srv:
        yield srv


def test_network_server_refuses_requests_without_or_with_a_wrong_token_even_with_a_loopback_host(
        network_server, scene2d):
    srv = network_server
    tok = srv.token
    assert tok is not None and len(tok) >= 40 and srv.url.endswith(f"/?token={tok}")
    cage = scene2d.cage.V.tolist()
    body = json.dumps({"method": next(iter(scene2d.weights)), "cage": cage}).encode()
    wrong = [{}, {"Host": "127.0.0.1"}, {"Host": f"localhost:{srv.port}"},  # forged Host: no pass
             {"Authorization": "token " + tok[:-1]}, {"Authorization": "token " + tok + "x"},
             {"Authorization": "token"}, {"Authorization": tok},  # no scheme
             {"Authorization": "token " + tok[:-1] + "\xe9"},  # not ASCII
             {"Cookie": f"vbc-viewer-token-{srv.port}={tok[::-1]}"},
             {"Cookie": f"vbc-viewer-token-{srv.port + 1}={tok}"},  # another viewer's cookie
             {"Cookie": "\x00;;=="}]
    for path in ("/", "/static/viewer.js", "/api/scene", "/api/scene.bin", "/api/health",
                 f"/?token={tok[:-1]}", f"/api/scene?token={tok.upper()}", "/api/scene?token="):
        for h in wrong:
            st, _, b = _request(srv, "GET", path, headers=h)
            assert st == 403, (path, h)
            assert "token" in json.loads(b)["error"]
    for h in wrong:
        st, _, _ = _request(srv, "POST", "/api/deform", body=body, headers=h)
        assert st == 403, h


def test_network_server_accepts_the_token_as_query_header_or_the_cookie_the_page_sets(network_server,
                                                                                      scene2d):
    srv = network_server
    tok = srv.token
    st, hd, page = _request(srv, "GET", f"/?token={tok}", headers={"Host": "viewer.example:80"})
    assert st == 200 and b"viewer.js" in page  # off loopback the Host header is not the check
    assert hd["Referrer-Policy"] == "no-referrer"
    cookie = hd["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/" in cookie
    jar = {"Cookie": cookie.split(";")[0]}
    assert jar["Cookie"] == f"vbc-viewer-token-{srv.port}={tok}"
    meta, blob = scene2d.payload()
    assert _request(srv, "GET", "/api/scene", headers=jar)[2] == meta
    assert _request(srv, "GET", "/static/viewer.js", headers=jar)[0] == 200
    # another site's cookies on this host (cookies ignore the port) that SimpleCookie refuses whole
    for other in ("msg=hello world", 'prefs={"theme":"dark"}', "caf\u00e9=1", "=;;", 'q="a b"'):
        for both in (f"{jar['Cookie']}; {other}", f"{other}; {jar['Cookie']}"):
            assert _request(srv, "GET", "/api/scene", headers={"Cookie": both.encode().decode("latin-1")})[2] == meta
    assert _request(srv, "GET", "/api/scene.bin", headers={"Authorization": f"token {tok}"})[2] == blob
    assert _request(srv, "GET", f"/api/health?token={tok}")[0] == 200
    V2 = scene2d.cage.V * 2.0
    name = next(iter(scene2d.weights))
    st, _, b = _request(srv, "POST", "/api/deform", body=json.dumps({"method": name, "cage": V2.tolist()}),
                        headers={"Authorization": f"Bearer {tok}"})
    assert st == 200
    np.testing.assert_allclose(json.loads(b)["V"], scene2d.weights[name] @ V2, rtol=0, atol=1e-12)


def test_each_network_server_has_its_own_token_and_a_loopback_one_none_and_keeps_the_host_check(scene2d):
    from vbc.viz.viewer import ViewerServer

    with ViewerServer(scene2d, port=0, require_token=True) as a, \
            ViewerServer(scene2d, port=0, require_token=True) as b:
        assert a.token != b.token
        assert _request(a, "GET", f"/api/health?token={b.token}")[0] == 403
    with ViewerServer(scene2d, port=0) as srv:
        assert srv.token is None and "token" not in srv.url
        assert _request(srv, "GET", "/api/health")[0] == 200
        assert "Set-Cookie" not in _request(srv, "GET", "/")[1]
        for h in ({"Host": "evil.example"}, {"Host": "evil.example", "Authorization": "token x"},
                  {"Host": f"127.0.0.1.evil.example:{srv.port}"}):
            st, _, b = _request(srv, "GET", "/api/scene?token=x", headers=h)
            assert st == 403 and "localhost only" in json.loads(b)["error"]


# body -> a word of the 400 message; nesting of 5000 fits the gingerbread's body limit (6656 bytes)
BAD_BODIES = {
    "nested arrays": (b"[" * 5000, "nested too deeply"),
    "nested in a field": (b'{"method": "m", "cage": ' + b"[" * 5000, "nested too deeply"),
    "nested objects": (b'{"a":' * 1300, "nested too deeply"),
    "nested too long": (b"[" * 100_000, "Content-Length 100000"),
    "not JSON": (b"method=mvc", "not JSON"),
    "not UTF-8": (b"\xff\xfe\xfd{}", "not JSON"),
    "truncated": (b'{"method": "mvc-double", "cage": [[1, 2]', "not JSON"),
    "an array": (b"[[0, 0], [1, 1]]", "an object"),
    "a string": (b'"mvc-double"', "an object"),
    "null": (b"null", "an object"),
    "no method": (b'{"cage": [[0, 0]]}', "'method'"),
    "method a number": (b'{"method": 3, "cage": [[0, 0]]}', "'method'"),
    "cage a string": (b'{"method": "mvc-double", "cage": "[[0, 0]]"}', "'cage'"),
    "cage of strings": (b'{"method": "mvc-double", "cage": [["0", "0"]]}', "'cage'"),
    "cage of booleans": (b'{"method": "mvc-double", "cage": [[true, false]]}', "'cage'"),
    "cage ragged": (b'{"method": "mvc-double", "cage": [[0, 0], [1]]}', "'cage'"),
    "cage too deep": (b'{"method": "mvc-double", "cage": [[[0, 0]]]}', "'cage'"),
    "cage empty": (b'{"method": "mvc-double", "cage": []}', "shape"),
    "cage too few": (b'{"method": "mvc-double", "cage": [[0, 0], [1, 1]]}', "2 vertices"),
    "cage NaN": (b'{"method": "mvc-double", "cage": [[NaN, 0]' + b", [0, 0]" * 19 + b"]}", "NaN"),
    "cage inf": (b'{"method": "mvc-double", "cage": [[1e999, 0]' + b", [0, 0]" * 19 + b"]}", "infinite"),
    "huge integer": (b'{"method": "mvc-double", "cage": [[' + b"9" * 5000 + b", 0]]}", "not JSON"),
    "integer beyond float": (b'{"method": "mvc-double", "cage": [[' + b"9" * 400 + b", 0]]}", "float range"),
    "unknown method": (b'{"method": "' + b"x" * 2000 + b'", "cage": [[0, 0]]}', "unknown method"),
}


@pytest.mark.parametrize("what", list(BAD_BODIES))
def test_a_malformed_deform_body_gets_400_with_one_line_and_the_server_goes_on(server2d, scene2d, capfd,
                                                                              what):
    body, word = BAD_BODIES[what]
    st, hd, b = _request(server2d, "POST", "/api/deform", body=body,
                         headers={"Content-Type": "application/json"})
    msg = json.loads(b)["error"]
    assert st == 400 and hd["Content-Type"] == "application/json" and word in msg, msg
    assert msg and "\n" not in msg and len(msg) < 300, msg
    _, err = capfd.readouterr()
    assert "Traceback" not in err and "Error" not in err, err
    # still serving, on a new connection and with a valid request
    assert _request(server2d, "GET", "/api/health")[0] == 200
    name = next(iter(scene2d.weights))
    V = np.array(_post(server2d.url + "api/deform", {"method": name, "cage": scene2d.cage.V.tolist()})["V"])
    np.testing.assert_allclose(V, scene2d.mesh.V, atol=1e-9)


@pytest.mark.parametrize("length", ["0", "-1", "12abc", "1e3", str(10**9), str(4096 + 64 * 40 + 1)])
def test_a_bad_or_oversized_content_length_gets_400_and_the_body_is_not_read(server2d, capfd, length):
    """The gingerbread cage has 20 vertices x 2 coordinates: 4096 + 64 * 40 bytes at most."""
    conn = http.client.HTTPConnection("127.0.0.1", server2d.port, timeout=5.0)
    try:
        conn.putrequest("POST", "/api/deform")
        conn.putheader("Content-Length", length)
        conn.endheaders()  # no body: a server that waited for it would time out here
        r = conn.getresponse()
        assert r.status == 400 and "Content-Length" in json.loads(r.read())["error"]
        assert r.headers["Connection"] == "close"
    finally:
        conn.close()
    assert "Traceback" not in capfd.readouterr().err
    assert _request(server2d, "GET", "/api/health")[0] == 200


def test_scene_3d_deform_is_the_affine_map_of_a_tetrahedron_cage():
    """Barycentric coordinates of a tetrahedron: W @ cage' equals the affine map cage -> cage'."""
    from vbc.viz.viewer import build_scene

    cage, mesh = tet_cage(), tet_inner_mesh()
    sc = build_scene([TetBarycentric(cage)], mesh, cage_target=cage.V * 2.0 + 1.0)
    np.testing.assert_allclose(sc.deform("tet-double", sc.cage_target), mesh.V * 2.0 + 1.0, atol=1e-12)


# --------------------------------------------------------------------------- the .glb download
def read_glb(data: bytes):
    """A minimal independent .glb reader: ``(json, accessor(i) -> array)`` (float / ubyte / ushort / uint)."""
    import struct

    magic, version, total = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and total == len(data)
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A
    doc = json.loads(data[20:20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    assert btype == 0x004E4942
    bin_ = data[28 + jlen:28 + jlen + blen]
    dtypes = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}

    def accessor(i):
        a = doc["accessors"][i]
        v = doc["bufferViews"][a["bufferView"]]
        dt = np.dtype(dtypes[a["componentType"]]).newbyteorder("<")
        w = width[a["type"]]
        arr = np.frombuffer(bin_, dtype=dt, count=a["count"] * w, offset=v.get("byteOffset", 0) + a.get("byteOffset", 0))
        return arr.reshape(a["count"], w) if w > 1 else arr

    return doc, accessor


def glb_skin_weights(data: bytes, K: int) -> np.ndarray:
    """The dense (n, K) skin weights of a vbc .glb, summed over its JOINTS_n / WEIGHTS_n sets."""
    doc, acc = read_glb(data)
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    n = doc["accessors"][attrs["POSITION"]]["count"]
    W = np.zeros((n, K))
    s = 0
    while f"JOINTS_{s}" in attrs:
        J, Wt = acc(attrs[f"JOINTS_{s}"]), acc(attrs[f"WEIGHTS_{s}"])
        np.add.at(W, (np.repeat(np.arange(n), 4), J.ravel().astype(np.int64)), Wt.ravel().astype(np.float64))
        s += 1
    return W


def top_n(W, n):
    """The n largest |w| of each row kept and renormalized (written out here, independent of vbc's cap)."""
    out = np.zeros_like(W)
    idx = np.argsort(-np.abs(W), axis=1, kind="stable")[:, :n]
    rows = np.arange(len(W))[:, None]
    out[rows, idx] = W[rows, idx]
    return out / out.sum(1, keepdims=True)


def _post_raw(srv, path, obj):
    return _request(srv, "POST", path, body=json.dumps(obj).encode(), headers={"Content-Type": "application/json"})


def clamped(W):
    """W with its negative weights set to 0 and each row renormalized (written out here)."""
    out = np.where(W < 0, 0.0, W)
    return out / out.sum(1, keepdims=True)


@pytest.mark.parametrize("cap", [4, 8, None])
def test_export_glb_download_is_the_capped_binding_with_the_posted_pose_and_reports_its_error(server2d, scene2d,
                                                                                            cap):
    """POST /api/export.glb with "negative": "clamp": the .glb (read by a reader written here) holds the
    mesh in file order, W with its negative weights (MVC in the concave gingerbread) set to 0, the
    top-``cap`` weights kept, renormalized (all of them for null), one joint per cage vertex at its rest
    position, the posted cage as the one-frame joint translations; the header reports the error of
    the changes on that pose, |(W_file - W)(P - V)| / bbox diagonal, computed here from scratch."""
    rng = np.random.default_rng(7)
    name = next(iter(scene2d.weights))
    W, V = scene2d.weights[name], scene2d.cage.V
    assert W.min() < -1e-3  # the clamping is exercised
    P = V + rng.normal(scale=0.05 * np.ptp(V), size=V.shape)
    st, hd, body = _post_raw(server2d, "/api/export.glb", {"method": name, "max_influences": cap, "cage": P.tolist(),
                                                           "negative": "clamp"})
    assert st == 200 and hd["Content-Type"] == "model/gltf-binary"
    assert hd["Content-Disposition"] == f'attachment; filename="mesh-{name}-{cap or "all"}.glb"'
    doc, acc = read_glb(body)
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    np.testing.assert_allclose(acc(attrs["POSITION"])[:, :2], scene2d.mesh.V, rtol=2.0**-23)
    np.testing.assert_array_equal(acc(attrs["POSITION"])[:, 2], 0)
    np.testing.assert_array_equal(acc(doc["meshes"][0]["primitives"][0]["indices"]), scene2d.mesh.F.ravel())
    Wf = glb_skin_weights(body, len(V))
    expect = clamped(W) if cap is None else top_n(clamped(W), cap)
    np.testing.assert_allclose(Wf, expect, rtol=0, atol=1e-7)
    assert Wf.min() >= 0
    assert ((Wf != 0).sum(1) <= (cap or len(V))).all()
    assert len([k for k in attrs if k.startswith("JOINTS_")]) == -(-int((expect != 0).sum(1).max()) // 4)
    joints = doc["skins"][0]["joints"]
    np.testing.assert_allclose([doc["nodes"][j]["translation"][:2] for j in joints], V, rtol=2.0**-23)
    (anim,) = doc["animations"]
    T = [acc(anim["samplers"][c["sampler"]]["output"]) for c in anim["channels"]]
    assert [c["target"]["node"] for c in anim["channels"]] == joints
    np.testing.assert_allclose(np.concatenate(T)[:, :2], P, rtol=2.0**-23)
    report = json.loads(hd["X-VBC-Export"])
    assert report["method"] == name and report["max_influences"] == cap and report["posed"] is True
    diag = np.linalg.norm(np.ptp(scene2d.mesh.V, axis=0))
    e = np.linalg.norm((expect - W) @ (P - V), axis=1) / diag
    ec = np.linalg.norm((clamped(W) - W) @ (P - V), axis=1) / diag
    assert report["clamped"]["weights"] == int((W < -1e-5).sum())
    np.testing.assert_allclose([report["clamped"]["max"], report["clamped"]["mean"]], [ec.max(), ec.mean()],
                               rtol=1e-9)
    if cap is None:
        assert "error" not in report
    else:
        np.testing.assert_allclose([report["error"]["max"], report["error"]["mean"]], [e.max(), e.mean()],
                                   rtol=1e-9)


def test_export_glb_refuses_negative_weights_unless_clamped(server2d, scene2d):
    """glTF forbids negative skin weights: without "negative": "clamp" the export is a 400 whose one
    line says how many there are and which box to tick."""
    name = next(iter(scene2d.weights))
    st, hd, b = _post_raw(server2d, "/api/export.glb", {"method": name, "max_influences": 4})
    msg = json.loads(b)["error"]
    assert st == 400 and "negative weights" in msg and "glTF forbids" in msg and "tick 'clamp negative" in msg
    assert "\n" not in msg


def test_export_glb_without_a_pose_has_no_animation_and_is_named_by_the_mesh(scene2d, tmp_path):
    """No cage posted: no animation; the 3D tetrahedron scene exports in 3D; the file name keeps only
    [A-Za-z0-9._-] of the mesh name."""
    from vbc.viz.viewer import ViewerServer, build_scene

    cage, mesh = tet_cage(), tet_inner_mesh()
    sc = build_scene([TetBarycentric(cage)], mesh, name="inner sphere/é")
    with ViewerServer(sc, port=0) as srv:
        st, hd, body = _post_raw(srv, "/api/export.glb", {"method": "tet-double", "max_influences": "all"})
    assert st == 200
    assert hd["Content-Disposition"] == 'attachment; filename="inner_sphere__-tet-double-all.glb"'
    doc, acc = read_glb(body)
    assert "animations" not in doc
    np.testing.assert_allclose(acc(doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]), mesh.V,
                               rtol=2.0**-23)
    np.testing.assert_allclose(glb_skin_weights(body, 4), sc.weights["tet-double"], atol=1e-7)
    report = json.loads(hd["X-VBC-Export"])
    assert report == {"method": "tet-double", "max_influences": None, "n_vertices": len(mesh.V), "n_joints": 4,
                      "posed": False, "influences": 4}


BAD_EXPORTS = {
    "cap 0": ({"method": "mvc-double", "max_influences": 0}, "max_influences"),
    "cap negative": ({"method": "mvc-double", "max_influences": -3}, "max_influences"),
    "cap float": ({"method": "mvc-double", "max_influences": 2.5}, "max_influences"),
    "cap bool": ({"method": "mvc-double", "max_influences": True}, "max_influences"),
    "cap text": ({"method": "mvc-double", "max_influences": "four"}, "max_influences"),
    "no method": ({"max_influences": 4}, "'method'"),
    "unknown method": ({"method": "nope", "max_influences": 4}, "unknown method"),
    "cage too few": ({"method": "mvc-double", "max_influences": 4, "cage": [[0, 0], [1, 1]]}, "2 vertices"),
    "cage not numbers": ({"method": "mvc-double", "cage": [["a", 0]]}, "'cage'"),
    "cage beyond float": ({"method": "mvc-double", "cage": [[10**400, 0]]}, "float range"),
    "negative keep": ({"method": "mvc-double", "negative": "keep"}, "'negative'"),
    "negative not text": ({"method": "mvc-double", "negative": 1}, "'negative'"),
}


@pytest.mark.parametrize("what", list(BAD_EXPORTS))
def test_a_bad_export_request_gets_400_with_one_line_and_the_server_goes_on(server2d, scene2d, capfd, what):
    obj, word = BAD_EXPORTS[what]
    st, hd, b = _post_raw(server2d, "/api/export.glb", obj)
    msg = json.loads(b)["error"]
    assert st == 400 and hd["Content-Type"] == "application/json" and word in msg, msg
    assert "\n" not in msg and len(msg) < 300, msg
    assert "Traceback" not in capfd.readouterr().err
    st, hd, body = _post_raw(server2d, "/api/export.glb", {"method": "mvc-double", "max_influences": 4,
                                                           "negative": "clamp"})
    assert st == 200 and body[:4] == b"glTF"


def test_export_glb_needs_the_token_off_loopback(scene2d):
    from vbc.viz.viewer import ViewerServer

    with ViewerServer(scene2d, port=0, require_token=True) as srv:
        body = json.dumps({"method": "mvc-double", "max_influences": 4, "negative": "clamp"}).encode()
        assert _request(srv, "POST", "/api/export.glb", body=body)[0] == 403
        st, _, glb = _request(srv, "POST", "/api/export.glb", body=body,
                              headers={"Authorization": f"token {srv.token}"})
        assert st == 200 and glb[:4] == b"glTF"


@contextlib.contextmanager
def _view_process(tmp_path, *flags):
    """``vbc view ... --port 0 FLAGS`` in a subprocess; yields ``(process, URL it printed, stderr line)``."""
    # a shell's background job inherits SIGINT ignored; give the child Python's default handler
    code = ("import signal, sys; sys.path.insert(0, %r)\n"
            "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
            "from tests.viz_doubles import double_factory\n"
            "from vbc.registry import Method, register\n"
            "register(Method('mvc', build=lambda cage, **kw: double_factory(cage)))\n"
            "from vbc.cli import main; sys.exit(main(sys.argv[1:]))\n") % str(ROOT)
    cmd = [sys.executable, "-c", code, "view", "--quiet", "--coords", "mvc", "--cage",
           str(DATA / "2d" / "gingerbread_cage.txt"), str(DATA / "2d" / "gingerbread_mesh.obj"),
           "--port", "0", *flags]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        line = p.stdout.readline()
        assert "serving http://" in line, line + p.stderr.read() if p.poll() is not None else line
        note = p.stderr.readline() if flags else ""
        yield p, line.split("serving ")[1].split()[0], note
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_view_command_prints_address_serves_and_stops_on_ctrl_c(tmp_path):
    """``vbc view`` in a subprocess: prints the 127.0.0.1 address, serves (the .glb download is named
    after the mesh file), exits 0 on SIGINT."""
    with _view_process(tmp_path) as (p, url, _):
        assert url.startswith("http://127.0.0.1:") and "token" not in url
        st, _, body = _get(url + "api/health")
        assert st == 200 and json.loads(body)["ok"]
        req = urllib.request.Request(url + "api/export.glb", method="POST",
                                     data=json.dumps({"method": "mvc-double", "max_influences": 8,
                                                      "negative": "clamp"}).encode())
        with urllib.request.urlopen(req, timeout=10) as r:
            assert r.headers["Content-Disposition"] == 'attachment; filename="gingerbread_mesh-mvc-double-8.glb"'
            assert r.read(4) == b"glTF"
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=60) == 0


def test_view_command_on_all_interfaces_prints_a_token_url_and_answers_only_with_it(tmp_path):
    """``--host 0.0.0.0``: the printed URL carries the token; without it even localhost gets 403."""
    with _view_process(tmp_path, "--host", "0.0.0.0") as (p, url, note):
        assert "reachable from other machines" in note and "token" in note
        base, _, query = url.partition("?")
        assert query.startswith("token=") and len(query) > 40
        port = int(base.rstrip("/").rsplit(":", 1)[1])
        local = f"http://127.0.0.1:{port}/"
        st, _, body = _get(f"{local}api/health?{query}")
        assert st == 200 and json.loads(body)["ok"]
        for bad in ("", "?token=", f"?{query[:-1]}"):
            with pytest.raises(urllib.error.HTTPError) as e:
                _get(f"{local}api/health{bad}")
            assert e.value.code == 403
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=60) == 0


def test_view_command_rejects_a_mesh_outside_the_cage(tmp_path, monkeypatch):
    from vbc.cli import main
    from vbc.registry import METHODS, Method

    from .viz_doubles import double_factory

    bad = tmp_path / "far.obj"
    bad.write_text("v 1000 1000 0\nv 1001 1000 0\nv 1000 1001 0\nf 1 2 3\n")
    monkeypatch.setitem(METHODS, "mvc", Method("mvc", build=lambda cage, **kw: double_factory(cage)))
    rc = main(["view", "--coords", "mvc", "--cage", str(DATA / "2d" / "gingerbread_cage.txt"),
               str(bad), "--port", "0"])
    assert rc == 2


# ---------------------------------------------------------------- end to end in headless Chromium
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


def _selenium():
    try:
        import selenium  # noqa: F401
    except ImportError:
        return False
    return True


needs_chromium = pytest.mark.skipif(
    not (CHROMIUM and CHROMEDRIVER and _selenium()),
    reason="end-to-end viewer test needs Debian's chromium + chromium-driver and selenium")


@pytest.fixture
def browser(tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--window-size=900,700", f"--user-data-dir={tmp_path / 'chromium-profile'}"):
        opts.add_argument(flag)
    drv = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    drv.set_page_load_timeout(20)
    drv.set_script_timeout(20)
    try:
        yield drv
    finally:
        drv.quit()


def _wait(drv, js, timeout=20.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = drv.execute_script(js)
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {js!r}; page error: "
                         f"{drv.execute_script('return window.vbcViewer && window.vbcViewer.error')}")


@needs_chromium
def test_e2e_drag_a_cage_vertex_in_chromium_deforms_the_mesh_as_W_predicts(server2d, scene2d, browser,
                                                                         tmp_path):
    """Load the page, drag cage vertex 5 with the mouse, check mesh' = W @ cage' and save a screenshot."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    drv = browser
    drv.get(server2d.url)
    _wait(drv, "return window.vbcViewer && (window.vbcViewer.ready || window.vbcViewer.error)")
    assert drv.execute_script("return window.vbcViewer.error") is None
    assert drv.execute_script("return window.vbcViewer.webgl") is True
    rest_cage = np.array(drv.execute_script("return window.vbcViewer.cagePositions()"))
    np.testing.assert_array_equal(rest_cage, scene2d.cage.V)
    rest_mesh = np.array(drv.execute_script("return window.vbcViewer.meshPositions()"))
    name = drv.execute_script("return window.vbcViewer.method()")
    W = scene2d.weights[name]
    np.testing.assert_allclose(rest_mesh, W @ scene2d.cage.V, rtol=0, atol=1e-9)

    k = 5
    x, y = drv.execute_script(f"return window.vbcViewer.handleScreen({k})")
    n0 = drv.execute_script("return window.vbcViewer.deformCount")
    ab = ActionBuilder(drv)
    ab.pointer_action.move_to_location(int(round(x)), int(round(y)))
    ab.pointer_action.pointer_down()
    for t in (0.25, 0.5, 0.75, 1.0):
        ab.pointer_action.move_to_location(int(round(x + 70 * t)), int(round(y - 50 * t)))
    ab.pointer_action.pointer_up()
    ab.perform()
    ActionChains(drv).pause(0.2).perform()
    assert drv.execute_script("return window.vbcViewer.deformCount") > n0

    cage2 = np.array(drv.execute_script("return window.vbcViewer.cagePositions()"))
    moved = np.flatnonzero(np.abs(cage2 - scene2d.cage.V).max(1) > 0)
    assert moved.tolist() == [k], moved
    d = cage2[k] - scene2d.cage.V[k]
    assert d[0] > 5 and d[1] > 5  # right and up on screen = +x, +y in the 2D view
    mesh2 = np.array(drv.execute_script("return window.vbcViewer.meshPositions()"))
    expected = W @ cage2
    np.testing.assert_allclose(mesh2, expected, rtol=0, atol=1e-9 * np.ptp(scene2d.cage.V))
    assert np.abs(mesh2 - rest_mesh).max() > 1.0  # the mesh really moved
    server_V = np.array(_post(server2d.url + "api/deform", {"method": name, "cage": cage2.tolist()})["V"])
    np.testing.assert_allclose(mesh2, server_V, rtol=0, atol=1e-9 * np.ptp(scene2d.cage.V))

    # a click on a vertex colours the mesh by its coordinate
    x, y = drv.execute_script("return window.vbcViewer.handleScreen(0)")
    ab = ActionBuilder(drv)
    ab.pointer_action.move_to_location(int(round(x)), int(round(y)))
    ab.pointer_action.click()
    ab.perform()
    _wait(drv, "return window.vbcViewer.colorVertex() === 0")
    cols = np.array(drv.execute_script("return window.vbcViewer.meshColors()")).reshape(-1, 3)
    hot = np.argmax(W[:, 0])
    assert cols[hot, 0] > cols[hot, 2] + 0.3  # red where W_0 is largest

    _wait(drv, "return window.vbcViewer.renderCount > 0")
    shot = tmp_path / "viewer.png"
    assert drv.save_screenshot(str(shot))
    png = shot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    if SCREENSHOT_DIR:
        shutil.copy(shot, Path(SCREENSHOT_DIR) / "viewer_e2e.png")


@needs_chromium
def test_e2e_network_mode_page_loads_from_the_token_url_and_is_refused_without_it(scene2d, browser):
    """Off loopback the page is refused without the token; loaded from the printed URL its module
    imports and scene fetches carry the token (the cookie) and it shows W @ cage."""
    from vbc.viz.viewer import ViewerServer

    with ViewerServer(scene2d, port=0, require_token=True) as srv:
        base = f"http://127.0.0.1:{srv.port}/"
        browser.get(base)
        assert "needs its token" in browser.page_source
        assert browser.execute_script("return window.vbcViewer === undefined")
        browser.get(srv.url)
        _wait(browser, "return window.vbcViewer && (window.vbcViewer.ready || window.vbcViewer.error)")
        assert browser.execute_script("return window.vbcViewer.error") is None
        mesh = np.array(browser.execute_script("return window.vbcViewer.meshPositions()"))
        W = scene2d.weights[browser.execute_script("return window.vbcViewer.method()")]
        np.testing.assert_allclose(mesh, W @ scene2d.cage.V, rtol=0, atol=1e-9)
        assert browser.execute_script("return document.cookie") == ""  # HttpOnly: no script reads it


@needs_chromium
def test_e2e_3d_page_loads_and_a_scripted_cage_move_matches_W(browser):
    """3D scene (tetrahedron cage, inner sphere): the page renders and its deformation is W @ cage'."""
    from vbc.viz.viewer import ViewerServer, build_scene

    cage, mesh = tet_cage(), tet_inner_mesh()
    sc = build_scene([TetBarycentric(cage)], mesh, cage_target=cage.V * 1.5)
    with ViewerServer(sc, port=0) as srv:
        browser.get(srv.url)
        _wait(browser, "return window.vbcViewer && (window.vbcViewer.ready || window.vbcViewer.error)")
        assert browser.execute_script("return window.vbcViewer.error") is None
        browser.execute_script("window.vbcViewer.setCageVertex(3, [0.1, 0.2, 1.4]);"
                               "window.vbcViewer.setColorVertex(3);")
        cage2 = np.array(browser.execute_script("return window.vbcViewer.cagePositions()"))
        mesh2 = np.array(browser.execute_script("return window.vbcViewer.meshPositions()"))
        np.testing.assert_allclose(cage2[3], [0.1, 0.2, 1.4])
        np.testing.assert_allclose(mesh2, sc.weights["tet-double"] @ cage2, rtol=0, atol=1e-12)
        _wait(browser, "return window.vbcViewer.renderCount > 0")
        if SCREENSHOT_DIR:
            browser.save_screenshot(str(Path(SCREENSHOT_DIR) / "viewer_e2e_3d.png"))


@needs_chromium
def test_e2e_3d_mouse_drag_keeps_the_vertex_under_the_cursor_in_the_view_plane_and_moves_the_mesh(browser):
    """Drag a tetrahedron-cage vertex with the mouse: it ends under the cursor, moved parallel to the
    screen (perpendicular to the view direction), and the mesh is W @ cage'."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    from vbc.viz.viewer import ViewerServer, build_scene

    cage, mesh = tet_cage(), tet_inner_mesh()
    sc = build_scene([TetBarycentric(cage)], mesh)
    W = sc.weights["tet-double"]
    dx, dy = 60, 40
    with ViewerServer(sc, port=0) as srv:
        drv = browser
        drv.get(srv.url)
        _wait(drv, "return window.vbcViewer && (window.vbcViewer.ready || window.vbcViewer.error)")
        assert drv.execute_script("return window.vbcViewer.error") is None
        P = np.array([drv.execute_script(f"return window.vbcViewer.handleScreen({i})") for i in range(4)])
        on_canvas = "const e = document.elementFromPoint(arguments[0], arguments[1]); return !!e && e.tagName"
        # a handle on the canvas (not under the panel), away from the others, with room to move
        ok = [i for i in range(4)
              if np.sort(np.linalg.norm(P - P[i], axis=1))[1] > 30
              and drv.execute_script(on_canvas, *P[i]) == "CANVAS"
              and drv.execute_script(on_canvas, P[i, 0] + dx, P[i, 1] + dy) == "CANVAS"]
        assert ok, P
        k = ok[0]
        x, y = (int(round(c)) for c in P[k])
        ab = ActionBuilder(drv)
        ab.pointer_action.move_to_location(x, y)
        ab.pointer_action.pointer_down()
        for t in (0.25, 0.5, 0.75, 1.0):
            ab.pointer_action.move_to_location(int(round(x + dx * t)), int(round(y + dy * t)))
        ab.pointer_action.pointer_up()
        ab.perform()
        ActionChains(drv).pause(0.2).perform()

        cage2 = np.array(drv.execute_script("return window.vbcViewer.cagePositions()"))
        moved = np.flatnonzero(np.abs(cage2 - cage.V).max(1) > 0)
        assert moved.tolist() == [k], moved
        np.testing.assert_allclose(drv.execute_script(f"return window.vbcViewer.handleScreen({k})"),
                                   [x + dx, y + dy], atol=0.5)
        d = cage2[k] - cage.V[k]
        view_dir = np.array(drv.execute_script("return window.vbcViewer.viewDirection()"))
        assert np.linalg.norm(d) > 0.05 and abs(d @ view_dir) < 1e-6 * np.linalg.norm(d)
        mesh2 = np.array(drv.execute_script("return window.vbcViewer.meshPositions()"))
        np.testing.assert_allclose(mesh2, W @ cage2, rtol=0, atol=1e-12)
        assert np.abs(mesh2 - mesh.V).max() > 0.01  # the mesh really moved


def _raw(host, port, data: bytes) -> tuple[bytes, dict, bytes]:
    """Send raw bytes, read until the server closes: (status line, headers, body)."""
    import socket

    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.settimeout(10)
        s.connect((host, port))
        s.sendall(data)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    head, _, body = out.partition(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    hd = dict(ln.decode("latin-1").split(": ", 1) for ln in lines[1:] if b": " in ln)
    return lines[0], hd, body


PROTOCOL_ERRORS = {
    "request line junk": (b"GARBAGE\r\n\r\n", 400, "Bad request syntax"),
    "unknown method": (b"PUT / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n", 405, "use GET, HEAD or POST"),
    "DELETE": (b"DELETE /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n", 405, "use GET, HEAD or POST"),
    "HTTP/9.9": (b"GET / HTTP/9.9\r\n\r\n", 505, "HTTP version"),
    "URL too long": (b"GET /" + b"a" * 70000 + b" HTTP/1.1\r\n\r\n", 414, "Too Long"),
    "too many headers": (b"GET / HTTP/1.1\r\n" + b"X-A: b\r\n" * 150 + b"\r\n", 431, "header"),
    "Content-Length not ASCII": ("POST /api/deform HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: \xb2\r\n\r\n"
                                 .encode("latin-1"), 400, "Content-Length"),
    "two Content-Lengths": (b"POST /api/deform HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 2\r\n"
                            b"Content-Length: 5\r\n\r\n{}", 400, "more than one Content-Length"),
    "chunked": (b"POST /api/deform HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n\r\n"
                b"2\r\n{}\r\n0\r\n\r\n", 400, "chunked or encoded bodies are not read"),
    "no Host": (b"GET /api/health HTTP/1.0\r\n\r\n", 403, "no Host header"),
}


@pytest.mark.parametrize("what", list(PROTOCOL_ERRORS))
def test_protocol_errors_get_one_json_line_and_the_server_goes_on(server2d, what):
    """Python's own error pages are HTML; the viewer answers them as it answers bad bodies: a status
    and one JSON line (an unknown method: 405 with Allow)."""
    data, status, word = PROTOCOL_ERRORS[what]
    line, hd, body = _raw("127.0.0.1", server2d.port, data)
    assert line.split()[1] == str(status).encode(), line
    msg = json.loads(body)["error"]
    assert hd["Content-Type"] == "application/json" and word.lower() in msg.lower() and "\n" not in msg
    if status == 405:
        assert hd["Allow"] == "GET, HEAD, POST"
    assert _get(server2d.url + "api/health")[0] == 200


def test_viewer_serves_ipv6_loopback_and_names_a_bad_host(scene2d):
    from vbc.errors import VBCError
    from vbc.viz.viewer import ViewerServer

    try:
        srv = ViewerServer(scene2d, host="::1", port=0)
    except VBCError as e:  # a machine without IPv6
        pytest.skip(str(e))
    with srv:
        assert srv.token is None and srv.url.startswith("http://[::1]:")
        line, _, body = _raw("::1", srv.port, b"GET /api/health HTTP/1.1\r\nHost: [::1]\r\nConnection: close\r\n\r\n")
        assert line.split()[1] == b"200" and json.loads(body)["ok"]
    with pytest.raises(VBCError, match="--host no.such.host.invalid: not an address of this machine"):
        ViewerServer(scene2d, host="no.such.host.invalid", port=0)
    with pytest.raises(VBCError, match=r"--host \[::1\]:80: not an address"):  # named as given
        ViewerServer(scene2d, host="[::1]:80", port=0)
    with pytest.raises(VBCError, match="--host '': give an address of this machine"):
        ViewerServer(scene2d, host=" ", port=0)


def test_view_binds_its_port_before_binding_the_mesh_and_opens_no_browser_in_its_way(tmp_path, capsys,
                                                                                      monkeypatch):
    """A port in use was found only after the whole binding (minutes for a trained model);
    --open waited for a text-mode browser (w3m) to exit before serving, and said nothing when
    no browser could be opened."""
    import socket
    import threading
    import webbrowser

    import vbc.viz.viewer as viewer
    from vbc.cli import main
    from vbc.cli.viz import _open_browser

    called, real_build = [], viewer.build_scene
    monkeypatch.setattr(viewer, "build_scene", lambda *a, **k: called.append(1))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rc = main(["view", "--coords", "mvc", "--cage", str(DATA / "2d" / "gingerbread_cage.txt"),
                   str(DATA / "2d" / "gingerbread_mesh.obj"), "--port", str(port), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and f"cannot listen on 127.0.0.1:{port}" in err and not called
    monkeypatch.setattr(webbrowser, "open", lambda url: False)
    _open_browser("http://127.0.0.1:1/")
    assert capsys.readouterr().err == ("vbc: warning: no browser could be opened (--open); open "
                                       "http://127.0.0.1:1/ yourself\n")
    gate = threading.Event()
    monkeypatch.setattr(webbrowser, "open", lambda url: gate.wait(30))  # a browser that does not return
    monkeypatch.setattr(viewer, "build_scene", real_build)
    served = {}

    def serve_forever(self):  # the server is reached while the browser still runs
        t = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        t.start()
        served["health"] = _request(self, "GET", "/api/health")[0]
        gate.set()
        self.httpd.shutdown()
        t.join(5)
        self.httpd.server_close()

    monkeypatch.setattr(viewer.ViewerServer, "serve_forever", serve_forever)
    rc = main(["view", "--coords", "mvc", "--cage", str(DATA / "2d" / "gingerbread_cage.txt"),
               str(DATA / "2d" / "gingerbread_mesh.obj"), "--port", "0", "--quiet", "--open"])
    assert rc == 0 and served["health"] == 200
