"""Splats that follow a deforming mesh (armature, shape keys, any modifier that keeps the vertices).

A bake made with ``gtex bake --bind`` carries, per Gaussian, its triangle's corners as the exported mesh's
vertex indices (``gtex_vertex_0..2``), barycentrics (``gtex_bary_1``, ``gtex_bary_2``), height along the
normal (``gtex_height``) and rotation in the triangle's surface frame (``gtex_rot_0..3``, w x y z); Blender's
PLY importer keeps them as point attributes. ``attach`` ties the splat object to its source mesh object and
keeps the rest pose's frames and SH; on every frame change the handler re-applies eq. 3 to the *evaluated*
source mesh with numpy — the same mapping as gtex's ``bake::remap``: means at the same barycentrics plus the
height along the new normal, rotations carried by the new frame, SH bands rotated with it per triangle, and
heights and scales times the triangle's stretch (its perimeter over the rest perimeter ``gtex_perimeter``: the
change of eq. 3's S^t, so a posed frame is what ``gtex bake`` makes of the posed mesh), or kept at their rest
size when the splat object's ``gtex_keep_size`` is set (or the bake has no ``gtex_perimeter``). No per-splat
Python loop; one least-squares fit per triangle for the SH bands.
"""

import bpy
import numpy as np

from ..com import conversions as cv
from .splats import read_attribute

#: On a splat object: the name of the mesh object it follows.
FOLLOW_KEY = "gtex_follow"
#: On a splat object: keep heights and scales at their rest world size instead of stretching with the surface.
KEEP_SIZE_KEY = "gtex_keep_size"
BIND_ATTRS = ("gtex_triangle", "gtex_vertex_0", "gtex_vertex_1", "gtex_vertex_2", "gtex_bary_1", "gtex_bary_2",
              "gtex_height", "gtex_rot_0", "gtex_rot_1", "gtex_rot_2", "gtex_rot_3")

# Per splat object (by name): the binding as numpy arrays, read once.
_cache = {}


def _put(mesh, name, kind, values, prop="value"):
    a = mesh.attributes.get(name) or mesh.attributes.new(name, kind, "POINT")
    a.data.foreach_set(prop, np.ascontiguousarray(values, dtype=np.float32).reshape(-1))


def is_bound(obj):
    return obj is not None and obj.type == "MESH" and all(a in obj.data.attributes for a in BIND_ATTRS)


def world_vertices(source, depsgraph):
    """World positions (n, 3) of the evaluated ``source`` mesh's vertices (modifiers, armature, shape keys)."""
    ev = source.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        p = np.empty(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", p)
    finally:
        ev.to_mesh_clear()
    p = p.reshape(-1, 3).astype(np.float64)
    m = np.array(ev.matrix_world, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def _binding(obj):
    b = _cache.get(obj.name)
    mesh = obj.data
    n = len(mesh.vertices)
    if b is not None and b["n"] == n:
        return b
    g = lambda name: read_attribute(mesh, name, n)  # noqa: E731
    tri = g("gtex_triangle").astype(np.int64)
    groups, first, group = np.unique(tri, return_index=True, return_inverse=True)
    k = sum(1 for a in mesh.attributes if a.name.startswith("gtex_rest_sh_"))
    b = {
        "n": n,
        "corners": np.stack([g(f"gtex_vertex_{i}") for i in range(3)], axis=1).astype(np.int64),
        "bary": np.stack([g("gtex_bary_1"), g("gtex_bary_2")], axis=1).astype(np.float64),
        "height": g("gtex_height").astype(np.float64),
        "perimeter": g("gtex_perimeter").astype(np.float64) if "gtex_perimeter" in mesh.attributes else None,
        "local": cv.normalize_quat_wxyz(np.stack([g(f"gtex_rot_{i}") for i in range(4)], axis=1)),
        "group": group.reshape(-1),
        "first": first,
        # The rest sizes: ``update`` writes each frame's sizes into ``scale``.
        "scale": read_attribute(mesh, "gtex_rest_scale" if "gtex_rest_scale" in mesh.attributes else "scale", n, 3,
                                "vector").astype(np.float64),
        "rest_frame": cv.normalize_quat_wxyz(read_attribute(mesh, "gtex_rest_frame", n, 4)) if "gtex_rest_frame" in mesh.attributes else None,
        "rest_sh": np.stack([read_attribute(mesh, f"gtex_rest_sh_{j}", n, 3, "vector") for j in range(k)], axis=1).astype(np.float64) if k else None,
    }
    _cache[obj.name] = b
    return b


def remap(b, verts, keep_size=False):
    """Positions (n, 3), rotations (n, 4, w x y z), scales (n, 3), per-triangle frames (T, 3, 3) and each
    splat's triangle group of a binding ``b`` on world vertices ``verts``; the numpy statement of gtex's
    ``bake::remap`` (``keep_size``: its ``Scaling::World``)."""
    c = b["corners"]
    if c.size and c.max() >= len(verts):
        raise RuntimeError(f"the splats are bound to vertex {int(c.max())}, the mesh has {len(verts)}")
    cf = c[b["first"]]
    frames, normals, _ = cv.surface_frames(verts[cf[:, 0]], verts[cf[:, 1]], verts[cf[:, 2]])
    g = b["group"]
    b1, b2 = b["bary"][:, 0:1], b["bary"][:, 1:2]
    foot = verts[c[:, 0]] * (1.0 - b1 - b2) + verts[c[:, 1]] * b1 + verts[c[:, 2]] * b2
    if keep_size or b["perimeter"] is None:
        k = np.ones(len(c))
    else:
        # Once per triangle, as the frames are.
        t0, t1, t2 = verts[cf[:, 0]], verts[cf[:, 1]], verts[cf[:, 2]]
        per = (np.linalg.norm(t1 - t0, axis=1) + np.linalg.norm(t2 - t1, axis=1) + np.linalg.norm(t0 - t2, axis=1))[g]
        # A triangle collapsed in this pose keeps its sizes (as gtex's remap does).
        k = np.where(per > 0, per / b["perimeter"], 1.0)
    pos = foot + normals[g] * (b["height"] * k)[:, None]
    rot = cv.normalize_quat_wxyz(cv.quat_multiply_wxyz(cv.matrix_to_quat_wxyz(frames)[g], b["local"]))
    return pos, rot, b["scale"] * k[:, None], frames, g


def attach(obj, source, depsgraph=None):
    """Make the bound splat object ``obj`` follow the mesh object ``source`` (the object it was baked from,
    in the pose it was baked in): keeps the rest frames and SH, then updates with every frame change."""
    if not is_bound(obj):
        raise RuntimeError(f"{obj.name}: no binding (bake with --bind)")
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    mesh = obj.data
    n = len(mesh.vertices)
    _cache.pop(obj.name, None)
    for a in [a.name for a in mesh.attributes if a.name.startswith("gtex_rest_")]:
        mesh.attributes.remove(mesh.attributes[a])
    b = _binding(obj)
    _, _, _, frames, g = remap(b, world_vertices(source, depsgraph))
    _put(mesh, "gtex_rest_frame", "QUATERNION", cv.matrix_to_quat_wxyz(frames)[g])
    _put(mesh, "gtex_rest_scale", "FLOAT_VECTOR", read_attribute(mesh, "scale", n, 3, "vector"), "vector")
    k = sum(1 for a in mesh.attributes if a.name.startswith("radiance:sh_"))
    for j in range(k):
        _put(mesh, f"gtex_rest_sh_{j}", "FLOAT_VECTOR", read_attribute(mesh, f"radiance:sh_{j}", n, 3, "vector"), "vector")
    _cache.pop(obj.name, None)
    obj[FOLLOW_KEY] = source.name
    register_handler()
    update(obj, depsgraph)


def update(obj, depsgraph):
    """Re-map the splats of ``obj`` onto the evaluated pose of the mesh it follows."""
    source = bpy.data.objects.get(obj.get(FOLLOW_KEY, ""))
    if source is None or source.type != "MESH":
        return
    b = _binding(obj)
    pos, rot, scale, frames, g = remap(b, world_vertices(source, depsgraph), bool(obj.get(KEEP_SIZE_KEY, False)))
    mesh = obj.data
    inv = np.linalg.inv(np.array(obj.matrix_world, dtype=np.float64))
    local = pos @ inv[:3, :3].T + inv[:3, 3]
    mesh.attributes["position"].data.foreach_set("vector", local.astype(np.float32).reshape(-1))
    _put(mesh, "rotation", "QUATERNION", rot)
    _put(mesh, "scale", "FLOAT_VECTOR", scale, "vector")
    cov = cv.covariance(rot, scale)
    _put(mesh, "gtex_cov_diag", "FLOAT_VECTOR", np.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]], 1), "vector")
    _put(mesh, "gtex_cov_off", "FLOAT_VECTOR", np.stack([cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]], 1), "vector")
    diag, off = cv.inverse_covariance(rot, scale)
    _put(mesh, "gtex_icov_diag", "FLOAT_VECTOR", diag, "vector")
    _put(mesh, "gtex_icov_off", "FLOAT_VECTOR", off, "vector")
    if b["rest_sh"] is not None and b["rest_frame"] is not None:
        rest = cv.quat_wxyz_to_matrix(b["rest_frame"][b["first"]])
        turn = frames @ rest.transpose(0, 2, 1)
        sh = cv.rotate_sh_grouped(b["rest_sh"], turn, g)
        for j in range(sh.shape[1]):
            _put(mesh, f"radiance:sh_{j}", "FLOAT_VECTOR", sh[:, j, :], "vector")
    mesh.update()


def refresh(obj, depsgraph):
    """Re-read ``obj``'s binding and rest copies (after something rewrote them, as relighting does) and pose it."""
    _cache.pop(obj.name, None)
    update(obj, depsgraph)


@bpy.app.handlers.persistent
def _on_frame_change(scene, depsgraph=None):
    # A render's frame change comes with the render's depsgraph, in which the source mesh is not evaluated
    # yet for the new frame (measured: its rest pose): the pose is read from the view layer's depsgraph,
    # evaluated at the scene's frame, and the splats written before the render copies them.
    if depsgraph is None or depsgraph.mode == "RENDER":
        depsgraph = bpy.context.evaluated_depsgraph_get()
    for obj in scene.objects:
        if FOLLOW_KEY in obj and obj.type == "MESH":
            try:
                update(obj, depsgraph)
            except (RuntimeError, KeyError, IndexError) as e:
                # The source lost the bound vertices (its topology was edited): stop following, say it once.
                del obj[FOLLOW_KEY]
                obj["gtex_follow_error"] = str(e)
                print(f"gtex: {obj.name} no longer follows its mesh: {e}")


def register_handler():
    if _on_frame_change not in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.append(_on_frame_change)


def unregister_handler():
    if _on_frame_change in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.remove(_on_frame_change)
    _cache.clear()
