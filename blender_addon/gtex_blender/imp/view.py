"""The view the splat quads face and are sorted for: the 3D viewport being looked through, or the scene camera.

The splat node trees (``render_setup``) read their viewpoint from one hidden empty, ``gtex view``, instead of
the scene's active camera: the material's EWA footprint is evaluated in the view being drawn, so quads that
faced and were sorted for the scene camera showed wrong in a viewport orbiting elsewhere. The empty carries a
Copy Transforms constraint on the scene camera (renders, scripts, looking through the camera); while a
viewport looks elsewhere, a timer (every ``THROTTLE_S``, only when that view changed) mutes the constraint and
puts the empty at the viewport's eye. Renders switch back to the camera (``render_pre``) and the viewport view
is restored after them. A view change re-evaluates every splat object's node tree (quads and depth sort).
"""

import time

import bpy
import mathutils

PROXY = "gtex view"
CONSTRAINT = "scene camera"
#: Seconds between looks at the viewport's view (a moving view re-sorts at most this often).
THROTTLE_S = 0.1

_state = {"last": None, "rendering": False}


def proxy(scene=None):
    """The viewpoint empty (created and linked into ``scene`` when missing), its constraint on the scene's
    camera kept current."""
    scene = scene or bpy.context.scene
    obj = bpy.data.objects.get(PROXY)
    if obj is None:
        obj = bpy.data.objects.new(PROXY, None)
        obj.empty_display_size = 0.01
        obj.hide_render = True
        obj.hide_select = True
        obj.constraints.new("COPY_TRANSFORMS").name = CONSTRAINT
    if scene is not None and obj.name not in scene.collection.objects:
        scene.collection.objects.link(obj)
    c = obj.constraints[CONSTRAINT]
    if scene is not None and c.target is not scene.camera:
        c.target = scene.camera
    return obj


def use_camera(scene=None):
    """Quads face and are sorted for the scene camera."""
    obj = proxy(scene)
    c = obj.constraints[CONSTRAINT]
    if c.mute:
        c.mute = False
        obj.update_tag()
    _state["last"] = None


def use_view(view_matrix, scene=None):
    """Quads face and are sorted for a view with this world → view matrix (a viewport's ``view_matrix``)."""
    obj = proxy(scene)
    obj.constraints[CONSTRAINT].mute = True
    obj.matrix_world = mathutils.Matrix(view_matrix).inverted()
    obj.update_tag()


def _viewport_view():
    """The view matrix of the first 3D viewport not looking through the camera, or None."""
    wm = bpy.context.window_manager
    for win in getattr(wm, "windows", []):
        for area in win.screen.areas:
            if area.type != "VIEW_3D":
                continue
            r3d = area.spaces.active.region_3d
            if r3d is not None:
                return None if r3d.view_perspective == "CAMERA" else r3d.view_matrix.copy()
    return None


def _poll():
    if bpy.app.background or _state["rendering"]:
        return THROTTLE_S
    try:
        m = _viewport_view()
        if m is None:
            if _state["last"] is not None:
                use_camera()
        elif _state["last"] is None or any(abs(a - b) > 1e-7 for ra, rb in zip(m, _state["last"]) for a, b in zip(ra, rb)):
            use_view(m)
            _state["last"] = m
    except (ReferenceError, AttributeError, RuntimeError):
        pass
    return THROTTLE_S


@bpy.app.handlers.persistent
def _render_pre(scene, *_):
    _state["rendering"] = True
    use_camera(scene)


@bpy.app.handlers.persistent
def _render_post(scene, *_):
    _state["rendering"] = False
    _state["last"] = None  # the viewport view is put back at the next poll


HANDLERS = (("render_pre", _render_pre), ("render_post", _render_post), ("render_cancel", _render_post))


def register():
    for name, fn in HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        if fn not in lst:
            lst.append(fn)
    if not bpy.app.background and not bpy.app.timers.is_registered(_poll):
        bpy.app.timers.register(_poll, first_interval=THROTTLE_S, persistent=True)


def unregister():
    for name, fn in HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        if fn in lst:
            lst.remove(fn)
    if bpy.app.timers.is_registered(_poll):
        bpy.app.timers.unregister(_poll)


def reevaluate_seconds(obj):
    """Seconds to evaluate ``obj``'s node tree again after a view change (what a redraw costs)."""
    t = time.perf_counter()
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    _ = len(ev.data.polygons)
    return time.perf_counter() - t
