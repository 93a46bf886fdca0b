"""File › Import › Gaussian splats (gtex / KHR_gaussian_splatting).

Any file gtex reads (.glb/.gltf with KHR_gaussian_splatting, .ply, .compressed.ply, .spz, .gtex.exr) is
converted by ``gtex convert`` into an INRIA PLY in a private job folder, read by Blender's native PLY
importer (C++), turned into splat attributes with numpy (``imp/splats.py``) and given the render setup
(``imp/render_setup.py``). A .glb's base mesh, if any, comes in through Blender's glTF importer.
"""

import os
import shutil
import tempfile
import time

import bpy
from bpy_extras.io_utils import ImportHelper

from .. import binary, preferences
from . import render_setup, splats

AXES = (
    ("AUTO", "Auto", "glTF files: +Y up → Blender's +Z up; other files: as is"),
    ("NONE", "As is", "Use the file's coordinates unchanged"),
    ("GLTF", "glTF → Blender", "(x, y, z) → (x, −z, y)"),
)


def _is_gltf(path):
    return path.lower().endswith((".glb", ".gltf"))


def _import_base_mesh(path):
    """The triangle meshes of a .glb (Blender's glTF importer; its point clouds are dropped)."""
    if not hasattr(bpy.ops.import_scene, "gltf"):
        return []
    before = set(bpy.data.objects)
    try:
        bpy.ops.import_scene.gltf(filepath=path)
    except RuntimeError:
        return []
    new = [o for o in bpy.data.objects if o not in before]
    keep = [o for o in new if o.type == "MESH" and len(o.data.polygons) > 0]
    bpy.context.view_layer.update()
    for o in keep:  # keep their place when their parents (glTF nodes) go
        mw = o.matrix_world.copy()
        o.parent = None
        o.matrix_world = mw
    for o in new:
        if o not in keep:
            bpy.data.objects.remove(o, do_unlink=True)
    return keep


def import_file(path, axes="AUTO", max_splats=0, setup_render=True, configure_scene=True, base_mesh=True,
                gtex=None, name=None, kernel="EWA", on_progress=None):
    """Import ``path``; returns (splat object, [base mesh objects], timings dict). Raises binary.GtexError.
    ``on_progress(fraction, stage)`` hears gtex's progress while it converts (the first 80 %) and the
    add-on's own stages after it."""
    report = on_progress or (lambda f, s: None)
    t0 = time.perf_counter()
    if not os.path.isfile(path):
        raise binary.GtexError(f"{path}: no such file")
    gtex = gtex or preferences.gtex_binary()
    job = tempfile.mkdtemp(prefix="import_", dir=preferences.output_dir())
    try:
        ply = os.path.join(job, "splats.ply")
        args = ["convert", path, ply, "-q"]
        if max_splats:
            args += ["--max-splats", str(max_splats)]
        binary.run(gtex, args, on_progress=lambda f, s: report(0.8 * f, s))
        report(0.8, "attributes")
        t1 = time.perf_counter()
        if axes == "AUTO":
            axes = "GLTF" if _is_gltf(path) else "NONE"
        base = os.path.basename(path)
        for ext in (".gtex.exr", ".compressed.ply", ".glb", ".gltf", ".ply", ".spz", ".exr"):
            if base.lower().endswith(ext):
                base = base[: -len(ext)]
                break
        try:
            obj = splats.import_ply(ply, name or base, axes=axes)
        except RuntimeError as e:
            raise binary.GtexError(str(e)) from e
        t2 = time.perf_counter()
    finally:
        shutil.rmtree(job, ignore_errors=True)
    report(0.9, "base mesh and render setup")
    meshes = _import_base_mesh(path) if base_mesh and _is_gltf(path) else []
    if setup_render:
        render_setup.add_splat_modifier(obj, kernel)
        if configure_scene:
            render_setup.configure_scene(bpy.context.scene)
    obj["gtex_source"] = path
    obj["gtex_axes"] = axes
    obj["gtex_max_splats"] = int(max_splats)
    t3 = time.perf_counter()
    return obj, meshes, {"convert_s": t1 - t0, "attributes_s": t2 - t1, "total_s": t3 - t0}


class GTEX_OT_import_splats(bpy.types.Operator, ImportHelper):
    """Import Gaussian splats through gtex, ready to render with EEVEE"""

    bl_idname = "import_scene.gtex_splats"
    bl_label = "Gaussian splats (gtex / KHR_gaussian_splatting)"
    bl_options = {"REGISTER", "UNDO", "PRESET"}

    filename_ext = ""
    filter_glob: bpy.props.StringProperty(default="*.glb;*.gltf;*.ply;*.spz;*.exr", options={"HIDDEN"})
    axes: bpy.props.EnumProperty(name="Axes", items=AXES, default="AUTO")
    max_splats: bpy.props.IntProperty(name="Max splats", description="Keep an evenly spaced subset (0: all)", min=0, default=0)
    setup_render: bpy.props.BoolProperty(name="Render setup", description="Camera-facing Gaussian quads for EEVEE", default=True)
    configure_scene: bpy.props.BoolProperty(
        name="Configure scene", description="EEVEE, 1 sample, pixel filter 0, Raw view transform, black world", default=True
    )
    base_mesh: bpy.props.BoolProperty(name="Base mesh", description="Also import a .glb's triangle meshes", default=True)
    kernel: bpy.props.EnumProperty(name="Kernel", items=render_setup.KERNELS, default="EWA")

    def execute(self, context):
        wm = context.window_manager
        ws = context.workspace

        def progress(frac, stage):
            wm.progress_update(int(100 * frac))
            if ws is not None:
                ws.status_text_set(f"gtex import: {stage} ({100 * frac:.0f} %)")

        wm.progress_begin(0, 100)
        try:
            obj, meshes, t = import_file(self.filepath, self.axes, self.max_splats, self.setup_render,
                                         self.configure_scene, self.base_mesh, kernel=self.kernel, on_progress=progress)
        except binary.GtexError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
            if ws is not None:
                ws.status_text_set(None)
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"imported {obj['gtex_splats']} splats in {t['total_s']:.2f} s")
        return {"FINISHED"}


def menu_func(self, context):
    self.layout.operator(GTEX_OT_import_splats.bl_idname, text="Gaussian splats (gtex / KHR_gaussian_splatting)")
