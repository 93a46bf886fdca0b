"""The scene's lighting as a ``gtex bake --light`` specification (the one place the add-on maps
Blender lights to gtex's).

- Each visible sun lamp becomes ``sun:DX,DY,DZ,R,G,B``: the direction towards it is its world +Z
  axis (a sun shines along its local -Z), in Blender's axes, which are the bake's world frame (the
  mesh is exported in them); the irradiance is the lamp's colour × strength, so strength 1 gives a
  surface facing the sun the brightness it had in the capture (gtex's light convention).
- The world's Background colour × strength (nodes or the plain world colour) becomes
  ``ambient:R,G,B``.

Approximated or left out: point, spot and area lamps (no distant direction), shadows, and worlds
lit by an environment texture (an HDRI is not passed yet: gtex's ``env:`` is +Y up, Blender's world
+Z up, and the spec has no turn).
"""


def _finite3(v):
    return all(x == x and abs(x) != float("inf") for x in v)


def scene_light_spec(scene):
    """The ``--light`` spec of ``scene``, or ``None`` when it has no sun and a black world."""
    terms = []
    for obj in scene.objects:
        if obj.type != "LIGHT" or obj.data.type != "SUN" or obj.hide_render:
            continue
        z = obj.matrix_world.to_3x3().col[2].normalized()
        rgb = [c * obj.data.energy for c in obj.data.color]
        if z.length > 0 and _finite3(z) and _finite3(rgb) and max(rgb) > 0:
            terms.append("sun:%.6g,%.6g,%.6g,%.6g,%.6g,%.6g" % (z.x, z.y, z.z, *rgb))
    world = scene.world
    ambient = None
    if world is not None:
        if getattr(world, "use_nodes", True) and world.node_tree is not None:
            bg = next((n for n in world.node_tree.nodes if n.type == "BACKGROUND"), None)
            if bg is not None and not bg.inputs["Color"].is_linked:
                c, s = bg.inputs["Color"].default_value, bg.inputs["Strength"].default_value
                ambient = [c[0] * s, c[1] * s, c[2] * s]
        else:
            ambient = list(world.color)
    if ambient is not None and _finite3(ambient) and max(ambient) > 0:
        terms.append("ambient:%.6g,%.6g,%.6g" % tuple(max(0.0, a) for a in ambient))
    return "+".join(terms) if terms else None
