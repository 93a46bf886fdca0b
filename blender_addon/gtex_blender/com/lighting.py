"""The scene's lighting as a ``gtex bake --light`` specification (the one place the add-on maps
Blender lights to gtex's).

- Each visible sun lamp becomes ``sun:DX,DY,DZ,R,G,B``: the direction towards it is its world +Z
  axis (a sun shines along its local -Z), in Blender's axes, which are the bake's world frame (the
  mesh is exported in them); the irradiance is the lamp's colour × strength, so strength 1 gives a
  surface facing the sun the brightness it had in the capture (gtex's light convention).
- The world's Background colour × strength (nodes or the plain world colour) becomes
  ``ambient:R,G,B``.
- A Background fed by an Environment Texture (equirectangular, an image on disk) becomes
  ``world:FILE,STRENGTH``: gtex reads the map as Blender's world maps it (+Z up, the image's centre
  towards +X) and projects it onto SH of degree 2.

Approximated or left out: point, spot and area lamps (no distant direction), shadows, an environment
texture's vector input (a Mapping node's turn is not applied) and images that are packed or
generated (no file for gtex to read), and everything a map holds beyond SH degree 2.
"""

import os


def _finite3(v):
    return all(x == x and abs(x) != float("inf") for x in v)


def environment_file(background):
    """The image file of the equirectangular Environment Texture feeding ``background``'s colour, or
    ``None`` (another node, another projection, a packed or generated image, no file, or a path with a
    ``+``, the spec's separator)."""
    link = background.inputs["Color"].links[0] if background.inputs["Color"].links else None
    node = link.from_node if link is not None else None
    if node is None or node.type != "TEX_ENVIRONMENT" or node.projection != "EQUIRECTANGULAR" or node.image is None:
        return None
    img = node.image
    if img.source != "FILE" or img.packed_file is not None:
        return None
    import bpy

    path = os.path.abspath(bpy.path.abspath(img.filepath, library=img.library))
    return path if os.path.isfile(path) and "+" not in path else None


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
            elif bg is not None:
                env = environment_file(bg)
                strength = bg.inputs["Strength"].default_value
                if env is not None and strength == strength and 0 < strength < float("inf"):
                    terms.append("world:%s,%.6g" % (env, strength))
        else:
            ambient = list(world.color)
    if ambient is not None and _finite3(ambient) and max(ambient) > 0:
        terms.append("ambient:%.6g,%.6g,%.6g" % tuple(max(0.0, a) for a in ambient))
    return "+".join(terms) if terms else None
