"""Relighting imported relightable splats with the scene's lights (the panel's *Relight with the scene*).

A relightable texture (``gtex texturize --appearance phong``, a latent one, or a reference import) and every
bake or conversion of one carry their materials (``kd_0..normal_2``); the splat object remembers the file it
came from (``gtex_source``). Relighting asks gtex for that file's splats shaded under the scene's lighting
(``gtex convert SOURCE --light SPEC``, the spec from ``com.lighting``, so what is approximated is said there),
at the object's SH degree and splat subset, and writes their colour into the object's ``radiance:*``
attributes (and, for splats that follow a mesh, into the rest copies ``imp.follow`` poses from). The shading
is gtex's own (``core::shading``); nothing of it is restated here.

Approximated: a bound bake is relit in its rest pose, and a posed frame turns that lighting with the surface
(as it turns the captured lighting); the source must be in Blender's axes (a PLY, a ``.gtex.exr`` or the bake
operator's output): a glTF source's frame differs from the scene's and is refused.
"""

import os
import shutil
import tempfile

import bpy
import numpy as np

from .. import binary, preferences
from ..com import lighting
from . import follow, splats


def relight(obj, scene, gtex=None, depsgraph=None):
    """Shade the materials of splat object ``obj`` under ``scene``'s lighting; returns the light spec used.
    Raises ``binary.GtexError`` with one line when it cannot."""
    spec = lighting.scene_light_spec(scene)
    if spec is None:
        raise binary.GtexError("the scene has no light gtex can use (a visible sun lamp or a world colour or map)")
    src = obj.get("gtex_source", "")
    if not src or not os.path.isfile(src):
        raise binary.GtexError(f"{obj.name}: the file its splats came from ('{src}') is gone")
    if obj.get("gtex_axes", "NONE") != "NONE":
        raise binary.GtexError(f"{obj.name}: imported from glTF, whose axes are not the scene's; relight a PLY or "
                               ".gtex.exr import, or a bake")
    gtex = gtex or preferences.gtex_binary()
    mesh = obj.data
    n = len(mesh.vertices)
    degree = int(obj.get("gtex_sh_degree", 0))
    job = tempfile.mkdtemp(prefix="relight_", dir=preferences.output_dir())
    tmp = None
    try:
        out = os.path.join(job, "relit.ply")
        args = ["convert", src, out, "--light", spec, "--sh-degree", str(degree), "-q"]
        if obj.get("gtex_max_splats", 0):
            args += ["--max-splats", str(int(obj["gtex_max_splats"]))]
        binary.run(gtex, args)
        try:
            tmp = splats.import_ply(out, "gtex relight", axes="NONE")
        except RuntimeError as e:
            raise binary.GtexError(str(e)) from e
        if len(tmp.data.vertices) != n:
            raise binary.GtexError(f"{obj.name}: {n} splats, but its source relights to {len(tmp.data.vertices)}")
        base = splats.read_attribute(mesh, "radiance:base", n, 4, "color")
        base[:, :3] = splats.read_attribute(tmp.data, "radiance:base", n, 4, "color")[:, :3]
        mesh.attributes["radiance:base"].data.foreach_set("color", base.reshape(-1))
        k = 0
        while f"radiance:sh_{k}" in tmp.data.attributes:
            sh = splats.read_attribute(tmp.data, f"radiance:sh_{k}", n, 3, "vector")
            for name in (f"radiance:sh_{k}", f"gtex_rest_sh_{k}"):
                if name in mesh.attributes:
                    mesh.attributes[name].data.foreach_set("vector", np.ascontiguousarray(sh).reshape(-1))
            k += 1
    finally:
        if tmp is not None:
            me = tmp.data
            bpy.data.objects.remove(tmp, do_unlink=True)
            bpy.data.meshes.remove(me)
        shutil.rmtree(job, ignore_errors=True)
    obj["gtex_light"] = spec
    if follow.FOLLOW_KEY in obj:
        follow.refresh(obj, depsgraph or bpy.context.evaluated_depsgraph_get())
    mesh.update()
    return spec


class GTEX_OT_relight(bpy.types.Operator):
    """Relight the active splats (from a relightable texture or a bake of one) with the scene's sun lamps and world"""

    bl_idname = "object.gtex_relight"
    bl_label = "Relight with the scene"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        o = context.active_object
        return o is not None and o.type == "MESH" and "gtex_splats" in o and "gtex_source" in o

    def execute(self, context):
        try:
            spec = relight(context.active_object, context.scene)
        except binary.GtexError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"relit with {spec}")
        return {"FINISHED"}
