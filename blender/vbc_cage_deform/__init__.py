"""vbc Cage Deform: bind a mesh to a cage with vbc's coordinates; plays back without vbc.

Bind (``object.vbc_bind``) computes the coordinates of the active mesh's vertices w.r.t. a cage
object with vbc (mean value, harmonic, or a trained vbc model file) and builds a plain-Blender rig:
one translation-only bone per cage vertex following it, vertex groups = the coordinates, an Armature
modifier. Bake (``object.vbc_bake``) turns a frame range into shape keys or a PC2 point cache.
Unbind (``object.vbc_unbind``) removes the rig. The panel is in the 3D view's sidebar, tab "vbc".

vbc itself is needed only to bind: in Blender's Python if it is installed there, else in the
Python named in the add-on's preferences (or ``$VBC_PYTHON``), run as a subprocess.
"""

bl_info = {
    "name": "vbc Cage Deform",
    "author": "vbc contributors",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "View3D > Sidebar > vbc",
    "description": "Cage deformation with generalized barycentric coordinates from vbc "
                   "(variational, mean value, harmonic), played back with a plain armature",
    "category": "Animation",
}

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, PointerProperty, StringProperty

from . import compute

METHOD_ITEMS = [
    ("MVC", "Mean value", "Mean value coordinates (closed form, fast; negative in concave cages)"),
    ("HARMONIC", "Harmonic", "Harmonic coordinates (Laplace equation on a tetrahedral mesh of the cage)"),
    ("MODEL", "vbc model", "A trained variational barycentric coordinates model file (vbc fit)"),
]
BACKEND_ITEMS = [
    ("AUTO", "Auto", "vbc in Blender's Python if it imports, else the Python set in the preferences"),
    ("IMPORT", "Import", "vbc imported in Blender's Python"),
    ("SUBPROCESS", "Subprocess", "run vbc in the Python set in the preferences"),
]
NEGATIVE_ITEMS = [
    ("ERROR", "Refuse", "Refuse negative weights (vertex groups hold 0..1)"),
    ("CLAMP", "Clamp", "Set negative weights to 0 and renormalize (inexact)"),
]
CAGE_SHAPE_ITEMS = [
    ("SHOWN", "As shown", "Bind to the cage as it looks now (shape keys, hooks, deforming modifiers, this "
                          "frame's animation): the mesh keeps its shape, and moves as the cage moves from there "
                          "(as Blender's Mesh Deform binds)"),
    ("REST", "Rest", "Bind to the cage's own mesh data: a pose the cage has now moves the mesh at once"),
]
OUTSIDE_ITEMS = [
    ("ERROR", "Refuse", "Refuse mesh vertices outside the cage"),
    ("ALLOW", "Allow", "Bind vertices outside the cage too (mean value and harmonic are defined there)"),
]


def _is_mesh(self, obj):
    return obj.type == "MESH"


def _prefs(context):
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon is not None else None


class VBC_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    python: StringProperty(
        name="Python with vbc", subtype="FILE_PATH", default="",
        description="Python interpreter that can import vbc, used when Blender's own Python cannot "
                    "(empty: $VBC_PYTHON, else python3 on PATH)")

    def draw(self, context):
        self.layout.prop(self, "python")
        self.layout.label(text=("vbc imports in Blender's Python" if compute.vbc_importable()
                                else "vbc is not importable here: binding uses the Python above"))


REPRODUCTION_WARN = 1e-3  # |W V - X| relative to the cage size: more is a visible change at rest


def _bind_refusal(context, mesh_obj, cage, method: str, cage_shape: str, positions: tuple) -> str | None:
    """Why binding ``mesh_obj`` to ``cage`` would fail or deform it wrongly, or None. Checked before
    anything in the scene changes; ``positions`` is :func:`cage_positions` of the cage."""
    if len(mesh_obj.data.vertices) == 0:
        return f"{mesh_obj.name} has no vertices; select the mesh to bind"
    if cage.mode == "EDIT":
        return f"the cage {cage.name} is in edit mode; leave edit mode (Tab) and bind again"
    if mesh_obj.data.users > 1:
        return (f"{mesh_obj.name}'s mesh data is shared by {mesh_obj.data.users} users, and the weights live "
                "on it; make it single-user (Object > Relations > Make Single User)")
    if mesh_obj.parent is not None:
        return (f"{mesh_obj.name} has a parent ({mesh_obj.parent.name}); the rig already moves it with the "
                "cage, so a moving parent would move it twice: clear the parent (Alt+P, Keep Transform)")
    rest, shown = positions
    if shown is None:
        mods = [m.name for m in cage.modifiers if m.show_viewport]
        return (f"the cage {cage.name}'s modifiers ({', '.join(mods[:3])}) change its vertex count, and each bone "
                "follows one cage vertex: apply or disable them (modifiers that only move vertices are fine)")
    if method == "MODEL" and cage_shape == "SHOWN" and shown is not rest:
        return (f"the cage {cage.name} is posed now (shape keys, hooks, modifiers or animation move its vertices) "
                "and a model holds the coordinates of its cage at rest: set Cage shape to Rest, or bind at rest")
    return None


def cage_positions(context, cage) -> tuple[np.ndarray, np.ndarray | None]:
    """(rest, shown): the cage's (K, 3) world positions from its mesh data, and as evaluated now
    (``rest`` itself when they agree to 1e-6 of its size; None when the evaluated cage has another
    vertex count)."""
    from . import rig

    rest = rig.world_coords(cage)
    shown = rig.world_coords(cage, evaluated=True, depsgraph=context.evaluated_depsgraph_get())
    if shown.shape != rest.shape:
        return rest, None
    ext = float(np.ptp(rest, axis=0).max()) or 1.0
    return rest, (rest if np.abs(shown - rest).max() <= 1e-6 * ext else shown)


def _active_mesh_poll(cls, context) -> bool:
    """Operator poll: the active object is a mesh; otherwise say so in the tooltip and error."""
    obj = context.active_object
    if obj is None:
        cls.poll_message_set("Select the mesh to deform (no object is active)")
        return False
    if obj.type != "MESH":
        cls.poll_message_set(f"The active object {obj.name} is a {obj.type.lower()}, not a mesh; "
                             "select the mesh to deform")
        return False
    return True


class VBC_Settings(bpy.types.PropertyGroup):
    cage: PointerProperty(name="Cage", type=bpy.types.Object, poll=_is_mesh,
                          description="Closed triangle-mesh cage object the mesh deforms with")
    method: EnumProperty(name="Method", items=METHOD_ITEMS, default="MVC")
    model_path: StringProperty(name="Model", subtype="FILE_PATH", description="vbc model file (vbc fit)")
    max_influences: IntProperty(name="Max influences", default=0, min=0,
                                description="Keep this many largest weights per vertex (0: all non-zero)")
    outside: EnumProperty(name="Outside vertices", items=OUTSIDE_ITEMS)
    negative: EnumProperty(name="Negative weights", items=NEGATIVE_ITEMS)
    cage_shape: EnumProperty(name="Cage shape", items=CAGE_SHAPE_ITEMS)
    bake_mode: EnumProperty(name="Bake to", items=[("SHAPE_KEYS", "Shape keys", "One shape key per frame"),
                                                   ("PC2", "Point cache", "A PC2 file + Mesh Cache modifier")])
    cache_path: StringProperty(name="Cache file", subtype="FILE_PATH", default="//vbc_cache.pc2")


class OBJECT_OT_vbc_bind(bpy.types.Operator):
    """Bind the active mesh to a cage with vbc's coordinates (live; plays back without vbc)"""

    bl_idname = "object.vbc_bind"
    bl_label = "Bind to cage (vbc)"
    bl_options = {"REGISTER", "UNDO"}

    cage: StringProperty(name="Cage", description="Cage object name (empty: the panel's cage)")
    method: EnumProperty(name="Method", items=METHOD_ITEMS, default="MVC")
    model_path: StringProperty(name="Model", subtype="FILE_PATH")
    max_influences: IntProperty(name="Max influences", default=0, min=0)
    outside: EnumProperty(name="Outside vertices", items=OUTSIDE_ITEMS)
    negative: EnumProperty(name="Negative weights", items=NEGATIVE_ITEMS)
    cage_shape: EnumProperty(name="Cage shape", items=CAGE_SHAPE_ITEMS)
    backend: EnumProperty(name="Route", items=BACKEND_ITEMS)
    python: StringProperty(name="Python", description="Python with vbc (empty: the preferences')")

    @classmethod
    def poll(cls, context):
        return _active_mesh_poll(cls, context)

    def execute(self, context):
        from . import rig

        mesh_obj = context.active_object
        settings = getattr(context.scene, "vbc_cage_deform", None)
        cage = bpy.data.objects.get(self.cage) if self.cage else (settings.cage if settings else None)
        if cage is None or cage.type != "MESH":
            self.report({"ERROR"}, f"no cage mesh object {self.cage!r}; choose the cage in the panel")
            return {"CANCELLED"}
        if cage == mesh_obj:
            self.report({"ERROR"}, "the cage and the mesh are the same object; select the mesh, pick the cage")
            return {"CANCELLED"}
        if self.method == "MODEL" and self.model_path.startswith("//") and not bpy.data.filepath:  # unsaved .blend
            self.report({"ERROR"}, f"model {self.model_path}: relative to the .blend file, which is not saved yet; "
                                   "save it first or give an absolute path")
            return {"CANCELLED"}
        rest, shown = positions = cage_positions(context, cage)
        why = _bind_refusal(context, mesh_obj, cage, self.method, self.cage_shape, positions)
        if why:
            self.report({"ERROR"}, why)
            return {"CANCELLED"}
        if mesh_obj.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        prefs = _prefs(context)
        python = self.python or (prefs.python if prefs is not None else "")
        model = bpy.path.abspath(self.model_path) if self.model_path else ""
        try:
            X = rig.world_coords(mesh_obj)  # rest shape: the mesh data, before any modifier
            cage_V, cage_F = (shown if self.cage_shape == "SHOWN" else rest), rig.triangles(cage)
            indptr, indices, data, info = compute.compute_weights(
                X, cage_V, cage_F, self.method.lower() if self.method != "MODEL" else "model",
                model_path=model, frames=rig.cage_frames(cage), outside=self.outside.lower(),
                negative=self.negative.lower(), max_influences=self.max_influences,
                backend=self.backend.lower(), python=python)
        except compute.BindError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        try:
            rig.build_rig(context, mesh_obj, cage, indptr, indices, np.asarray(data), info, cage_V)
        except RuntimeError as e:  # nothing of the new rig is left (build_rig removes it)
            self.report({"ERROR"}, f"could not build the rig: {str(e).splitlines()[0]}")
            return {"CANCELLED"}
        msg = (f"bound {info['n_points']} vertices to {info['n_cage']} cage vertices "
               f"({info['method']}, {info['seconds']:.2f} s)")
        for note in info.get("warnings", []):  # vbc's own warnings (an open cage, merged vertices, ...)
            self.report({"WARNING"}, note)
        if info.get("reproduction_error", 0.0) > REPRODUCTION_WARN:
            self.report({"WARNING"}, f"{msg}; the weights reproduce the mesh only to "
                                     f"{info['reproduction_error']:.2g} of the cage size (Max influences "
                                     f"{self.max_influences}, or clamped weights): raise Max influences")
        else:
            self.report({"INFO"}, msg)
        return {"FINISHED"}

    def invoke(self, context, event):
        s = context.scene.vbc_cage_deform
        if not self.cage and s.cage is not None:
            self.cage = s.cage.name
        return self.execute(context)


class OBJECT_OT_vbc_unbind(bpy.types.Operator):
    """Remove the vbc rig (armature, modifier, vertex groups) from the active mesh"""

    bl_idname = "object.vbc_unbind"
    bl_label = "Unbind (vbc)"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _active_mesh_poll(cls, context)

    def execute(self, context):
        from . import rig

        if not rig.unbind(context.active_object):
            self.report({"WARNING"}, "the mesh was not bound")
        return {"FINISHED"}


SCENE_RANGE = -1048575  # below Blender's first frame (-1048574): "the scene's frame range"


class OBJECT_OT_vbc_bake(bpy.types.Operator):
    """Bake the cage deformation of the active mesh for a frame range (shape keys or PC2 cache)"""

    bl_idname = "object.vbc_bake"
    bl_label = "Bake (vbc)"
    bl_options = {"REGISTER", "UNDO"}

    mode: EnumProperty(name="Bake to", items=[("SHAPE_KEYS", "Shape keys", ""), ("PC2", "Point cache", "")])
    frame_start: IntProperty(name="Start", default=SCENE_RANGE,
                             description=f"{SCENE_RANGE} (the default): the scene's start frame")
    frame_end: IntProperty(name="End", default=SCENE_RANGE,
                           description=f"{SCENE_RANGE} (the default): the scene's end frame")
    filepath: StringProperty(name="Cache file", subtype="FILE_PATH", default="//vbc_cache.pc2")

    @classmethod
    def poll(cls, context):
        return _active_mesh_poll(cls, context)

    def execute(self, context):
        import os

        from . import rig

        obj = context.active_object
        s = context.scene
        a = self.frame_start if self.frame_start != SCENE_RANGE else s.frame_start  # negative frames are frames
        b = self.frame_end if self.frame_end != SCENE_RANGE else s.frame_end
        if b < a:
            self.report({"ERROR"}, f"frame range {a}..{b} is empty; give end >= start")
            return {"CANCELLED"}
        if obj.mode != "OBJECT":  # shape keys added in edit mode are lost on leaving it
            bpy.ops.object.mode_set(mode="OBJECT")
        try:
            if self.mode == "SHAPE_KEYS":
                n = rig.bake_shape_keys(context, obj, a, b)
                self.report({"INFO"}, f"baked {n} shape keys (frames {a}-{b}); the rig's modifier is off")
            else:
                path = bpy.path.abspath(self.filepath)
                if path.startswith("//") or not os.path.isabs(path):
                    self.report({"ERROR"}, "save the .blend first or give an absolute cache path")
                    return {"CANCELLED"}
                rig.bake_point_cache(context, obj, a, b, path)
                self.report({"INFO"}, f"baked frames {a}-{b} to {path}; the rig's modifier is off")
        except (ValueError, OSError) as e:
            self.report({"ERROR"}, str(e).splitlines()[0])
            return {"CANCELLED"}
        return {"FINISHED"}


class VIEW3D_PT_vbc_cage_deform(bpy.types.Panel):
    bl_label = "Cage Deform (vbc)"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "vbc"

    def draw(self, context):
        s = context.scene.vbc_cage_deform
        obj = context.active_object
        col = self.layout.column()
        col.prop(s, "cage")
        col.prop(s, "method")
        if s.method == "MODEL":
            col.prop(s, "model_path")
        col.prop(s, "max_influences")
        col.prop(s, "outside")
        col.prop(s, "negative")
        col.prop(s, "cage_shape")
        op = col.operator(OBJECT_OT_vbc_bind.bl_idname)
        op.cage = s.cage.name if s.cage else ""
        op.method = s.method
        op.model_path = s.model_path
        op.max_influences = s.max_influences
        op.outside = s.outside
        op.negative = s.negative
        op.cage_shape = s.cage_shape
        if obj is not None and obj.get("vbc_armature"):
            box = col.box()
            box.label(text=f"bound to {obj.get('vbc_cage')} ({obj.get('vbc_method')})")
            box.label(text=str(obj.get("vbc_info", "")))
            box.prop(s, "bake_mode")
            if s.bake_mode == "PC2":
                box.prop(s, "cache_path")
            op = box.operator(OBJECT_OT_vbc_bake.bl_idname)
            op.mode = s.bake_mode
            op.filepath = s.cache_path
            box.operator(OBJECT_OT_vbc_unbind.bl_idname)


CLASSES = (VBC_AddonPreferences, VBC_Settings, OBJECT_OT_vbc_bind, OBJECT_OT_vbc_unbind,
           OBJECT_OT_vbc_bake, VIEW3D_PT_vbc_cage_deform)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.vbc_cage_deform = PointerProperty(type=VBC_Settings)


def unregister():
    del bpy.types.Scene.vbc_cage_deform
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
