"""The splat object: an INRIA PLY (written by ``gtex convert``) read by Blender's native PLY importer,
its raw columns turned into Blender attributes with numpy and ``foreach_set`` (no per-splat Python loop).

Attributes on the point domain of the splat mesh:

- Blender 5.3's native splat names, so the same object renders natively there: ``scale`` (float3,
  linear), ``rotation`` (QUATERNION, w, x, y, z), ``radiance:base`` (FLOAT_COLOR: raw SH DC r, g, b and
  opacity), ``radiance:sh_K`` (float3, K = 0..dim−1, the higher SH coefficients).
- What the add-on's own render setup reads (``imp/render_setup.py``; it computes the view-dependent
  ``gtex_color`` itself): ``gtex_opacity``, ``gtex_cov_diag`` / ``gtex_cov_off`` (3-D covariance), ``gtex_icov_diag`` / ``gtex_icov_off`` (inverse 3-D covariance), ``gtex_radius``
  (the α ≥ 1/255 extent).
"""

import bpy
import numpy as np

from ..com import conversions as cv

RAW_PREFIXES = ("f_dc_", "f_rest_", "scale_", "rot_", "opacity", "nx", "ny", "nz")


def read_attribute(mesh, name, n, width=1, prop="value"):
    """Point attribute ``name`` of a mesh with ``n`` points as a float32 array ((n,) or (n, width))."""
    a = mesh.attributes[name]
    buf = np.empty(n * width, dtype=np.float32)
    a.data.foreach_get(prop, buf)
    return buf if width == 1 else buf.reshape(n, width)


def _set(mesh, name, kind, values, prop="value"):
    if name in mesh.attributes:
        mesh.attributes.remove(mesh.attributes[name])
    a = mesh.attributes.new(name, kind, "POINT")
    a.data.foreach_set(prop, np.ascontiguousarray(values, dtype=np.float32).reshape(-1))
    return a


def import_ply(path, name, axes="NONE"):
    """Import a gtex-written INRIA PLY as a splat object in the active collection; returns the object.

    ``axes``: ``NONE`` (the file's frame as is) or ``GLTF`` (the splats come from a glTF file, whose
    +Y-up frame is turned into Blender's +Z up)."""
    before = set(bpy.data.objects)
    bpy.ops.wm.ply_import(filepath=path, forward_axis="Y", up_axis="Z")
    new = [o for o in bpy.data.objects if o not in before]
    if len(new) != 1 or new[0].type != "MESH":
        raise RuntimeError(f"the PLY importer did not create one mesh from {path}")
    obj = new[0]
    obj.name = name
    mesh = obj.data
    mesh.name = name
    n = len(mesh.vertices)
    names = {a.name for a in mesh.attributes}
    for need in ("f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0"):
        if need not in names:
            raise RuntimeError(f"{path}: not a 3DGS PLY (no '{need}')")
    n_rest = sum(1 for a in names if a.startswith("f_rest_"))
    degree = cv.sh_degree_for_rest(n_rest)
    if degree is None:
        raise RuntimeError(f"{path}: {n_rest} f_rest columns is no SH degree")

    pos = read_attribute(mesh, "position", n, 3, "vector").astype(np.float64)
    dc = np.stack([read_attribute(mesh, f"f_dc_{c}", n) for c in range(3)], axis=1)
    rest = np.stack([read_attribute(mesh, f"f_rest_{k}", n) for k in range(n_rest)], axis=1) if n_rest else np.zeros((n, 0), np.float32)
    scale = cv.exp_scale(np.stack([read_attribute(mesh, f"scale_{c}", n) for c in range(3)], axis=1))
    quat = cv.normalize_quat_wxyz(np.stack([read_attribute(mesh, f"rot_{c}", n) for c in range(4)], axis=1))
    opacity = cv.sigmoid(read_attribute(mesh, "opacity", n))
    sh_rest = cv.sh_rest_from_ply(rest, degree)

    if axes == "GLTF":
        pos = cv.gltf_to_blender_positions(pos)
        quat = cv.gltf_to_blender_quat_wxyz(quat)
        sh_rest = cv.gltf_to_blender_sh(sh_rest)
        mesh.attributes["position"].data.foreach_set("vector", pos.astype(np.float32).reshape(-1))

    for a in [a.name for a in mesh.attributes if a.name.startswith(RAW_PREFIXES) or a.name == "normal"]:
        if a in mesh.attributes:
            mesh.attributes.remove(mesh.attributes[a])

    _set(mesh, "scale", "FLOAT_VECTOR", scale, "vector")
    _set(mesh, "rotation", "QUATERNION", quat)
    _set(mesh, "radiance:base", "FLOAT_COLOR", np.concatenate([dc, opacity[:, None]], axis=1), "color")
    for k in range(sh_rest.shape[1]):
        _set(mesh, f"radiance:sh_{k}", "FLOAT_VECTOR", sh_rest[:, k, :], "vector")

    diag, off = cv.inverse_covariance(quat, scale)
    cov = cv.covariance(quat, scale)
    _set(mesh, "gtex_cov_diag", "FLOAT_VECTOR", np.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]], 1), "vector")
    _set(mesh, "gtex_cov_off", "FLOAT_VECTOR", np.stack([cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]], 1), "vector")
    _set(mesh, "gtex_opacity", "FLOAT", opacity)
    _set(mesh, "gtex_icov_diag", "FLOAT_VECTOR", diag, "vector")
    _set(mesh, "gtex_icov_off", "FLOAT_VECTOR", off, "vector")
    _set(mesh, "gtex_radius", "FLOAT", cv.footprint_radius(scale, opacity))
    obj["gtex_splats"] = n
    obj["gtex_sh_degree"] = degree
    mesh.update()
    return obj
