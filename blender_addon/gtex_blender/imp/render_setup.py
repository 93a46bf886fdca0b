"""The render setup that makes EEVEE draw a splat object the way 3DGS / ``gtex render`` does.

Geometry nodes (``gtex splat quads``), evaluated again whenever the viewpoint moves (the ``gtex view`` empty of
``imp/view.py``: the scene camera for renders, the viewport's eye while a viewport looks elsewhere):

1. store each splat's centre as ``gtex_mean`` and its view-dependent SH colour as ``gtex_color``;
2. one camera-facing square per splat, centred on it, half-size r/√(1 − (r/D)²) where r is the
   α ≥ 1/255 extent σ_max·√(2 ln(255 o)) (``gtex_radius``) and D the distance to the camera, so the square
   covers the perspective outline of that sphere;
3. realise the squares and sort the faces far to near by camera depth (the camera-space z of the centre,
   as ``gtex render`` sorts), so EEVEE's blended pass composites them back to front;
4. the material ``gtex splat``.

The material (``gtex splat (ewa)`` or ``gtex splat (ray)``) computes each splat's alpha at the shading
point P and blends mix(Transparent, Emission(colour, strength 1), α) in EEVEE's blended mode, i.e. "over"
compositing, with α = min(0.99, o·exp(−m²/2)), 0 where α < 1/255. Two kernels give m²:

- ``EWA`` (default; what ``gtex render`` and 3DGS renderers draw): the 2-D Gaussian of the covariance
  projected with the Jacobian at the splat centre, evaluated at the offset of P's projection from the
  centre's, in normalised camera coordinates (no Jacobian clamp and no dilation: render gtex with
  ``--dilation 0``);
- ``RAY``: the exact 3-D Gaussian along the view ray through P (object space): with q = P − mean, d the
  ray direction and A = Σ⁻¹, m² = qᵀAq − (dᵀAq)²/(dᵀAd). It departs from EWA where a splat is large against
  its distance to the camera (on the 5 cm lawn: 48 dB against gtex instead of 66 dB).

Colour: the geometry nodes evaluate the splat's SH (to degree 3, ``radiance:base`` and ``radiance:sh_K``)
at the direction from the camera to its centre, as ``gtex render`` does, and store it as ``gtex_color``.
"""

import bpy

from ..com import conversions as cv
from . import view

GROUP_NAME = "gtex splat quads"
MATERIAL_NAME = "gtex splat"
MODIFIER_NAME = "gtex splats"
QUAD_MARGIN = 1.1
#: Splat kernels of the material: the exact Gaussian along the view ray, or 3DGS's EWA splat (the 2-D
#: Gaussian of the covariance projected with the Jacobian at the splat centre), which is what gtex render and
#: other 3DGS renderers draw. They differ where a splat is large against its distance to the camera.
KERNELS = (
    ("RAY", "Exact along the ray", "Smallest Mahalanobis distance along the view ray (exact 3-D Gaussian)"),
    ("EWA", "EWA (3DGS)", "2-D Gaussian of the covariance projected at the splat centre, as 3DGS renderers draw it"),
)


def ensure_node_tree(idblock):
    """The node tree of a material or world: ``use_nodes`` before Blender 5.0 (deprecated after, where node
    trees are always on)."""
    if idblock.node_tree is None or bpy.app.version < (5, 0, 0):
        idblock.use_nodes = True
    return idblock.node_tree


def eevee_engine_id():
    """EEVEE's engine id: BLENDER_EEVEE_NEXT in 4.2–4.5, BLENDER_EEVEE again from 5.0."""
    ids = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    return "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in ids else "BLENDER_EEVEE"


# ---------------------------------------------------------------- geometry nodes


def _link(tree, a, b):
    tree.links.new(a, b)


def _math(tree, op, a=None, b=None, vector=False):
    n = tree.nodes.new("ShaderNodeVectorMath" if vector else "ShaderNodeMath")
    n.operation = op
    for i, v in enumerate((a, b)):
        if v is None:
            continue
        if isinstance(v, (int, float)):
            n.inputs[i].default_value = v
        else:
            _link(tree, v, n.inputs[i])
    return n.outputs["Value"] if (not vector or op in ("DOT_PRODUCT", "LENGTH", "DISTANCE")) else n.outputs["Vector"]


def _named(tree, name, data_type="FLOAT_VECTOR"):
    n = tree.nodes.new("GeometryNodeInputNamedAttribute")
    n.data_type = data_type
    n.inputs["Name"].default_value = name
    return n.outputs["Attribute"]


def _sh_color(g, direction):
    """max(0, 0.5 + C0·dc + Σ_k basis_k(direction)·radiance:sh_{k−1}) as a field, the basis of
    ``conversions.sh_basis`` (3DGS order and signs). Missing bands read as zero, so one group serves every degree."""
    sep = g.nodes.new("ShaderNodeSeparateXYZ")
    _link(g, direction, sep.inputs[0])
    x, y, z = sep.outputs
    m = lambda a, b: _math(g, "MULTIPLY", a, b)  # noqa: E731
    sub = lambda a, b: _math(g, "SUBTRACT", a, b)  # noqa: E731
    xx, yy, zz, xy, yz, xz = m(x, x), m(y, y), m(z, z), m(x, y), m(y, z), m(x, z)
    c1, c2, c3 = cv.SH_C1, cv.SH_C2, cv.SH_C3
    basis = [
        m(y, -c1), m(z, c1), m(x, -c1),
        m(xy, c2[0]), m(yz, c2[1]), m(sub(m(zz, 2.0), _math(g, "ADD", xx, yy)), c2[2]), m(xz, c2[3]), m(sub(xx, yy), c2[4]),
        m(m(y, sub(m(xx, 3.0), yy)), c3[0]),
        m(m(xy, z), c3[1]),
        m(m(y, sub(m(zz, 4.0), _math(g, "ADD", xx, yy))), c3[2]),
        m(m(z, sub(m(zz, 2.0), m(_math(g, "ADD", xx, yy), 3.0))), c3[3]),
        m(m(x, sub(m(zz, 4.0), _math(g, "ADD", xx, yy))), c3[4]),
        m(m(z, sub(xx, yy)), c3[5]),
        m(m(x, sub(xx, m(yy, 3.0))), c3[6]),
    ]

    def scale(v, f):
        n = g.nodes.new("ShaderNodeVectorMath")
        n.operation = "SCALE"
        _link(g, v, n.inputs[0])
        if isinstance(f, (int, float)):
            n.inputs["Scale"].default_value = f
        else:
            _link(g, f, n.inputs["Scale"])
        return n.outputs["Vector"]

    total = scale(_named(g, "radiance:base", "FLOAT_COLOR"), cv.SH_C0)
    for k, b in enumerate(basis):
        total = _math(g, "ADD", total, scale(_named(g, f"radiance:sh_{k}"), b), vector=True)
    half = g.nodes.new("ShaderNodeVectorMath")
    half.operation = "ADD"
    _link(g, total, half.inputs[0])
    half.inputs[1].default_value = (0.5, 0.5, 0.5)
    zero = g.nodes.new("ShaderNodeVectorMath")
    zero.operation = "MAXIMUM"
    _link(g, half.outputs["Vector"], zero.inputs[0])
    zero.inputs[1].default_value = (0.0, 0.0, 0.0)
    return zero.outputs["Vector"]


def splat_node_group(kernel="EWA"):
    """The splat node tree for one kernel. The kernel's material is set inside the tree (one tree per kernel)
    rather than as a modifier input: Blender 5.2 no longer lets Python assign a modifier's material input
    (``mod[identifier] = material`` raises), and a tree per kernel works the same on 4.5 and 5.x."""
    name = f"{GROUP_NAME} {kernel}"
    g = bpy.data.node_groups.get(name)
    if g is not None:
        # The viewpoint empty may have been deleted (and is made again) since the tree was built.
        for n in g.nodes:
            if n.bl_idname == "GeometryNodeObjectInfo" and n.inputs["Object"].default_value is None:
                n.inputs["Object"].default_value = view.proxy()
        return g
    g = bpy.data.node_groups.new(name, "GeometryNodeTree")
    g.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    g.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes = g.nodes
    gin = nodes.new("NodeGroupInput")
    gout = nodes.new("NodeGroupOutput")

    pos = nodes.new("GeometryNodeInputPosition").outputs["Position"]
    store = nodes.new("GeometryNodeStoreNamedAttribute")
    store.data_type = "FLOAT_VECTOR"
    store.domain = "POINT"
    store.inputs["Name"].default_value = "gtex_mean"
    _link(g, gin.outputs[0], store.inputs["Geometry"])
    _link(g, pos, store.inputs["Value"])

    # The viewpoint: the ``gtex view`` empty (``imp/view.py``), at the scene camera for renders and at the
    # eye of the viewport being looked through otherwise.
    info = nodes.new("GeometryNodeObjectInfo")
    info.transform_space = "RELATIVE"
    info.inputs["Object"].default_value = view.proxy()
    cam_pos = info.outputs["Location"]

    # Camera-facing square: local +Z towards the camera.
    to_cam = _math(g, "SUBTRACT", cam_pos, pos, vector=True)

    # View-dependent colour: SH to degree 3 at the direction camera → centre (object space), stored per splat.
    color_store = nodes.new("GeometryNodeStoreNamedAttribute")
    color_store.data_type = "FLOAT_VECTOR"
    color_store.domain = "POINT"
    color_store.inputs["Name"].default_value = "gtex_color"
    _link(g, store.outputs["Geometry"], color_store.inputs["Geometry"])
    _link(g, _sh_color(g, _math(g, "NORMALIZE", _math(g, "SUBTRACT", pos, cam_pos, vector=True), vector=True)),
          color_store.inputs["Value"])
    align = nodes.new("FunctionNodeAlignRotationToVector")
    align.axis = "Z"
    _link(g, to_cam, align.inputs["Vector"])

    # Half-size r / sqrt(1 - min(r/D, 0.99)^2).
    r = _named(g, "gtex_radius", "FLOAT")
    dist = _math(g, "LENGTH", to_cam, vector=True)
    ratio = _math(g, "MINIMUM", _math(g, "DIVIDE", r, _math(g, "MAXIMUM", dist, 1e-12)), 0.99)
    half = _math(g, "DIVIDE", r, _math(g, "SQRT", _math(g, "SUBTRACT", 1.0, _math(g, "MULTIPLY", ratio, ratio))))
    # Margin for the EWA kernel, whose linearised footprint can reach slightly past the exact outline.
    half = _math(g, "MULTIPLY", half, QUAD_MARGIN)

    quad = nodes.new("GeometryNodeMeshGrid")
    quad.inputs["Size X"].default_value = 2.0
    quad.inputs["Size Y"].default_value = 2.0
    quad.inputs["Vertices X"].default_value = 2
    quad.inputs["Vertices Y"].default_value = 2

    inst = nodes.new("GeometryNodeInstanceOnPoints")
    _link(g, color_store.outputs["Geometry"], inst.inputs["Points"])
    _link(g, quad.outputs["Mesh"], inst.inputs["Instance"])
    _link(g, align.outputs["Rotation"], inst.inputs["Rotation"])
    _link(g, half, inst.inputs["Scale"])

    real = nodes.new("GeometryNodeRealizeInstances")
    _link(g, inst.outputs["Instances"], real.inputs["Geometry"])

    # Sort faces by camera-space z of their splat's centre, ascending: farthest (most negative) first.
    inv = nodes.new("FunctionNodeInvertMatrix")
    _link(g, info.outputs["Transform"], inv.inputs["Matrix"])
    tp = nodes.new("FunctionNodeTransformPoint")
    _link(g, _named(g, "gtex_mean"), tp.inputs["Vector"])
    _link(g, inv.outputs["Matrix"], tp.inputs["Transform"])
    sep = nodes.new("ShaderNodeSeparateXYZ")
    _link(g, tp.outputs["Vector"], sep.inputs[0])
    sort = nodes.new("GeometryNodeSortElements")
    sort.domain = "FACE"
    _link(g, real.outputs["Geometry"], sort.inputs["Geometry"])
    _link(g, sep.outputs["Z"], sort.inputs["Sort Weight"])

    setmat = nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = splat_material(kernel)
    _link(g, sort.outputs["Geometry"], setmat.inputs["Geometry"])
    _link(g, setmat.outputs["Geometry"], gout.inputs[0])
    return g


# ---------------------------------------------------------------- material


def _attr(tree, name):
    n = tree.nodes.new("ShaderNodeAttribute")
    n.attribute_type = "GEOMETRY"
    n.attribute_name = name
    return n


def _matvec(tree, diag, off, v):
    """A·v for the symmetric A with diagonal ``diag`` (xx, yy, zz) and off-diagonal ``off`` (xy, xz, yz)."""
    sv = tree.nodes.new("ShaderNodeSeparateXYZ")
    _link(tree, v, sv.inputs[0])
    so = tree.nodes.new("ShaderNodeSeparateXYZ")
    _link(tree, off, so.inputs[0])
    x, y, z = sv.outputs
    xy, xz, yz = so.outputs
    m = lambda a, b: _math(tree, "MULTIPLY", a, b)  # noqa: E731
    s = lambda a, b: _math(tree, "ADD", a, b)  # noqa: E731
    comb = tree.nodes.new("ShaderNodeCombineXYZ")
    _link(tree, s(m(xy, y), m(xz, z)), comb.inputs[0])
    _link(tree, s(m(xy, x), m(yz, z)), comb.inputs[1])
    _link(tree, s(m(xz, x), m(yz, y)), comb.inputs[2])
    return _math(tree, "ADD", _math(tree, "MULTIPLY", diag, v, vector=True), comb.outputs[0], vector=True)


def _ewa_m2(t):
    """m² of the EWA splat at this shading point, in normalised camera coordinates (u, v) = (x, y)/(−z) of
    Blender's camera frame: δ = (u, v)(P) − (u, v)(mean), cov2d = J Σc Jᵀ with Σc = L Σ Lᵀ (L the linear part
    of object → camera) and J the Jacobian of (u, v) at the mean; no Jacobian clamp, no dilation."""
    mean = _attr(t, "gtex_mean").outputs["Vector"]
    cdiag = _attr(t, "gtex_cov_diag").outputs["Vector"]
    coff = _attr(t, "gtex_cov_off").outputs["Vector"]
    geo = t.nodes.new("ShaderNodeNewGeometry")

    def vt(v, vector_type, src, dst):
        n = t.nodes.new("ShaderNodeVectorTransform")
        n.vector_type, n.convert_from, n.convert_to = vector_type, src, dst
        _link(t, v, n.inputs[0])
        return n.outputs[0]

    def sep(v):
        n = t.nodes.new("ShaderNodeSeparateXYZ")
        _link(t, v, n.inputs[0])
        return n.outputs

    def comb(x, y, z):
        n = t.nodes.new("ShaderNodeCombineXYZ")
        for i, c in enumerate((x, y, z)):
            if isinstance(c, (int, float)):
                n.inputs[i].default_value = c
            else:
                _link(t, c, n.inputs[i])
        return n.outputs[0]

    m = lambda a, b: _math(t, "MULTIPLY", a, b)  # noqa: E731
    add = lambda a, b: _math(t, "ADD", a, b)  # noqa: E731
    sub = lambda a, b: _math(t, "SUBTRACT", a, b)  # noqa: E731
    div = lambda a, b: _math(t, "DIVIDE", a, b)  # noqa: E731
    vadd = lambda a, b: _math(t, "ADD", a, b, vector=True)  # noqa: E731
    vscale = lambda v, f: _math(t, "MULTIPLY", v, comb(f, f, f), vector=True)  # noqa: E731
    dot = lambda a, b: _math(t, "DOT_PRODUCT", a, b, vector=True)  # noqa: E731

    pc = sep(vt(geo.outputs["Position"], "POINT", "WORLD", "CAMERA"))
    mc_v = vt(mean, "POINT", "OBJECT", "CAMERA")
    mx, my, mz = sep(mc_v)
    # Normalised coordinates of the shading point and of the mean (Blender camera looks down −Z).
    up_, vp_ = div(pc[0], m(pc[2], -1.0)), div(pc[1], m(pc[2], -1.0))
    um, vm = div(mx, m(mz, -1.0)), div(my, m(mz, -1.0))
    du, dv = sub(up_, um), sub(vp_, vm)
    # Σ's columns in object space, then Σc = L Σ Lᵀ (Σc column i = L · row i of L Σ).
    dx, dy, dz = sep(cdiag)
    oxy, oxz, oyz = sep(coff)
    cols = [comb(dx, oxy, oxz), comb(oxy, dy, oyz), comb(oxz, oyz, dz)]
    lc = [sep(vt(c, "VECTOR", "OBJECT", "CAMERA")) for c in cols]
    rows = [comb(lc[0][i], lc[1][i], lc[2][i]) for i in range(3)]
    sc = [vt(r, "VECTOR", "OBJECT", "CAMERA") for r in rows]  # columns of Σc
    # J rows: j1 = (−1/z, 0, x/z²), j2 = (0, −1/z, y/z²).
    inv_z = div(-1.0, mz)
    z2 = m(mz, mz)
    j1x, j1z = inv_z, div(mx, z2)
    j2y, j2z = inv_z, div(my, z2)
    s_j1 = vadd(vscale(sc[0], j1x), vscale(sc[2], j1z))
    s_j2 = vadd(vscale(sc[1], j2y), vscale(sc[2], j2z))
    j1 = comb(j1x, 0.0, j1z)
    j2 = comb(0.0, j2y, j2z)
    a, b, c = dot(j1, s_j1), dot(j1, s_j2), dot(j2, s_j2)
    det = _math(t, "MAXIMUM", sub(m(a, c), m(b, b)), 1e-30)
    num = add(sub(m(c, m(du, du)), m(2.0, m(b, m(du, dv)))), m(a, m(dv, dv)))
    return _math(t, "MAXIMUM", div(num, det), 0.0)


def _ray_m2(t):
    mean = _attr(t, "gtex_mean").outputs["Vector"]
    diag = _attr(t, "gtex_icov_diag").outputs["Vector"]
    off = _attr(t, "gtex_icov_off").outputs["Vector"]
    tc = t.nodes.new("ShaderNodeTexCoord")
    geo = t.nodes.new("ShaderNodeNewGeometry")
    vt = t.nodes.new("ShaderNodeVectorTransform")
    vt.vector_type = "VECTOR"
    vt.convert_from = "WORLD"
    vt.convert_to = "OBJECT"
    _link(t, geo.outputs["Incoming"], vt.inputs[0])
    d = vt.outputs[0]
    q = _math(t, "SUBTRACT", tc.outputs["Object"], mean, vector=True)
    aq = _matvec(t, diag, off, q)
    ad = _matvec(t, diag, off, d)
    qaq = _math(t, "DOT_PRODUCT", q, aq, vector=True)
    daq = _math(t, "DOT_PRODUCT", d, aq, vector=True)
    dad = _math(t, "MAXIMUM", _math(t, "DOT_PRODUCT", d, ad, vector=True), 1e-30)
    return _math(t, "MAXIMUM", _math(t, "SUBTRACT", qaq, _math(t, "DIVIDE", _math(t, "MULTIPLY", daq, daq), dad)), 0.0)


def splat_material(kernel="EWA"):
    name = f"{MATERIAL_NAME} ({kernel.lower()})"
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(name)
    t = ensure_node_tree(mat)
    t.nodes.clear()
    out = t.nodes.new("ShaderNodeOutputMaterial")
    color = _attr(t, "gtex_color").outputs["Vector"]
    opac = _attr(t, "gtex_opacity").outputs["Fac"]
    m2 = _ewa_m2(t) if kernel == "EWA" else _ray_m2(t)
    alpha = _math(t, "MINIMUM", _math(t, "MULTIPLY", opac, _math(t, "EXPONENT", _math(t, "MULTIPLY", m2, -0.5))), cv.ALPHA_MAX)
    keep = _math(t, "GREATER_THAN", alpha, cv.ALPHA_MIN - 1e-7)
    alpha = _math(t, "MULTIPLY", alpha, keep)

    emit = t.nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    _link(t, color, emit.inputs["Color"])
    transp = t.nodes.new("ShaderNodeBsdfTransparent")
    transp.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    mix = t.nodes.new("ShaderNodeMixShader")
    _link(t, alpha, mix.inputs["Fac"])
    _link(t, transp.outputs[0], mix.inputs[1])
    _link(t, emit.outputs[0], mix.inputs[2])
    _link(t, mix.outputs[0], out.inputs["Surface"])

    if hasattr(mat, "surface_render_method"):
        mat.surface_render_method = "BLENDED"
    if hasattr(mat, "blend_method"):
        try:
            mat.blend_method = "BLEND"
        except TypeError:
            pass
    if hasattr(mat, "use_transparency_overlap"):
        mat.use_transparency_overlap = True
    mat.use_backface_culling = False
    if hasattr(mat, "use_backface_culling_shadow"):
        mat.use_backface_culling_shadow = False
    return mat


# ---------------------------------------------------------------- object and scene


def add_splat_modifier(obj, kernel="EWA"):
    mod = obj.modifiers.get(MODIFIER_NAME) or obj.modifiers.new(MODIFIER_NAME, "NODES")
    set_kernel(obj, kernel)
    return mod


def set_kernel(obj, kernel):
    """Switch a splat object's material between the RAY and EWA kernels (its modifier's node tree)."""
    mod = obj.modifiers[MODIFIER_NAME]
    mod.node_group = splat_node_group(kernel)
    mat = splat_material(kernel)
    obj.data.materials.clear()
    obj.data.materials.append(mat)
    obj.update_tag()


def configure_scene(scene, width=None, height=None):
    """EEVEE settings under which a splat render matches ``gtex render --dilation 0``: 1 sample, pixel filter
    ≈ 0, view transform Raw, black world, no film transparency, no motion blur; float EXR output."""
    scene.render.engine = eevee_engine_id()
    if width:
        scene.render.resolution_x = width
    if height:
        scene.render.resolution_y = height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.render.filter_size = 0.0
    scene.render.film_transparent = False
    scene.render.use_motion_blur = False
    ee = scene.eevee
    ee.taa_render_samples = 1
    for prop, value in (("use_gtao", False), ("use_bloom", False), ("use_ssr", False), ("use_raytracing", False),
                        ("use_shadows", False), ("use_volumetric_shadows", False)):
        if hasattr(ee, prop):
            setattr(ee, prop, value)
    vs = scene.view_settings
    vs.view_transform = "Raw"
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    vs.use_curve_mapping = False
    if scene.world is None:
        scene.world = bpy.data.worlds.new("gtex black")
    w = scene.world
    bg = next((n for n in ensure_node_tree(w).nodes if n.type == "BACKGROUND"), None)
    if bg is not None:
        bg.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        bg.inputs["Strength"].default_value = 0.0
    img = scene.render.image_settings
    img.file_format = "OPEN_EXR"
    img.color_depth = "32"
    img.color_mode = "RGB"
    img.exr_codec = "ZIP"
