"""The Blender add-on (blender/vbc_cage_deform) in real Blender: the ``bpy`` wheel as a module.

Run with ``.venv-blender/bin/python -m pytest tests/test_blender.py`` (``make test-blender`` builds
that environment once). Each test starts from an empty factory scene, registers the add-on, binds
with its operator, poses the cage, evaluates the depsgraph and compares with vbc's own W @ V'.
The last tests import ``vbc export`` files with Blender's own glTF and USD importers instead.
"""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="bpy (Blender as a Python module) is not installed here; "
                                        "run make test-blender (it builds .venv-blender)")

ROOT = Path(__file__).resolve().parents[1]
DATA3 = ROOT / "src" / "vbc" / "data" / "3d"
sys.path.insert(0, str(ROOT / "blender"))

import vbc_cage_deform as addon  # noqa: E402
from vbc_cage_deform import rig  # noqa: E402

from vbc.applications.binding import bind  # noqa: E402
from vbc.geometry.cage import make_cage  # noqa: E402
from vbc.geometry.io import read_mesh  # noqa: E402
from vbc.registry import build_method  # noqa: E402

TOL = 1e-5  # relative to the cage's extent (float32 vertex groups and coordinates in Blender)


@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    yield bpy.context.scene
    addon.unregister()


def make_object(name, V, F=(), matrix=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata(np.asarray(V, float).tolist(), [], np.asarray(F, int).tolist())
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    if matrix is not None:
        from mathutils import Matrix

        obj.matrix_world = Matrix(np.asarray(matrix).tolist())
    return obj


def affine(M, P):
    return np.asarray(P) @ M[:3, :3].T + M[:3, 3]


def similarity(angle=0.4, scale=1.5, t=(1.0, -2.0, 0.5)):
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    M = np.eye(4)
    M[:3, :3] = scale * R
    M[:3, 3] = t
    return M


def bind_active(mesh_obj, **kw):
    bpy.context.view_layer.objects.active = mesh_obj
    return bpy.ops.object.vbc_bind(**kw)


def vertex_group_weights(obj, K):
    W = np.zeros((len(obj.data.vertices), K))
    names = {vg.index: vg.name for vg in obj.vertex_groups}
    for v in obj.data.vertices:
        for g in v.groups:
            W[v.index, int(names[g.group][len(rig.PREFIX):])] = g.weight
    return W


def pose_cage(cage, V_local):
    for j, v in enumerate(cage.data.vertices):
        v.co = V_local[j]
    cage.data.update()


def evaluated_world(obj):
    return rig.world_coords(obj, evaluated=True, depsgraph=bpy.context.evaluated_depsgraph_get())


def rel_err(A, B, ref):
    return float(np.abs(A - B).max() / np.ptp(ref, axis=0).max())


def sphere_scene(cage_matrix, mesh_matrix):
    """The bundled sphere cage (14 vertices) and mesh (642), placed with object transforms."""
    c, m = read_mesh(DATA3 / "sphere_cage.obj"), read_mesh(DATA3 / "sphere_mesh.obj")
    cage = make_object("Cage", c.V, c.F, cage_matrix)
    X_world = affine(cage_matrix, m.V)
    mesh = make_object("Mesh", affine(np.linalg.inv(mesh_matrix), X_world), m.F, mesh_matrix)
    return cage, mesh, c, X_world


# --------------------------------------------------------------------------- live rig
def test_bind_mvc_rig_deforms_like_vbc_w_times_deformed_cage(scene):
    Mc, Mm = similarity(0.4, 1.5, (1, -2, 0.5)), similarity(-0.7, 0.8, (0.3, 0.2, -1))
    cage, mesh, c, X = sphere_scene(Mc, Mm)
    assert bind_active(mesh, cage="Cage", method="MVC") == {"FINISHED"}
    Vw = affine(Mc, c.V)
    W = bind(build_method("mvc", make_cage(Vw, c.F)), X).W.toarray()
    # the vertex groups are vbc's coordinates (float32)
    assert np.abs(vertex_group_weights(mesh, len(c.V)) - W).max() < 1e-6
    # at rest the rig changes nothing; posed, it gives W @ V'
    assert rel_err(evaluated_world(mesh), X, Vw) < TOL
    Vd = read_mesh(DATA3 / "sphere_cage_deformed.obj").V
    pose_cage(cage, Vd)
    P = evaluated_world(mesh)
    expected = W @ affine(Mc, Vd)
    assert rel_err(P, expected, Vw) < TOL
    assert rel_err(P, X, Vw) > 0.05  # the pose really moves the mesh
    # a second pose (the depsgraph follows the cage's vertices, not a cached first pose)
    Vd2 = c.V + 0.2 * np.sin(3 * c.V[:, [1, 2, 0]])
    pose_cage(cage, Vd2)
    assert rel_err(evaluated_world(mesh), W @ affine(Mc, Vd2), Vw) < TOL


def test_playback_needs_neither_vbc_nor_the_addon(scene, tmp_path):
    cage, mesh, c, X = sphere_scene(np.eye(4), similarity(0.3, 1.0, (0, 0, 1)))
    bind_active(mesh, cage="Cage", method="MVC")
    Vd = read_mesh(DATA3 / "sphere_cage_deformed.obj").V
    W = bind(build_method("mvc", make_cage(c.V, c.F)), X).W.toarray()
    blend, out = tmp_path / "rig.blend", tmp_path / "P.npy"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    np.save(tmp_path / "Vd.npy", Vd)
    script = f"""
import sys
sys.modules['vbc'] = None  # importing vbc now fails
import bpy, numpy as np
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
assert 'vbc_cage_deform' not in sys.modules
cage, mesh = bpy.data.objects['Cage'], bpy.data.objects['Mesh']
for j, v in enumerate(cage.data.vertices):
    v.co = np.load({str(tmp_path / 'Vd.npy')!r})[j]
cage.data.update()
ev = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
me = ev.to_mesh(); co = np.empty(3 * len(me.vertices)); me.vertices.foreach_get('co', co)
M = np.array(ev.matrix_world); np.save({str(out)!r}, co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3])
"""
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                       cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert rel_err(np.load(out), W @ Vd, c.V) < TOL


def test_max_influences_caps_and_renormalizes_the_vertex_groups(scene):
    cage, mesh, c, X = sphere_scene(np.eye(4), np.eye(4))
    bind_active(mesh, cage="Cage", method="MVC", max_influences=4)
    Wg = vertex_group_weights(mesh, len(c.V))
    W = bind(build_method("mvc", make_cage(c.V, c.F)), X).W.toarray()
    assert (np.count_nonzero(Wg, axis=1) <= 4).all()
    assert np.abs(Wg.sum(1) - 1).max() < 1e-6
    top = np.argsort(-W, axis=1)[:, :4]
    Wc = np.zeros_like(W)
    np.put_along_axis(Wc, top, np.take_along_axis(W, top, 1), 1)
    assert np.abs(Wg - Wc / Wc.sum(1, keepdims=True)).max() < 1e-6


def test_rebind_replaces_the_rig_and_unbind_removes_it(scene):
    cage, mesh, c, X = sphere_scene(np.eye(4), np.eye(4))
    bind_active(mesh, cage="Cage", method="MVC")
    bind_active(mesh, cage="Cage", method="MVC", max_influences=3)
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(arms) == 1 and len(arms[0].data.bones) == len(c.V)
    assert [m.type for m in mesh.modifiers] == ["ARMATURE"]
    pose_cage(cage, read_mesh(DATA3 / "sphere_cage_deformed.obj").V)
    assert rel_err(evaluated_world(mesh), X, c.V) > 0.05
    assert bpy.ops.object.vbc_unbind() == {"FINISHED"}
    assert not mesh.modifiers and not mesh.vertex_groups and "vbc_armature" not in mesh
    assert not [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert rel_err(evaluated_world(mesh), X, c.V) < 1e-7


# --------------------------------------------------------------------------- routes and methods
def box(lo=-1.0, hi=1.0):
    V = np.array([[x, y, z] for x in (lo, hi) for y in (lo, hi) for z in (lo, hi)], float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, F


def test_subprocess_route_gives_the_import_routes_weights(scene):
    V, F = box()
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.8, 0.8, (60, 3))
    make_object("Cage", V, F)
    a, b = make_object("A", X), make_object("B", X)
    bind_active(a, cage="Cage", method="MVC", backend="IMPORT")
    bind_active(b, cage="Cage", method="MVC", backend="SUBPROCESS", python=sys.executable)
    Wa, Wb = vertex_group_weights(a, 8), vertex_group_weights(b, 8)
    assert np.abs(Wa - Wb).max() < 1e-7 and np.abs(Wa.sum(1) - 1).max() < 1e-6
    with pytest.raises(RuntimeError, match="not found"):
        bind_active(b, cage="Cage", method="MVC", backend="SUBPROCESS", python=str(Path("/nonexistent/python")))


def test_model_route_matches_a_cage_given_in_the_files_y_up_frame(scene, tmp_path):
    from vbc.training.fit import fit

    c, m = read_mesh(DATA3 / "sphere_cage.obj"), read_mesh(DATA3 / "sphere_mesh.obj")
    X = m.V[::8]
    model = fit(make_cage(c.V, c.F), X, steps=3, batch=256)
    path = tmp_path / "sphere.vbc"
    model.save(path)
    from vbc_cage_deform.compute import Y_UP

    # the cage as Blender's OBJ importer makes it: Z-up vertex data, then an object transform
    Mc = similarity(0.2, 2.0, (0, 1, 0))
    cage = make_object("Cage", affine(Y_UP, c.V), c.F, Mc)
    Mw = Mc @ Y_UP  # file frame -> world
    mesh = make_object("Mesh", affine(Mw, X))
    bind_active(mesh, cage="Cage", method="MODEL", model_path=str(path))
    assert np.abs(vertex_group_weights(mesh, len(c.V)) - np.asarray(model(X))).max() < 1e-5
    Vd = read_mesh(DATA3 / "sphere_cage_deformed.obj").V
    pose_cage(cage, affine(Y_UP, Vd))
    assert rel_err(evaluated_world(mesh), affine(Mw, np.asarray(model(X), float) @ Vd), affine(Mw, c.V)) < TOL
    # another cage is refused with one line
    other = make_object("Other", *box())
    with pytest.raises(RuntimeError, match="not the model's cage"):
        bind_active(mesh, cage=other.name, method="MODEL", model_path=str(path))


def test_negative_mvc_weights_are_refused_or_clamped(scene):
    c, m = read_mesh(DATA3 / "bishop_cage.obj"), read_mesh(DATA3 / "bishop_mesh.obj")
    make_object("Cage", c.V, c.F)
    mesh = make_object("Mesh", m.V[::40])
    W = bind(build_method("mvc", make_cage(c.V, c.F)), m.V[::40]).W.toarray()
    assert W.min() < -1e-3  # the bishop's cage is concave
    with pytest.raises(RuntimeError, match="negative weights"):
        bind_active(mesh, cage="Cage", method="MVC")
    assert "vbc_armature" not in mesh  # nothing half-made
    bind_active(mesh, cage="Cage", method="MVC", negative="CLAMP")
    Wg = vertex_group_weights(mesh, len(c.V))
    assert Wg.min() >= 0 and np.abs(Wg.sum(1) - 1).max() < 1e-6


def test_outside_vertices_are_refused_with_one_line(scene):
    V, F = box()
    make_object("Cage", V, F)
    mesh = make_object("Mesh", np.array([[0.0, 0, 0], [3.0, 0, 0]]))
    with pytest.raises(RuntimeError, match="outside"):
        bind_active(mesh, cage="Cage", method="MVC")
    assert not mesh.modifiers


# --------------------------------------------------------------------------- bakes
def animated_sphere_scene():
    c, m = read_mesh(DATA3 / "sphere_cage.obj"), read_mesh(DATA3 / "sphere_mesh.obj")
    cage = make_object("Cage", c.V, c.F)
    mesh = make_object("Mesh", m.V, m.F)
    cage.shape_key_add(name="Basis", from_mix=False)
    kb = cage.shape_key_add(name="pose", from_mix=False)
    kb.data.foreach_set("co", read_mesh(DATA3 / "sphere_cage_deformed.obj").V.ravel())
    for f, v in ((1, 0.0), (5, 1.0)):
        kb.value = v
        kb.keyframe_insert("value", frame=f)
    W = bind(build_method("mvc", make_cage(c.V, c.F)), m.V).W.toarray()
    bpy.context.scene.frame_set(1)  # the cage at rest (key value 0) when it is bound
    return cage, mesh, W


@pytest.mark.parametrize("mode", ["SHAPE_KEYS", "PC2"])
def test_bake_plays_back_w_times_the_animated_cage(scene, mode, tmp_path):
    cage, mesh, W = animated_sphere_scene()
    bind_active(mesh, cage="Cage", method="MVC")
    kw = {"filepath": str(tmp_path / "mesh.pc2")} if mode == "PC2" else {}
    assert bpy.ops.object.vbc_bake(mode=mode, frame_start=1, frame_end=5, **kw) == {"FINISHED"}
    assert not mesh.modifiers[rig.MODIFIER].show_viewport  # the bake plays alone
    if mode == "SHAPE_KEYS":
        assert sum(kb.name.startswith(rig.KEY_PREFIX) for kb in mesh.data.shape_keys.key_blocks) == 5
    else:
        raw = (tmp_path / "mesh.pc2").read_bytes()
        assert raw[:12] == b"POINTCACHE2\0" and len(raw) == 32 + 5 * len(W) * 12
    moved = 0.0
    for f in (1, 2, 3, 5):
        scene.frame_set(f)
        Vc = evaluated_world(cage)
        P = evaluated_world(mesh)
        assert rel_err(P, W @ Vc, Vc) < TOL, f
        moved = max(moved, rel_err(P, W @ read_mesh(DATA3 / "sphere_cage.obj").V, Vc))
    assert moved > 0.05


def test_bake_without_binding_is_refused(scene):
    mesh = make_object("Mesh", *box())
    bpy.context.view_layer.objects.active = mesh
    with pytest.raises(RuntimeError, match="not bound"):
        bpy.ops.object.vbc_bake(mode="SHAPE_KEYS", frame_start=1, frame_end=2)


# --------------------------------------------------------------------------- Blender's Mesh Deform
def test_harmonic_rig_agrees_with_blenders_mesh_deform(scene, capsys):
    """Mesh Deform is harmonic coordinates on a voxel grid (Joshi et al. 2007): compare with vbc's
    harmonic coordinates (tetrahedral mesh) through the add-on, on a box cage with a shear-and-pinch
    pose. Loose bound: the two discretizations differ; the figure goes to the README."""
    V, F = box()
    cage = make_object("Cage", V, F)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, radius=0.7)
    ref = bpy.context.active_object
    X = rig.world_coords(ref)
    ours = make_object("Ours", X, rig.triangles(ref))
    mvc = make_object("MVC", X, rig.triangles(ref))
    md = ref.modifiers.new("md", "MESH_DEFORM")
    md.object = cage
    md.precision = 5
    with bpy.context.temp_override(object=ref, active_object=ref):
        bpy.ops.object.meshdeform_bind(modifier=md.name)
    assert md.is_bound
    bind_active(ours, cage="Cage", method="HARMONIC")
    bind_active(mvc, cage="Cage", method="MVC")
    Vd = V.copy()
    top = V[:, 2] > 0
    Vd[top, 0] += 0.6          # shear the top
    Vd[7] += [0.3, 0.3, 0.5]   # pull one corner
    pose_cage(cage, Vd)
    P_md, P_h, P_mvc = evaluated_world(ref), evaluated_world(ours), evaluated_world(mvc)
    diag = float(np.linalg.norm(np.ptp(V, axis=0)))
    err_h = np.linalg.norm(P_h - P_md, axis=1) / diag
    err_mvc = np.linalg.norm(P_mvc - P_md, axis=1) / diag
    moved = np.linalg.norm(P_md - X, axis=1).max() / diag
    figure = {"mesh_deform_vs_vbc_harmonic_max": float(err_h.max()), "mean": float(err_h.mean()),
              "mesh_deform_vs_vbc_mvc_max": float(err_mvc.max()), "mvc_mean": float(err_mvc.mean()),
              "max_displacement": float(moved)}
    with capsys.disabled():
        print("\nMesh Deform agreement (relative to the cage diagonal):", json.dumps(figure))
    assert moved > 0.1
    # same deformation up to the discretizations (measured: 1.9e-4 max), and closer than MVC's
    assert err_h.max() < 2e-3 and err_h.mean() < 0.5 * err_mvc.mean()


def test_addon_zip_installs_as_a_blender_extension(tmp_path):
    sys.path.insert(0, str(ROOT / "blender"))
    import build_zip

    out = tmp_path / "vbc_cage_deform.zip"
    files = build_zip.build(out)
    with zipfile.ZipFile(out) as z:
        assert sorted(z.namelist()) == sorted(files)
    assert "vbc_cage_deform/blender_manifest.toml" in files and not any("__pycache__" in f for f in files)
    script = f"""
import bpy
r = bpy.ops.extensions.package_install_files(filepath={str(out)!r}, repo='user_default', enable_on_install=True)
assert r == {{'FINISHED'}}, r
assert hasattr(bpy.types, 'OBJECT_OT_vbc_bind') and hasattr(bpy.types, 'OBJECT_OT_vbc_bake')
print('installed', bpy.utils.user_resource('EXTENSIONS'))
"""
    env = {**__import__("os").environ, "BLENDER_USER_RESOURCES": str(tmp_path / "user")}
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                       env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "user" / "extensions" / "user_default" / "vbc_cage_deform" / "__init__.py").is_file()


# --------------------------------------------------------------------------- vbc export read by Blender
MAIN_PYTHON = ROOT / ".venv" / "bin" / "python"  # has usd-core; the Blender env writes glTF only


def _export_with(python, tmp_path, out, *flags, shape="sphere"):
    cmd = [str(python), "-m", "vbc", "export", "--coords", "mvc", "--cage", str(DATA3 / f"{shape}_cage.obj"),
           str(DATA3 / f"{shape}_mesh.obj"), "-o", str(tmp_path / out), "--keys",
           str(DATA3 / f"{shape}_cage_deformed.obj"), "--quiet", *flags]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return tmp_path / out


def _imported_posed(path, n_vertices=642, n_joints=14):
    """Import ``path`` with Blender's own glTF or USD importer and return the skinned mesh's world
    vertices at frame 1 (the file's one posed key), in the file's Y-up frame."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.suffix in (".glb", ".gltf"):
        assert bpy.ops.import_scene.gltf(filepath=str(path)) == {"FINISHED"}
    else:
        assert bpy.ops.wm.usd_import(filepath=str(path)) == {"FINISHED"}
    (mesh,) = [o for o in bpy.context.scene.objects if o.type == "MESH" and len(o.data.vertices) == n_vertices]
    assert [m.type for m in mesh.modifiers] == ["ARMATURE"] and len(mesh.vertex_groups) == n_joints
    bpy.context.scene.frame_set(1)
    P = rig.world_coords(mesh, evaluated=True, depsgraph=bpy.context.evaluated_depsgraph_get())
    return np.stack([P[:, 0], P[:, 2], -P[:, 1]], 1)  # Blender is Z up: (x, y, z)_file = (x, z, -y)


@pytest.mark.parametrize("out, flags", [("s.glb", []), ("s.gltf", []), ("s4.glb", ["--max-influences", "4"]),
                                        ("s.usdc", []), ("s.usda", ["--max-influences", "4"])])
def test_blenders_importers_pose_vbc_exports_like_the_cage(tmp_path, out, flags):
    """``vbc export`` files read by Blender's own glTF and USD importers: an armature, one vertex group
    per cage vertex, and at the posed key the mesh is W V' (capped: X + W_4 (V' - V)) to 1e-5."""
    from vbc.applications.export import cap_influences, skinned_points
    from vbc.applications import read_deformed_cage

    if out.endswith((".usdc", ".usda")):
        _need_usd_writer()
        path = _export_with(MAIN_PYTHON, tmp_path, out, *flags)
    else:
        path = _export_with(sys.executable, tmp_path, out, *flags)
    c, m = read_mesh(DATA3 / "sphere_cage.obj"), read_mesh(DATA3 / "sphere_mesh.obj")
    cage = make_cage(c.V, c.F)
    Vd = read_deformed_cage(DATA3 / "sphere_cage_deformed.obj", cage)
    W = bind(build_method("mvc", cage), m.V).W
    expect = W @ Vd if not flags else skinned_points(cap_influences(W, 4), m.V, c.V, Vd)
    shown = _imported_posed(path)
    assert rel_err(shown, expect, c.V) < TOL
    assert rel_err(shown, m.V, c.V) > 0.1  # it did move


def _need_usd_writer():
    if not MAIN_PYTHON.exists() or subprocess.run([str(MAIN_PYTHON), "-c", "import pxr"]).returncode:
        pytest.skip("writing USD needs .venv with usd-core (make setup)")


def test_blenders_usd_importer_clamps_negative_weights_as_the_export_warns(tmp_path):
    """USD keeps MVC's negative weights (the concave bishop), and vbc export warns that importers whose
    weights hold 0..1 clamp them: Blender's USD importer shows clamp_negative(W)'s deformation, not
    W V' (the same as a --negative clamp export)."""
    from vbc.applications import read_deformed_cage
    from vbc.applications.export import clamp_negative, skinned_points

    _need_usd_writer()
    path = _export_with(MAIN_PYTHON, tmp_path, "b.usdc", shape="bishop")
    c, m = read_mesh(DATA3 / "bishop_cage.obj"), read_mesh(DATA3 / "bishop_mesh.obj")
    cage = make_cage(c.V, c.F)
    Vd = read_deformed_cage(DATA3 / "bishop_cage_deformed.obj", cage)
    W = bind(build_method("mvc", cage), m.V).W
    assert W.min() < -1e-3
    shown = _imported_posed(path, len(m.V), len(c.V))
    assert rel_err(shown, skinned_points(clamp_negative(W), m.V, c.V, Vd), c.V) < TOL
    assert rel_err(shown, W @ Vd, c.V) > 100 * TOL


# --------------------------------------------------------------------------- odd scenes (the add-on probe)
def _no_rig_anywhere(mesh):
    assert not [o for o in bpy.data.objects if o.type == "ARMATURE"] and not bpy.data.armatures
    assert not [vg for vg in mesh.vertex_groups if vg.name.startswith(rig.PREFIX)] and not mesh.modifiers


def _refusal(what):
    """(scene setup, expected message) for binds that must be refused before the scene changes."""
    cage, mesh, c, X = sphere_scene(np.eye(4), np.eye(4))
    if what == "empty mesh":
        mesh = make_object("Empty", np.zeros((0, 3)))
        return mesh, "has no vertices"
    if what == "cage in edit mode":
        bpy.context.view_layer.objects.active = cage
        bpy.ops.object.mode_set(mode="EDIT")
        return mesh, "is in edit mode"
    if what == "cage modifier":
        cage.modifiers.new("Subdivision", "SUBSURF")
        return mesh, r"modifiers \(Subdivision\) change its vertex count"
    if what == "shared mesh data":
        other = bpy.data.objects.new("Instance", mesh.data)
        bpy.context.scene.collection.objects.link(other)
        return mesh, "make it single-user"
    if what == "parented mesh":
        mesh.parent = cage
        return mesh, r"has a parent \(Cage\)"
    raise KeyError(what)


@pytest.mark.parametrize("what", ["empty mesh", "cage in edit mode", "cage modifier", "shared mesh data",
                                  "parented mesh"])
def test_binds_that_would_fail_or_deform_wrongly_are_refused_first(scene, what):
    """Each used to give a traceback with a half-built rig, or a mesh that moved at rest / moved
    twice: now one line, and the scene as it was."""
    mesh, match = _refusal(what)
    with pytest.raises(RuntimeError, match=match):
        bind_active(mesh, cage="Cage", method="MVC")
    if bpy.data.objects["Cage"].mode == "EDIT":
        bpy.context.view_layer.objects.active = bpy.data.objects["Cage"]
        bpy.ops.object.mode_set(mode="OBJECT")
    _no_rig_anywhere(mesh)
    assert not [vg for vg in bpy.data.objects["Cage"].vertex_groups if vg.name.startswith(rig.PREFIX)]



def posed_sphere_scene():
    """The sphere scene with its cage posed by a shape key (value 1): (cage, mesh, key, cage file,
    mesh vertices, posed cage vertices); the pose stretches the cage unevenly and shifts it."""
    cage, mesh, c, X = sphere_scene(np.eye(4), np.eye(4))
    cage.shape_key_add(name="Basis", from_mix=False)
    kb = cage.shape_key_add(name="pose", from_mix=False)
    Vd = c.V * np.array([1.3, 1.15, 1.2]) + np.array([0.03, 0.0, -0.02]) * np.ptp(c.V, axis=0).max()
    kb.data.foreach_set("co", Vd.ravel())  # the mesh stays inside
    kb.value = 1.0
    return cage, mesh, kb, c, X, Vd


def test_a_posed_cage_binds_as_shown_or_at_rest(scene, tmp_path):
    """As shown (the default, as Mesh Deform binds): the mesh keeps its shape and follows the cage
    from its pose. Rest: the weights are the rest cage's and the pose moves the mesh at once. A
    model (fit on the rest cage) binds only at rest."""
    cage, mesh, kb, c, X, Vd = posed_sphere_scene()
    assert bind_active(mesh, cage="Cage", method="MVC") == {"FINISHED"}
    W_shown = bind(build_method("mvc", make_cage(Vd, c.F)), X).W.toarray()
    assert np.abs(vertex_group_weights(mesh, len(c.V)) - W_shown).max() < 1e-6
    assert rel_err(evaluated_world(mesh), X, c.V) < TOL
    kb.value = 0.0  # the cage back at rest
    assert rel_err(evaluated_world(mesh), W_shown @ c.V, c.V) < TOL
    assert rel_err(evaluated_world(mesh), X, c.V) > 0.02

    kb.value = 1.0
    assert bind_active(mesh, cage="Cage", method="MVC", cage_shape="REST") == {"FINISHED"}
    W_rest = bind(build_method("mvc", make_cage(c.V, c.F)), X).W.toarray()
    assert np.abs(vertex_group_weights(mesh, len(c.V)) - W_rest).max() < 1e-6
    assert rel_err(evaluated_world(mesh), W_rest @ Vd, c.V) < TOL

    from vbc.training.fit import fit

    model = fit(make_cage(c.V, c.F), X[::8], steps=2, batch=128)
    path = tmp_path / "sphere.vbc"
    model.save(path)
    with pytest.raises(RuntimeError, match="set Cage shape to Rest"):
        bind_active(mesh, cage="Cage", method="MODEL", model_path=str(path))
    assert bind_active(mesh, cage="Cage", method="MODEL", model_path=str(path), cage_shape="REST") == {"FINISHED"}
    Wm = np.asarray(model(X), float)
    assert rel_err(evaluated_world(mesh), Wm @ Vd, c.V) < TOL


def test_a_cage_moved_by_a_deforming_modifier_drives_the_mesh(scene):
    """A modifier that only moves the cage's vertices (here Simple Deform's twist) is followed: the
    mesh is W @ the modified cage. It used to be refused with every modifier."""
    cage, mesh, c, X = sphere_scene(np.eye(4), np.eye(4))
    twist = cage.modifiers.new("Twist", "SIMPLE_DEFORM")
    twist.deform_method = "TWIST"
    twist.angle = 0.0
    assert bind_active(mesh, cage="Cage", method="MVC") == {"FINISHED"}
    assert rel_err(evaluated_world(mesh), X, c.V) < TOL
    twist.angle = 0.8
    V_twisted = evaluated_world(cage)
    assert rel_err(V_twisted, c.V, c.V) > 0.05
    W = bind(build_method("mvc", make_cage(c.V, c.F)), X).W.toarray()
    assert rel_err(evaluated_world(mesh), W @ V_twisted, c.V) < TOL

def test_rig_goes_to_a_shown_collection_and_a_duplicate_does_not_break_the_original(scene):
    cage, mesh, c, X = sphere_scene(np.eye(4), np.eye(4))
    hidden = bpy.data.collections.new("A_excluded")
    bpy.context.scene.collection.children.link(hidden)
    bpy.context.view_layer.layer_collection.children["A_excluded"].exclude = True
    bpy.context.scene.collection.objects.unlink(mesh)
    hidden.objects.link(mesh)
    shown = bpy.data.collections.new("B_shown")
    bpy.context.scene.collection.children.link(shown)
    shown.objects.link(mesh)
    user = mesh.vertex_groups.new(name="vbc_mask")  # a user's own group with the prefix
    bind_active(mesh, cage="Cage", method="MVC")
    assert mesh.get("vbc_armature") in shown.objects and "vbc_mask" in mesh.vertex_groups
    copy = mesh.copy()
    copy.data = mesh.data.copy()
    shown.objects.link(copy)
    bpy.context.view_layer.objects.active = copy
    assert bpy.ops.object.vbc_unbind() == {"FINISHED"}
    Vd = read_mesh(DATA3 / "sphere_cage_deformed.obj").V
    pose_cage(cage, Vd)
    W = bind(build_method("mvc", make_cage(c.V, c.F)), X).W.toarray()
    assert rel_err(evaluated_world(mesh), W @ Vd, c.V) < TOL  # the original still has its armature
    assert user.name in mesh.vertex_groups
    bpy.context.view_layer.objects.active = mesh
    bpy.ops.object.vbc_unbind()
    assert "vbc_mask" in mesh.vertex_groups and not [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert not [vg for vg in cage.vertex_groups if vg.name.startswith(rig.CAGE_PREFIX)]  # gone with the last rig


def test_nested_cages_keep_their_own_groups(scene):
    """The mesh bound to an inner cage, the inner cage bound to an outer one: the cage's one-vertex
    groups (vbc_cage_NNNN) and its own binding weights (vbc_NNNN) no longer share names."""
    c, m = read_mesh(DATA3 / "sphere_cage.obj"), read_mesh(DATA3 / "sphere_mesh.obj")
    Vo, Fo = box(-3.0, 3.0)
    outer = make_object("Outer", Vo, Fo)
    inner = make_object("Cage", c.V, c.F)
    mesh = make_object("Mesh", m.V, m.F)
    bind_active(mesh, cage="Cage", method="MVC")
    bind_active(inner, cage="Outer", method="MVC")
    assert rel_err(evaluated_world(mesh), m.V, c.V) < TOL  # nothing moves at rest
    P = Vo * np.array([1.2, 0.9, 1.0]) + np.array([0.3, 0.0, 0.0])
    pose_cage(outer, P)
    Wi = bind(build_method("mvc", make_cage(Vo, Fo)), c.V).W.toarray()
    inner_posed = Wi @ P
    assert rel_err(evaluated_world(inner), inner_posed, c.V) < TOL
    Wm = bind(build_method("mvc", make_cage(c.V, c.F)), m.V).W.toarray()
    assert rel_err(evaluated_world(mesh), Wm @ inner_posed, c.V) < TOL


def test_rebake_samples_the_live_rig_without_the_meshs_own_keys(scene, tmp_path):
    """A second bake after the cage's animation changed bakes the new motion (it re-sampled the
    first bake); the mesh's own shape keys are not counted twice; negative frames are frames; the
    first bake's keyframes go (Blender 5's layered actions)."""
    cage, mesh, W = animated_sphere_scene()
    bind_active(mesh, cage="Cage", method="MVC")
    mesh.shape_key_add(name="Basis", from_mix=False)
    bulge = mesh.shape_key_add(name="bulge", from_mix=False)
    co = np.empty(3 * len(mesh.data.vertices))
    bulge.data.foreach_get("co", co)
    bulge.data.foreach_set("co", co * 1.02)
    bulge.value = 0.5
    assert bpy.ops.object.vbc_bake(mode="SHAPE_KEYS", frame_start=2, frame_end=6) == {"FINISHED"}
    kb = cage.data.shape_keys.key_blocks["pose"]
    kb.keyframe_insert("value", frame=-3)  # the animation changes: value 0 now also at frame -3
    kb.value = 1.0
    kb.keyframe_insert("value", frame=-1)
    assert bpy.ops.object.vbc_bake(mode="SHAPE_KEYS", frame_start=-3, frame_end=1) == {"FINISHED"}
    keys = [k.name for k in mesh.data.shape_keys.key_blocks if k.name.startswith(rig.KEY_PREFIX)]
    assert len(keys) == 5
    X = rig.world_coords(mesh)
    own = co.reshape(-1, 3) * 0.02 * 0.5  # the bulge key's share
    for f in (-3, -1, 1):
        bpy.context.scene.frame_set(f)
        Vc = evaluated_world(cage)
        expect = X + own + W @ Vc - W @ read_mesh(DATA3 / "sphere_cage.obj").V
        assert rel_err(evaluated_world(mesh), expect, Vc) < TOL, f


def test_bake_with_the_cage_gone_is_refused(scene):
    cage, mesh, W = animated_sphere_scene()
    bind_active(mesh, cage="Cage", method="MVC")
    bpy.data.objects.remove(cage, do_unlink=True)
    bpy.context.view_layer.objects.active = mesh
    with pytest.raises(RuntimeError, match="cage the rig follows is gone"):
        bpy.ops.object.vbc_bake(mode="SHAPE_KEYS", frame_start=1, frame_end=2)


@pytest.mark.parametrize("op", ["vbc_bind", "vbc_unbind", "vbc_bake"])
def test_operators_say_why_they_cannot_run_without_an_active_mesh(scene, op):
    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.objects.active = empty
    with pytest.raises(RuntimeError, match="active object Empty is a empty, not a mesh"):
        getattr(bpy.ops.object, op)()
    bpy.context.view_layer.objects.active = None
    with pytest.raises(RuntimeError, match="no object is active"):
        getattr(bpy.ops.object, op)()

def test_a_folder_as_the_subprocess_python_is_one_line(scene, tmp_path):
    cage, mesh, c, X = sphere_scene(np.eye(4), np.eye(4))
    with pytest.raises(RuntimeError, match="is not an executable Python"):
        bind_active(mesh, cage="Cage", method="MVC", backend="SUBPROCESS", python=str(tmp_path))
    _no_rig_anywhere(mesh)


def test_vbcs_warnings_reach_the_operator_and_an_unsaved_relative_model_path_is_named(scene, capfd):
    V, F = box()
    make_object("Cage", V, F[:-2])  # one side open: accepted as a winding-number domain, with a warning
    mesh = make_object("Mesh", np.array([[0.1, 0.2, -0.3], [0.0, 0.0, 0.0], [-0.4, 0.1, 0.2]]))
    bind_active(mesh, cage="Cage", method="HARMONIC")
    out = capfd.readouterr()
    assert "open mesh" in out.out + out.err and "Warning" in out.out + out.err
    with pytest.raises(RuntimeError, match="not saved yet"):
        bind_active(mesh, cage="Cage", method="MODEL", model_path="//cage.vbc")


@pytest.mark.parametrize("ext", [".pc2", ".usdc"])
def test_blender_plays_vbc_animate_point_caches(tmp_path, ext):
    """``vbc animate -o .pc2`` played by Blender's Mesh Cache modifier on the rest mesh, and
    ``-o .usdc`` imported by its USD importer (a Mesh Sequence Cache): each frame is W V'_t."""
    from vbc.applications import inbetween, read_deformed_cage

    if ext == ".usdc":
        _need_usd_writer()
    python = MAIN_PYTHON if ext == ".usdc" else sys.executable
    out = tmp_path / f"a{ext}"
    cmd = [str(python), "-m", "vbc", "animate", "--coords", "mvc", "--cage", str(DATA3 / "sphere_cage.obj"),
           str(DATA3 / "sphere_mesh.obj"), str(DATA3 / "sphere_cage_deformed.obj"), "--from-rest", "--frames", "4",
           "-o", str(out), "-q"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    c, m = read_mesh(DATA3 / "sphere_cage.obj"), read_mesh(DATA3 / "sphere_mesh.obj")
    cage = make_cage(c.V, c.F)
    W = bind(build_method("mvc", cage), m.V).W
    expect = [W @ P for P in inbetween(np.stack([c.V, read_deformed_cage(DATA3 / "sphere_cage_deformed.obj", cage)]),
                                       4, "linear")]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if ext == ".pc2":
        obj = make_object("Mesh", m.V, m.F)
        mod = obj.modifiers.new("cache", "MESH_CACHE")
        mod.cache_format, mod.filepath, mod.frame_start = "PC2", str(out), 0
        mod.forward_axis, mod.up_axis = "POS_Y", "POS_Z"  # the file's axes as they are
    else:
        assert bpy.ops.wm.usd_import(filepath=str(out)) == {"FINISHED"}
        (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
        assert [md.type for md in obj.modifiers] == ["MESH_SEQUENCE_CACHE"]
    for f in range(4):
        bpy.context.scene.frame_set(f)
        P = evaluated_world(obj)
        if ext == ".usdc":
            P = np.stack([P[:, 0], P[:, 2], -P[:, 1]], 1)  # Blender is Z up
        assert rel_err(P, expect[f], c.V) < TOL, f
    assert rel_err(expect[3], m.V, c.V) > 0.1


@pytest.mark.parametrize("ext", [".obj", ".ply", ".usda"])
def test_blenders_importers_read_vbcs_quads_and_ngons_back(tmp_path, ext):
    """A quad mesh deformed by ``vbc deform`` (OBJ, PLY) or exported by ``vbc export`` (USD) is
    read by Blender's own importers with its own faces: the same polygons, corner for corner."""
    g = np.linspace(-0.3, 0.3, 5)
    V = np.array([[x, y, 0.2 * x * y] for y in g for x in g])
    faces = [[j * 5 + i, j * 5 + i + 1, (j + 1) * 5 + i + 1, (j + 1) * 5 + i] for j in range(4) for i in range(4)]
    faces[-1] = faces[-1] + [len(V)]  # a pentagon
    V = np.vstack([V, [0.36, 0.36, 0.0]])
    src = tmp_path / "grid.obj"
    src.write_text("".join("v " + " ".join(map(repr, map(float, v))) + "\n" for v in V)
                   + "".join("f " + " ".join(str(i + 1) for i in f) + "\n" for f in faces))
    cage = [str(DATA3 / "sphere_cage.obj")]
    if ext == ".usda":
        _need_usd_writer()
        cmd = [str(MAIN_PYTHON), "-m", "vbc", "export", "--coords", "mvc", "--cage", *cage, str(src),
               "-o", str(tmp_path / f"q{ext}"), "-q"]
    else:
        cmd = [sys.executable, "-m", "vbc", "deform", "--coords", "mvc", "--cage", *cage, str(src),
               str(DATA3 / "sphere_cage_deformed.obj"), "-o", str(tmp_path / f"q{ext}"), "-q"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    importer = {".obj": bpy.ops.wm.obj_import, ".ply": bpy.ops.wm.ply_import, ".usda": bpy.ops.wm.usd_import}[ext]
    assert importer(filepath=str(tmp_path / f"q{ext}")) == {"FINISHED"}
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    shown = [list(poly.vertices) for poly in obj.data.polygons]
    assert shown == faces
