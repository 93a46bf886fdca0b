"""The sidebar panel (3D viewport › N › gtex): bake settings kept with the scene, an estimate of the bake's
Gaussian count before baking (``gtex bake --estimate``), the bake, import and relight buttons; and the
preferences' binary check.
"""

import json
import os
import shutil
import subprocess
import tempfile

import bpy

from . import binary, preferences
from .exp import bake


class GTEX_PG_bake(bpy.types.PropertyGroup):
    texture: bpy.props.StringProperty(name="Texture", description=".gtex.exr texture, or a capture to texturize", subtype="FILE_PATH")
    texel_size: bpy.props.FloatProperty(name="Texel size", description="World size of one texel (0: gtex's default)", min=0.0, default=0.0, precision=4)
    method: bpy.props.EnumProperty(name="Method", items=bake.METHODS, default="full")
    seed: bpy.props.IntProperty(name="Seed", min=0, default=1)
    follow_mesh: bpy.props.BoolProperty(name="Follow the mesh", default=True,
                                        description="Bind the splats to the mesh so they follow its deformation")
    keep_size: bpy.props.BoolProperty(name="Keep Gaussian size", default=False,
                                      description="While following, keep each Gaussian's baked size where the surface "
                                                  "stretches (off: they stretch with it, as a bake of the posed mesh would)")
    scene_lighting: bpy.props.BoolProperty(name="Scene lighting", default=False,
                                           description="Relight a relightable texture with the scene's sun lamps and world "
                                                       "(gtex bake --light)")
    estimate_gaussians: bpy.props.FloatProperty(name="Estimated Gaussians", default=-1.0)
    estimate_bytes: bpy.props.FloatProperty(name="Estimated bytes", default=-1.0)
    estimate_for: bpy.props.StringProperty(name="Estimate of", default="")


def _key(obj, s):
    return f"{obj.name}|{s.texture}|{s.texel_size:.6g}"


class GTEX_OT_estimate(bpy.types.Operator):
    """Estimate the Gaussians (and memory) baking the texture onto the active mesh would make, without baking"""

    bl_idname = "object.gtex_estimate"
    bl_label = "Estimate"

    @classmethod
    def poll(cls, context):
        o = context.active_object
        return o is not None and o.type == "MESH"

    def execute(self, context):
        s = context.scene.gtex_bake
        tex = bpy.path.abspath(s.texture)
        if not s.texture or not os.path.isfile(tex):
            self.report({"ERROR"}, f"texture '{s.texture}' is not a file")
            return {"CANCELLED"}
        job = tempfile.mkdtemp(prefix="estimate_", dir=preferences.output_dir())
        try:
            mesh_path = os.path.join(job, "mesh.obj")
            bake.export_mesh_obj(context.active_object, mesh_path)
            args = bake.bake_args(tex, mesh_path, os.path.join(job, "unused.ply"), s.texel_size, s.method, s.seed)
            out = binary.run(preferences.gtex_binary(context), args + ["--estimate", "--json"])
            e = json.loads(out)
        except (binary.GtexError, RuntimeError, ValueError) as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        finally:
            shutil.rmtree(job, ignore_errors=True)
        s.estimate_gaussians, s.estimate_bytes = float(e["gaussians"]), float(e["bytes"])
        s.estimate_for = _key(context.active_object, s)
        self.report({"INFO"}, f"about {e['gaussians']:.0f} Gaussians ({e['bytes'] / 1e6:.0f} MB)")
        return {"FINISHED"}


class GTEX_OT_check_binary(bpy.types.Operator):
    """Find the gtex binary the add-on will run and ask it for its version"""

    bl_idname = "preferences.gtex_check_binary"
    bl_label = "Check gtex binary"

    #: The last check's message (for the preferences and tests).
    last = ""

    def execute(self, context):
        try:
            path = preferences.gtex_binary(context)
            r = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
            if r.returncode != 0:
                raise binary.GtexError(f"{path} --version failed: {r.stderr.strip() or r.returncode}")
            GTEX_OT_check_binary.last = f"{r.stdout.strip()} at {path}"
        except (binary.GtexError, OSError, subprocess.TimeoutExpired) as err:
            GTEX_OT_check_binary.last = f"error: {err}"
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report({"INFO"}, GTEX_OT_check_binary.last)
        return {"FINISHED"}


class GTEX_PT_bake(bpy.types.Panel):
    bl_label = "Gaussian texture"
    bl_idname = "GTEX_PT_bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "gtex"

    def draw(self, context):
        s = context.scene.gtex_bake
        col = self.layout.column()
        for p in ("texture", "texel_size", "method", "seed", "follow_mesh"):
            col.prop(s, p)
        sub = col.row()
        sub.enabled = s.follow_mesh
        sub.prop(s, "keep_size")
        col.prop(s, "scene_lighting")
        row = col.row()
        row.operator(GTEX_OT_estimate.bl_idname)
        obj = context.active_object
        if obj is not None and s.estimate_gaussians >= 0 and s.estimate_for == _key(obj, s):
            row.label(text=f"≈ {s.estimate_gaussians:,.0f} Gaussians, {s.estimate_bytes / 1e6:,.0f} MB")
        op = col.operator(bake.GTEX_OT_bake.bl_idname)
        for p in ("texture", "texel_size", "method", "seed", "follow_mesh", "keep_size", "scene_lighting"):
            setattr(op, p, getattr(s, p))
        col.separator()
        col.operator("import_scene.gtex_splats", text="Import splats…")
        col.operator("object.gtex_relight")


CLASSES = (GTEX_PG_bake, GTEX_OT_estimate, GTEX_OT_check_binary, GTEX_PT_bake)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.gtex_bake = bpy.props.PointerProperty(type=GTEX_PG_bake)


def unregister():
    del bpy.types.Scene.gtex_bake
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
