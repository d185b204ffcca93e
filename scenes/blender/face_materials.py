"""Procedural Cycles materials for the face: skin (with lips, brows, nostrils), eyes, teeth.

The skin's texture is driven by the point attribute ``rest_mm`` (the undeformed vertex
position in head-frame mm), not by object coordinates, so the pattern sticks to the skin
while the rig deforms it: what a point tracker follows is a material point. Colour
masks are point attributes too (``mask_lip``, ``mask_brow``, ``mask_nostril``,
``mask_blush``). Multi-scale noise and Voronoi give blotches, freckles and pores in the
albedo itself (bump alone would vanish under flat light), so Lucas-Kanade has texture
to lock onto everywhere on the face.

Speed: the skin shader dominates the path tracer's cost. Most of the face lies outside
the lips, brows and hair, where their noise layers are mixed in with factor 0 and change
nothing, so the material holds three Principled BSDFs joined by Mix Shaders whose factors are
exactly 0 or 1: a plain-skin BSDF (the same inputs the full graph yields where those
masks are 0), a hair-only one (where the lip and brow masks are 0) and the full one,
chosen by conservative zone tests. Cycles' SVM compiler skips the nodes only one branch
uses, so the feature layers are evaluated only inside their zones; the rendered image is
bit-identical to the single full graph.
"""

from __future__ import annotations


def _nodes(mat):
    if mat.node_tree is None:  # Blender < 5 creates materials without nodes
        mat.use_nodes = True
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    return nt, nt.nodes, nt.links


def _principled_material(name: str):
    """A new material whose emptied node tree holds a Principled BSDF wired to the output.

    Returns (material, nodes, links, bsdf)."""
    import bpy

    mat = bpy.data.materials.new(name)
    _, nodes, links = _nodes(mat)
    out = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat, nodes, links, bsdf


def _attr(nodes, name, kind="GEOMETRY"):
    a = nodes.new("ShaderNodeAttribute")
    a.attribute_type = kind
    a.attribute_name = name
    return a


def _mix(nodes, links, fac, a, b, blend="MIX"):
    """Colour mix node: returns its output socket."""
    m = nodes.new("ShaderNodeMix")
    m.data_type = "RGBA"
    m.blend_type = blend
    if isinstance(fac, float):
        m.inputs["Factor"].default_value = fac
    else:
        links.new(fac, m.inputs["Factor"])
    for sock, val in ((m.inputs[6], a), (m.inputs[7], b)):
        if isinstance(val, tuple):
            sock.default_value = val
        else:
            links.new(val, sock)
    return m.outputs[2]


def _math(nodes, links, op, a, b=None, clamp=False):
    m = nodes.new("ShaderNodeMath")
    m.operation = op
    m.use_clamp = clamp
    for sock, val in ((m.inputs[0], a), (m.inputs[1], b)):
        if val is None:
            continue
        if isinstance(val, (int, float)):
            sock.default_value = float(val)
        else:
            links.new(val, sock)
    return m.outputs[0]


def _noise(nodes, links, vec, scale, detail=4.0, rough=0.55, kind="fac"):
    n = nodes.new("ShaderNodeTexNoise")
    n.inputs["Scale"].default_value = scale
    n.inputs["Detail"].default_value = detail
    n.inputs["Roughness"].default_value = rough
    links.new(vec, n.inputs["Vector"])
    return n.outputs["Fac"] if kind == "fac" else n.outputs["Color"]


def _ramp(nodes, links, fac, stops):
    r = nodes.new("ShaderNodeValToRGB")
    el = r.color_ramp.elements
    el[0].position, el[0].color = stops[0]
    el[1].position, el[1].color = stops[-1]
    for pos, col in stops[1:-1]:
        e = el.new(pos)
        e.color = col
    links.new(fac, r.inputs["Fac"])
    return r.outputs["Color"]


def _map(nodes, links, value, lo, hi):
    """Smoothstep of value from lo (0) to hi (1), clamped."""
    m = nodes.new("ShaderNodeMapRange")
    m.interpolation_type = "SMOOTHSTEP"
    m.clamp = True
    m.inputs["From Min"].default_value = lo
    m.inputs["From Max"].default_value = hi
    links.new(value, m.inputs["Value"])
    return m.outputs["Result"]


def _brow_arch(nodes, links, rest, drop_mm: float = 0.0):
    """The eyebrow arch shared by ``_brow_band`` and ``_brow_zone``: the rest position's
    XYZ split, |x|, the distance from the arch y = 19.5 - drop_mm - 0.0125 (|x| - 30)^2 and
    the band's half-width before its wobble (4.5 mm medially, tapering by 0.065 per mm)."""
    sep = nodes.new("ShaderNodeSeparateXYZ")
    links.new(rest, sep.inputs["Vector"])
    ax = _math(nodes, links, "ABSOLUTE", sep.outputs["X"])
    dx = _math(nodes, links, "SUBTRACT", ax, 30.0)
    yc = _math(nodes, links, "SUBTRACT", 19.5 - drop_mm, _math(nodes, links, "MULTIPLY",
                                                      _math(nodes, links, "MULTIPLY", dx, dx), 0.0125))
    dist = _math(nodes, links, "ABSOLUTE", _math(nodes, links, "SUBTRACT", sep.outputs["Y"], yc))
    half0 = _math(nodes, links, "SUBTRACT", 4.5 + 0.065 * 12.0, _math(nodes, links, "MULTIPLY", ax, 0.065))
    return sep, ax, dist, half0


def _brow_band(nodes, links, rest, noise_vec=None, drop_mm: float = 0.0):
    """Eyebrow mask computed per shading point from the rest position (mm), so its edge is
    smooth whatever the mesh density: an arch y = 19.5 - 0.0125 (|x| - 30)^2, 4.5 mm half-width
    medially tapering to 2.2 mm at the tail, for 10 < |x| < 51 on the front of the head.
    ``noise_vec``: where the edge's wobble noise reads (default ``rest``; the seed's offset)."""
    sep, ax, dist, half = _brow_arch(nodes, links, rest, drop_mm)
    # a ragged edge: the band's half-width wobbles with fine noise (hairs)
    wob = _noise(nodes, links, rest if noise_vec is None else noise_vec, 3.0, 2.0, 0.6)
    half = _math(nodes, links, "ADD", half, _math(nodes, links, "MULTIPLY",
                                                  _math(nodes, links, "SUBTRACT", wob, 0.5), 2.4))
    band = _map(nodes, links, _math(nodes, links, "SUBTRACT", half, dist), -0.1, 1.3)
    lat = _math(nodes, links, "MULTIPLY", _map(nodes, links, ax, 9.0, 14.0),
                _map(nodes, links, _math(nodes, links, "SUBTRACT", 52.0, ax), 0.0, 5.0))
    front = _map(nodes, links, sep.outputs["Z"], -2.0, 2.0)
    return _math(nodes, links, "MULTIPLY", _math(nodes, links, "MULTIPLY", band, lat), front)


def texture_offset_mm(seed) -> tuple[float, float, float] | None:
    """The skin texture's noise offset (mm) for ``seed``: ``None`` -> no offset (the default)."""
    if seed is None:
        return None
    import numpy as np

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED5C1]))
    return tuple(float(v) for v in rng.uniform(-400.0, 400.0, 3))


def skin_material(name: str = "face_skin", tone=(0.60, 0.42, 0.33), features: bool = True,
                  seed: int | None = None, hair_rgb=None, lips_rgb=None, freckles: float = 0.5,
                  brow_strength: float = 1.0, brow_drop_mm: float = 0.0):
    """Skin + lips + brows + nostrils + hair, all on one mesh via point-attribute masks.

    ``features=False`` (an imported face): no analytic brows; masks that the mesh lacks read 0.
    ``seed``: ``None`` gives the default texture; an int shifts every noise / Voronoi pattern
    (blotches, freckles, pores, lip and hair streaks) by a seed-drawn offset in ``rest_mm``
    space, so each seed is a different skin with the same statistics. The feature masks (lips,
    brow band, hair line, ...) are never shifted (only the brow edge's fine wobble is).
    ``hair_rgb``: (dark, light) linear RGB strands of hair and brows (default dark brown);
    ``lips_rgb``: (dark, light) lip colours (default: a red); ``freckles``: 0..1 density
    (0.5: the default); ``brow_strength``: scales the brows' cover (1: the default);
    ``brow_drop_mm``: the painted brows this much lower on the skin (0: the default, the
    brow landmarks along the brows' middle; ``BROW_UPPER_EDGE_DROP_MM``: along their upper
    edge, as iBUG annotates them).
    """

    mat, nodes, links, bsdf = _principled_material(name)
    rest_mask = _attr(nodes, "rest_mm").outputs["Vector"]
    rest = rest_mask  # the position the noise patterns read
    offset = texture_offset_mm(seed)
    if offset is not None:
        add = nodes.new("ShaderNodeVectorMath")
        add.operation = "ADD"
        add.name = add.label = "seed_offset"
        links.new(rest_mask, add.inputs[0])
        add.inputs[1].default_value = offset
        rest = add.outputs["Vector"]

    # skin albedo: large blotches, mid mottling, fine freckles and pores (scales are 1/mm)
    big = _noise(nodes, links, rest, 0.045, 3.0, 0.5)
    mid = _noise(nodes, links, rest, 0.22, 4.0, 0.6)
    fine = _noise(nodes, links, rest, 1.1, 2.0, 0.5)
    vor = nodes.new("ShaderNodeTexVoronoi")
    vor.inputs["Scale"].default_value = 0.55
    links.new(rest, vor.inputs["Vector"])
    spots = _math(nodes, links, "LESS_THAN", vor.outputs["Distance"], 0.32 * freckles)
    r, g, b = tone
    base = _ramp(nodes, links, big, [(0.3, (r * 0.88, g * 0.84, b * 0.86, 1)),
                                     (0.7, (r * 1.05, g * 1.02, b * 1.0, 1))])
    mottled = _mix(nodes, links, _math(nodes, links, "MULTIPLY", mid, 0.8), base,
                   (r * 0.78, g * 0.62, b * 0.56, 1.0), "MULTIPLY")
    speck = _mix(nodes, links, _math(nodes, links, "MULTIPLY", fine, 0.6), mottled,
                 (r * 0.9, g * 0.8, b * 0.78, 1.0), "MULTIPLY")
    freckled = _mix(nodes, links, _math(nodes, links, "MULTIPLY", spots, min(1.0, freckles)), speck,
                    (r * 0.55, g * 0.38, b * 0.30, 1.0))
    blush = _attr(nodes, "mask_blush").outputs["Fac"]
    skin_col = _mix(nodes, links, _math(nodes, links, "MULTIPLY", blush, 0.18), freckled,
                    (0.85, 0.42, 0.40, 1.0))
    # lips
    lipm = _attr(nodes, "mask_lip").outputs["Fac"]
    lip_n = _noise(nodes, links, rest, 0.9, 3.0, 0.6)
    lip_lo, lip_hi = lips_rgb if lips_rgb is not None else ((0.30, 0.075, 0.07), (0.42, 0.13, 0.12))
    lip_col = _ramp(nodes, links, lip_n, [(0.3, (*lip_lo, 1)), (0.7, (*lip_hi, 1))])
    col = _mix(nodes, links, lipm, skin_col, lip_col)
    # brows: streaky hair along x
    browm = (_brow_band(nodes, links, rest_mask, rest, brow_drop_mm) if features
             else _attr(nodes, "mask_brow").outputs["Fac"])
    mapn = nodes.new("ShaderNodeMapping")
    mapn.inputs["Scale"].default_value = (0.5, 2.6, 1.0)
    links.new(rest, mapn.inputs["Vector"])
    hair = _noise(nodes, links, mapn.outputs["Vector"], 2.0, 2.0, 0.6)
    h_dark, h_light = hair_rgb if hair_rgb is not None else ((0.018, 0.012, 0.008), (0.075, 0.048, 0.03))
    b_dark, b_light = (((0.015, 0.009, 0.006), (0.06, 0.036, 0.022)) if hair_rgb is None
                       else (tuple(0.8 * c for c in h_dark), tuple(0.8 * c for c in h_light)))
    hairc = _ramp(nodes, links, hair, [(0.35, (*b_dark, 1)), (0.65, (*b_light, 1))])
    density = _math(nodes, links, "ADD", 0.72, _math(nodes, links, "MULTIPLY", hair, 0.5), clamp=True)
    if brow_strength != 1.0:
        density = _math(nodes, links, "MULTIPLY", density, brow_strength, clamp=True)
    browf = _math(nodes, links, "MULTIPLY", browm, density, clamp=True)
    col = _mix(nodes, links, browf, col, hairc)
    hairm = _attr(nodes, "mask_hair").outputs["Fac"]
    hmap = nodes.new("ShaderNodeMapping")
    hmap.inputs["Scale"].default_value = (1.6, 1.6, 0.4)
    links.new(rest, hmap.inputs["Vector"])
    strands = _noise(nodes, links, hmap.outputs["Vector"], 1.2, 3.0, 0.7)
    hcol = _ramp(nodes, links, strands, [(0.3, (*h_dark, 1)), (0.7, (*h_light, 1))])
    col = _mix(nodes, links, hairm, col, hcol)
    col = _lash_nostril(nodes, links, col)
    links.new(col, bsdf.inputs["Base Color"])
    # roughness: lips glossier, brows matte
    rough = _math(nodes, links, "ADD", SKIN_ROUGHNESS, _math(nodes, links, "MULTIPLY", lipm, -0.05))
    rough = _math(nodes, links, "ADD", rough, _math(nodes, links, "MULTIPLY", browm, 0.3))
    links.new(_math(nodes, links, "ADD", rough, _math(nodes, links, "MULTIPLY", hairm, 0.25)),
              bsdf.inputs["Roughness"])
    # pores as bump
    pores = nodes.new("ShaderNodeTexVoronoi")
    pores.inputs["Scale"].default_value = 2.5
    links.new(rest, pores.inputs["Vector"])
    bump = nodes.new("ShaderNodeBump")
    bump.inputs["Strength"].default_value = 0.25
    bump.inputs["Distance"].default_value = 0.0003
    links.new(pores.outputs["Distance"], bump.inputs["Height"])
    links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    if "Specular IOR Level" in bsdf.inputs:
        bsdf.inputs["Specular IOR Level"].default_value = SKIN_SPECULAR

    # fast paths (see the module docstring). Where the lip, brow and hair masks are all 0 the
    # mixes above return their first input unchanged and the roughness sums to SKIN_ROUGHNESS:
    # the plain BSDF gets exactly the full graph's inputs there. Where only the hair mask can be
    # non-zero (the hair covers much of the head) the hair BSDF does, without the lip and brow
    # layers. Zone factors are exactly 0 or 1, so each point gets one of the three BSDFs.
    def principled(name, color, roughness):
        b = nodes.new("ShaderNodeBsdfPrincipled")
        b.name = b.label = name
        links.new(color, b.inputs["Base Color"])
        if isinstance(roughness, float):
            b.inputs["Roughness"].default_value = roughness
        else:
            links.new(roughness, b.inputs["Roughness"])
        links.new(bump.outputs["Normal"], b.inputs["Normal"])
        if "Specular IOR Level" in b.inputs:
            b.inputs["Specular IOR Level"].default_value = SKIN_SPECULAR
        return b

    plain = principled("skin_plain", _lash_nostril(nodes, links, skin_col), SKIN_ROUGHNESS)
    hair_only = principled("skin_hair", _lash_nostril(nodes, links, _mix(nodes, links, hairm, skin_col, hcol)),
                           _math(nodes, links, "ADD", SKIN_ROUGHNESS,
                                 _math(nodes, links, "MULTIPLY", hairm, 0.25)))
    brow_zone = (_brow_zone(nodes, links, rest_mask, brow_drop_mm) if features
                 else _nonzero(nodes, links, browm))
    lip_or_brow = _math(nodes, links, "MAXIMUM", _nonzero(nodes, links, lipm), brow_zone)
    any_zone = _math(nodes, links, "MAXIMUM", _nonzero(nodes, links, hairm), lip_or_brow)
    features_mix = nodes.new("ShaderNodeMixShader")
    features_mix.name = features_mix.label = "skin_zone_lip_brow"
    links.new(lip_or_brow, features_mix.inputs[0])
    links.new(hair_only.outputs["BSDF"], features_mix.inputs[1])  # factor 0: hair at most
    links.new(bsdf.outputs["BSDF"], features_mix.inputs[2])  # factor 1: everything
    mixs = nodes.new("ShaderNodeMixShader")
    mixs.name = mixs.label = "skin_zone"
    links.new(any_zone, mixs.inputs[0])
    links.new(plain.outputs["BSDF"], mixs.inputs[1])  # factor 0: plain skin
    links.new(features_mix.outputs["Shader"], mixs.inputs[2])  # factor 1: lips, brows, hair
    out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
    links.new(mixs.outputs["Shader"], out.inputs["Surface"])
    return mat


SKIN_ROUGHNESS = 0.52
#: brows painted this much lower put the brow landmarks on their upper edge (iBUG)
BROW_UPPER_EDGE_DROP_MM = 3.5
SKIN_SPECULAR = 0.35


def _lash_nostril(nodes, links, col):
    """The lash line and nostrils over ``col`` (cheap, everywhere on the skin)."""
    lash = _attr(nodes, "mask_lash").outputs["Fac"]
    col = _mix(nodes, links, lash, col, (0.02, 0.012, 0.01, 1.0))
    nost = _attr(nodes, "mask_nostril").outputs["Fac"]
    return _mix(nodes, links, _math(nodes, links, "MULTIPLY", nost, 0.8, clamp=True), col,
                (0.12, 0.05, 0.04, 1.0))


def _nonzero(nodes, links, value):
    """1.0 where ``value`` != 0, else 0.0."""
    return _math(nodes, links, "GREATER_THAN", _math(nodes, links, "ABSOLUTE", value), 0.0)


def _brow_zone(nodes, links, rest, drop_mm: float = 0.0):
    """1.0 on a superset of where ``_brow_band`` can be non-zero, else 0.0 (no noise read).

    The band is 0 unless ``half - dist > -0.1`` with ``half = half0 + 2.4 (wob - 0.5)`` and the
    noise ``wob`` within [-0.02, 1.02], i.e. unless ``half0 - dist > -1.35``; this tests
    ``> -3``. Likewise 9 < |x| < 52 and z > -2 are widened by 0.5 mm."""
    sep, ax, dist, half0 = _brow_arch(nodes, links, rest, drop_mm)
    near = _math(nodes, links, "GREATER_THAN", _math(nodes, links, "SUBTRACT", half0, dist), -3.0)
    lat = _math(nodes, links, "MULTIPLY", _math(nodes, links, "GREATER_THAN", ax, 8.5),
                _math(nodes, links, "LESS_THAN", ax, 52.5))
    front = _math(nodes, links, "GREATER_THAN", sep.outputs["Z"], -2.5)
    return _math(nodes, links, "MULTIPLY", _math(nodes, links, "MULTIPLY", near, lat), front)


def eye_material(name: str = "face_eye", iris_radius_m=0.0058, pupil_radius_m=0.0022,
                 iris=(0.22, 0.36, 0.48)):
    """Sclera / iris / pupil by distance from the eyeball's forward axis (object -Y)."""
    import bpy

    if name in bpy.data.materials:
        return bpy.data.materials[name]
    mat, nodes, links, bsdf = _principled_material(name)
    tc = nodes.new("ShaderNodeTexCoord")
    sep = nodes.new("ShaderNodeSeparateXYZ")
    links.new(tc.outputs["Object"], sep.inputs["Vector"])
    # the eyeball mesh is built around its centre with its pole towards -Y (the face's front)
    rx = _math(nodes, links, "MULTIPLY", sep.outputs["X"], sep.outputs["X"])
    rz = _math(nodes, links, "MULTIPLY", sep.outputs["Z"], sep.outputs["Z"])
    rad = _math(nodes, links, "SQRT", _math(nodes, links, "ADD", rx, rz))
    front = _math(nodes, links, "LESS_THAN", sep.outputs["Y"], 0.0)
    # local coordinates are relative to the object origin: the eye objects keep their origin at
    # the head frame origin, so subtract the eye centre x via the mesh's own bounds
    in_iris = _math(nodes, links, "MULTIPLY", _math(nodes, links, "LESS_THAN", rad, iris_radius_m), front)
    in_pupil = _math(nodes, links, "MULTIPLY", _math(nodes, links, "LESS_THAN", rad, pupil_radius_m), front)
    veins = _noise(nodes, links, tc.outputs["Object"], 900.0, 3.0, 0.6)
    sclera = _ramp(nodes, links, veins, [(0.45, (0.86, 0.84, 0.80, 1)), (0.75, (0.80, 0.62, 0.60, 1))])
    stripes = nodes.new("ShaderNodeTexWave")
    stripes.wave_type = "RINGS"
    stripes.inputs["Scale"].default_value = 2500.0
    stripes.inputs["Distortion"].default_value = 3.0
    links.new(tc.outputs["Object"], stripes.inputs["Vector"])
    ir, ig, ib = iris
    iris_col = _ramp(nodes, links, stripes.outputs["Fac"],
                     [(0.2, (ir * 0.5, ig * 0.5, ib * 0.5, 1)), (0.8, (ir * 1.3, ig * 1.2, ib * 1.1, 1))])
    limbal = _math(nodes, links, "MULTIPLY", _math(nodes, links, "GREATER_THAN", rad, iris_radius_m * 0.85),
                   in_iris)
    iris_col = _mix(nodes, links, _math(nodes, links, "MULTIPLY", limbal, 0.6), iris_col, (0.03, 0.03, 0.04, 1))
    col = _mix(nodes, links, in_iris, sclera, iris_col)
    col = _mix(nodes, links, in_pupil, col, (0.01, 0.01, 0.012, 1.0))
    links.new(col, bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.08
    if "Coat Weight" in bsdf.inputs:
        bsdf.inputs["Coat Weight"].default_value = 0.5
    return mat


def teeth_material(name: str = "face_teeth"):

    mat, nodes, links, bsdf = _principled_material(name)
    tc = nodes.new("ShaderNodeTexCoord")
    sep = nodes.new("ShaderNodeSeparateXYZ")
    links.new(tc.outputs["Object"], sep.inputs["Vector"])
    wave = nodes.new("ShaderNodeTexWave")
    wave.wave_type = "BANDS"
    wave.bands_direction = "X"
    wave.inputs["Scale"].default_value = 14.0
    links.new(tc.outputs["Object"], wave.inputs["Vector"])
    col = _ramp(nodes, links, wave.outputs["Fac"], [(0.0, (0.45, 0.40, 0.33, 1)), (0.12, (0.88, 0.85, 0.76, 1)),
                                                    (1.0, (0.90, 0.87, 0.78, 1))])
    links.new(col, bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.3
    return mat


def mouth_material(name: str = "face_mouth"):

    mat, nodes, links, bsdf = _principled_material(name)
    bsdf.inputs["Base Color"].default_value = (0.16, 0.04, 0.04, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.6
    return mat


def image_material(name: str, image):
    """Image-textured material on the mesh's active UV map (bring-your-own-face)."""

    mat, nodes, links, bsdf = _principled_material(name)
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    uv = nodes.new("ShaderNodeUVMap")
    links.new(uv.outputs["UV"], tex.inputs["Vector"])
    links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.5
    return mat


# --------------------------------------------------------------------------- bump variants

SKIN_BUMP_MODES = ("finite", "analytic", "none")


def _vmath(nodes, links, op, a, b=None, scale=None):
    n = nodes.new("ShaderNodeVectorMath")
    n.operation = op
    for sock, val in ((n.inputs[0], a), (n.inputs[1], b)):
        if val is None:
            continue
        if isinstance(val, tuple):
            sock.default_value = val
        else:
            links.new(val, sock)
    if scale is not None:
        if isinstance(scale, (int, float)):
            n.inputs["Scale"].default_value = float(scale)
        else:
            links.new(scale, n.inputs["Scale"])
    return n.outputs["Value"] if op in ("DOT_PRODUCT", "LENGTH", "DISTANCE") else n.outputs["Vector"]


def _analytic_bump(nodes, links, bump):
    """The Bump node's normal for a Voronoi-F1-distance height, from one Voronoi evaluation.

    The F1 distance's gradient is the unit vector from the nearest feature point (the node's
    Position output), times the Voronoi scale, in ``rest_mm`` units; the rest frame maps to the
    skin's object frame by a fixed axis swap (x, y, z mm -> X, -Z, Y m: face_rig), and a Vector
    Transform takes it to the world. Cycles' Bump node computes ``normalize(N - distance g_t)``
    (``g_t``: the height gradient in the tangent plane) by finite differences over 0.1 pixel and
    blends it with N by Strength; this is the same formula with the exact gradient, and the
    height's two extra Voronoi evaluations (the finite differences) are gone."""
    height = bump.inputs["Height"].links[0].from_node
    if height.type != "TEX_VORONOI" or not height.inputs["Vector"].is_linked:
        return None
    vin = height.inputs["Vector"].links[0].from_socket
    scale = float(height.inputs["Scale"].default_value)
    dist = float(bump.inputs["Distance"].default_value)
    strength = float(bump.inputs["Strength"].default_value)
    u = _vmath(nodes, links, "NORMALIZE", _vmath(nodes, links, "SUBTRACT", vin, height.outputs["Position"]))
    sep = nodes.new("ShaderNodeSeparateXYZ")
    links.new(u, sep.inputs["Vector"])
    local = nodes.new("ShaderNodeCombineXYZ")  # gradient per m in the object frame
    links.new(sep.outputs["X"], local.inputs["X"])
    links.new(_math(nodes, links, "MULTIPLY", sep.outputs["Z"], -1.0), local.inputs["Y"])
    links.new(sep.outputs["Y"], local.inputs["Z"])
    to_world = nodes.new("ShaderNodeVectorTransform")
    to_world.vector_type = "VECTOR"
    to_world.convert_from, to_world.convert_to = "OBJECT", "WORLD"
    links.new(_vmath(nodes, links, "SCALE", local.outputs["Vector"], scale=scale * 1000.0), to_world.inputs[0])
    g = to_world.outputs["Vector"]
    n = nodes.new("ShaderNodeNewGeometry").outputs["Normal"]
    g_t = _vmath(nodes, links, "SUBTRACT", g,
                 _vmath(nodes, links, "SCALE", n, scale=_vmath(nodes, links, "DOT_PRODUCT", g, n)))
    bumped = _vmath(nodes, links, "NORMALIZE",
                    _vmath(nodes, links, "SUBTRACT", n, _vmath(nodes, links, "SCALE", g_t, scale=dist)))
    return _vmath(nodes, links, "NORMALIZE",
                  _vmath(nodes, links, "ADD", _vmath(nodes, links, "SCALE", bumped, scale=strength),
                         _vmath(nodes, links, "SCALE", n, scale=1.0 - strength)))


def set_skin_bump(mat, mode: str) -> int:
    """Re-wire the pore bump of a skin material: ``finite`` (the Bump node, the default),
    ``analytic`` (same formula, exact gradient, one Voronoi evaluation instead of three) or
    ``none`` (no bump). Returns how many BSDF normals were re-wired (0: nothing to do)."""
    if mode not in SKIN_BUMP_MODES:
        raise ValueError(f"bump mode: one of {SKIN_BUMP_MODES}, got {mode!r}")
    if mat is None or mat.node_tree is None:
        return 0
    nt = mat.node_tree
    bumps = [n for n in nt.nodes if n.type == "BUMP" and n.inputs["Height"].is_linked]
    n_done = 0
    for bump in bumps:
        targets = [lk.to_socket for lk in nt.links if lk.from_node == bump]
        if mode == "finite" or not targets:
            continue
        normal = _analytic_bump(nt.nodes, nt.links, bump) if mode == "analytic" else None
        if mode == "analytic" and normal is None:
            continue  # not a Voronoi height: keep the Bump node
        for sock in targets:
            for lk in list(sock.links):
                nt.links.remove(lk)
            if normal is not None:
                nt.links.new(normal, sock)
            n_done += 1
    return n_done
