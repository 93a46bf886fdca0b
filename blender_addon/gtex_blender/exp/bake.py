"""Object › Bake Gaussian texture.

The selected mesh is exported (world space, Blender's axes, with its UVs) to OBJ in a private job folder
under the extension's user folder, ``gtex bake`` runs on it with ``--progress-lines`` (progress shown
with ``wm.progress_*`` and in the status bar), and the result is moved next to the job folder and
imported as a splat object. Errors are reported as gtex's one line; cancelling (Esc) kills the process and
removes the job folder, so no partial file is left.
"""

import os
import shutil
import tempfile

import bpy

from .. import binary, preferences
from ..com import lighting
from ..imp import follow, render_setup, splats

METHODS = (
    ("full", "Full", "Autocovariance-preserving patches with variance-preserving blending (the paper's)"),
    ("autocov", "Autocov", "Autocovariance-preserving patch selection"),
    ("variance", "Variance", "Random patches with variance-preserving blending"),
    ("random", "Random", "Random patches, linear blending"),
    ("repeat", "Repeat", "Plain tiling"),
)


def export_mesh_obj(obj, path):
    """Write ``obj`` (modifiers applied, world transform, Blender axes, UVs) as OBJ. Faces are written as they
    are, not triangulated: gtex splits each the same way whatever the pose (a convex face by its corners' order),
    while Blender's triangulation picks a quad's diagonal by its shape, so a posed export would have other
    triangles than the rest pose's and a bake of it other Gaussians."""
    view_layer = bpy.context.view_layer
    selected = [o for o in view_layer.objects if o.select_get()]
    active = view_layer.objects.active
    try:
        for o in selected:
            o.select_set(False)
        obj.select_set(True)
        view_layer.objects.active = obj
        bpy.ops.wm.obj_export(
            filepath=path, export_selected_objects=True, apply_modifiers=True, export_uv=True,
            export_normals=False, export_materials=False, export_triangulated_mesh=False,
            forward_axis="Y", up_axis="Z",
        )
    finally:
        obj.select_set(False)
        for o in selected:
            o.select_set(True)
        view_layer.objects.active = active


def bake_args(texture, mesh_path, out_path, texel_size, method, seed, bind=False, light=None):
    args = ["bake", "--texture", texture, "--mesh", mesh_path, "-o", out_path, "--method", method, "--seed", str(seed), "-q"]
    if bind:
        args.append("--bind")
    if light:
        args += ["--light", light]
    if texel_size > 0:
        args += ["--texel-size", repr(float(texel_size))]
    return args


def final_path(obj_name):
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in obj_name)
    return os.path.join(preferences.output_dir(), f"{safe}_gtex_bake.ply")


def finish_bake(job_dir, result, obj_name, setup_render=True, follow_mesh=False, keep_size=False):
    """Move the bake out of the job folder and import it; returns the splat object. With ``follow_mesh`` (a
    bake made with ``--bind``) the splats follow the mesh object ``obj_name`` as it deforms, stretching with
    its surface or, with ``keep_size``, at their rest size."""
    dst = final_path(obj_name)
    os.replace(result, dst)
    shutil.rmtree(job_dir, ignore_errors=True)
    try:
        s = splats.import_ply(dst, f"{obj_name} gtex bake", axes="NONE")
    except RuntimeError as e:
        raise binary.GtexError(str(e)) from e
    s["gtex_source"] = dst
    if setup_render:
        render_setup.add_splat_modifier(s)
    source = bpy.data.objects.get(obj_name)
    if follow_mesh and source is not None:
        s[follow.KEEP_SIZE_KEY] = bool(keep_size)
        try:
            follow.attach(s, source)
        except RuntimeError as e:
            raise binary.GtexError(str(e)) from e
    return s


class GTEX_OT_bake(bpy.types.Operator):
    """Bake a Gaussian texture onto the selected mesh with gtex"""

    bl_idname = "object.gtex_bake"
    bl_label = "Bake Gaussian texture"
    bl_options = {"REGISTER", "UNDO"}

    texture: bpy.props.StringProperty(name="Texture", description=".gtex.exr texture, or a capture to texturize", subtype="FILE_PATH")
    texel_size: bpy.props.FloatProperty(name="Texel size", description="World size of one texel (0: gtex's default)", min=0.0, default=0.0, precision=4)
    method: bpy.props.EnumProperty(name="Method", items=METHODS, default="full")
    seed: bpy.props.IntProperty(name="Seed", min=0, default=1)
    setup_render: bpy.props.BoolProperty(name="Render setup", default=True)
    follow_mesh: bpy.props.BoolProperty(
        name="Follow the mesh", default=True,
        description="Bind each Gaussian to its triangle (gtex bake --bind) so the splats follow the mesh as it deforms "
                    "(armature, shape keys), re-mapped on every frame change")
    keep_size: bpy.props.BoolProperty(
        name="Keep Gaussian size", default=False,
        description="While following the mesh, keep each Gaussian's height and size as baked where the surface "
                    "stretches or shrinks (off: they stretch with it, as a bake of the posed mesh would)")

    scene_lighting: bpy.props.BoolProperty(
        name="Scene lighting", default=False,
        description="Relight a relightable texture (gtex texturize --appearance phong, or a latent one) with the scene's "
                    "sun lamps and world colour or HDRI (gtex bake --light; see com/lighting.py for what is approximated)")

    _job = None
    _timer = None

    @classmethod
    def poll(cls, context):
        o = context.active_object
        return o is not None and o.type == "MESH"

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def _start(self, context):
        if not self.texture or not os.path.isfile(bpy.path.abspath(self.texture)):
            raise binary.GtexError(f"texture '{self.texture}' is not a file")
        gtex = preferences.gtex_binary(context)
        self._obj_name = context.active_object.name
        self._job_dir = tempfile.mkdtemp(prefix="bake_", dir=preferences.output_dir())
        mesh_path = os.path.join(self._job_dir, "mesh.obj")
        self._result = os.path.join(self._job_dir, "bake.ply")
        try:
            export_mesh_obj(context.active_object, mesh_path)
        except RuntimeError as e:
            shutil.rmtree(self._job_dir, ignore_errors=True)
            raise binary.GtexError(f"mesh export failed: {e}") from e
        light = lighting.scene_light_spec(context.scene) if self.scene_lighting else None
        if self.scene_lighting and light is None:
            shutil.rmtree(self._job_dir, ignore_errors=True)
            raise binary.GtexError("scene lighting: the scene has no sun lamp and a black world")
        args = bake_args(bpy.path.abspath(self.texture), mesh_path, self._result, self.texel_size, self.method, self.seed,
                         self.follow_mesh, light)
        return gtex, args

    def _fail(self, msg):
        if getattr(self, "_job_dir", None):
            shutil.rmtree(self._job_dir, ignore_errors=True)
        self.report({"ERROR"}, msg)
        return {"CANCELLED"}

    def execute(self, context):
        try:
            gtex, args = self._start(context)
        except binary.GtexError as e:
            return self._fail(str(e))
        wm = context.window_manager
        if context.window is not None and not bpy.app.background:
            self._job = binary.Job(gtex, args)
            wm.progress_begin(0, 100)
            self._timer = wm.event_timer_add(0.1, window=context.window)
            wm.modal_handler_add(self)
            return {"RUNNING_MODAL"}
        # Headless (tests, scripts): run to the end.
        wm.progress_begin(0, 100)
        try:
            binary.run(gtex, args, on_progress=lambda f, s: wm.progress_update(int(100 * f)))
            obj = finish_bake(self._job_dir, self._result, self._obj_name, self.setup_render, self.follow_mesh,
                              self.keep_size)
        except binary.GtexError as e:
            return self._fail(str(e))
        finally:
            wm.progress_end()
        self.report({"INFO"}, f"baked {obj['gtex_splats']} Gaussians")
        return {"FINISHED"}

    def _end_modal(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        context.workspace.status_text_set(None)

    def cancel(self, context):
        """Blender ends the modal itself (the window closes, a new file is loaded): stop gtex, drop the timer
        and the job folder, so no process, timer or partial file outlives the operator."""
        if self._job is not None:
            self._job.cancel()
        self._end_modal(context)
        if getattr(self, "_job_dir", None):
            shutil.rmtree(self._job_dir, ignore_errors=True)

    def modal(self, context, event):
        if event.type == "ESC":
            self._job.cancel()
            self._end_modal(context)
            shutil.rmtree(self._job_dir, ignore_errors=True)
            self.report({"WARNING"}, "bake cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        for _, frac, stage in self._job.poll():
            context.window_manager.progress_update(int(100 * frac))
            context.workspace.status_text_set(f"gtex bake: {stage} ({100 * frac:.0f} %) — Esc to cancel")
        if self._job.running():
            return {"RUNNING_MODAL"}
        self._end_modal(context)
        try:
            self._job.finish()
            obj = finish_bake(self._job_dir, self._result, self._obj_name, self.setup_render, self.follow_mesh,
                              self.keep_size)
        except binary.GtexError as e:
            return self._fail(str(e))
        self.report({"INFO"}, f"baked {obj['gtex_splats']} Gaussians")
        return {"FINISHED"}


def menu_func(self, context):
    self.layout.operator(GTEX_OT_bake.bl_idname)
