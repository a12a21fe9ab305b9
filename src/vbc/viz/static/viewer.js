// vbc viewer (MIT): drag cage vertices, the mesh follows as mesh' = W @ cage' (computed here).
// State is exposed on window.vbcViewer for scripting and tests.
import * as THREE from './vbc-three.min.js';
import { OrbitControls } from './vbc-three.min.js';

const api = (window.vbcViewer = { ready: false, error: null, deformCount: 0, renderCount: 0 });
const $ = (id) => document.getElementById(id);

function fail(msg) {
  api.error = String(msg);
  $('error').textContent = String(msg);
}
function clearError() {
  api.error = null;
  $('error').textContent = '';
}

// diverging map (blue - white - red), value in [-1, 1]
const C_NEG = [0.129, 0.4, 0.675], C_MID = [0.969, 0.969, 0.969], C_POS = [0.698, 0.094, 0.169];
function diverging(t, out, o) {
  t = Math.max(-1, Math.min(1, t));
  const a = t < 0 ? C_NEG : C_POS, s = Math.abs(t);
  for (let c = 0; c < 3; c++) out[o + c] = C_MID[c] + (a[c] - C_MID[c]) * s;
}

// Off loopback the server wants its token; the page got it as a cookie when it was loaded from the
// printed URL, and same-origin fetches and module imports send that cookie.
async function get(url) {
  const res = await fetch(url, { credentials: 'same-origin' });
  if (!res.ok) {
    const why = await res.json().then((j) => j.error, () => '');
    throw new Error(`${url} request failed: ${res.status}${why ? ' (' + why + ')' : ''}`);
  }
  return res;
}

// The scene: small JSON whose heavy arrays are {offset, dtype, shape} references into scene.bin
// (little-endian, offsets multiples of 8), viewed in place as typed arrays.
const TYPED = { float32: Float32Array, float64: Float64Array, int32: Int32Array, uint32: Uint32Array };
async function loadScene() {
  const [S, buf] = await Promise.all([get('api/scene').then((r) => r.json()),
    get('api/scene.bin').then((r) => r.arrayBuffer())]);
  if (buf.byteLength !== S.bytes) throw new Error(`scene.bin: ${buf.byteLength} bytes, expected ${S.bytes}`);
  const arr = (ref) => new TYPED[ref.dtype](buf, ref.offset, ref.shape.reduce((a, b) => a * b, 1));
  S.mesh.V = arr(S.mesh.V);
  S.mesh.F = arr(S.mesh.F);
  for (const m of S.methods) for (const k of ['indptr', 'indices', 'data']) m[k] = arr(m[k]);
  return S;
}

async function main() {
  const S = await loadScene();
  const dim = S.dim, K = S.cage.V.length, n = S.mesh.V.length / dim;
  const to3 = (p) => [p[0], p[1], dim === 3 ? p[2] : 0];
  const rest = S.cage.V.map(to3);
  let cage = rest.map((p) => p.slice());
  let cur = 0, colorVertex = -1;
  const pos64 = new Float64Array(n * 3);

  // ---------- three.js scene ----------
  const view = $('view');
  let renderer = null;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    renderer.setSize(view.clientWidth, view.clientHeight);
    renderer.setClearColor(0xe4e7eb);
    view.appendChild(renderer.domElement);
  } catch (e) {
    renderer = null;
    fail('WebGL is not available (' + e.message + '); deformation still works, drawing does not');
  }
  const scene = new THREE.Scene();
  const box = new THREE.Box3();
  for (const p of rest) box.expandByPoint(new THREE.Vector3(...p));
  const q = new THREE.Vector3();
  for (let r = 0; r < n; r++) {
    box.expandByPoint(q.set(S.mesh.V[dim * r], S.mesh.V[dim * r + 1], dim === 3 ? S.mesh.V[dim * r + 2] : 0));
  }
  const center = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3()).length();
  const aspect = () => Math.max(view.clientWidth, 1) / Math.max(view.clientHeight, 1);
  let camera;
  if (dim === 2) {
    const h = 0.6 * Math.max(box.max.y - box.min.y, (box.max.x - box.min.x) / aspect());
    camera = new THREE.OrthographicCamera(-h * aspect(), h * aspect(), h, -h, -10 * size, 10 * size);
    camera.position.set(center.x, center.y, size);
  } else {
    camera = new THREE.PerspectiveCamera(35, aspect(), size * 0.01, size * 20);
    camera.position.set(center.x + size * 0.9, center.y + size * 0.35, center.z + size * 1.3);
  }
  camera.lookAt(center);
  scene.add(camera);
  scene.add(new THREE.AmbientLight(0xffffff, 0.45));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(0.4, 0.8, 1.0);
  camera.add(sun);

  const geom = new THREE.BufferGeometry();
  const posAttr = new THREE.BufferAttribute(new Float32Array(n * 3), 3);
  const colAttr = new THREE.BufferAttribute(new Float32Array(n * 3).fill(0.75), 3);
  geom.setAttribute('position', posAttr);
  geom.setAttribute('color', colAttr);
  geom.setIndex(new THREE.BufferAttribute(S.mesh.F, 1));
  const mat = dim === 3
    ? new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide })
    : new THREE.MeshBasicMaterial({ vertexColors: true, side: THREE.DoubleSide });
  const meshObj = new THREE.Mesh(geom, mat);
  scene.add(meshObj);
  const wire = new THREE.Mesh(geom, new THREE.MeshBasicMaterial({ color: 0x223355, wireframe: true,
    transparent: true, opacity: 0.25 }));
  wire.visible = false;
  scene.add(wire);

  const E = S.cage.E;
  const cageGeom = new THREE.BufferGeometry();
  const cagePos = new THREE.BufferAttribute(new Float32Array(E.length * 6), 3);
  cageGeom.setAttribute('position', cagePos);
  scene.add(new THREE.LineSegments(cageGeom, new THREE.LineBasicMaterial({ color: 0x111111 })));
  const rHandle = size * (dim === 2 ? 0.008 : 0.01);
  const sphere = new THREE.SphereGeometry(rHandle, 16, 12);
  const handles = rest.map(() => {
    const h = new THREE.Mesh(sphere, new THREE.MeshBasicMaterial({ color: 0x111111 }));
    h.renderOrder = 2;
    scene.add(h);
    return h;
  });

  let controls = null;
  if (renderer) {
    controls = new OrbitControls(camera, renderer.domElement);
    controls.target.copy(center);
    if (dim === 2) { controls.enableRotate = false; controls.screenSpacePanning = true; }
    controls.update();
    controls.addEventListener('change', requestRender);
  }

  let pending = false;
  function requestRender() {
    if (!renderer || pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; renderer.render(scene, camera); api.renderCount++; });
  }
  window.addEventListener('resize', () => {
    if (!renderer) return;
    renderer.setSize(view.clientWidth, view.clientHeight);
    if (camera.isPerspectiveCamera) camera.aspect = aspect();
    else { const h = camera.top; camera.left = -h * aspect(); camera.right = h * aspect(); }
    camera.updateProjectionMatrix();
    requestRender();
  });

  // ---------- deformation and colours ----------
  function deform() {
    const m = S.methods[cur], ip = m.indptr, ix = m.indices, w = m.data;
    for (let r = 0; r < n; r++) {
      let x = 0, y = 0, z = 0;
      for (let k = ip[r]; k < ip[r + 1]; k++) {
        const p = cage[ix[k]], a = w[k];
        x += a * p[0]; y += a * p[1]; z += a * p[2];
      }
      pos64[3 * r] = x; pos64[3 * r + 1] = y; pos64[3 * r + 2] = z;
    }
    posAttr.array.set(pos64);
    posAttr.needsUpdate = true;
    if (dim === 3) geom.computeVertexNormals();
    geom.computeBoundingSphere();
    for (let e = 0; e < E.length; e++) {
      cagePos.array.set(cage[E[e][0]], 6 * e);
      cagePos.array.set(cage[E[e][1]], 6 * e + 3);
    }
    cagePos.needsUpdate = true;
    handles.forEach((h, i) => h.position.set(...cage[i]));
    api.deformCount++;
    requestRender();
  }

  function column(i) {
    const m = S.methods[cur], ip = m.indptr, ix = m.indices, w = m.data, v = new Float64Array(n);
    for (let r = 0; r < n; r++) for (let k = ip[r]; k < ip[r + 1]; k++) if (ix[k] === i) { v[r] = w[k]; break; }
    return v;
  }

  function recolor() {
    const c = colAttr.array;
    if (colorVertex < 0) {
      c.fill(dim === 3 ? 0.8 : 0.72);
    } else {
      const v = column(colorVertex);
      let span = 1e-12;
      for (let r = 0; r < n; r++) span = Math.max(span, Math.abs(v[r]));
      for (let r = 0; r < n; r++) diverging(v[r] / span, c, 3 * r);
    }
    colAttr.needsUpdate = true;
    handles.forEach((h, i) => h.material.color.set(i === colorVertex ? 0x00cc44 : 0x111111));
    $('colorVertex').value = String(colorVertex);
    requestRender();
  }

  function status(extra) {
    const m = S.methods[cur];
    let moved = 0;
    for (let i = 0; i < K; i++) if (cage[i].some((x, c) => x !== rest[i][c])) moved++;
    $('status').textContent = `${dim}D cage: ${K} vertices, mesh: ${n} vertices\n` +
      `method ${m.name}  (W range ${m.min.toFixed(3)} .. ${m.max.toFixed(3)})\n` +
      `${moved} cage vertices moved` + (extra ? '\n' + extra : '');
  }

  // ---------- UI ----------
  const sel = $('method');
  S.methods.forEach((m, i) => sel.add(new Option(m.name, String(i))));
  sel.addEventListener('change', () => { cur = Number(sel.value); deform(); recolor(); status(); });
  const cv = $('colorVertex');
  for (let i = 0; i < K; i++) cv.add(new Option(`vertex ${i}`, String(i)));
  cv.addEventListener('change', () => { colorVertex = Number(cv.value); recolor(); });
  $('wire').addEventListener('change', (e) => { wire.visible = e.target.checked; requestRender(); });
  $('reset').addEventListener('click', () => { cage = rest.map((p) => p.slice()); deform(); status(); });
  if (S.cage_target) {
    $('target').hidden = false;
    $('target').addEventListener('click', () => { cage = S.cage_target.map(to3); deform(); status(); });
  }

  // ---------- dragging (capture phase on the container, before OrbitControls) ----------
  function screenOf(p) {
    const v = new THREE.Vector3(...p).project(camera), rect = view.getBoundingClientRect();
    return [rect.left + (v.x + 1) / 2 * rect.width, rect.top + (1 - v.y) / 2 * rect.height];
  }
  function rayAt(x, y) {
    const rect = view.getBoundingClientRect();
    const ndc = new THREE.Vector2((x - rect.left) / rect.width * 2 - 1, -((y - rect.top) / rect.height) * 2 + 1);
    const rc = new THREE.Raycaster();
    rc.setFromCamera(ndc, camera);
    return rc.ray;
  }
  let drag = null;
  view.addEventListener('pointerdown', (ev) => {
    if (ev.button !== 0) return;
    let best = -1, bestD = 12;
    for (let i = 0; i < K; i++) {
      const [sx, sy] = screenOf(cage[i]);
      const d = Math.hypot(sx - ev.clientX, sy - ev.clientY);
      if (d < bestD) { bestD = d; best = i; }
    }
    if (best < 0) return;
    ev.stopPropagation();
    ev.preventDefault();
    const normal = camera.getWorldDirection(new THREE.Vector3());
    const plane = new THREE.Plane().setFromNormalAndCoplanarPoint(normal, new THREE.Vector3(...cage[best]));
    drag = { i: best, plane, x: ev.clientX, y: ev.clientY, moved: false };
    if (controls) controls.enabled = false;
    handles[best].material.color.set(0xff8800);
    requestRender();
  }, true);
  window.addEventListener('pointermove', (ev) => {
    if (!drag) return;
    if (Math.hypot(ev.clientX - drag.x, ev.clientY - drag.y) < 2 && !drag.moved) return;
    const hit = rayAt(ev.clientX, ev.clientY).intersectPlane(drag.plane, new THREE.Vector3());
    if (!hit) return;
    drag.moved = true;
    cage[drag.i] = dim === 3 ? [hit.x, hit.y, hit.z] : [hit.x, hit.y, 0];
    deform();
    status(`dragging vertex ${drag.i}: (${cage[drag.i].slice(0, dim).map((x) => x.toFixed(3)).join(', ')})`);
  });
  window.addEventListener('pointerup', () => {
    if (!drag) return;
    const d = drag;
    drag = null;
    if (controls) controls.enabled = true;
    if (!d.moved) colorVertex = d.i;  // a click selects the vertex to colour by
    recolor();
    status(d.moved ? `moved vertex ${d.i}` : `colouring by vertex ${d.i}`);
  });

  // ---------- download: the server writes the binding as a skinned .glb (vbc's exporter) ----------
  // POST api/export.glb {method, max_influences: N | null, cage?, negative?}: the .glb bytes, and in
  // the X-VBC-Export header what the cap (and clamping negative weights) costs on the posted cage.
  async function exportGlb(cap, withPose, clampNeg) {
    const body = { method: S.methods[cur].name, max_influences: cap === 'all' || cap == null ? null : Number(cap),
      negative: clampNeg ? 'clamp' : 'error' };
    if (withPose) body.cage = cage.map((p) => p.slice(0, dim));
    const res = await fetch('api/export.glb', { method: 'POST', credentials: 'same-origin',
      headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) });
    if (!res.ok) {
      const why = await res.json().then((j) => j.error, () => '');
      throw new Error(`export failed: ${res.status}${why ? ' (' + why + ')' : ''}`);
    }
    const report = JSON.parse(res.headers.get('X-VBC-Export') || '{}');
    const name = /filename="([^"]+)"/.exec(res.headers.get('Content-Disposition') || '');
    return { bytes: await res.arrayBuffer(), report, filename: name ? name[1] : 'vbc.glb' };
  }
  function describe(r) {
    let s = `${r.n_vertices} vertices, ${r.n_joints} joints, up to ${r.influences} influences`;
    if (r.error) s += `\ncap error on this pose: max ${r.error.max.toExponential(2)}, mean ` +
      `${r.error.mean.toExponential(2)} of the bbox diagonal`;
    else if (r.dropped_weight) s += `\nweight dropped per vertex: mean ${r.dropped_weight.mean.toExponential(2)}`;
    if (r.clamped) s += `\n${r.clamped.weights} negative weights at ${r.clamped.vertices} vertices set to 0` +
      (r.clamped.max != null ? ` (error on this pose: max ${r.clamped.max.toExponential(2)})` : '');
    return s;
  }
  $('download').addEventListener('click', async () => {
    $('exportInfo').textContent = 'exporting...';
    try {
      const out = await exportGlb($('cap').value, $('withPose').checked, $('clampNeg').checked);
      const url = URL.createObjectURL(new Blob([out.bytes], { type: 'model/gltf-binary' }));
      const a = document.createElement('a');
      a.href = url; a.download = out.filename;
      document.body.appendChild(a); a.click(); a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 10000);
      api.lastExport = out.report;
      clearError();  // an earlier refusal (e.g. negative weights before 'clamp') is over
      $('exportInfo').textContent = `${out.filename}: ` + describe(out.report);
    } catch (e) {
      $('exportInfo').textContent = '';
      fail(e.message);
    }
  });

  // ---------- scripting interface ----------
  Object.assign(api, {
    dim, K, n,
    methods: S.methods.map((m) => m.name),
    method: () => S.methods[cur].name,
    setMethod(name) {
      const i = S.methods.findIndex((m) => m.name === name);
      if (i < 0) throw new Error('unknown method ' + name);
      cur = i; sel.value = String(i); deform(); recolor(); status();
    },
    setColorVertex(i) { colorVertex = i; recolor(); },
    colorVertex: () => colorVertex,
    setCageVertex(i, p) { cage[i] = to3(p); deform(); status(); },
    resetCage() { cage = rest.map((p) => p.slice()); deform(); status(); },
    cagePositions: () => cage.map((p) => p.slice(0, dim)),
    meshPositions() {
      const out = new Array(n);
      for (let r = 0; r < n; r++) out[r] = Array.from(pos64.subarray(3 * r, 3 * r + dim));
      return out;
    },
    meshColors: () => Array.from(colAttr.array),
    handleScreen: (i) => screenOf(cage[i]),
    viewDirection: () => camera.getWorldDirection(new THREE.Vector3()).toArray(),
    exportGlb,  // (cap: 4 | 8 | 'all', withPose) -> Promise<{bytes: ArrayBuffer, report, filename}>
    lastExport: null,
    webgl: !!renderer,
  });
  deform();
  recolor();
  status();
  api.ready = true;
}

main().catch((e) => { fail(e && e.stack ? e.stack : e); api.ready = false; });
