"""The Blender add-on in bpy 4.5 and 5.2 headless: installation from the built zip, imports checked against
`gtex info --json`, errors, the progress protocol and cancelling, the bake operator on spot.obj, the
verification renders (EEVEE against `gtex render`, PSNR), and the import time of 1M splats."""

import os
import shutil
import subprocess
import sys
import time

import bpy
import numpy as np
import pytest

from conftest import DATA, REPO, gtex_json, record
import verify_blender

LAWN_TINY = os.path.join(DATA, "splats", "lawn_patch_tiny_5cm.ply")
LAWN_A = os.path.join(DATA, "splats", "lawn_patch_A_15cm.ply")
SPOT = os.path.join(DATA, "meshes", "spot.obj")
# Bounds just under the figures measured on llvmpipe (bpy 4.5, 128², 1 sample): EWA (the default kernel)
# 66.3–75.0 dB, RAY (the exact ray integral, which differs from EWA for large splats near the camera)
# 48.7–62.0 dB. README quotes these.
MIN_PSNR = 48.0  # RAY
GOAL_PSNR = 65.0  # EWA


def read_inria_ply(path):
    """Raw columns of a binary little-endian float INRIA PLY (the test's own reader, independent of gtex)."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    assert "format binary_little_endian 1.0" in header
    n = int(next(l for l in header if l.startswith("element vertex")).split()[-1])
    props = [l.split()[-1] for l in header if l.startswith("property")]
    assert all(l.split()[1] == "float" for l in header if l.startswith("property"))
    a = np.frombuffer(data, dtype="<f4", count=n * len(props), offset=end).reshape(n, len(props))
    return {p: a[:, i] for i, p in enumerate(props)}


def write_inria_ply(path, cols):
    names = list(cols)
    n = len(cols[names[0]])
    header = "ply\nformat binary_little_endian 1.0\nelement vertex %d\n%send_header\n" % (
        n, "".join(f"property float {k}\n" for k in names))
    body = np.stack([np.asarray(cols[k], dtype="<f4") for k in names], axis=1)
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(body.tobytes())


def attr(obj, name, width=1):
    a = obj.data.attributes[name]
    prop = {"FLOAT": "value", "FLOAT_VECTOR": "vector", "FLOAT_COLOR": "color", "QUATERNION": "value"}[a.data_type]
    buf = np.empty(len(a.data) * width, dtype=np.float32)
    a.data.foreach_get(prop, buf)
    return buf if width == 1 else buf.reshape(-1, width)


def import_op(path, **kw):
    before = set(bpy.data.objects)
    r = bpy.ops.import_scene.gtex_splats(filepath=path, **kw)
    assert r == {"FINISHED"}, r
    new = [o for o in bpy.data.objects if o not in before]
    splat = [o for o in new if "gtex_splats" in o]
    assert len(splat) == 1
    # The render setup's viewpoint empty (imp/view.py) is the add-on's, not the file's.
    return splat[0], [o for o in new if o not in splat and o.name != "gtex view"]


def test_installed_from_zip(addon):
    assert addon.__name__ == "bl_ext.user_default.gtex_blender"
    assert bpy.ops.import_scene.gtex_splats.get_rna_type().name == "Gaussian splats (gtex / KHR_gaussian_splatting)"
    assert bpy.ops.object.gtex_bake.get_rna_type().name == "Bake Gaussian texture"
    want = "BLENDER_EEVEE_NEXT" if bpy.app.version < (5, 0, 0) else "BLENDER_EEVEE"
    assert addon.imp.render_setup.eevee_engine_id() == want
    out = bpy.utils.extension_path_user(addon.__name__, path="", create=True)
    assert addon.preferences.output_dir() == out


def test_import_ply_matches_gtex_info(addon, gtex):
    info = gtex_json(gtex, "info", "--json", LAWN_A)
    t = time.perf_counter()
    obj, _ = import_op(LAWN_A)
    record_s = time.perf_counter() - t
    cv = addon.com.conversions
    assert len(obj.data.vertices) == info["count"] == obj["gtex_splats"]
    assert obj["gtex_sh_degree"] == info["sh_degree"]
    raw = read_inria_ply(LAWN_A)
    pos = attr(obj, "position", 3)
    np.testing.assert_array_equal(pos, np.stack([raw["x"], raw["y"], raw["z"]], 1))
    np.testing.assert_allclose(pos.min(0), info["bbox_min"], rtol=0, atol=0)
    np.testing.assert_allclose(pos.max(0), info["bbox_max"], rtol=0, atol=0)
    opac = attr(obj, "gtex_opacity")
    assert abs(opac.min() - info["opacity_min"]) < 1e-6 and abs(opac.max() - info["opacity_max"]) < 1e-6
    scale = attr(obj, "scale", 3)
    assert np.isclose(scale.min(), info["scale_min"], rtol=1e-6) and np.isclose(scale.max(), info["scale_max"], rtol=1e-6)
    f = info["first_splat"]
    np.testing.assert_allclose(scale[0], f["scale"], rtol=1e-6)
    q = attr(obj, "rotation", 4)[0]  # w, x, y, z
    xyzw = np.array(f["rotation_xyzw"])
    assert min(np.abs(q[[1, 2, 3, 0]] - xyzw).max(), np.abs(q[[1, 2, 3, 0]] + xyzw).max()) < 1e-6
    base = attr(obj, "radiance:base", 4)
    np.testing.assert_allclose(base[0, 3], f["opacity"], rtol=1e-6)
    np.testing.assert_array_equal(base[:, :3], np.stack([raw["f_dc_0"], raw["f_dc_1"], raw["f_dc_2"]], 1))
    cov = cv.covariance(attr(obj, "rotation", 4)[:1].astype(np.float64), scale[:1].astype(np.float64))[0]
    np.testing.assert_allclose(cov[np.triu_indices(3)], f["covariance"], rtol=1e-4, atol=1e-12)
    # f_rest is channel-major in the PLY; radiance:sh_K is coefficient K+1's RGB.
    k = (info["sh_degree"] + 1) ** 2 - 1
    sh3 = attr(obj, "radiance:sh_3", 3)
    np.testing.assert_array_equal(sh3[:, 0], raw["f_rest_3"])
    np.testing.assert_array_equal(sh3[:, 1], raw[f"f_rest_{k + 3}"])
    assert f"radiance:sh_{k - 1}" in obj.data.attributes and f"radiance:sh_{k}" not in obj.data.attributes
    # One node tree per kernel, the kernel's material set inside it (Blender 5.2 refuses a material
    # assigned as a modifier input from Python).
    mod = obj.modifiers["gtex splats"]
    assert mod.node_group.name == "gtex splat quads EWA"
    setmat = next(n for n in mod.node_group.nodes if n.bl_idname == "GeometryNodeSetMaterial")
    assert setmat.inputs["Material"].default_value == obj.data.materials[0]
    assert bpy.context.scene.view_settings.view_transform == "Raw"
    print(f"import of {info['count']} splats: {record_s:.3f} s")


def test_import_exports_of_earlier_stages(addon, gtex, out_dir, lawn_texture):
    """Every GLB export scripts/test made for the reader checks (GTEX_EXPORTS: every capture converted, a
    quantized one, the lawn baked on spot, Duck and BoxTextured; here a few of them if unset) imports with
    gtex info's count, and its first splat matches info's, turned into Blender's frame."""
    d = os.environ.get("GTEX_EXPORTS")
    if not d:
        d = os.path.join(out_dir, "exports")
        os.makedirs(d, exist_ok=True)
        for f in ("lod4_tile_0.ply", "guitar.compressed.ply", "biker.spz"):
            subprocess.run([gtex, "convert", os.path.join(DATA, "splats", f), os.path.join(d, f + ".glb"), "-q"], check=True)
        subprocess.run([gtex, "bake", "--texture", lawn_texture, "--mesh", SPOT, "--texel-size", "0.02", "-o",
                        os.path.join(d, "bake_spot.glb"), "-q"], check=True)
    glbs = sorted(f for f in os.listdir(d) if f.endswith(".glb"))
    assert len(glbs) >= 4
    cv = addon.com.conversions
    for f in glbs:
        verify_blender.clear_scene()
        path = os.path.join(d, f)
        info = gtex_json(gtex, "info", "--json", path)
        obj, meshes = import_op(path)
        assert obj["gtex_splats"] == info["count"] and obj["gtex_sh_degree"] == info["sh_degree"], f
        assert len(meshes) == (1 if f.startswith("bake_") else 0), f
        first = info["first_splat"]
        want = cv.gltf_to_blender_positions(np.array([first["position"]]))[0]
        np.testing.assert_allclose(attr(obj, "position", 3)[0], want, rtol=0, atol=1e-6, err_msg=f)
        np.testing.assert_allclose(attr(obj, "gtex_opacity")[0], first["opacity"], rtol=1e-6, atol=1e-7, err_msg=f)
        np.testing.assert_allclose(attr(obj, "scale", 3)[0], first["scale"], rtol=1e-5, err_msg=f)
        m = cv.GLTF_TO_BLENDER
        c = np.array(first["covariance"])  # xx, xy, xz, yy, yz, zz in glTF's frame
        cg = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
        cb = cv.covariance(attr(obj, "rotation", 4)[:1].astype(float), attr(obj, "scale", 3)[:1].astype(float))[0]
        np.testing.assert_allclose(cb, m @ cg @ m.T, rtol=1e-4, atol=1e-10, err_msg=f)
    record(out_dir, "imported_exports", len(glbs))


def test_import_glb_axes_and_formats(addon, gtex, out_dir):
    """A GLB export of the capture imports with glTF → Blender axes; SPZ and .gtex.exr import with gtex's counts."""
    glb = os.path.join(out_dir, "lawn_tiny.glb")
    spz = os.path.join(out_dir, "lawn_tiny.spz")
    subprocess.run([gtex, "convert", LAWN_TINY, glb, "-q"], check=True)
    subprocess.run([gtex, "convert", LAWN_TINY, spz, "-q"], check=True)
    ply_obj, _ = import_op(LAWN_TINY)
    glb_obj, meshes = import_op(glb)
    assert meshes == []  # no base mesh in a plain conversion
    p, g = attr(ply_obj, "position", 3), attr(glb_obj, "position", 3)
    np.testing.assert_array_equal(g, np.stack([p[:, 0], -p[:, 2], p[:, 1]], 1))
    # The same covariance, turned with the frame: Σ_blender = M Σ Mᵀ.
    cv = addon.com.conversions
    m = cv.GLTF_TO_BLENDER
    cp = cv.covariance(attr(ply_obj, "rotation", 4)[:50].astype(float), attr(ply_obj, "scale", 3)[:50].astype(float))
    cg = cv.covariance(attr(glb_obj, "rotation", 4)[:50].astype(float), attr(glb_obj, "scale", 3)[:50].astype(float))
    np.testing.assert_allclose(cg, m @ cp @ m.T, atol=1e-9)
    # The SH bands turn with the frame: the same colour along corresponding directions.
    k = (ply_obj["gtex_sh_degree"] + 1) ** 2

    def coeffs(o):
        c = [attr(o, "radiance:base", 4)[:, :3]] + [attr(o, f"radiance:sh_{i}", 3) for i in range(k - 1)]
        return np.stack(c, axis=1).astype(np.float64)

    dirs = np.random.default_rng(3).normal(size=(len(p), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    np.testing.assert_allclose(cv.sh_eval(coeffs(glb_obj), dirs @ m.T), cv.sh_eval(coeffs(ply_obj), dirs), atol=2e-5)
    for path in (spz, LAWN_TINY):
        info = gtex_json(gtex, "info", "--json", path)
        o, _ = import_op(path)
        assert o["gtex_splats"] == info["count"]
    tex = os.path.join(out_dir, "tiny_for_import.gtex.exr")
    subprocess.run([gtex, "texturize", LAWN_TINY, "-o", tex, "--no-eval", "-q"], check=True)
    o, _ = import_op(tex)
    assert o["gtex_splats"] == gtex_json(gtex, "info", "--json", tex)["occupied"]
    o, _ = import_op(LAWN_A, max_splats=1000)
    assert o["gtex_splats"] == 1000


def test_import_bake_glb_with_base_mesh(addon, gtex, lawn_texture, out_dir):
    """A bake's GLB brings its base mesh (Blender's glTF importer) and its splats (gtex, glTF → Blender axes):
    both must land in the same place, which checks our axis conversion against Blender's own."""
    glb = os.path.join(out_dir, "spot_bake.glb")
    subprocess.run([gtex, "bake", "--texture", lawn_texture, "--mesh", SPOT, "--texel-size", "0.05", "-o", glb, "-q"], check=True)
    obj, meshes = import_op(glb)
    assert obj["gtex_splats"] == gtex_json(gtex, "info", "--json", glb)["count"]
    assert len(meshes) == 1 and len(meshes[0].data.polygons) > 1000
    mesh = meshes[0]
    bpy.context.view_layer.update()
    cv = addon.com.conversions
    # Blender's glTF importer turns the base mesh by the same (x, y, z) → (x, −z, y) as our conversion.
    obj_v = np.array([[float(x) for x in l.split()[1:4]] for l in open(SPOT) if l.startswith("v ")])
    n = len(mesh.data.vertices)
    v = np.empty(n * 3, np.float32)
    mesh.data.vertices.foreach_get("co", v)
    mw = np.array(mesh.matrix_world)
    v = v.reshape(n, 3).astype(np.float64) @ mw[:3, :3].T + mw[:3, 3]
    want = cv.gltf_to_blender_positions(obj_v)
    np.testing.assert_allclose(v.min(0), want.min(0), atol=1e-5)
    np.testing.assert_allclose(v.max(0), want.max(0), atol=1e-5)
    # And the splats: the same bake written as PLY (the mesh's own frame), turned by the conversion.
    ply = os.path.join(out_dir, "spot_bake_005.ply")
    subprocess.run([gtex, "bake", "--texture", lawn_texture, "--mesh", SPOT, "--texel-size", "0.05", "-o", ply, "-q"], check=True)
    raw = read_inria_ply(ply)
    want = cv.gltf_to_blender_positions(np.stack([raw["x"], raw["y"], raw["z"]], 1))
    np.testing.assert_array_equal(attr(obj, "position", 3), want.astype(np.float32))


def test_bad_input_one_line_no_files(addon, out_dir):
    bad = os.path.join(out_dir, "broken.ply")
    with open(bad, "wb") as f:
        f.write(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\x00\x01")
    user = addon.preferences.output_dir()
    before = set(os.listdir(user))
    with pytest.raises(RuntimeError) as e:
        bpy.ops.import_scene.gtex_splats(filepath=bad)
    msg = str(e.value).strip()
    assert "broken.ply" in msg and len(msg.splitlines()) == 1, msg
    assert set(os.listdir(user)) == before
    with pytest.raises(addon.binary.GtexError) as e:
        addon.imp.operator.import_file(os.path.join(out_dir, "missing.ply"))
    assert "no such file" in str(e.value)


def test_progress_protocol_and_cancel(addon, gtex, lawn_texture, out_dir):
    b = addon.binary
    assert b.parse_line("gtex-progress 0.350 baking\n") == ("progress", 0.35, "baking")
    assert b.parse_line("gtex-error x.ply: truncated") == ("error", "x.ply: truncated")
    job_dir = os.path.join(out_dir, "cancel_job")
    os.makedirs(job_dir, exist_ok=True)
    out = os.path.join(job_dir, "bake.ply")
    args = addon.exp.bake.bake_args(lawn_texture, SPOT, out, 0.004, "full", 1)
    seen = []
    with pytest.raises(b.Cancelled):
        b.run(gtex, args, on_progress=lambda f, s: seen.append((f, s)), should_cancel=lambda: any(s == "baking" for _, s in seen))
    assert [s for _, s in seen][:3] == ["reading texture", "loading mesh", "unwrapping"]
    assert os.listdir(job_dir) == []  # killed before writing: nothing, not even a temporary file
    with pytest.raises(b.GtexError) as e:
        b.run(gtex, ["bake", "--texture", lawn_texture, "--mesh", os.path.join(out_dir, "nope.obj"), "-o", out])
    assert "nope.obj" in str(e.value) and "\n" not in str(e.value)
    # Lookup: GTEX_BIN is used; a bad preference path falls through to it.
    assert b.find_binary("/nonexistent/gtex") == gtex


def test_binary_lookup_order_and_bundled_chmod(addon, gtex, monkeypatch, tmp_path):
    b = addon.binary
    assert not os.path.exists(b.BUNDLED)
    os.makedirs(os.path.dirname(b.BUNDLED), exist_ok=True)
    shutil.copyfile(gtex, b.BUNDLED)  # copied without +x, as an installed extension has it
    os.chmod(b.BUNDLED, 0o644)
    try:
        monkeypatch.delenv("GTEX_BIN")
        assert b.find_binary("") == b.BUNDLED and os.access(b.BUNDLED, os.X_OK)
        monkeypatch.setenv("GTEX_BIN", gtex)
        assert b.find_binary("") == gtex  # the environment before the bundled binary
        other = str(tmp_path / "gtex")
        shutil.copyfile(gtex, other)
        os.chmod(other, 0o755)
        assert b.find_binary(other) == other  # the preference first
    finally:
        os.remove(b.BUNDLED)
        os.rmdir(os.path.dirname(b.BUNDLED))
    # The zip can carry the binary, executable.
    import zipfile

    zpath = subprocess.run(["scripts/build-addon", "--with-binary", gtex], cwd=REPO, check=True, capture_output=True, text=True).stdout.strip()
    with zipfile.ZipFile(os.path.join(REPO, zpath)) as z:
        info = z.getinfo("bin/gtex")
        assert (info.external_attr >> 16) & 0o111 and "blender_manifest.toml" in z.namelist()
        # A bundled binary ties the zip to its platform (this machine: Linux x86-64).
        assert 'platforms = ["linux-x64"]' in z.read("blender_manifest.toml").decode()
    zpath = subprocess.run(["scripts/build-addon", "--with-binary", gtex], cwd=REPO, check=True, capture_output=True, text=True,
                           env={**os.environ, "GTEX_ADDON_PLATFORM": "windows-x64"}).stdout.strip()
    with zipfile.ZipFile(os.path.join(REPO, zpath)) as z:
        assert "bin/gtex.exe" in z.namelist() and 'platforms = ["windows-x64"]' in z.read("blender_manifest.toml").decode()
    zpath = subprocess.run(["scripts/build-addon"], cwd=REPO, check=True, capture_output=True, text=True).stdout.strip()  # the plain zip
    with zipfile.ZipFile(os.path.join(REPO, zpath)) as z:
        assert "platforms" not in z.read("blender_manifest.toml").decode() and not [n for n in z.namelist() if n.startswith("bin/")]


def test_bake_operator_errors(addon, out_dir):
    bpy.ops.wm.obj_import(filepath=SPOT)
    bpy.context.view_layer.objects.active = bpy.context.selected_objects[0]
    user = addon.preferences.output_dir()
    with pytest.raises(RuntimeError) as e:
        bpy.ops.object.gtex_bake(texture=os.path.join(out_dir, "missing.gtex.exr"))
    assert "missing.gtex.exr' is not a file" in str(e.value)
    bad = os.path.join(out_dir, "not_a_texture.gtex.exr")
    with open(bad, "wb") as f:
        f.write(b"\x76\x2f\x31\x01garbage")
    with pytest.raises(RuntimeError) as e:
        bpy.ops.object.gtex_bake(texture=bad)
    msg = str(e.value).strip().splitlines()
    assert any("not_a_texture.gtex.exr" in l for l in msg), msg
    assert not [d for d in os.listdir(user) if d.startswith("bake_")]  # the job folder is gone
    assert not [f for f in os.listdir(user) if f.endswith("_gtex_bake.ply")]


def test_bake_operator_spot(addon, gtex, lawn_texture, out_dir):
    """Object › Bake Gaussian texture on spot.obj with the lawn texture, end to end, then EEVEE against gtex on
    the bake (subsampled to 10k splats) with the base mesh's silhouette as the opaque axis check."""
    bpy.ops.wm.obj_import(filepath=SPOT)
    mesh = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = mesh
    t = time.perf_counter()
    r = bpy.ops.object.gtex_bake(texture=lawn_texture, texel_size=0.02, method="full", seed=1)
    assert r == {"FINISHED"}
    bake_s = time.perf_counter() - t
    splat = next(o for o in bpy.data.objects if "gtex_splats" in o)
    path = splat["gtex_source"]
    assert os.path.isfile(path)
    info = gtex_json(gtex, "info", "--json", path)
    assert splat["gtex_splats"] == info["count"] > 10000
    user = addon.preferences.output_dir()
    assert not [d for d in os.listdir(user) if d.startswith(("bake_", "import_"))]  # job folders removed
    # The bake lies on the mesh as Blender has it (Z up after the OBJ importer's axis conversion).
    mw = np.array(mesh.matrix_world)
    n = len(mesh.data.vertices)
    v = np.empty(n * 3, np.float32)
    mesh.data.vertices.foreach_get("co", v)
    v = v.reshape(n, 3) @ mw[:3, :3].T + mw[:3, 3]
    p = attr(splat, "position", 3)
    grow = 0.05 * np.linalg.norm(v.max(0) - v.min(0))
    inside = np.all((p > v.min(0) - grow) & (p < v.max(0) + grow), axis=1)
    # 0.94 with the lawn texture of issue 14 (which keeps its bottom 1 %: the 0.3rd height
    # percentile); in the Y-up frame of the file most would be outside.
    assert inside.mean() > 0.9, inside.mean()
    # Verification render of the bake, through a 10k subsample.
    sub = os.path.join(out_dir, "spot_bake", "scene.ply")
    os.makedirs(os.path.dirname(sub), exist_ok=True)
    subprocess.run([gtex, "convert", path, sub, "--max-splats", "10000", "-q"], check=True)
    bpy.data.objects.remove(splat, do_unlink=True)
    res = verify_blender.verify(path, os.path.join(out_dir, "spot_bake"), gtex, addon, size=128, camera="orbit:30,20",
                                up="z", mesh_obj=mesh, scene_ply=sub)
    record(out_dir, "bake_operator_spot_s", bake_s)
    record(out_dir, "psnr_spot_bake_ewa", res["psnr"])
    assert res["splats"] == 10000
    assert res["psnr"] >= GOAL_PSNR, res
    for o in [o for o in bpy.data.objects if "gtex_splats" in o]:
        bpy.data.objects.remove(o, do_unlink=True)
    ray = verify_blender.verify(path, os.path.join(out_dir, "spot_bake_ray"), gtex, addon, size=128, camera="orbit:30,20",
                                up="z", scene_ply=sub, kernel="RAY")
    record(out_dir, "psnr_spot_bake_ray", ray["psnr"])
    assert ray["psnr"] >= MIN_PSNR, ray
    assert res["centroid_px_error"] < 1e-2
    sil = res["silhouette"]
    assert sil["silhouette_pixels"] > 500 and sil["vertices_on_silhouette"] > 0.999 and sil["bbox_error_px"] < 1.5, sil


def test_verify_full_scene_bake_glb(addon, gtex, lawn_texture, out_dir):
    """A bake's GLB rendered whole, as glTF clients show it: the base mesh opaque and unlit in its base colour
    (mid grey: gtex's bakes carry no material) with the splats depth-tested against it, in EEVEE (the
    add-on's import: splats, and the base mesh through Blender's glTF importer) and in ``gtex render``
    (which draws a glTF's base mesh by default). Against gtex's splats alone the same EEVEE image is far off:
    the mesh hides the far side's grass and shows between the blades."""
    glb = os.path.join(out_dir, "spot_bake_full.glb")
    subprocess.run([gtex, "bake", "--texture", lawn_texture, "--mesh", SPOT, "--texel-size", "0.02", "-o", glb, "-q"], check=True)
    d = os.path.join(out_dir, "spot_bake_full")
    res = verify_blender.verify(glb, d, gtex, addon, size=256, camera="orbit:120,25", full_scene=True)
    record(out_dir, "psnr_spot_bake_full_scene", res["psnr"])
    assert res["full_scene"] and res["axes"] == "GLTF"
    assert res["splats"] == gtex_json(gtex, "info", "--json", glb)["count"] > 40000
    assert res["centroid_px_error"] < 1e-2
    # Measured 49.3 dB on llvmpipe (bpy 4.5).
    assert res["psnr"] >= 40.0, res
    alone = os.path.join(d, "gtex_splats_alone.exr")
    subprocess.run([gtex, "render", glb, "--camera-json", os.path.join(d, "camera.json"), "--dilation", "0", "--no-mesh", "-o", alone, "-q"],
                   check=True)
    off = gtex_json(gtex, "compare", alone, os.path.join(d, "eevee.exr"), "--json")["psnr"]
    record(out_dir, "psnr_spot_bake_full_scene_vs_splats_alone", off)
    assert off < res["psnr"] - 15.0, (off, res["psnr"])


SCENES = {
    "lawn_tiny": (LAWN_TINY, "NONE"),  # the raw capture (SH degree 2)
    "texturized_tiny": ("tiny.gtex.exr", "NONE"),  # its texture's flat patch
    "lod4_tile": (os.path.join(DATA, "splats", "lod4_tile_0.ply"), "NONE"),  # SH degree 3
    "lawn_tiny_glb": (LAWN_TINY, "GLTF"),  # a .glb export: glTF → Blender axes and SH rotation
}


@pytest.mark.parametrize("name,kernel", [(n, "EWA") for n in SCENES] + [("lawn_tiny", "RAY"), ("texturized_tiny", "RAY")])
def test_verify_render(addon, gtex, out_dir, name, kernel):
    src, axes = SCENES[name]
    if src == "tiny.gtex.exr":
        src = os.path.join(out_dir, src)
        if not os.path.exists(src):
            subprocess.run([gtex, "texturize", LAWN_TINY, "-o", src, "--no-eval", "-q"], check=True)
    d = os.path.join(out_dir, f"{name}_{kernel.lower()}")
    res = verify_blender.verify(src, d, gtex, addon, max_splats=10000, size=128, camera="orbit:30,45", kernel=kernel, axes=axes)
    record(out_dir, f"psnr_{name}_{kernel.lower()}", res["psnr"])
    assert res["camera_roundtrip_error"] < 1e-5  # Blender keeps matrix_world in float32
    assert res["centroid_px_error"] < 1e-2
    assert res["psnr"] >= (GOAL_PSNR if kernel == "EWA" else MIN_PSNR), res
    for f in ("side_by_side.png", "diff.png", "eevee.exr", "gtex.exr"):
        assert os.path.getsize(os.path.join(d, f)) > 0


def test_import_1m_splats(addon, out_dir):
    """1M random splats (degree 0) through the whole import path: gtex convert, Blender's PLY importer,
    the attribute setup, the render setup. Every splat arrives; the times (goal ≤ 10 s) are recorded as
    benchmark figures in numbers.json."""
    n = 1_000_000
    rng = np.random.default_rng(7)
    cols = {"x": rng.uniform(-1, 1, n), "y": rng.uniform(-1, 1, n), "z": rng.uniform(-0.1, 0.1, n),
            "nx": np.zeros(n), "ny": np.zeros(n), "nz": np.zeros(n)}
    for c in range(3):
        cols[f"f_dc_{c}"] = rng.normal(0, 1, n)
    cols["opacity"] = rng.normal(0, 2, n)
    for c in range(3):
        cols[f"scale_{c}"] = rng.uniform(-7, -4, n)
    q = rng.normal(0, 1, (n, 4))
    for c in range(4):
        cols[f"rot_{c}"] = q[:, c]
    path = os.path.join(out_dir, "random_1m.ply")
    write_inria_ply(path, cols)
    # The import function itself, then the first evaluation of the geometry nodes (1M camera-facing quads).
    scene = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = (0.0, -3.0, 2.0)
    obj, _, t = addon.imp.operator.import_file(path, gtex=os.environ["GTEX_BIN"])
    t0 = time.perf_counter()
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    quads = len(ev.data.polygons)
    eval_s = time.perf_counter() - t0
    assert obj["gtex_splats"] == n and quads == n
    # What a viewport's view change costs per redraw (the node tree evaluated again: quads and depth sort),
    # for these 1M splats and an evenly spaced 100k of them.
    import mathutils

    view = addon.imp.view

    def view_change_s(o):
        times = []
        for k in range(3):
            view.use_view(mathutils.Matrix(cv_look_at((3.0 * np.cos(k), 3.0 * np.sin(k), 1.0))).inverted())
            times.append(view.reevaluate_seconds(o))
        view.use_camera()
        return float(np.median(times))

    record(out_dir, "view_change_1m_s", view_change_s(obj))
    bpy.data.objects.remove(obj, do_unlink=True)
    small, _, _ = addon.imp.operator.import_file(path, gtex=os.environ["GTEX_BIN"], max_splats=100_000)
    assert small["gtex_splats"] == 100_000
    view.reevaluate_seconds(small)
    record(out_dir, "view_change_100k_s", view_change_s(small))
    verify_blender.clear_scene()
    # The operator (undo push and view-layer update included).
    t0 = time.perf_counter()
    obj, _ = import_op(path)
    op_s = time.perf_counter() - t0
    assert obj["gtex_splats"] == n
    for k, v in t.items():
        record(out_dir, f"import_1m_{k}", v)
    record(out_dir, "import_1m_geometry_nodes_s", eval_s)
    record(out_dir, "import_1m_operator_s", op_s)
    # Times are measurements, reported in numbers.json (printed by scripts/test), not pass/fail bounds.
    print(f"1M splats: import {t['total_s']:.2f} s (convert {t['convert_s']:.2f} s), geometry nodes {eval_s:.2f} s, operator {op_s:.2f} s")
    os.remove(path)


def _arm_cylinder(rings=24, sides=24, radius=0.2, length=2.0):
    """A UV-mapped open cylinder along Z (from z = 0), skinned to a two-bone armature (weights blend over
    the middle fifth); returns (mesh object, armature object)."""
    z = np.linspace(0.0, length, rings + 1)
    th = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    verts = [(radius * np.cos(t), radius * np.sin(t), zz) for zz in z for t in th]
    faces = [(a * sides + b, a * sides + (b + 1) % sides, (a + 1) * sides + (b + 1) % sides, (a + 1) * sides + b)
             for a in range(rings) for b in range(sides)]
    me = bpy.data.meshes.new("arm")
    me.from_pydata([tuple(map(float, v)) for v in verts], [], faces)
    uv = me.uv_layers.new(name="UVMap")
    loops = []
    for a in range(rings):
        for b in range(sides):
            loops += [(b, a), (b + 1, a), (b + 1, a + 1), (b, a + 1)]
    uvs = np.array(loops, dtype=np.float64) / np.array([sides, rings]) * np.array([2 * np.pi * radius, length])
    uv.data.foreach_set("uv", uvs.astype(np.float32).reshape(-1))
    me.update()
    obj = bpy.data.objects.new("arm", me)
    bpy.context.scene.collection.objects.link(obj)
    arm = bpy.data.armatures.new("rig")
    rig = bpy.data.objects.new("rig", arm)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    lower = arm.edit_bones.new("lower")
    lower.head, lower.tail = (0, 0, 0), (0, 0, length / 2)
    upper = arm.edit_bones.new("upper")
    upper.head, upper.tail = (0, 0, length / 2), (0, 0, length)
    upper.parent = lower
    bpy.ops.object.mode_set(mode="OBJECT")
    w_up = np.clip((np.array([v[2] for v in verts]) - 0.4 * length) / (0.2 * length), 0.0, 1.0)
    g_lo, g_up = obj.vertex_groups.new(name="lower"), obj.vertex_groups.new(name="upper")
    for i, w in enumerate(w_up):
        if w < 1:
            g_lo.add([i], float(1 - w), "REPLACE")
        if w > 0:
            g_up.add([i], float(w), "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    return obj, rig


def _point_triangle_distance(p, a, b, c):
    """Distances (n,) from points p to triangles (a, b, c), each (n, 3)."""
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    q = p - n * np.sum((p - a) * n, axis=1, keepdims=True)
    inside = np.ones(len(p), bool)
    for x, y in ((a, b), (b, c), (c, a)):
        inside &= np.sum(np.cross(y - x, q - x) * n, axis=1) >= 0

    def seg(x, y):
        t = np.clip(np.sum((p - x) * (y - x), 1) / np.sum((y - x) ** 2, 1), 0, 1)[:, None]
        return np.linalg.norm(p - (x + (y - x) * t), axis=1)

    edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(inside, np.linalg.norm(p - q, axis=1), edge)


def test_bound_bake_follows_an_armature(addon, gtex, lawn_texture, out_dir):
    """The bake operator binds the splats to the mesh (``--bind``); posing a bone 45° at frame 10 moves every
    splat with the evaluated surface: each centre within the largest height of the bake of that pose, positions,
    rotations and SH equal to ``gtex remap`` of the bake onto the posed mesh exported from Blender, and EEVEE's
    frame 10 within 45 dB of gtex's render of a fresh ``gtex bake`` of that posed mesh. With ``gtex_keep_size``
    the splats keep their rest sizes and stay within the rest bake's largest height."""
    obj, rig = _arm_cylinder()
    for o in bpy.context.selected_objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    r = bpy.ops.object.gtex_bake(texture=lawn_texture, texel_size=0.01, method="full", seed=1, follow_mesh=True)
    assert r == {"FINISHED"}
    splat = next(o for o in bpy.data.objects if "gtex_splats" in o)
    follow = addon.imp.follow
    assert splat[follow.FOLLOW_KEY] == obj.name and follow.is_bound(splat)
    n = splat["gtex_splats"]
    assert n > 20000, n
    rest = attr(splat, "position", 3).astype(np.float64)
    heights = np.abs(attr(splat, "gtex_height"))
    # Pose: the upper bone turned 45° about X at frame 10, rest at frame 1.
    scene = bpy.context.scene
    pb = rig.pose.bones["upper"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.0, 0.0, 0.0)
    pb.keyframe_insert("rotation_euler", frame=1)
    pb.rotation_euler = (np.radians(45.0), 0.0, 0.0)
    pb.keyframe_insert("rotation_euler", frame=10)
    scene.frame_set(1)
    np.testing.assert_allclose(attr(splat, "position", 3), rest, atol=2e-5)
    t = time.perf_counter()
    scene.frame_set(10)
    frame_s = time.perf_counter() - t
    pos = attr(splat, "position", 3).astype(np.float64)
    moved = np.linalg.norm(pos - rest, axis=1).max()
    assert moved > 0.3, moved
    # Every centre within the largest height of its own triangle of the evaluated mesh.
    verts = follow.world_vertices(obj, bpy.context.evaluated_depsgraph_get())
    c = np.stack([attr(splat, f"gtex_vertex_{k}") for k in range(3)], axis=1).astype(np.int64)
    d = _point_triangle_distance(pos, verts[c[:, 0]], verts[c[:, 1]], verts[c[:, 2]])
    # A fresh bake of the posed mesh (exported as the bake operator exports it), with the operator's settings.
    posed = os.path.join(out_dir, "arm_posed.obj")
    addon.exp.bake.export_mesh_obj(obj, posed)
    # Faces as they are (ARCHITECTURE.md: the export triangulates nothing), so the posed export has the rest's triangles.
    with open(posed) as f:
        assert {len(line.split()) - 1 for line in f if line.startswith("f ")} == {4}
    fresh = os.path.join(out_dir, "arm_posed_bake.ply")
    fresh_rep = gtex_json(gtex, "bake", "--texture", lawn_texture, "--mesh", posed, "-o", fresh, "--texel-size", "0.01",
                          "--method", "full", "--seed", "1", "--json")
    # Each centre within the largest height of the posed bake (the stretched skin carries taller Gaussians).
    posed_height = fresh_rep["max_height"]
    record(out_dir, "follow_max_distance", {"distance": float(d.max()), "posed_bake_max_height": posed_height,
                                            "rest_max_height": float(heights.max())})
    assert d.max() <= posed_height * (1 + 1e-3) + 1e-5, (d.max(), posed_height)
    # The same as gtex's own remap of the bake onto the posed mesh.
    remapped = os.path.join(out_dir, "arm_posed.ply")
    subprocess.run([gtex, "remap", splat["gtex_source"], "--mesh", posed, "-o", remapped, "-q"], check=True)
    # Read as the bake operator reads a bake (Blender's PLY importer, the file's order).
    other = addon.imp.splats.import_ply(remapped, "remapped", axes="NONE")
    # OBJ stores 6 decimals: positions agree to its rounding.
    dp = np.abs(attr(other, "position", 3) - pos).max()
    q1, q2 = attr(splat, "rotation", 4).astype(np.float64), attr(other, "rotation", 4).astype(np.float64)
    dq = (1 - np.abs(np.sum(q1 * q2, axis=1))).max()
    dsh = max(np.abs(attr(splat, f"radiance:sh_{k}", 3) - attr(other, f"radiance:sh_{k}", 3)).max()
              for k in range(splat["gtex_sh_degree"] * (splat["gtex_sh_degree"] + 2)))
    record(out_dir, "follow_frame_s", frame_s)
    record(out_dir, "follow_splats", n)
    record(out_dir, "follow_vs_gtex_remap", {"position": float(dp), "rotation": float(dq), "sh": float(dsh)})
    print(f"follow: {n} splats, frame update {frame_s:.3f} s, against gtex remap: position {dp:.2e}, "
          f"rotation {dq:.2e}, SH {dsh:.2e}")
    assert dp < 1e-4 and dq < 1e-5 and dsh < 1e-3, (dp, dq, dsh)
    # EEVEE's render of the followed splats at frame 10 against gtex's render of its own remap.
    bpy.data.objects.remove(other, do_unlink=True)
    res = verify_blender.verify(remapped, os.path.join(out_dir, "follow"), gtex, addon, size=128, camera="orbit:60,20",
                                up="z", scene_ply=remapped, splat_obj=splat)
    record(out_dir, "psnr_follow_frame10_ewa", res["psnr"])
    print(f"follow: EEVEE at frame 10 against gtex render of gtex remap: {res['psnr']:.2f} dB")
    assert res["psnr"] >= 45.0, res
    # Against gtex's render of the fresh bake of the posed mesh.
    fresh_exr = os.path.join(out_dir, "follow", "fresh_bake.exr")
    subprocess.run([gtex, "render", fresh, "--camera-json", os.path.join(out_dir, "follow", "camera.json"), "--dilation", "0",
                    "-o", fresh_exr, "-q"], check=True)
    fresh_psnr = gtex_json(gtex, "compare", fresh_exr, os.path.join(out_dir, "follow", "eevee.exr"), "--json")["psnr"]
    record(out_dir, "psnr_follow_vs_fresh_posed_bake", fresh_psnr)
    print(f"follow: EEVEE at frame 10 against gtex render of a fresh bake of the posed mesh: {fresh_psnr:.2f} dB")
    assert fresh_psnr >= 45.0, fresh_psnr
    # Keeping the rest sizes: every centre within the rest bake's largest height, scales as baked.
    splat[follow.KEEP_SIZE_KEY] = True
    scene.frame_set(1)
    scene.frame_set(10)
    kept = attr(splat, "position", 3).astype(np.float64)
    d = _point_triangle_distance(kept, verts[c[:, 0]], verts[c[:, 1]], verts[c[:, 2]])
    print(f"follow, sizes kept: largest distance {d.max():.4f} (rest max height {heights.max():.4f}, "
          f"posed bake's {posed_height:.4f})")
    assert d.max() <= heights.max() * (1 + 1e-3) + 1e-5, (d.max(), heights.max())
    np.testing.assert_allclose(attr(splat, "scale", 3), attr(splat, "gtex_rest_scale", 3), rtol=1e-6)


def _quad_facing(obj, eye):
    """For the evaluated quads of a splat object: the smallest cosine between a face's normal and the direction
    to ``eye`` (both signs: a quad is two-sided), and the share of faces in far-to-near order of depth along
    the view direction (``eye`` looking at the origin, as ``cv_look_at`` builds it)."""
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.data
    n = len(me.polygons)
    nrm = np.empty(n * 3, np.float32)
    me.polygons.foreach_get("normal", nrm)
    ctr = np.empty(n * 3, np.float32)
    me.polygons.foreach_get("center", ctr)
    nrm, ctr = nrm.reshape(n, 3).astype(np.float64), ctr.reshape(n, 3).astype(np.float64)
    to_eye = np.asarray(eye, dtype=np.float64) - ctr
    dist = np.linalg.norm(to_eye, axis=1)
    cos = np.abs(np.sum(nrm * to_eye, axis=1)) / dist
    fwd = -np.asarray(eye, dtype=np.float64) / np.linalg.norm(eye)
    depth = np.sum((ctr - np.asarray(eye)) * fwd, axis=1)
    return cos.min(), float(np.mean(np.diff(depth) <= 1e-6))


def test_quads_face_the_view_being_drawn(addon, gtex, out_dir):
    """The quads face and are sorted for the viewpoint empty: the scene camera by default, a viewport's view
    when one is fed to it (the path the viewport timer takes; headless, the view matrix is given directly)."""
    import mathutils

    view = addon.imp.view
    scene = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.matrix_world = mathutils.Matrix(cv_look_at((0.0, -3.0, 1.0)))
    r = bpy.ops.import_scene.gtex_splats(filepath=LAWN_TINY, max_splats=2000)
    assert r == {"FINISHED"}
    obj = next(o for o in bpy.data.objects if "gtex_splats" in o)
    bpy.context.view_layer.update()
    cos, order = _quad_facing(obj, (0.0, -3.0, 1.0))
    assert cos > 0.999 and order > 0.999, (cos, order)
    # A viewport looking from the other side: its world → view matrix.
    eye = (2.5, 2.0, 1.5)
    world = mathutils.Matrix(cv_look_at(eye))
    view.use_view(world.inverted())
    bpy.context.view_layer.update()
    cos, order = _quad_facing(obj, eye)
    assert cos > 0.999 and order > 0.999, (cos, order)
    # Renders (and looking through the camera) go back to the scene camera.
    view.use_camera()
    bpy.context.view_layer.update()
    cos, order = _quad_facing(obj, (0.0, -3.0, 1.0))
    assert cos > 0.999 and order > 0.999, (cos, order)


def cv_look_at(eye, target=(0.0, 0.0, 0.0)):
    """A camera's world matrix at ``eye`` looking at ``target`` (Blender camera: −Z forward, +Y up)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, (0.0, 0.0, 1.0))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, u, -f, eye
    return m.tolist()


def test_sidebar_panel_estimates_then_bakes(addon, gtex, lawn_texture, out_dir):
    """The sidebar's settings live on the scene; its estimate (``gtex bake --estimate``, no synthesis) is within
    5 % of the bake's count; the preferences' check finds the binary and its version."""
    assert hasattr(bpy.types, "GTEX_PT_bake") and hasattr(bpy.context.scene, "gtex_bake")
    bpy.ops.wm.obj_import(filepath=SPOT)
    mesh = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = mesh
    s = bpy.context.scene.gtex_bake
    s.texture, s.texel_size, s.follow_mesh = lawn_texture, 0.02, False
    assert bpy.ops.object.gtex_estimate() == {"FINISHED"}
    user = addon.preferences.output_dir()
    assert not [d for d in os.listdir(user) if d.startswith("estimate_")]  # its job folder is gone
    est = s.estimate_gaussians
    assert bpy.ops.object.gtex_bake(texture=s.texture, texel_size=s.texel_size, follow_mesh=False) == {"FINISHED"}
    n = next(o for o in bpy.data.objects if "gtex_splats" in o)["gtex_splats"]
    record(out_dir, "panel_estimate_vs_bake", [est, n])
    print(f"panel: estimate {est:.0f} Gaussians, bake {n}")
    assert abs(est / n - 1) < 0.05, (est, n)
    assert bpy.ops.preferences.gtex_check_binary() == {"FINISHED"}
    last = addon.panel.GTEX_OT_check_binary.last
    assert last.startswith("gtex ") and gtex in last, last


def test_import_reports_progress(addon, gtex):
    """The import reports gtex's conversion progress, then its own stages, in order, ending at 90 %."""
    seen = []
    addon.imp.operator.import_file(LAWN_TINY, gtex=gtex, on_progress=lambda f, s: seen.append((f, s)))
    fr = [f for f, _ in seen]
    assert fr == sorted(fr) and fr[-1] == 0.9 and any(s == "attributes" for _, s in seen), seen


def test_blenders_own_validator_accepts_the_zips(addon, gtex):
    """Blender's extension tool (``blender_ext.py validate``, shipped inside bpy) accepts the plain zip and the
    one that bundles the binary (its ``platforms``); it refused a 71-character tagline before."""
    tool = os.path.join(bpy.utils.resource_path("LOCAL"), "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
    assert os.path.isfile(tool), tool
    try:
        for args in (["--with-binary", gtex], []):
            zpath = subprocess.run(["scripts/build-addon", *args], cwd=REPO, check=True, capture_output=True, text=True).stdout.strip()
            r = subprocess.run([sys.executable, tool, "validate", os.path.join(REPO, zpath)], capture_output=True, text=True)
            assert r.returncode == 0 and "Success" in r.stdout, (args, r.stdout, r.stderr)
    finally:
        subprocess.run(["scripts/build-addon"], cwd=REPO, check=True, capture_output=True)  # the plain zip again


def test_a_follower_whose_mesh_lost_its_vertices_stops_with_one_message(addon, gtex, lawn_texture):
    obj, _ = _arm_cylinder(rings=6, sides=8)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.object.gtex_bake(texture=lawn_texture, texel_size=0.05, follow_mesh=True) == {"FINISHED"}
    splat = next(o for o in bpy.data.objects if "gtex_splats" in o)
    follow = addon.imp.follow
    assert follow.FOLLOW_KEY in splat
    # Replace the mesh by one with fewer vertices: the next frame change ends the following.
    small = bpy.data.meshes.new("small")
    small.from_pydata([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], [], [(0, 1, 2)])
    obj.data = small
    bpy.context.scene.frame_set(2)
    assert follow.FOLLOW_KEY not in splat and "vertex" in splat["gtex_follow_error"], dict(splat)


def bake_spot_with_scene_lighting(gtex, out_dir, texel_size):
    """The bake operator on spot.obj with the tiny lawn's phong texture, lit by the scene."""
    phong = os.path.join(out_dir, "lawn_tiny_phong.gtex.exr")
    if not os.path.exists(phong):
        subprocess.run([gtex, "texturize", os.path.join(DATA, "splats", "lawn_patch_tiny_5cm.ply"), "-o", phong,
                        "--appearance", "phong", "--no-eval", "-q"], check=True)
    bpy.ops.wm.obj_import(filepath=SPOT)
    bpy.context.view_layer.objects.active = bpy.context.selected_objects[0]
    return bpy.ops.object.gtex_bake(texture=phong, texel_size=texel_size, scene_lighting=True, follow_mesh=False)


def test_bake_with_scene_lighting(addon, gtex, out_dir):
    """The scene's sun lamps and world colour reach `gtex bake --light` (issue 15): the spec names the
    sun's direction towards it (its world +Z) and irradiance, and the world as ambient; a relightable
    texture bakes with it, an SH texture is refused in one line."""
    import sys
    lighting = sys.modules[addon.__name__ + ".com.lighting"]
    scene = bpy.context.scene
    for o in [o for o in scene.objects if o.type == "LIGHT"]:
        bpy.data.objects.remove(o)
    ld = bpy.data.lights.new("gtex_test_sun", "SUN")
    ld.energy, ld.color = 2.0, (1.0, 0.5, 0.25)
    sun = bpy.data.objects.new("gtex_test_sun", ld)
    sun.rotation_euler = (np.radians(90.0), 0.0, 0.0)  # +Z turned to -Y: the sun lies towards -Y
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("gtex_test_world")
    bg = next(n for n in addon.imp.render_setup.ensure_node_tree(world).nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = (0.2, 0.2, 0.3, 1.0)
    bg.inputs["Strength"].default_value = 0.5
    scene.world = world
    bpy.context.view_layer.update()
    spec = lighting.scene_light_spec(scene)
    terms = spec.split("+")
    assert len(terms) == 2 and terms[0].startswith("sun:") and terms[1].startswith("ambient:"), spec
    v = [float(x) for x in terms[0][4:].split(",")]
    assert np.allclose(v, [0, -1, 0, 2.0, 1.0, 0.5], atol=1e-5), spec
    assert np.allclose([float(x) for x in terms[1][8:].split(",")], [0.1, 0.1, 0.15], atol=1e-5), spec

    assert bake_spot_with_scene_lighting(gtex, out_dir, 0.03) == {"FINISHED"}
    sh_tex = os.path.join(out_dir, "lawn_tiny_sh.gtex.exr")
    subprocess.run([gtex, "texturize", os.path.join(DATA, "splats", "lawn_patch_tiny_5cm.ply"), "-o", sh_tex, "--no-eval", "-q"], check=True)
    with pytest.raises(RuntimeError) as e:
        bpy.ops.object.gtex_bake(texture=sh_tex, texel_size=0.03, scene_lighting=True, follow_mesh=False)
    assert "SH appearance" in str(e.value)
    bpy.data.objects.remove(sun)


def test_imported_relightable_splats_relight_from_the_panel(addon, gtex, out_dir):
    """*Relight with the scene* (the panel's button, ``object.gtex_relight``) on an imported phong texture: its
    colour becomes exactly what ``gtex convert --light`` makes of the same file under the scene's sun, and a sun
    from below darkens the (upward-facing) lawn; splats without materials are refused in one line."""
    scene = bpy.context.scene
    for o in [o for o in scene.objects if o.type == "LIGHT"]:
        bpy.data.objects.remove(o)
    scene.world = None
    phong = os.path.join(out_dir, "lawn_tiny_phong.gtex.exr")
    subprocess.run([gtex, "texturize", os.path.join(DATA, "splats", "lawn_patch_tiny_5cm.ply"), "-o", phong,
                    "--appearance", "phong", "--no-eval", "-q"], check=True)
    obj, _, _ = addon.imp.operator.import_file(phong, gtex=gtex)
    n, degree = obj["gtex_splats"], obj["gtex_sh_degree"]
    own = attr(obj, "radiance:base", 4)
    ld = bpy.data.lights.new("gtex_relight_sun", "SUN")
    ld.energy = 1.5
    sun = bpy.data.objects.new("gtex_relight_sun", ld)
    scene.collection.objects.link(sun)  # unturned: it shines down, towards the light is +Z
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    assert bpy.ops.object.gtex_relight() == {"FINISHED"}
    assert obj["gtex_light"].startswith("sun:"), obj["gtex_light"]
    want_ply = os.path.join(out_dir, "relit_want.ply")
    subprocess.run([gtex, "convert", phong, want_ply, "--light", obj["gtex_light"], "--sh-degree", str(degree), "-q"],
                   check=True)
    want = addon.imp.splats.import_ply(want_ply, "relit want", axes="NONE")
    for name, width in [("radiance:base", 4)] + [(f"radiance:sh_{k}", 3) for k in range(degree * (degree + 2))]:
        np.testing.assert_allclose(attr(obj, name, width), attr(want, name, width), atol=1e-6, err_msg=name)
    np.testing.assert_array_equal(attr(obj, "radiance:base", 4)[:, 3], own[:, 3])
    bpy.data.objects.remove(want, do_unlink=True)
    lum = lambda o: float(np.mean(attr(o, "radiance:base", 4)[:, :3]))  # noqa: E731
    from_above = lum(obj)
    sun.rotation_euler = (np.radians(180.0), 0.0, 0.0)  # now towards the light is -Z
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    assert bpy.ops.object.gtex_relight() == {"FINISHED"}
    from_below = lum(obj)
    print(f"relight: mean SH DC {from_above:.3f} under a sun from above, {from_below:.3f} from below ({n} splats)")
    assert from_below < from_above - 0.5, (from_above, from_below)
    # A bake of the texture that follows its mesh: relit in its rest pose, rest copies included.
    bpy.ops.mesh.primitive_plane_add(size=1.0)
    plane = bpy.context.active_object
    assert bpy.ops.object.gtex_bake(texture=phong, texel_size=0.02, method="full", seed=1, follow_mesh=True) == {"FINISHED"}
    baked = next(o for o in bpy.data.objects if o.get("gtex_follow") == plane.name)
    bpy.context.view_layer.objects.active = baked
    assert bpy.ops.object.gtex_relight() == {"FINISHED"}
    want_ply = os.path.join(out_dir, "relit_bake_want.ply")
    subprocess.run([gtex, "convert", baked["gtex_source"], want_ply, "--light", baked["gtex_light"], "--sh-degree",
                    str(baked["gtex_sh_degree"]), "-q"], check=True)
    want = addon.imp.splats.import_ply(want_ply, "relit bake want", axes="NONE")
    np.testing.assert_allclose(attr(baked, "radiance:base", 4)[:, :3], attr(want, "radiance:base", 4)[:, :3], atol=1e-6)
    if baked["gtex_sh_degree"]:
        np.testing.assert_allclose(attr(baked, "gtex_rest_sh_0", 3), attr(want, "radiance:sh_0", 3), atol=1e-6)
    for o in (want, baked, plane):
        bpy.data.objects.remove(o, do_unlink=True)
    # An SH capture has no materials: one line from gtex, nothing changed.
    plain, _, _ = addon.imp.operator.import_file(os.path.join(DATA, "splats", "lawn_patch_tiny_5cm.ply"), gtex=gtex)
    before = attr(plain, "radiance:base", 4)
    bpy.context.view_layer.objects.active = plain
    with pytest.raises(RuntimeError) as e:
        bpy.ops.object.gtex_relight()
    assert "no materials" in str(e.value) and "\n" not in str(e.value).strip(), e.value
    np.testing.assert_array_equal(attr(plain, "radiance:base", 4), before)
    for o in (obj, plain, sun):
        bpy.data.objects.remove(o, do_unlink=True)


def test_hdri_world_reaches_the_bake_in_blender_axes(addon, gtex, out_dir):
    """A world lit by an equirectangular Environment Texture becomes ``world:FILE,STRENGTH`` (gtex reads the
    map as Blender maps it: +Z up, the image's centre towards +X, a quarter in towards +Y; the Rust test
    `a_blender_world_is_turned_into_blender_axes` checks gtex's side). Here Blender's side: EEVEE, looking
    along +X and +Y from the origin, sees the map's centre and quarter columns; and the bake operator
    relights a phong texture with the world."""
    import sys
    lighting = sys.modules[addon.__name__ + ".com.lighting"]
    scene = bpy.context.scene
    for o in [o for o in scene.objects if o.type == "LIGHT"]:
        bpy.data.objects.remove(o)
    w, h = 64, 32
    px = np.zeros((h, w, 4), np.float32)
    px[..., :3], px[..., 3] = 0.02, 1.0
    rows = slice(h // 2 - 3, h // 2 + 3)
    px[rows, w // 2 - 2:w // 2 + 2, :3] = (8.0, 0.0, 0.0)  # centre column: red
    px[rows, w // 4 - 2:w // 4 + 2, :3] = (0.0, 8.0, 0.0)  # a quarter in: green
    px[-3:, :, :3] = (0.0, 0.0, 8.0)  # the top rows (Blender's rows run bottom to top): blue
    img = bpy.data.images.new("gtex_test_hdri", w, h, alpha=True, float_buffer=True)
    img.pixels.foreach_set(px.ravel())
    hdri = os.path.join(out_dir, "test_world.exr")
    img.filepath_raw, img.file_format = hdri, "OPEN_EXR"
    img.save()
    bpy.data.images.remove(img)
    world = bpy.data.worlds.new("gtex_test_hdri_world")
    nt = addon.imp.render_setup.ensure_node_tree(world)
    bg = next(n for n in nt.nodes if n.type == "BACKGROUND")
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(hdri)
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    bg.inputs["Strength"].default_value = 1.5
    scene.world = world
    spec = lighting.scene_light_spec(scene)
    assert spec == "world:%s,1.5" % os.path.abspath(hdri), spec
    # Blender's own mapping, seen by a narrow camera at the origin (the render setup blacks out the world it
    # finds, so it runs on a scratch world first).
    scene.world = bpy.data.worlds.new("gtex scratch")
    addon.imp.render_setup.configure_scene(scene)
    scene.world = world
    data = bpy.data.cameras.new("gtex hdri camera")
    data.lens, data.sensor_width = 200.0, 36.0
    cam = bpy.data.objects.new("gtex hdri camera", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.resolution_x = scene.render.resolution_y = 16
    seen = {}
    for name, euler in (("+x", (np.pi / 2, 0.0, -np.pi / 2)), ("+y", (np.pi / 2, 0.0, 0.0)), ("+z", (np.pi, 0.0, 0.0))):
        cam.rotation_euler = euler
        bpy.context.view_layer.update()
        path = os.path.join(out_dir, f"hdri_{name[1]}.exr")
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        seen[name] = verify_blender.load_exr_rgb(path)[8, 8]
    assert seen["+x"][0] > 1.0 and seen["+x"][1] < 0.5, seen  # the centre column: red, towards +X
    assert seen["+y"][1] > 1.0 and seen["+y"][0] < 0.5, seen  # a quarter in: green, towards +Y
    assert seen["+z"][2] > 1.0 and seen["+z"][0] < 0.5, seen  # the top row: blue, up (+Z)
    bpy.data.objects.remove(cam)
    # The operator passes it to gtex, which reads and turns it.
    assert bake_spot_with_scene_lighting(gtex, out_dir, 0.05) == {"FINISHED"}
