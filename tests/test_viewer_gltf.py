"""vbc's skinned .glb read by three.js in headless Chromium: GLTFLoader, SkinnedMesh, CPU skinning.

A ``vbc export --max-influences 4`` file of the bundled sphere cage (14 vertices, mean value
coordinates: every vertex has more than 4 non-zero weights, so the cap matters) and its deformed
cage as the keyed pose is parsed in the viewer page by three.js's own ``GLTFLoader`` (vendored in
``vbc-three.min.js``). Its skeleton is posed two ways, the joints moved to the deformed cage's
vertices by hand and the file's animation played by an ``AnimationMixer``; the positions three.js's
``SkinnedMesh.applyBoneTransform`` computes must equal vbc's capped deformation
``skinned_points(cap_influences(W, 4), X, V, V') = X + W_4 (V' - V)`` to 1e-5 of the bounding-box
diagonal (float32 file), and differ from the uncapped ``W V'`` by the error ``vbc export`` reports. The page's own
download button (``POST /api/export.glb``, the file Chromium saves) is checked the same way.
"""
from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from vbc import registry
from vbc.applications import read_deformed_cage
from vbc.applications.export import cap_influences, joint_name, skinned_points
from vbc.demo import bundled
from vbc.geometry import read_cage, read_mesh

from .conftest import run_cli
from .test_viewer import _wait, browser, needs_chromium  # noqa: F401  (browser: a fixture)

CAGE, MESH, DEFORMED = (bundled(f"3d/sphere_{s}.obj") for s in ("cage", "mesh", "cage_deformed"))
TOL = 1e-5  # relative to the mesh's bounding-box diagonal (float32 file, float64 skinning in JS)

# Parse a .glb (base64) with three.js's GLTFLoader and skin every vertex on the CPU, posed (a) by
# setting joint j's translation to pose[j] and (b) by the file's first animation at time 0. Returns
# {a, b, info} where a and b are flat [x0, y0, z0, x1, ...] world positions.
SKIN_JS = r"""
const [b64, pose, done] = arguments;
(async () => {
  const T = await import('./static/vbc-three.min.js');
  const raw = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0)).buffer;
  const gltf = await new T.GLTFLoader().parseAsync(raw, '');
  let skinned = null;
  gltf.scene.traverse((o) => { if (o.isSkinnedMesh) skinned = o; });
  if (!skinned) throw new Error('no SkinnedMesh in the file');
  const bones = skinned.skeleton.bones, pos = skinned.geometry.attributes.position;
  const skin = () => {
    gltf.scene.updateMatrixWorld(true);
    const out = new Array(3 * pos.count), v = new T.Vector3();
    for (let i = 0; i < pos.count; i++) {
      v.fromBufferAttribute(pos, i);
      skinned.applyBoneTransform(i, v).applyMatrix4(skinned.matrixWorld);
      out[3 * i] = v.x; out[3 * i + 1] = v.y; out[3 * i + 2] = v.z;
    }
    return out;
  };
  const rest = bones.map((b) => b.position.toArray());
  const info = {
    revision: T.REVISION, bones: bones.length, vertices: pos.count,
    boneNames: bones.map((b) => b.name), rest,
    skinIndexSize: skinned.geometry.attributes.skinIndex.itemSize,
    restSkinned: skin(),
    animations: gltf.animations.length,
  };
  bones.forEach((b, j) => b.position.set(pose[j][0], pose[j][1], pose[j][2]));
  const a = skin();
  bones.forEach((b, j) => b.position.fromArray(rest[j]));
  let b = null;
  if (gltf.animations.length) {
    const mixer = new T.AnimationMixer(gltf.scene);
    mixer.clipAction(gltf.animations[0]).play();
    mixer.setTime(0);
    b = skin();
  }
  return { a, b, info };
})().then(done, (e) => done({ error: String(e && e.stack ? e.stack : e) }));
"""


@pytest.fixture(scope="module")
def sphere():
    cage = read_cage(CAGE)
    mesh = read_mesh(MESH)
    Vd = read_deformed_cage(DEFORMED, cage)
    return cage, mesh, Vd, registry.build_method("mvc", cage)


def _page(browser, scene):  # noqa: F811
    from vbc.viz.viewer import ViewerServer

    srv = ViewerServer(scene, port=0).start()
    browser.get(srv.url)
    _wait(browser, "return window.vbcViewer && (window.vbcViewer.ready || window.vbcViewer.error)")
    assert browser.execute_script("return window.vbcViewer.error") is None
    return srv


def _skin_in_page(browser, glb: bytes, pose) -> dict:  # noqa: F811
    browser.set_script_timeout(60)
    res = browser.execute_async_script(SKIN_JS, base64.b64encode(glb).decode("ascii"), np.asarray(pose).tolist())
    assert "error" not in res, res.get("error")
    return res


def _rel(A, B, ref) -> float:
    return float(np.abs(np.asarray(A) - np.asarray(B)).max() / np.linalg.norm(np.ptp(ref, axis=0)))


@needs_chromium
def test_threejs_gltfloader_skins_a_max_influences_4_export_like_vbcs_capped_deformation(
        sphere, browser, tmp_path, capsys):  # noqa: F811
    from vbc.viz.viewer import build_scene

    cage, mesh, Vd, mvc = sphere
    out = tmp_path / "sphere4.glb"
    rc, so, err = run_cli(["export", "--coords", "mvc", "--cage", CAGE, MESH, "-o", out, "--keys", DEFORMED,
                           "--max-influences", "4", "--json"], capsys)
    assert rc == 0, err
    report = json.loads(so)
    W = mvc(mesh.V)
    assert ((np.abs(W) > 0).sum(1) > 4).all()  # every vertex loses weights to the cap
    Wc = cap_influences(W, 4)
    capped, full = skinned_points(Wc, mesh.V, cage.V, Vd), W @ Vd  # what a 4-influence skin shows; the cage's

    srv = _page(browser, build_scene([mvc], mesh))
    try:
        res = _skin_in_page(browser, out.read_bytes(), Vd)
    finally:
        srv.stop()
    info = res["info"]
    assert info["revision"] == "187" and info["bones"] == cage.n_vertices and info["vertices"] == len(mesh.V)
    assert info["boneNames"] == [joint_name(j) for j in range(cage.n_vertices)]  # joint j = cage vertex j
    np.testing.assert_allclose(info["rest"], cage.V, rtol=0, atol=1e-6 * np.ptp(cage.V))  # joints at the cage
    assert info["skinIndexSize"] == 4 and info["animations"] == 1
    # the rest pose is the mesh itself; posed by hand and by the file's animation: vbc's capped deformation
    assert _rel(np.reshape(info["restSkinned"], (-1, 3)), mesh.V, mesh.V) < TOL
    a, b = np.reshape(res["a"], (-1, 3)), np.reshape(res["b"], (-1, 3))
    err_a, err_b = _rel(a, capped, mesh.V), _rel(b, capped, mesh.V)
    assert err_a < TOL and err_b < TOL, (err_a, err_b)
    # the test can tell: the uncapped deformation is far off, by the error vbc export reported
    off = _rel(a, full, mesh.V)
    assert off > 100 * TOL, off
    diag = np.linalg.norm(np.ptp(mesh.V, axis=0))
    np.testing.assert_allclose(np.linalg.norm(a - full, axis=1).max() / diag, report["capped"]["max"], rtol=1e-4)


@needs_chromium
def test_the_pages_download_button_saves_a_glb_that_threejs_skins_to_the_capped_deformation_of_its_pose(
        sphere, browser, tmp_path):  # noqa: F811
    """Move two cage vertices in the page, pick 4 influences, press "download .glb" (Chromium saves
    the file into tmp_path), parse the saved bytes with GLTFLoader and play the pose it carries."""
    import time

    from selenium.webdriver.support.ui import Select

    from vbc.viz.viewer import build_scene

    cage, mesh, Vd, mvc = sphere
    scene = build_scene([mvc], mesh)
    name = next(iter(scene.weights))
    W = scene.weights[name]
    downloads = tmp_path / "downloads"
    downloads.mkdir()
    browser.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
    srv = _page(browser, scene)
    try:
        browser.execute_script("window.vbcViewer.setCageVertex(0, arguments[0]);"
                               "window.vbcViewer.setCageVertex(5, arguments[1]);", Vd[0].tolist(), Vd[5].tolist())
        P = np.array(browser.execute_script("return window.vbcViewer.cagePositions()"))
        Select(browser.find_element("id", "cap")).select_by_value("4")
        assert browser.find_element("id", "withPose").is_selected()
        browser.find_element("id", "download").click()
        _wait(browser, "return window.vbcViewer.lastExport")
        saved = downloads / f"mesh-{name}-4.glb"
        t0 = time.monotonic()
        while not saved.exists() and time.monotonic() - t0 < 20:
            time.sleep(0.1)
        assert saved.exists(), list(downloads.iterdir())
        assert saved.name in browser.find_element("id", "exportInfo").text
        r = browser.execute_script("return window.vbcViewer.lastExport")
        res = _skin_in_page(browser, saved.read_bytes(), P)
    finally:
        srv.stop()
    expect = skinned_points(cap_influences(W, 4), mesh.V, cage.V, P)
    a, b = np.reshape(res["a"], (-1, 3)), np.reshape(res["b"], (-1, 3))
    assert _rel(a, expect, mesh.V) < TOL and _rel(b, expect, mesh.V) < TOL
    assert r["posed"] and r["influences"] == 4 and r["error"]["max"] > 100 * TOL
    diag = np.linalg.norm(np.ptp(mesh.V, axis=0))
    e = np.linalg.norm((expect - W @ P), axis=1) / diag
    np.testing.assert_allclose([r["error"]["max"], r["error"]["mean"]], [e.max(), e.mean()], rtol=1e-9)
