"""Skinned-mesh export (glTF / UsdSkel) and point caches, read back with readers that are not ours.

The exported skin must deform the mesh exactly like the cage: usd-core's own UsdSkel skinning and
linear blend skinning of what pygltflib reads give ``W @ V'`` to 1e-5 (float32 files).
"""
import json
import struct

import numpy as np
import pytest

from vbc import registry
from vbc.applications import animate_mesh, bind, inbetween, read_deformed_cage
from vbc.applications.export import cap_influences, capped_error, influence_counts
from vbc.demo import bundled
from vbc.geometry import read_cage, read_mesh

from .conftest import error_line, run_cli, small_config

try:
    import pxr
except ImportError:
    pxr = None
try:
    import pygltflib
except ImportError:
    pygltflib = None
needs_usd = pytest.mark.skipif(pxr is None, reason="usd-core not installed (pip install 'vbc[export]')")
needs_gltf = pytest.mark.skipif(pygltflib is None, reason="pygltflib not installed (pip install 'vbc[export]')")

CAGE, MESH, DEFORMED = (bundled(f"3d/sphere_{s}.obj") for s in ("cage", "mesh", "cage_deformed"))
TOL = 1e-5  # float32 files, relative to the mesh's size


@pytest.fixture(scope="module")
def sphere():
    cage = read_cage(CAGE)
    mesh = read_mesh(MESH)
    Vd = read_deformed_cage(DEFORMED, cage)
    b = bind(registry.build_method("mvc", cage), mesh.V)
    return cage, mesh, Vd, b


def _rel(A, B, ref):
    return float(np.abs(np.asarray(A) - np.asarray(B)).max() / np.ptp(ref, axis=0).max())


def _export(tmp_path, capsys, out, *extra):
    rc, so, err = run_cli(["export", "--coords", "mvc", "--cage", CAGE, MESH, "-o", tmp_path / out,
                           "--json", *extra], capsys)
    assert rc == 0, err
    return tmp_path / out, json.loads(so)


# --------------------------------------------------------------------------- USD (usd-core's skinning)
def _usd_skinned(path, times):
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Root")), Usd.TraverseInstanceProxies())
    skel_q = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Root/Skeleton")))
    mesh_prim = stage.GetPrimAtPath("/Root/Mesh")
    skin_q = cache.GetSkinningQuery(mesh_prim)
    out = []
    for t in times:
        xf = skel_q.ComputeSkinningTransforms(Usd.TimeCode(t))
        pts = Vt.Vec3fArray(UsdGeom.Mesh(mesh_prim).GetPointsAttr().Get(t))
        assert skin_q.ComputeSkinnedPoints(xf, pts, Usd.TimeCode(t))
        out.append(np.array(pts, dtype=np.float64))
    return stage, skel_q, skin_q, out


@needs_usd
@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usd"])
def test_usdskel_skinning_equals_cage_deformation(sphere, tmp_path, capsys, ext):
    cage, mesh, Vd, b = sphere
    path, res = _export(tmp_path, capsys, "skin" + ext, "--keys", DEFORMED, "--from-rest", "--frames", "5",
                        "--fps", "30")
    cages = inbetween(np.stack([cage.V, Vd]), 5)
    stage, skel_q, skin_q, skinned = _usd_skinned(path, range(5))
    assert stage.GetTimeCodesPerSecond() == 30 and res["frames"] == 5
    for P, S in zip(cages, skinned):
        assert _rel(S, b.deform(P), mesh.V) < TOL
    assert _rel(skinned[-1], b.deform(Vd), mesh.V) < TOL  # the last frame is the deformed cage
    # joint j = cage vertex j, translation-only rest transforms at the vertex; mesh in file order
    rest = np.array(skel_q.GetSkeleton().GetRestTransformsAttr().Get())
    assert np.allclose(rest[:, 3, :3], cage.V, atol=1e-12)
    assert np.allclose(rest[:, :3, :3], np.eye(3)) and list(skel_q.GetJointOrder())[:2] == ["cage_0", "cage_1"]
    pts = np.array(pxr.UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Mesh")).GetPointsAttr().Get())
    assert _rel(pts, mesh.V, mesh.V) < 1e-7
    # every non-zero weight is there: elementSize = the largest influence count
    assert skin_q.GetNumInfluencesPerComponent() == int(np.diff(b.W.indptr).max()) == res["max_influences"]


# --------------------------------------------------------------------------- glTF (pygltflib + LBS)
_DT = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
_NC = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _gltf_read(path):
    g = pygltflib.GLTF2().load(str(path))
    if str(path).endswith(".gltf"):
        g.convert_buffers(pygltflib.BufferFormat.BINARYBLOB)
    blob = g.binary_blob()

    def acc(i):
        a = g.accessors[i]
        v = g.bufferViews[a.bufferView]
        n = _NC[a.type]
        return np.frombuffer(blob, _DT[a.componentType], a.count * n,
                             v.byteOffset + (a.byteOffset or 0)).reshape(a.count, n)

    return g, acc


def _gltf_lbs(path, frame=None):
    """Linear blend skinning of a glTF file as a reader sees it: sum_s w_s (G_js IBM_js) x, with
    G the joint's global matrix (parent chain of node TRS; animated translation at ``frame``)."""
    g, acc = _gltf_read(path)
    prim = g.meshes[0].primitives[0]
    X = acc(prim.attributes.POSITION).astype(np.float64)
    skin = g.skins[0]
    ibm = acc(skin.inverseBindMatrices).astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
    trans = {i: np.array(n.translation if n.translation else [0.0, 0, 0], dtype=np.float64)
             for i, n in enumerate(g.nodes)}
    if frame is not None:
        anim = g.animations[0]
        for ch in anim.channels:
            assert ch.target.path == "translation"
            s = anim.samplers[ch.sampler]
            assert s.interpolation == "LINEAR"
            trans[ch.target.node] = acc(s.output)[frame].astype(np.float64)
    parent = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}

    def glob(i):
        M = np.eye(4)
        M[:3, 3] = trans[i]
        assert not g.nodes[i].rotation and not g.nodes[i].scale and not g.nodes[i].matrix
        return glob(parent[i]) @ M if i in parent else M

    G = np.stack([glob(j) @ ibm[k] for k, j in enumerate(skin.joints)])
    Xh = np.concatenate([X, np.ones((len(X), 1))], axis=1)
    out = np.zeros((len(X), 3))
    s = 0
    while getattr(prim.attributes, f"JOINTS_{s}", None) is not None:
        J = acc(getattr(prim.attributes, f"JOINTS_{s}")).astype(np.int64)
        W = acc(getattr(prim.attributes, f"WEIGHTS_{s}")).astype(np.float64)
        for c in range(4):
            out += W[:, c:c + 1] * np.einsum("nij,nj->ni", G[J[:, c]], Xh)[:, :3]
        s += 1
    return out, g, acc, s


@needs_gltf
@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_gltf_linear_blend_skinning_equals_cage_deformation(sphere, tmp_path, capsys, ext):
    cage, mesh, Vd, b = sphere
    path, res = _export(tmp_path, capsys, "skin" + ext, "--keys", DEFORMED, "--from-rest", "--frames", "4",
                        "--fps", "12")
    cages = inbetween(np.stack([cage.V, Vd]), 4)
    rest, g, acc, n_sets = _gltf_lbs(path)
    assert _rel(rest, mesh.V, mesh.V) < TOL  # no animation applied: the rest pose
    for f in range(4):
        assert _rel(_gltf_lbs(path, f)[0], b.deform(cages[f]), mesh.V) < TOL
    # all non-zero weights, over ceil(max / 4) sets; joint j = cage vertex j at its rest position
    assert n_sets == -(-int(np.diff(b.W.indptr).max()) // 4) == res["weight_sets"]
    skin = g.skins[0]
    assert [g.nodes[j].name for j in skin.joints[:3]] == ["cage_0", "cage_1", "cage_2"]
    assert np.allclose([g.nodes[j].translation for j in skin.joints], cage.V, atol=1e-6)
    root = g.nodes[skin.skeleton]
    assert sorted(root.children) == sorted(skin.joints) and not root.translation
    times = acc(g.animations[0].samplers[0].input)[:, 0]
    assert np.allclose(times, np.arange(4) / 12)


def test_gltf_opened_by_trimesh_keeps_file_vertex_order(sphere, tmp_path, capsys):
    trimesh = pytest.importorskip("trimesh")
    _, mesh, _, _ = sphere
    path, _ = _export(tmp_path, capsys, "skin.glb")
    scene = trimesh.load(str(path), process=False)
    (geom,) = scene.geometry.values()
    assert _rel(geom.vertices, mesh.V, mesh.V) < 1e-7
    assert np.array_equal(np.asarray(geom.faces), mesh.F)


@needs_gltf
def test_single_key_is_a_pose(sphere, tmp_path, capsys):
    _, mesh, Vd, b = sphere
    path, res = _export(tmp_path, capsys, "pose.glb", "--keys", DEFORMED)
    assert res["frames"] == 1
    assert _rel(_gltf_lbs(path, 0)[0], b.deform(Vd), mesh.V) < TOL


@needs_usd
def test_vbc_model_export_is_exact(sphere, tmp_path, capsys):
    from vbc.field.model import VBCModel
    from vbc.simplices import build_virtual_simplices

    cage, mesh, Vd, _ = sphere
    vs = build_virtual_simplices(cage, mesh.V, seed=0)
    model_path = tmp_path / "m.vbc"
    VBCModel(vs, small_config(), seed=0).save(model_path)
    model = registry.load_method(model_path)
    Wm = model(mesh.V)
    rc, so, err = run_cli(["export", model_path, MESH, "-o", tmp_path / "v.usdc", "--keys", DEFORMED,
                           "--json"], capsys)
    assert rc == 0, err
    res = json.loads(so)
    counts = (np.abs(Wm) > 1e-12).sum(1)
    assert res["max_influences"] == counts.max()  # every non-zero weight of the field
    _, _, _, (S,) = _usd_skinned(tmp_path / "v.usdc", [0])
    assert _rel(S, Wm @ Vd, mesh.V) < TOL


# --------------------------------------------------------------------------- influence cap
def _independent_cap(W, n):
    idx = np.argsort(-np.abs(W), axis=1, kind="stable")[:, :n]
    C = np.zeros_like(W)
    np.put_along_axis(C, idx, np.take_along_axis(W, idx, 1), 1)
    return C / C.sum(1, keepdims=True)


@needs_gltf
@pytest.mark.parametrize("cap", [1, 4, 8])
def test_max_influences_error_reported_matches_independent_computation(sphere, tmp_path, capsys, cap):
    cage, mesh, Vd, _ = sphere
    W = registry.build_method("mvc", cage)(mesh.V)  # dense, straight from the method
    C = _independent_cap(W, cap)
    Vd2 = cage.V + 0.5 * (Vd - cage.V)
    path, res = _export(tmp_path, capsys, "cap.glb", "--keys", DEFORMED, Vd2_path(tmp_path, cage, Vd2),
                        "--frames", "3", "--max-influences", str(cap))
    c = res["capped"]
    assert c["cap"] == cap and res["max_influences"] == cap and res["weight_sets"] == -(-cap // 4)
    # what the file shows at each key, read back: rest vertices moved by the capped blend of the
    # joint displacements; its distance from the exact deformation W V' is the error reported
    diag = np.linalg.norm(np.ptp(mesh.V, axis=0))
    d = []
    for frame, P in ((0, Vd), (2, Vd2)):
        shown = _gltf_lbs(path, frame)[0]
        assert _rel(shown, mesh.V + C @ (P - cage.V), mesh.V) < TOL
        d.append(np.linalg.norm(shown - W @ P, axis=1) / diag)
    assert c["max"] == pytest.approx(max(x.max() for x in d), rel=1e-4, abs=1e-6)
    assert c["mean"] == pytest.approx(np.mean([x.mean() for x in d]), rel=1e-4, abs=1e-6)
    assert c["per_pose"][1]["max"] == pytest.approx(d[1].max(), rel=1e-4, abs=1e-6)
    assert c["max"] > 1e-3  # MVC on this cage is global: a cap costs something
    assert c["dropped_weight"]["max"] == pytest.approx(np.abs(W - W * (C != 0)).sum(1).max(), rel=1e-12)
    assert (influence_counts(C) <= cap).all()


def Vd2_path(tmp_path, cage, Vd2):
    from vbc.geometry.io import write_mesh

    p = tmp_path / "half.obj"
    write_mesh(p, Vd2, cage.F)
    return p


def test_max_influences_without_keys_reports_dropped_weight(tmp_path, capsys):
    rc, so, err = run_cli(["export", "--coords", "mvc", "--cage", CAGE, MESH, "-o", tmp_path / "c.glb",
                           "--max-influences", "4"], capsys)
    assert rc == 0, err
    assert "give --keys" in so and "dropped" in so


def test_cap_influences_keeps_rows_within_cap(rng):
    W = rng.random((50, 12)) ** 4
    W /= W.sum(1, keepdims=True)
    C = cap_influences(W, 3).toarray()
    assert np.allclose(C.sum(1), 1) and ((C > 0).sum(1) == 3).all()
    assert np.allclose(C, _independent_cap(W, 3))
    assert cap_influences(W, 12).nnz == W.size
    err = capped_error(W, W, rng.random((50, 3)), rng.random((12, 3)), [rng.random((12, 3))])
    assert err["max"] < 1e-15 and err["dropped_weight"]["max"] == 0


@needs_usd
def test_max_influences_above_count_changes_nothing(sphere, tmp_path, capsys):
    _, mesh, Vd, b = sphere
    path, res = _export(tmp_path, capsys, "cap.usda", "--keys", DEFORMED, "--max-influences", "64")
    assert res["capped"]["max"] < 1e-15
    _, _, _, (S,) = _usd_skinned(path, [0])
    assert _rel(S, b.deform(Vd), mesh.V) < TOL


# --------------------------------------------------------------------------- point caches
def test_animate_pc2_round_trip(sphere, tmp_path, capsys):
    cage, mesh, Vd, b = sphere
    out = tmp_path / "a.pc2"
    rc, _, err = run_cli(["animate", "--coords", "mvc", "--cage", CAGE, MESH, DEFORMED, "--from-rest",
                          "--frames", "7", "-o", out, "--quiet"], capsys)
    assert rc == 0, err
    raw = out.read_bytes()
    assert raw[:12] == b"POINTCACHE2\0"
    version, n, start, rate, T = struct.unpack("<iiffi", raw[12:32])
    assert (version, n, start, rate, T) == (1, len(mesh.V), 0.0, 1.0, 7)
    assert len(raw) == 32 + 12 * n * T
    P = np.frombuffer(raw, "<f4", offset=32).reshape(T, n, 3)
    frames = animate_mesh(b, inbetween(np.stack([cage.V, Vd]), 7))
    assert _rel(P, frames, mesh.V) < 1e-6


@needs_usd
def test_animate_usd_point_cache(sphere, tmp_path, capsys):
    from pxr import Usd, UsdGeom

    cage, mesh, Vd, b = sphere
    out = tmp_path / "a.usdc"
    rc, so, err = run_cli(["animate", "--coords", "mvc", "--cage", CAGE, MESH, DEFORMED, "--from-rest",
                           "--frames", "5", "--fps", "25", "-o", out, "--json"], capsys)
    assert rc == 0, err
    assert json.loads(so)["out"] == str(out)
    stage = Usd.Stage.Open(str(out))
    pts = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Mesh")).GetPointsAttr()
    assert pts.GetTimeSamples() == [0, 1, 2, 3, 4] and stage.GetTimeCodesPerSecond() == 25
    frames = animate_mesh(b, inbetween(np.stack([cage.V, Vd]), 5))
    for t in range(5):
        assert _rel(np.array(pts.Get(t)), frames[t], mesh.V) < 1e-6


@needs_usd
def test_usd_keeps_the_meshs_quads_and_ngons(tmp_path, capsys):
    """A quad mesh goes to USD as quads (faceVertexCounts 4), skinned and as a point cache, and
    still skins exactly; glTF, triangles only, gets the triangles."""
    from pxr import Usd, UsdGeom

    cage = read_cage(CAGE)
    lo, hi = cage.V.min(0), cage.V.max(0)
    c, r = (lo + hi) / 2, (hi - lo).min() / 8
    g = np.linspace(-r, r, 5)
    V = np.array([c + [x, y, 0.3 * x * y / r] for y in g for x in g])
    faces = [[j * 5 + i, j * 5 + i + 1, (j + 1) * 5 + i + 1, (j + 1) * 5 + i] for j in range(4) for i in range(4)]
    faces[-1] = faces[-1] + [len(V)]
    V = np.vstack([V, c + [r * 1.2, r * 1.2, 0]])
    src = tmp_path / "grid.obj"
    src.write_text("".join("v " + " ".join(map(repr, map(float, v))) + "\n" for v in V)
                   + "".join("f " + " ".join(str(i + 1) for i in f) + "\n" for f in faces))
    m = read_mesh(src)
    assert [len(f) for f in m.polygons.rows()] == [4] * 15 + [5]
    out = tmp_path / "q.usda"
    rc, _, err = run_cli(["export", "--coords", "mvc", "--cage", CAGE, src, "-o", out, "--keys", DEFORMED,
                          "--from-rest", "--frames", "3", "-q"], capsys)
    assert rc == 0, err
    stage, _, _, skinned = _usd_skinned(out, range(3))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Mesh"))
    assert list(mesh.GetFaceVertexCountsAttr().Get()) == [4] * 15 + [5]
    assert list(mesh.GetFaceVertexIndicesAttr().Get()) == [i for f in faces for i in f]
    b = bind(registry.build_method("mvc", cage), m.V)
    assert _rel(skinned[-1], b.deform(read_deformed_cage(DEFORMED, cage)), m.V) < TOL
    cache = tmp_path / "q.usdc"
    rc, _, err = run_cli(["animate", "--coords", "mvc", "--cage", CAGE, src, DEFORMED, "--from-rest",
                          "--frames", "2", "-o", cache, "-q"], capsys)
    assert rc == 0, err
    stage = Usd.Stage.Open(str(cache))  # kept: a prim is valid while its stage lives
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Mesh"))
    assert list(mesh.GetFaceVertexCountsAttr().Get()) == [4] * 15 + [5]


# --------------------------------------------------------------------------- bad input
def _bad_cases(tmp_path, b):
    bpath = tmp_path / "b.npz"
    b.save(bpath)
    other = tmp_path / "other.obj"
    other.write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n")
    outside = tmp_path / "outside.obj"
    outside.write_text("v 0 0 0\nv 5 0 0\nv 0 0.1 0\nf 1 2 3\n")
    src = ["--coords", "mvc", "--cage", CAGE]
    return {
        "vertex count": ([bpath, other], "out.glb", [], "vertices"),
        "unknown extension": (src + [MESH], "out.fbx", [], "unknown output format"),
        "no extension": (src + [MESH], "out", [], "unknown output format"),
        "zero influences": (src + [MESH], "out.glb", ["--max-influences", "0"], "at least 1"),
        "negative influences": (src + [MESH], "out.gltf", ["--max-influences", "-2"], "at least 1"),
        "outside": (src + [outside], "out.glb", [], "outside the cage"),
        "key count": (src + [MESH], "out.glb", ["--keys", bundled("3d/bishop_cage.obj")], "vertices"),
        "fps": (src + [MESH], "out.glb", ["--keys", DEFORMED, DEFORMED, "--fps", "0"], "frame rate"),
        "loop without keys": (src + [MESH], "out.glb", ["--loop"], "--keys"),
        "frames without keys": (src + [MESH], "out.glb", ["--frames", "10"], "--frames shape an animation"),
        "fps and interp without keys": (src + [MESH], "out.glb", ["--fps", "30", "--interp", "catmull-rom"],
                                        "--fps / --interp shape an animation of keyframes, and there is none"),
        "frames with one key": (src + [MESH], "out.glb", ["--keys", DEFORMED, "--frames", "10"],
                                "one key alone is a single pose"),
    }


@pytest.mark.parametrize("case", ["vertex count", "unknown extension", "no extension", "zero influences",
                                  "negative influences", "outside", "key count", "fps", "loop without keys",
                                  "frames without keys", "fps and interp without keys", "frames with one key"])
def test_bad_input_one_line_exit_2_nothing_written(sphere, tmp_path, capsys, case):
    inputs, out, extra, msg = _bad_cases(tmp_path, sphere[3])[case]
    before = set(tmp_path.iterdir())
    rc, _, err = run_cli(["export", *inputs, "-o", tmp_path / out, *extra], capsys)
    assert rc == 2
    assert msg in error_line(err)
    assert set(tmp_path.iterdir()) == before  # nothing written, no temporary left



def test_an_animation_too_big_for_memory_is_one_line_before_binding(tmp_path, capsys, monkeypatch):
    import vbc.applications.animate as animate

    monkeypatch.setattr(animate, "MAX_FRAMES_BYTES", 14 * 3 * 8 * 100)  # 100 frames of the sphere cage
    rc, _, err = run_cli(["export", "--coords", "mvc", "--cage", CAGE, MESH, "--keys", DEFORMED, "--from-rest",
                          "--frames", "101", "-o", tmp_path / "a.glb"], capsys)
    assert rc == 2 and not list(tmp_path.iterdir())
    assert "--frames 101: the animated cages (14 vertices each)" in error_line(err)
    assert "use at most 100 frames or a smaller cage" in error_line(err)

def test_animate_bad_cache_extension(tmp_path, capsys):
    rc, _, err = run_cli(["animate", "--coords", "mvc", "--cage", CAGE, MESH, DEFORMED, "--from-rest",
                          "-o", tmp_path / "a.abc"], capsys)
    assert rc == 2 and ".pc2" in error_line(err) and not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- other sources
@needs_gltf
def test_binding_file_exports_the_same_skin(sphere, tmp_path, capsys):
    _, mesh, Vd, b = sphere
    rc, _, err = run_cli(["bind", "--coords", "mvc", "--cage", CAGE, MESH, "-o", tmp_path / "b.npz", "--quiet"],
                         capsys)
    assert rc == 0, err
    rc, so, err = run_cli(["export", tmp_path / "b.npz", MESH, "-o", tmp_path / "b.glb", "--keys", DEFORMED,
                           "--json"], capsys)
    assert rc == 0, err
    assert _rel(_gltf_lbs(tmp_path / "b.glb", 0)[0], b.deform(Vd), mesh.V) < TOL


@needs_gltf
def test_2d_binding_exports_in_the_plane(tmp_path):
    from vbc.applications.export import export_binding

    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    mesh = read_mesh(bundled("2d/gingerbread_mesh.obj"))
    b = bind(registry.build_method("harmonic", cage), mesh.V)  # non-negative (MVC is not, in this cage)
    P = cage.V + 0.1 * np.sin(3 * cage.V[:, ::-1])
    res = export_binding(tmp_path / "g.glb", b, mesh.F, frames=P[None])
    shown = _gltf_lbs(tmp_path / "g.glb", 0)[0]
    assert res["frames"] == 1 and np.abs(shown[:, 2]).max() == 0
    assert _rel(shown[:, :2], b.deform(P), mesh.V) < TOL


BISHOP = bundled("3d/bishop_cage.obj"), bundled("3d/bishop_mesh.obj"), bundled("3d/bishop_cage_deformed.obj")


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_gltf_refuses_negative_weights_without_writing(tmp_path, capsys, ext):
    """glTF forbids negative skin weights (Khronos' validator reports each one as an error): MVC in the
    concave bishop cage is refused with one line naming the ways out, and nothing is written."""
    cage, mesh, _ = BISHOP
    rc, _, err = run_cli(["export", "--coords", "mvc", "--cage", cage, mesh, "-o", tmp_path / f"b{ext}"], capsys)
    line = error_line(err)
    assert rc == 2 and "negative weights" in line and "glTF forbids" in line and "--negative clamp" in line
    assert ".usd" in line and not any(tmp_path.iterdir())
    # --negative keep is refused for glTF before any binding
    rc, _, err = run_cli(["export", "--coords", "mvc", "--cage", cage, mesh, "-o", tmp_path / f"b{ext}",
                          "--negative", "keep"], capsys)
    assert rc == 2 and "glTF forbids" in error_line(err) and "binding" not in err and not any(tmp_path.iterdir())


@needs_gltf
@pytest.mark.parametrize("cap", [None, 4])
def test_negative_clamp_writes_non_negative_weights_and_reports_their_error(tmp_path, capsys, cap):
    """--negative clamp: the file's weights are W with negatives set to 0, renormalized (then capped),
    and the reported error on the key is |(W_file - W)(V' - V)| / bbox diagonal, computed here."""
    cage_f, mesh_f, key = BISHOP
    cage, mesh = read_cage(cage_f), read_mesh(mesh_f)
    Vd = read_deformed_cage(key, cage)
    W = bind(registry.build_method("mvc", cage), mesh.V).W.toarray()
    extra = [] if cap is None else ["--max-influences", str(cap)]
    rc, so, err = run_cli(["export", "--coords", "mvc", "--cage", cage_f, mesh_f, "-o", tmp_path / "b.glb",
                           "--keys", key, "--negative", "clamp", "--json", *extra], capsys)
    assert rc == 0, err
    res = json.loads(so)
    Wc = np.where(W < 0, 0.0, W)
    Wc /= Wc.sum(1, keepdims=True)
    if cap is not None:
        Wc = cap_influences(Wc, cap).toarray()
    shown, _, _, _ = _gltf_lbs(tmp_path / "b.glb", 0)
    diag = np.linalg.norm(np.ptp(mesh.V, axis=0))
    e = np.linalg.norm(shown - (mesh.V + Wc @ (Vd - cage.V)), axis=1).max() / diag
    assert e < TOL
    assert res["negative_weights"] == 0 and res["clamped"]["weights"] == int((W < -1e-5).sum())
    assert res["clamped"]["min"] == pytest.approx(W.min())
    err_w = np.linalg.norm((Wc - W) @ (Vd - cage.V), axis=1) / diag
    got = res["capped"] if cap is not None else res["clamped"]
    np.testing.assert_allclose([got["max"], got["mean"]], [err_w.max(), err_w.mean()], rtol=1e-9)


@needs_usd
def test_usd_keeps_negative_weights_with_a_warning(tmp_path, capsys):
    """USD allows negative weights: they are written as they are (usd-core's skinning reproduces the
    exact cage deformation), with one warning line."""
    cage_f, mesh_f, key = BISHOP
    rc, so, err = run_cli(["export", "--coords", "mvc", "--cage", cage_f, mesh_f, "-o", tmp_path / "b.usdc",
                           "--keys", key, "--json"], capsys)
    assert rc == 0, err
    assert json.loads(so)["negative_weights"] > 0
    assert any(ln.startswith("vbc: warning:") and "negative skin weights kept" in ln for ln in err.splitlines())
    cage, mesh = read_cage(cage_f), read_mesh(mesh_f)
    b = bind(registry.build_method("mvc", cage), mesh.V)
    _, _, _, (S,) = _usd_skinned(tmp_path / "b.usdc", [0])
    assert _rel(S, b.deform(read_deformed_cage(key, cage)), mesh.V) < TOL
    # --negative error refuses them, and for USD does not say "glTF forbids ... export .usd"
    rc, _, err = run_cli(["export", "--coords", "mvc", "--cage", cage_f, mesh_f, "-o", tmp_path / "e.usda",
                          "--negative", "error"], capsys)
    line = error_line(err)
    assert rc == 2 and "--negative error refuses them" in line and "glTF" not in line
    assert not (tmp_path / "e.usda").exists()


def test_round_off_negatives_are_zeroed_in_gltf_and_the_writer_refuses_real_ones(tmp_path):
    """Weights in [-1e-5, 0) (an iterative solver's round-off) are set to 0 in glTF without a word; a
    SkinnedMesh with negative weights handed to the glTF writer directly is refused."""
    import scipy.sparse as sp

    from vbc.applications.export import SkinnedMesh, skin_weights, write_gltf
    from vbc.errors import VBCError

    X = np.array([[0.2, 0.2, 0.2], [0.5, 0.1, 0.1]])
    V = np.vstack([np.zeros(3), np.eye(3)])  # a tetrahedron
    W = np.array([[0.4, 0.2, 0.2 + 3e-6, 0.2 - 3e-6], [0.4, 0.5, 0.1 + 2e-6, -2e-6]])
    Wf, rep = skin_weights(W, X, V, ".glb")
    assert rep == {} and Wf.min() >= 0 and np.allclose(Wf.sum(1), 1, atol=1e-15)
    assert np.abs(Wf.toarray() - W).max() < 1e-5
    Wu, _ = skin_weights(W, X, V, ".usda")
    assert Wu.min() == -2e-6  # USD keeps them
    bad = np.array([[1.1, -0.1, 0, 0], [1.0, 0, 0, 0]])
    with pytest.raises(VBCError, match="glTF forbids"):
        skin_weights(bad, X, V, ".gltf")
    with pytest.raises(VBCError, match="glTF forbids"):
        write_gltf(tmp_path / "x.glb", SkinnedMesh(V=X, F=np.array([[0, 1, 1]]), W=sp.csr_matrix(bad), cage_V=V))
    assert not any(tmp_path.iterdir())
    with pytest.raises(VBCError, match="negative 'nope'"):
        skin_weights(W, X, V, ".glb", negative="nope")
    with pytest.raises(VBCError, match="no positive weight"):
        skin_weights(np.array([[1.0, 0, 0, 0], [0, 0, 0, -1.0]]), X, V, ".glb", negative="clamp")


@needs_usd
def test_usd_files_state_their_units_and_pass_usds_own_validators(tmp_path, capsys):
    """metersPerUnit (1: the file's units are meters, as in glTF) and upAxis Y, so usd-core's
    registered validators (UsdValidation) report no error on a skinned file or a point cache."""
    from pxr import Usd, UsdGeom, UsdValidation

    skinned, _ = _export(tmp_path, capsys, "s.usda", "--keys", DEFORMED, CAGE, "--frames", "3")
    rc, _, err = run_cli(["animate", "--coords", "mvc", "--cage", CAGE, MESH, DEFORMED, "--from-rest", "--frames", "3",
                          "-o", tmp_path / "p.usdc", "--quiet"], capsys)
    assert rc == 0, err
    reg = UsdValidation.ValidationRegistry()
    ctx = UsdValidation.ValidationContext(reg.GetOrLoadValidatorsByName([m.name for m in reg.GetAllValidatorMetadata()]))
    for path in (skinned, tmp_path / "p.usdc"):
        stage = Usd.Stage.Open(str(path))
        assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Y"
        errors = [e for e in ctx.Validate(stage) if e.GetType() == UsdValidation.ValidationErrorType.Error]
        assert not errors, [e.GetMessage() for e in errors]


