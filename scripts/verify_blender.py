"""Verification renders: the same splat scene and camera through Blender (EEVEE, the add-on's render setup)
and through ``gtex render``, compared with ``gtex compare``.

Run it with the bpy venv (scripts/verify-blender does): for each input it writes into OUT/<name>/

- ``scene.ply``: the input as rendered on both sides (``gtex convert --max-splats N``, optionally
  ``--sh-degree D``);
- ``camera.json``: the Blender camera converted to gtex's OpenCV JSON by the add-on's one conversion
  (``com/conversions.py``);
- ``eevee.exr``, ``gtex.exr`` (float, linear), ``side_by_side.png`` (gtex | EEVEE | diff ×10) and
  ``diff.png`` (``gtex compare --diff``);
- ``result.json``: PSNR / SSIM / FLIP, the centroid projection check (pixel positions of every splat
  centre through Blender's own projection against the OpenCV camera's), and with ``--mesh`` an opaque
  silhouette check of the base mesh.

With ``--full-scene`` each input is a bake's .glb rendered whole, as glTF clients show it: the base mesh
opaque and unlit in its base colour (mid grey without a material) and the splats depth-tested against it.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

if "BLENDER_USER_RESOURCES" not in os.environ:
    # Keep the user's own Blender configuration out of it; the add-on installs into this folder.
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="gtex_blender_user_")

import bpy  # noqa: E402
import numpy as np  # noqa: E402

ADDON_MODULE = "bl_ext.user_default.gtex_blender"


def load_addon(zip_path=None):
    """The add-on's package: installed from the extension zip (as a user would), or loaded from the source
    tree. Returns the module."""
    if zip_path:
        if ADDON_MODULE not in sys.modules:
            r = bpy.ops.extensions.package_install_files(filepath=os.path.abspath(zip_path), repo="user_default", enable_on_install=True)
            if r != {"FINISHED"} or ADDON_MODULE not in sys.modules:
                raise RuntimeError(f"installing {zip_path} failed: {r}")
        return sys.modules[ADDON_MODULE]
    if "gtex_blender" not in sys.modules:
        sys.path.insert(0, os.path.join(REPO, "blender_addon"))
        import gtex_blender

        gtex_blender.register()
    return sys.modules["gtex_blender"]


def clear_scene():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o, do_unlink=True)
    for m in list(bpy.data.meshes):
        if m.users == 0:
            bpy.data.meshes.remove(m)


def gtex_run(gtex, *args):
    p = subprocess.run([gtex, *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"gtex {' '.join(map(str, args))}: {p.stderr.strip()}")
    return p.stdout


def load_exr_rgb(path):
    img = bpy.data.images.load(path, check_existing=False)
    try:
        w, h = img.size
        px = np.empty(w * h * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
        return px.reshape(h, w, 4)[::-1, :, :3].copy()
    finally:
        bpy.data.images.remove(img)


def save_png(path, rgb):
    """Save a float RGB array (rows top to bottom) as an 8-bit PNG, values clamped to [0, 1], no transform."""
    h, w, _ = rgb.shape
    img = bpy.data.images.new("gtex_out", w, h, alpha=True, float_buffer=True)
    try:
        img.colorspace_settings.name = "Non-Color"
        rgba = np.concatenate([np.clip(rgb, 0, 1), np.ones((h, w, 1), np.float32)], axis=2)[::-1]
        img.pixels.foreach_set(rgba.astype(np.float32).reshape(-1))
        img.filepath_raw = path
        img.file_format = "PNG"
        img.save()
    finally:
        bpy.data.images.remove(img)


def set_camera(scene, cam_json, cv):
    import mathutils

    matrix_world, lens, sensor, w, h = cv.opencv_to_blender_camera(cam_json)
    data = bpy.data.cameras.new("gtex camera")
    cam = bpy.data.objects.new("gtex camera", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.matrix_world = mathutils.Matrix(matrix_world.tolist())
    data.lens = lens
    data.sensor_width = sensor
    data.sensor_fit = "AUTO"
    data.clip_start = 1e-3
    data.clip_end = 1e4
    scene.render.resolution_x, scene.render.resolution_y = w, h
    bpy.context.view_layer.update()
    return cam


def camera_json_from_blender(scene, cv):
    cam = scene.camera
    r = scene.render
    return cv.blender_camera_to_opencv(np.array(cam.matrix_world), cam.data.lens, cam.data.sensor_width,
                                       r.resolution_x, r.resolution_y, cam.data.shift_x, cam.data.shift_y)


def centroid_check(scene, obj, cam_json, cv):
    """Max pixel distance between Blender's projection of the splat centres and the OpenCV camera's."""
    from bpy_extras.object_utils import world_to_camera_view

    n = len(obj.data.vertices)
    pos = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", pos)
    pos = pos.reshape(n, 3).astype(np.float64)
    mw = np.array(obj.matrix_world)
    pos = pos @ mw[:3, :3].T + mw[:3, 3]
    uv, z = cv.project_opencv(cam_json, pos)
    w, h = cam_json["width"], cam_json["height"]
    import mathutils

    sel = np.flatnonzero(z > 0)[:2000]
    err = 0.0
    for i in sel:  # a check on ≤ 2000 points, not the import path
        b = world_to_camera_view(scene, scene.camera, mathutils.Vector(pos[i]))
        bu, bv = b.x * w, (1.0 - b.y) * h
        err = max(err, abs(bu - uv[i, 0]), abs(bv - uv[i, 1]))
    return float(err)


def silhouette_check(scene, mesh_obj, cam_json, cv, out_dir, engine_setup):
    """Render the base mesh opaque (white emission) with EEVEE and check that its silhouette and the OpenCV
    projection of its vertices agree: every projected vertex inside the image lies on (or within 1 px of)
    the silhouette, and their bounding boxes match to 1.5 px."""
    mat = bpy.data.materials.new("gtex check opaque")
    t = engine_setup.ensure_node_tree(mat)
    t.nodes.clear()
    e = t.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (1, 1, 1, 1)
    o = t.nodes.new("ShaderNodeOutputMaterial")
    t.links.new(e.outputs[0], o.inputs["Surface"])
    hidden = [ob for ob in scene.objects if ob.type == "MESH" and ob != mesh_obj]
    for ob in hidden:
        ob.hide_render = True
    saved = list(mesh_obj.data.materials)
    mesh_obj.data.materials.clear()
    mesh_obj.data.materials.append(mat)
    path = os.path.join(out_dir, "silhouette.exr")
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    for ob in hidden:
        ob.hide_render = False
    mesh_obj.data.materials.clear()
    for m in saved:
        mesh_obj.data.materials.append(m)
    mask = load_exr_rgb(path)[:, :, 0] > 0.5
    n = len(mesh_obj.data.vertices)
    pos = np.empty(n * 3, np.float32)
    mesh_obj.data.vertices.foreach_get("co", pos)
    mw = np.array(mesh_obj.matrix_world)
    pos = pos.reshape(n, 3).astype(np.float64) @ mw[:3, :3].T + mw[:3, 3]
    uv, z = cv.project_opencv(cam_json, pos)
    h, w = mask.shape
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    ij = np.floor(uv[inside]).astype(int)
    grown = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            grown |= np.roll(np.roll(mask, dy, 0), dx, 1)
    on = grown[ij[:, 1], ij[:, 0]]
    ys, xs = np.nonzero(mask)
    bbox_mask = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1] if len(xs) else [0, 0, 0, 0]
    bbox_proj = [uv[inside, 0].min(), uv[inside, 1].min(), uv[inside, 0].max(), uv[inside, 1].max()]
    return {
        "vertices_on_silhouette": float(on.mean()) if len(on) else 0.0,
        "bbox_error_px": float(max(abs(a - b) for a, b in zip(bbox_mask, bbox_proj))),
        "silhouette_pixels": int(mask.sum()),
    }


def display_material(mat_src, engine_setup):
    """An unlit material showing a mesh as ``gtex render`` and the glTF clients draw a base mesh: its base
    colour as the display value (emission 1 under the Raw view transform), mid grey without a material."""
    colour = (0.5, 0.5, 0.5, 1.0)
    if mat_src is not None and mat_src.use_nodes:
        bsdf = next((n for n in mat_src.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
        if bsdf is not None and not bsdf.inputs["Base Color"].is_linked:
            colour = tuple(bsdf.inputs["Base Color"].default_value)
    mat = bpy.data.materials.new("gtex display " + (mat_src.name if mat_src else "grey"))
    t = engine_setup.ensure_node_tree(mat)
    t.nodes.clear()
    e = t.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = colour
    e.inputs["Strength"].default_value = 1.0
    o = t.nodes.new("ShaderNodeOutputMaterial")
    t.links.new(e.outputs[0], o.inputs["Surface"])
    return mat


def show_as_clients(mesh_objs, engine_setup):
    """Give each base mesh the display material of its own (first) material; returns what to restore."""
    saved = []
    for ob in mesh_objs:
        mats = list(ob.data.materials)
        saved.append((ob, mats))
        ob.data.materials.clear()
        ob.data.materials.append(display_material(mats[0] if mats else None, engine_setup))
    return saved


def verify(input_path, out_dir, gtex, addon, max_splats=10000, size=128, camera="orbit:30,45", up="auto",
           mesh_obj=None, scene_ply=None, kernel="EWA", sh_degree=None, axes="NONE", splat_obj=None, full_scene=False):
    """Render ``input_path`` on both sides and compare; returns the result dict (also in result.json).
    ``splat_obj``: render this splat object (already in the scene, e.g. one that follows a posed mesh) on
    Blender's side instead of importing ``scene_ply``, which gtex renders. ``full_scene``: the scene is a
    .glb with its base mesh (``scene_ply`` or ``input_path`` itself); both sides draw the mesh, opaque and
    unlit in its base colour, with the splats depth-tested against it (gtex's default for such a file)."""
    cv = addon.com.conversions
    os.makedirs(out_dir, exist_ok=True)
    scene = bpy.context.scene
    t0 = time.perf_counter()
    # The scene both sides render, in the file's frame; glTF scenes are imported with the glTF → Blender turn.
    ext = ".glb" if axes == "GLTF" else ".ply"
    if full_scene:
        scene_ply, axes = scene_ply or input_path, "GLTF"
    ply = scene_ply or os.path.join(out_dir, "scene" + ext)
    if scene_ply is None:
        args = ["convert", input_path, ply, "--max-splats", max_splats, "-q"]
        if sh_degree is not None:
            args += ["--sh-degree", sh_degree]
        gtex_run(gtex, *args)
    m = cv.file_to_blender_matrix(axes)
    cam_file = json.loads(gtex_run(gtex, "render", ply, "--camera", camera, "--up", up, "--width", size, "--print-camera"))
    cam_in = cv.camera_change_world(cam_file, np.linalg.inv(m))
    base = []
    if splat_obj is None:
        before = set(bpy.data.objects)
        r = bpy.ops.import_scene.gtex_splats(filepath=ply, axes=axes, kernel=kernel)
        if r != {"FINISHED"}:
            raise RuntimeError(f"import of {ply} failed")
        obj = next(o for o in bpy.data.objects if o not in before and "gtex_splats" in o)
        base = [o for o in bpy.data.objects if o not in before and o.type == "MESH" and o != obj and len(o.data.polygons) > 0]
        if full_scene and not base:
            raise RuntimeError(f"{ply} has no base mesh to render the full scene with")
    else:
        obj = splat_obj
    set_camera(scene, cam_in, cv)
    addon.imp.render_setup.configure_scene(scene)
    cam = camera_json_from_blender(scene, cv)  # Blender's world
    cam_gtex = cv.camera_change_world(cam, m)  # the file's world
    with open(os.path.join(out_dir, "camera.json"), "w") as f:
        json.dump(cam_gtex, f)
    cam_roundtrip = float(np.max(np.abs(np.array(cam_gtex["world_to_camera"]) - np.array(cam_file["world_to_camera"]))))
    eevee = os.path.join(out_dir, "eevee.exr")
    scene.render.filepath = eevee
    others = [o for o in scene.objects if o.type == "MESH" and o != obj and not o.hide_render and not (full_scene and o in base)]
    for o in others:  # only the splats (and with full_scene the file's base mesh), as gtex renders them
        o.hide_render = True
    saved = show_as_clients(base, addon.imp.render_setup) if full_scene else []
    t1 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    t2 = time.perf_counter()
    for o in others:
        o.hide_render = False
    for ob, mats in saved:
        ob.data.materials.clear()
        for m in mats:
            ob.data.materials.append(m)
    ref = os.path.join(out_dir, "gtex.exr")
    mesh_flag = [] if full_scene else ["--no-mesh"]
    gtex_run(gtex, "render", ply, "--camera-json", os.path.join(out_dir, "camera.json"), "--dilation", "0", *mesh_flag, "-o", ref, "-q")
    scores = json.loads(gtex_run(gtex, "compare", ref, eevee, "--json", "--diff", os.path.join(out_dir, "diff.png")))
    a, b = load_exr_rgb(ref), load_exr_rgb(eevee)
    save_png(os.path.join(out_dir, "side_by_side.png"), np.concatenate([a, b, np.abs(a - b) * 10], axis=1))
    result = {
        "input": input_path,
        "splats": int(obj["gtex_splats"]),
        "size": [cam["width"], cam["height"]],
        "camera": camera,
        "kernel": kernel,
        "axes": axes,
        "full_scene": full_scene,
        "sh_degree": int(obj["gtex_sh_degree"]),
        "psnr": scores["psnr"],
        "ssim": scores["ssim"],
        "flip": scores["flip"],
        "camera_roundtrip_error": cam_roundtrip,
        "centroid_px_error": centroid_check(scene, obj, cam, cv),
        "eevee_render_s": t2 - t1,
        "total_s": time.perf_counter() - t0,
    }
    if mesh_obj is not None:
        obj.hide_render = True
        result["silhouette"] = silhouette_check(scene, mesh_obj, cam, cv, out_dir, addon.imp.render_setup)
        obj.hide_render = False
    with open(os.path.join(out_dir, "result.json"), "w") as f:
        json.dump(result, f, indent=1)
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(prog="scripts/verify-blender", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("inputs", nargs="+", help="splat files gtex reads (.ply, .spz, .glb, .gtex.exr)")
    ap.add_argument("-o", "--out", default="out/verify-blender")
    ap.add_argument("--gtex", default=os.environ.get("GTEX_BIN", "gtex"))
    ap.add_argument("--addon-zip", help="install this extension zip instead of loading blender_addon/ from the tree")
    ap.add_argument("--max-splats", type=int, default=10000)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--camera", default="orbit:30,45", help="gtex render --camera (top, orbit:AZ,EL[,DIST])")
    ap.add_argument("--up", default="auto")
    ap.add_argument("--sh-degree", type=int, choices=[0, 1, 2, 3], help="drop the SH bands above this degree first")
    ap.add_argument("--axes", choices=["NONE", "GLTF"], default="NONE",
                    help="GLTF: render a .glb export of each input, imported with the glTF → Blender turn")
    ap.add_argument("--kernel", choices=["RAY", "EWA"], default="EWA", help="the material's splat kernel")
    ap.add_argument("--full-scene", action="store_true",
                    help="inputs are .glb bakes: render them whole (base mesh opaque in its base colour, splats "
                         "depth-tested against it) on both sides instead of the splats alone")
    a = ap.parse_args(argv)
    os.environ["GTEX_BIN"] = a.gtex
    addon = load_addon(a.addon_zip)
    results = []
    for inp in a.inputs:
        clear_scene()
        name = os.path.basename(inp).split(".")[0]
        r = verify(inp, os.path.join(a.out, name), a.gtex, addon, a.max_splats, a.size, a.camera, a.up, kernel=a.kernel, sh_degree=a.sh_degree, axes=a.axes,
                   full_scene=a.full_scene)
        results.append(r)
        print(f"{inp}: {r['splats']} splats, SH degree {r['sh_degree']}, {r['kernel']}, PSNR {r['psnr']:.2f} dB, SSIM {r['ssim']:.4f}, "
              f"centroids {r['centroid_px_error']:.2e} px -> {os.path.join(a.out, name)}/side_by_side.png")
    return results


def exit_now(status):
    """Leave without Python's normal shutdown: the bpy 4.5 module can hang in its exit handlers after
    rendering (seen here: a futex wait after its leak report)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":
    try:
        main()
    except Exception as e:  # one line, like gtex
        print(f"verify-blender: error: {e}", file=sys.stderr)
        exit_now(1)
    exit_now(0)
