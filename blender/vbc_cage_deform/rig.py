"""The live rig and the bakes, in plain Blender data (no vbc at playback).

Coordinates reproduce linear functions, so one translation-only bone per cage vertex j, its head at
the position v_j the coordinates were computed for (the cage's mesh data, or the cage as shown when
it was bound), with the coordinates as vertex-group weights, deforms the mesh like
the cage: the Armature modifier moves vertex i by sum_j W_ij (v'_j - v_j), which is
sum_j W_ij v'_j - x_i since sum_j W_ij v_j = x_i and sum_j W_ij = 1. Bone j follows its cage vertex
through a Copy Location constraint (world space to world space) whose target is the cage object with
a one-vertex group ``vbc_NNNN`` as subtarget, so moving, shape-keying, hooking or animating the
cage's vertices drives the mesh.
"""
from __future__ import annotations

import os
import re

import bpy
import numpy as np
from mathutils import Matrix

PREFIX = "vbc_"           # mesh vertex groups and bone names: vbc_0000, vbc_0001, ...
CAGE_PREFIX = "vbc_cage_"  # the cage's one-vertex groups (a cage may itself be bound to an outer cage)
MODIFIER = "vbc cage"     # the Armature modifier on the mesh
CACHE_MODIFIER = "vbc cache"
KEY_PREFIX = "vbc_frame_"
GROUP_RE = re.compile(r"^vbc_\d{4,}$")  # only these are the rig's: a user's "vbc_mask" is kept
CAGE_GROUP_RE = re.compile(r"^vbc_cage_\d{4,}$")


def group_name(j: int) -> str:
    return f"{PREFIX}{j:04d}"


def cage_group_name(j: int) -> str:
    return f"{CAGE_PREFIX}{j:04d}"


def world_coords(obj, evaluated: bool = False, depsgraph=None) -> np.ndarray:
    """(n, 3) world positions of a mesh object's vertices (rest data, or evaluated)."""
    if evaluated:
        ev = obj.evaluated_get(depsgraph or bpy.context.evaluated_depsgraph_get())
        me = ev.to_mesh()
        try:
            co = np.empty(len(me.vertices) * 3)
            me.vertices.foreach_get("co", co)
            M = np.array(ev.matrix_world)
        finally:
            ev.to_mesh_clear()
    else:
        me = obj.data
        co = np.empty(len(me.vertices) * 3)
        me.vertices.foreach_get("co", co)
        M = np.array(obj.matrix_world)
    co = co.reshape(-1, 3)
    return co @ M[:3, :3].T + M[:3, 3]


def triangles(obj) -> np.ndarray:
    """(m, 3) triangles of a mesh object (its faces split as Blender draws them)."""
    me = obj.data
    me.calc_loop_triangles()
    F = np.empty(len(me.loop_triangles) * 3, np.int64)
    me.loop_triangles.foreach_get("vertices", F)
    return F.reshape(-1, 3)


def cage_frames(cage) -> dict:
    """Frames a model's cage may be given in (name -> frame-to-world 4x4)."""
    M = np.array(cage.matrix_world)
    from .compute import Y_UP

    return {"world": np.eye(4), "local": M, "local Y-up": M @ Y_UP}


def rig_armature(mesh_obj):
    """The armature of ``mesh_obj``'s vbc rig: its own modifier's object (a renamed rig too), else
    the one its ``vbc_armature`` property names; None if neither exists."""
    mod = mesh_obj.modifiers.get(MODIFIER)
    if mod is not None and mod.object is not None:
        return mod.object
    name = mesh_obj.get("vbc_armature")
    return bpy.data.objects.get(name) if name else None


def _followers(cage) -> list:
    """Armatures whose bones follow ``cage``'s vertices."""
    return [o for o in bpy.data.objects if o.type == "ARMATURE" and any(
        c.type == "COPY_LOCATION" and c.target == cage for pb in o.pose.bones for c in pb.constraints)]


def _armature_users(arm, but):
    return [o for o in bpy.data.objects if o is not but and o.type == "MESH"
            and any(m.type == "ARMATURE" and m.object == arm for m in o.modifiers)]


def unbind(mesh_obj) -> bool:
    """Remove the rig made by :func:`build_rig` (modifier, armature, vbc vertex groups); True if
    there was one. The armature is kept while another object deforms with it (a duplicate of the
    bound mesh shares it)."""
    arm = rig_armature(mesh_obj)
    cages = set()
    if arm is not None and arm.type == "ARMATURE":
        cages = {c.target for pb in arm.pose.bones for c in pb.constraints
                 if c.type == "COPY_LOCATION" and c.target is not None}
    found = False
    for mod in list(mesh_obj.modifiers):
        if mod.name in (MODIFIER, CACHE_MODIFIER):
            mesh_obj.modifiers.remove(mod)
            found = True
    if arm is not None and arm.type == "ARMATURE":
        found = True
        if not _armature_users(arm, mesh_obj):
            data = arm.data
            bpy.data.objects.remove(arm, do_unlink=True)
            if data is not None and data.users == 0:
                bpy.data.armatures.remove(data)
    for vg in list(mesh_obj.vertex_groups):
        if GROUP_RE.match(vg.name):
            mesh_obj.vertex_groups.remove(vg)
    for cage in cages:  # its one-vertex groups go with the last rig that follows it
        if cage.name in bpy.data.objects and not _followers(cage):
            for vg in list(cage.vertex_groups):
                if CAGE_GROUP_RE.match(vg.name):
                    cage.vertex_groups.remove(vg)
    for k in ("vbc_armature", "vbc_cage", "vbc_method", "vbc_info"):
        if k in mesh_obj:
            del mesh_obj[k]
    return found


def _ensure_cage_groups(cage, K: int) -> None:
    for j in range(K):
        name = cage_group_name(j)
        vg = cage.vertex_groups.get(name) or cage.vertex_groups.new(name=name)
        vg.remove(list(range(len(cage.data.vertices))))
        vg.add([j], 1.0, "REPLACE")


def _visible_collection(context, obj):
    """A collection of ``obj`` that the view layer shows (not excluded), else the scene's own."""
    def walk(lc):
        yield lc
        for c in lc.children:
            yield from walk(c)

    shown = {lc.collection for lc in walk(context.view_layer.layer_collection) if not lc.exclude}
    return next((c for c in obj.users_collection if c in shown), context.scene.collection)


def build_rig(context, mesh_obj, cage, indptr, indices, data, info: dict, cage_V=None):
    """Armature (one bone per cage vertex, its head at ``cage_V[j]``: the (K, 3) world positions
    the weights were computed for; default the cage's mesh data), vertex groups = W, Armature
    modifier; returns the armature object. A failure part way removes what was built (the mesh is
    then unbound)."""
    unbind(mesh_obj)
    try:
        return _build_rig(context, mesh_obj, cage, indptr, indices, data, info, cage_V)
    except BaseException:
        unbind(mesh_obj)
        raise


def _build_rig(context, mesh_obj, cage, indptr, indices, data, info: dict, cage_V=None):
    Vc = world_coords(cage) if cage_V is None else np.asarray(cage_V, float)
    K = len(Vc)
    ext = float(np.ptp(Vc, axis=0).max()) or 1.0
    _ensure_cage_groups(cage, K)

    arm_data = bpy.data.armatures.new(f"vbc rig {mesh_obj.name}")
    arm_data.display_type = "STICK"
    arm = bpy.data.objects.new(f"vbc rig {mesh_obj.name}", arm_data)
    _visible_collection(context, mesh_obj).objects.link(arm)
    mesh_obj["vbc_armature"] = arm.name  # from here on unbind() finds (and removes) it
    arm.matrix_world = Matrix.Identity(4)
    arm.show_in_front = True

    view_layer = context.view_layer
    prev_active = view_layer.objects.active
    prev_mode = prev_active.mode if prev_active is not None else "OBJECT"
    if prev_mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        length = 0.03 * ext
        for j in range(K):
            eb = arm_data.edit_bones.new(group_name(j))
            eb.head = Vc[j]
            eb.tail = Vc[j] + np.array([0.0, 0.0, length])
            eb.use_deform = True
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    for pb in arm.pose.bones:
        c = pb.constraints.new("COPY_LOCATION")
        c.name = "vbc follow cage vertex"
        c.target = cage
        c.subtarget = CAGE_PREFIX + pb.name[len(PREFIX):]  # the cage's group of this vertex
        c.target_space = "WORLD"
        c.owner_space = "WORLD"
        pb.lock_rotation = (True, True, True)
        pb.lock_rotation_w = True
        pb.lock_scale = (True, True, True)

    # vertex groups = weights (one call per non-zero)
    groups = [mesh_obj.vertex_groups.new(name=group_name(j)) for j in range(K)]
    rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    order = np.lexsort((rows, indices))
    for i, j, w in zip(rows[order].tolist(), indices[order].tolist(), data[order].tolist()):
        groups[j].add((i,), w, "REPLACE")

    mod = mesh_obj.modifiers.new(MODIFIER, "ARMATURE")
    mod.object = arm
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mod.use_deform_preserve_volume = False
    try:
        mesh_obj.modifiers.move(len(mesh_obj.modifiers) - 1, 0)  # skin first, like any rig
    except (AttributeError, RuntimeError):  # older API
        pass
    mesh_obj["vbc_armature"] = arm.name
    mesh_obj["vbc_cage"] = cage.name
    mesh_obj["vbc_method"] = info.get("method", "")
    mesh_obj["vbc_info"] = (f"{info.get('n_cage')} bones, {info.get('nnz')} weights "
                            f"(<= {info.get('max_influences')} per vertex), "
                            f"reproduction {info.get('reproduction_error', 0):.1e}")
    view_layer.objects.active = prev_active if prev_active is not None else mesh_obj
    if prev_active is not None and prev_mode != "OBJECT":
        bpy.ops.object.mode_set(mode=prev_mode)
    return arm


# --------------------------------------------------------------------------- bakes
def _sample(context, mesh_obj, frame_start: int, frame_end: int) -> np.ndarray:
    """(frames, n, 3) object-space positions of the mesh after the vbc modifier.

    While sampling, the rig's modifier is on (an earlier bake switched it off), an earlier cache
    and later modifiers are off, and every shape key is muted: the rig moves each vertex by the
    same displacement whatever its rest position, so a key baked from the basis, played on top of
    the mesh's own keys, shows the rig applied to them (unmuted, they would count twice).
    """
    mods = list(mesh_obj.modifiers)
    names = [m.name for m in mods]
    if MODIFIER not in names:
        raise ValueError(f"{mesh_obj.name} is not bound to a cage (no '{MODIFIER}' modifier); bind it first")
    rig_mod = mesh_obj.modifiers[MODIFIER]
    arm = rig_mod.object
    if arm is None or arm.type != "ARMATURE":
        raise ValueError(f"{mesh_obj.name}: the rig's armature is gone; bind the mesh again")
    if any(c.target is None for pb in arm.pose.bones for c in pb.constraints if c.type == "COPY_LOCATION"):
        raise ValueError(f"{mesh_obj.name}: the cage the rig follows is gone; bind the mesh again")
    off = [m for m in mods[names.index(MODIFIER) + 1:] if m.show_viewport]
    off += [m for m in mods if m.name == CACHE_MODIFIER and m.show_viewport and m not in off]
    keys = mesh_obj.data.shape_keys
    unmuted = [kb for kb in keys.key_blocks if not kb.mute] if keys is not None else []
    rig_was = rig_mod.show_viewport
    scene = context.scene
    frame0 = scene.frame_current
    n = len(mesh_obj.data.vertices)
    out = np.empty((frame_end - frame_start + 1, n, 3))
    try:
        for m in off:
            m.show_viewport = False
        for kb in unmuted:
            kb.mute = True
        rig_mod.show_viewport = True
        for k, f in enumerate(range(frame_start, frame_end + 1)):
            scene.frame_set(f)
            ev = mesh_obj.evaluated_get(context.evaluated_depsgraph_get())
            me = ev.to_mesh()
            try:
                if len(me.vertices) != n:
                    raise ValueError(f"{mesh_obj.name}: the modifiers before '{MODIFIER}' change the vertex "
                                     "count; apply or remove them before baking")
                co = np.empty(n * 3)
                me.vertices.foreach_get("co", co)
            finally:
                ev.to_mesh_clear()
            out[k] = co.reshape(n, 3)
    finally:
        for m in off:
            m.show_viewport = True
        for kb in unmuted:
            kb.mute = False
        rig_mod.show_viewport = rig_was
        scene.frame_set(frame0)
    return out


def _fcurves(action) -> list:
    """``(collection, fcurve)`` pairs of an action: ``action.fcurves`` before Blender 5, the
    layered actions' channel bags (layers -> strips -> channelbags) from Blender 5 on."""
    try:
        return [(action.fcurves, fc) for fc in action.fcurves]
    except AttributeError:
        return [(bag.fcurves, fc) for layer in action.layers for strip in layer.strips
                for bag in strip.channelbags for fc in bag.fcurves]


def _disable_rig(mesh_obj) -> None:
    mod = mesh_obj.modifiers.get(MODIFIER)
    if mod is not None:
        mod.show_viewport = False
        mod.show_render = False


def bake_shape_keys(context, mesh_obj, frame_start: int, frame_end: int) -> int:
    """One shape key per frame (value 1 on its frame, 0 on the neighbours, linear), then the rig's
    modifier is switched off; returns the number of keys."""
    P = _sample(context, mesh_obj, frame_start, frame_end)
    if mesh_obj.data.shape_keys is None:
        mesh_obj.shape_key_add(name="Basis", from_mix=False)
    keys = mesh_obj.data.shape_keys
    for kb in list(keys.key_blocks):
        if kb.name.startswith(KEY_PREFIX):
            mesh_obj.shape_key_remove(kb)
    if keys.animation_data and keys.animation_data.action:  # an earlier bake's keyframes
        for coll, fc in _fcurves(keys.animation_data.action):
            if KEY_PREFIX in fc.data_path:
                coll.remove(fc)
    for k, f in enumerate(range(frame_start, frame_end + 1)):
        kb = mesh_obj.shape_key_add(name=f"{KEY_PREFIX}{f:04d}", from_mix=False)
        kb.data.foreach_set("co", P[k].ravel())
        for ff, v in ((f - 1, 0.0), (f, 1.0), (f + 1, 0.0)):
            if frame_start <= ff <= frame_end or ff == f:
                kb.value = v
                kb.keyframe_insert("value", frame=ff)
        kb.value = 0.0
    _set_linear(keys)
    _disable_rig(mesh_obj)
    return len(P)


def _set_linear(id_data) -> None:
    ad = id_data.animation_data
    if not ad or not ad.action:
        return
    for _, fc in _fcurves(ad.action):
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"


def write_pc2(path: str, P: np.ndarray, frame_start: float, sample_rate: float = 1.0) -> None:
    """PC2 point cache (Blender's Mesh Cache modifier reads it), written atomically."""
    P = np.ascontiguousarray(P, "<f4")
    head = (b"POINTCACHE2\0" + np.array([1, P.shape[1]], "<i4").tobytes()
            + np.array([frame_start, sample_rate], "<f4").tobytes() + np.array([P.shape[0]], "<i4").tobytes())
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder; give a .pc2 file path")
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    tmp = os.path.join(d, f".{os.path.basename(path)}.part")
    try:
        with open(tmp, "wb") as fh:
            fh.write(head)
            fh.write(P.tobytes())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def bake_point_cache(context, mesh_obj, frame_start: int, frame_end: int, path: str):
    """Write the frames to a PC2 file and play them with a Mesh Cache modifier (the rig's modifier
    is switched off); returns the modifier."""
    P = _sample(context, mesh_obj, frame_start, frame_end)
    write_pc2(path, P, frame_start)
    mod = mesh_obj.modifiers.get(CACHE_MODIFIER) or mesh_obj.modifiers.new(CACHE_MODIFIER, "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = path
    mod.deform_mode = "OVERWRITE"
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = frame_start
    mod.frame_scale = 1.0
    mod.forward_axis = "POS_Y"
    mod.up_axis = "POS_Z"
    names = [m.name for m in mesh_obj.modifiers]
    try:
        mesh_obj.modifiers.move(names.index(CACHE_MODIFIER), names.index(MODIFIER))
    except (AttributeError, RuntimeError, ValueError):
        pass
    _disable_rig(mesh_obj)
    return mod
