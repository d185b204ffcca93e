"""The face rig shared by the built-in face and imported faces (runs under bpy).

Structure
---------
One armature object, ``rig.root``, whose matrix_world IS the head frame (Blender-style
axes: X subject's left, Y back of the head, Z up; metres; origin between the eyeball
centres). Every bone points along +Y with roll 0, so its rest axes equal the armature
axes and a pose channel means the same thing for every bone: ``location`` in metres
along X/Y/Z, ``rotation_euler[0]`` about X through the bone head (positive moves
points in front of the head downwards), and so on.

Bones (``.L``/``.R`` are the subject's sides)::

    head                      static deform bone: takes the weight nobody else takes
      jaw                     hinge near the ears (TMJ); opens by +X rotation, glides forward
        lip_lower             lower lip (rides on the jaw)
      lip_upper               upper lip
      lip_corner.L/R          mouth corners
      cheek.L/R, nose, nostril.L/R
      brow_inner/mid/outer.L/R   pivots deep behind the brow: a rotation slides the brow
                                  over the forehead; plus a sideways translation
      lid_upper.L/R, lid_lower.L/R   at the eyeball centres: they rotate about it, so the lids
                                  slide over the eyeball (dual-quaternion skinning keeps a
                                  partly weighted vertex on its sphere)

Weights are computed from the 68 iBUG landmarks (no painting): smooth compact bumps and
masks around each bone's landmarks, a mouth split curve from the inner lip landmarks
(the jaw takes everything below it), and for the lids a per-vertex closure angle: each
upper-lid vertex must rotate by the angle between its lid margin and the meeting line at
the same horizontal position, which the weight encodes exactly (see ``_dqs_weight``).

Controls: eight float custom properties on ``rig.root`` (``EXPRESSIONS``) in [0, 1].
Every animated pose channel has a driver (Blender's simple-expression evaluator, no
Python) summing one term per control, ``coef * ease(control)``. Each motion pairs a
primary component with an early ease (``a (2 - a)``) and a secondary one with a late ease
(``a^3``), so landmark paths are curved (like a hinge-then-glide jaw), and controls mix
additively per bone channel. The lids' closure from ``eyes_close``/``blink_*`` overrides
the other lid terms as it approaches 1, so a closed eye stays closed whatever else is on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from facemanifold.errors import InputError
from facemanifold.landmarks import EXPRESSIONS, IBUG68_INDICES, N_LANDMARKS

CONTROLS: tuple[str, ...] = EXPRESSIONS
SIDES = (("L", 1.0), ("R", -1.0))  # subject's left has x > 0
BONE_LEN_M = 0.01

# --------------------------------------------------------------------------- conversions

#: head frame (mm; x left, y up, z out of the face) from root-local (m; X left, Y back, Z up).
_HEAD_FROM_LOCAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]) * 1000.0


def head_mm_from_local_m(co_m: np.ndarray) -> np.ndarray:
    """(n, 3) root-local metres -> (n, 3) head frame mm: x_h = 1000 X, y_h = 1000 Z, z_h = -1000 Y."""
    return np.asarray(co_m, dtype=float) @ _HEAD_FROM_LOCAL.T


def local_m_from_head_mm(p_mm: np.ndarray) -> np.ndarray:
    """Inverse of ``head_mm_from_local_m``."""
    return np.asarray(p_mm, dtype=float) @ np.linalg.inv(_HEAD_FROM_LOCAL).T


# --------------------------------------------------------------------------- small math


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def bump(u2):
    """Compact smooth bump of a squared normalised distance: 1 at 0, 0 for u2 >= 1."""
    u2 = np.clip(u2, 0.0, 1.0)
    return (1.0 - u2) ** 2


def _dqs_weight(theta, full):
    """Weight w on a bone rotated by ``full`` (rest: identity bone) so that dual-quaternion
    blending rotates the vertex by ``theta`` about the same axis.

    DQS blends (1 - w) * 1 + w * q(full) and normalises, giving half-angle b with
    tan b = w sin(A/2) / (1 - w + w cos(A/2)); solved for w.
    """
    t = np.tan(np.asarray(theta, dtype=float) / 2.0)
    s, c = math.sin(full / 2.0), math.cos(full / 2.0)
    return np.clip(t / (s + t * (1.0 - c)), 0.0, 1.0)


def _hermite_curve(xk: np.ndarray, yk: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Monotone-in-x cubic (Catmull-Rom tangents) through (xk, yk), clamped outside."""
    order = np.argsort(xk)
    xk, yk = np.asarray(xk, float)[order], np.asarray(yk, float)[order]
    n = len(xk)
    m = np.zeros(n)
    for i in range(n):
        lo, hi = max(i - 1, 0), min(i + 1, n - 1)
        m[i] = (yk[hi] - yk[lo]) / max(xk[hi] - xk[lo], 1e-9)
    x = np.clip(np.asarray(x, float), xk[0], xk[-1])
    i = np.clip(np.searchsorted(xk, x) - 1, 0, n - 2)
    h = xk[i + 1] - xk[i]
    t = (x - xk[i]) / h
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * yk[i] + h10 * h * m[i] + h01 * yk[i + 1] + h11 * h * m[i + 1]


# --------------------------------------------------------------------------- anchors


@dataclass
class Anchors:
    """Rig geometry derived from the 68 landmarks (head frame, mm)."""

    lm68: np.ndarray  # (68, 3)
    eye_centre: dict  # side -> (3,)
    eye_radius: float  # eyeball radius
    margin_radius: float  # radius of the lid margins about the eye centre
    lid_curves: dict  # side -> {"upper": (k, 2) (dx, phi), "lower": (k, 2)}
    jaw_hinge: np.ndarray
    scale: float  # 1.0 for an average adult (64 mm between the eye centres)
    extra: dict = field(default_factory=dict)


def _lid_arcs(lm68, side):
    """Upper and lower lid landmarks of one eye, each ordered inner -> outer corner."""
    if side == "L":  # 42 inner, 43-44 upper, 45 outer, 46-47 lower (outer -> inner)
        upper = lm68[[42, 43, 44, 45]]
        lower = lm68[[42, 47, 46, 45]]
    else:  # 39 inner, 38-37 upper, 36 outer, 41-40 lower
        upper = lm68[[39, 38, 37, 36]]
        lower = lm68[[39, 40, 41, 36]]
    return upper, lower


def _fit_eye_centre(points: np.ndarray, radius: float) -> np.ndarray:
    """Centre c behind the contour with |p - c| ~= radius for the eye-contour points."""
    c = points.mean(axis=0) - np.array([0.0, 0.0, 0.6 * radius])
    for _ in range(50):  # Gauss-Newton on |p - c| - r
        d = points - c
        n = np.linalg.norm(d, axis=1)
        J = -d / n[:, None]
        r = n - radius
        # keep c on the face's own horizontal line through the contour centroid in x
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        c = c + 0.7 * step
    return c


def compute_anchors(lm68: np.ndarray, eye_centres: dict | None = None,
                    eye_radius: float | None = None, margin_radius: float | None = None,
                    lid_contours: dict | None = None) -> Anchors:
    """Rig anchors from 68 iBUG landmarks (head frame, mm).

    ``eye_centres``/``eye_radius``/``margin_radius``/``lid_contours`` may be given exactly
    (the built-in face); otherwise they are estimated from the eye contours.
    ``lid_contours[side] = {"upper": (k, 3), "lower": (k, 3)}`` dense lid margins.
    """
    lm68 = np.asarray(lm68, dtype=float)
    if lm68.shape != (68, 3) or not np.all(np.isfinite(lm68)):
        raise InputError(f"landmarks68: expected finite (68, 3) points, got shape {lm68.shape}")
    width = {s: float(np.linalg.norm(lm68[a] - lm68[b])) for s, a, b in (("L", 42, 45), ("R", 39, 36))}
    if margin_radius is None:
        margin_radius = 0.53 * 0.5 * (width["L"] + width["R"])
    if eye_radius is None:
        eye_radius = margin_radius - 0.6
    if eye_centres is None:
        eye_centres = {}
        for side, idx in (("L", range(42, 48)), ("R", range(36, 42))):
            eye_centres[side] = _fit_eye_centre(lm68[list(idx)], margin_radius)
    eye_centres = {s: np.asarray(c, dtype=float) for s, c in eye_centres.items()}
    scale = float(np.linalg.norm(eye_centres["L"] - eye_centres["R"]) / 64.0)

    lid_curves = {}
    for side in ("L", "R"):
        if lid_contours is not None:
            up, lo = np.asarray(lid_contours[side]["upper"]), np.asarray(lid_contours[side]["lower"])
        else:
            up, lo = _lid_arcs(lm68, side)
        E = eye_centres[side]
        curves = {}
        for name, pts in (("upper", up), ("lower", lo)):
            d = pts - E
            phi = np.arctan2(d[:, 1], d[:, 2])  # elevation about the x axis
            curves[name] = np.column_stack([d[:, 0], phi])
        lid_curves[side] = curves

    ear = 0.5 * (lm68[0] + lm68[16])
    jaw_hinge = np.array([0.0, ear[1] - 14.0 * scale, ear[2] - 40.0 * scale])
    return Anchors(lm68=lm68, eye_centre=eye_centres, eye_radius=float(eye_radius),
                   margin_radius=float(margin_radius), lid_curves=lid_curves,
                   jaw_hinge=jaw_hinge, scale=scale)


# --------------------------------------------------------------------------- bones

#: bone -> (parent, head position function name)
BONE_PARENTS = {
    "head": None,
    "jaw": "head",
    "lip_lower": "jaw",
    "lip_upper": "head",
    "nose": "head",
}
for _s, _ in SIDES:
    for _b in ("lip_corner", "cheek", "nostril", "brow_inner", "brow_mid", "brow_outer",
               "lid_upper", "lid_lower"):
        BONE_PARENTS[f"{_b}.{_s}"] = "head"

BROW_IDX = {"L": {"inner": 22, "mid": 24, "outer": 26}, "R": {"inner": 21, "mid": 19, "outer": 17}}
CORNER_SHARE_JAW = 0.35  # a mouth corner follows the jaw this much


def bone_heads(a: Anchors) -> dict:
    """Bone head positions (head frame, mm)."""
    L, s = a.lm68, a.scale
    heads = {"head": np.array([0.0, -20.0 * s, -60.0 * s]), "jaw": a.jaw_hinge,
             "lip_lower": 0.5 * (L[57] + L[66]), "lip_upper": 0.5 * (L[51] + L[62]),
             "nose": L[29].copy()}
    fore = np.array([0.0, 0.35, 0.94])  # pivot direction: brows slide up-and-back on the forehead
    for side, _ in SIDES:
        c_idx = 54 if side == "L" else 48
        n_idx = 35 if side == "L" else 31
        heads[f"lip_corner.{side}"] = L[c_idx].copy()
        heads[f"nostril.{side}"] = L[n_idx].copy()
        E = a.eye_centre[side]
        heads[f"cheek.{side}"] = np.array([E[0] * 1.05, E[1] - 26.0 * s, E[2] + 8.0 * s])
        for part, idx in BROW_IDX[side].items():
            heads[f"brow_{part}.{side}"] = L[idx] - 75.0 * s * fore
        heads[f"lid_upper.{side}"] = E.copy()
        heads[f"lid_lower.{side}"] = E.copy()
    return heads


# --------------------------------------------------------------------------- weights


def compute_weights(verts: np.ndarray, a: Anchors) -> tuple[dict, dict]:
    """Per-bone vertex weights (V,) for the skin (head frame mm), and the lids' full angles.

    Returns ``(weights, lid_angles)``; ``weights["head"]`` is the remainder.
    """
    P = np.asarray(verts, dtype=float)
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    L, s = a.lm68, a.scale
    w: dict[str, np.ndarray] = {}

    # ---- mouth split (inner lip midline), below-mask for the jaw
    mids = [0.5 * (L[61] + L[67]), 0.5 * (L[62] + L[66]), 0.5 * (L[63] + L[65])]
    cR, cL = 0.5 * (L[48] + L[60]), 0.5 * (L[54] + L[64])
    xs = np.array([cR[0]] + [m[0] for m in mids] + [cL[0]])
    ys = np.array([cR[1]] + [m[1] for m in mids] + [cL[1]])
    xc_half = 0.5 * (cL[0] - cR[0])
    xmid = 0.5 * (cL[0] + cR[0])
    out = np.maximum(np.abs(x - xmid) - xc_half, 0.0)
    split = np.interp(x, xs, ys) + 0.45 * out
    width = 0.35 + 0.6 * np.maximum(out + 2.0 * s, 0.0)
    below = smoothstep(0.5 + (split - y) / width)
    crisp = a.extra.get("mouth_below")  # optional exact side of the mouth slit (NaN: unknown)
    if crisp is not None:
        crisp = np.asarray(crisp, dtype=float)
        below = np.where(np.isfinite(crisp), crisp, below)
    front = smoothstep((z - (a.jaw_hinge[2] + 8.0 * s)) / (30.0 * s))
    chin_y = L[8][1]
    neck = 1.0 - smoothstep((chin_y + 4.0 * s - y) / (28.0 * s))
    w_jaw = below * front * neck

    def ell(centre, rx, ry, rz):
        d = P - centre
        return bump((d[:, 0] / rx) ** 2 + (d[:, 1] / ry) ** 2 + (d[:, 2] / rz) ** 2)

    lipc = 0.5 * (L[57] + L[66])
    w_ll = below * ell(lipc, 1.0 * xc_half + 6 * s, 16.0 * s, 22.0 * s)
    lipu = 0.5 * (L[51] + L[62])
    w_lu = (1.0 - below) * ell(lipu, 1.0 * xc_half + 6 * s, 18.0 * s, 22.0 * s)
    corners = {}
    for side, _ in SIDES:
        c = L[54] if side == "L" else L[48]
        corners[side] = ell(c, 15.0 * s, 15.0 * s, 20.0 * s)
    csum = corners["L"] + corners["R"]
    w["jaw"] = w_jaw * (1.0 - np.clip(w_ll + csum, 0, 1)) + CORNER_SHARE_JAW * csum * below.clip(0.3, 1.0)
    w["lip_lower"] = w_ll * (1.0 - csum).clip(0, 1)
    w["lip_upper"] = w_lu * (1.0 - csum).clip(0, 1)
    for side, _ in SIDES:
        w[f"lip_corner.{side}"] = (1.0 - CORNER_SHARE_JAW) * corners[side]

    # ---- lids: per-vertex closure angles
    lid_angles = {}
    lid_region = np.zeros(len(P))
    for side, _ in SIDES:
        E = a.eye_centre[side]
        d = P - E
        dx = d[:, 0]
        phi = np.arctan2(d[:, 1], d[:, 2])
        rad = np.linalg.norm(d, axis=1)
        up, lo = a.lid_curves[side]["upper"], a.lid_curves[side]["lower"]
        dx_lo_lim = max(up[:, 0].min(), lo[:, 0].min())
        dx_hi_lim = min(up[:, 0].max(), lo[:, 0].max())
        phi_u = _hermite_curve(up[:, 0], up[:, 1], dx)
        phi_l = _hermite_curve(lo[:, 0], lo[:, 1], dx)
        inside_x = (dx > dx_lo_lim) & (dx < dx_hi_lim)
        gap = np.where(inside_x, np.maximum(phi_u - phi_l, 0.0), 0.0)
        phi_meet = phi_l + 0.25 * gap
        R = a.margin_radius
        near = (d[:, 2] > -2.0 * s) & (rad < R + 9.0 * s)
        d_up = (phi - phi_u) * np.hypot(d[:, 1], d[:, 2])  # mm above the upper margin (arc)
        d_lo = (phi_l - phi) * np.hypot(d[:, 1], d[:, 2])  # mm below the lower margin
        lat = np.maximum.reduce([dx_lo_lim - dx, dx - dx_hi_lim, np.zeros_like(dx)])
        lat_f = 1.0 - smoothstep(lat / (4.0 * s))
        g_u = np.where(near & (d_up > -0.05), 1.0 - smoothstep((d_up - 3.0 * s) / (7.0 * s)), 0.0) * lat_f
        g_l = np.where(near & (d_lo > -0.05), 1.0 - smoothstep((d_lo - 2.0 * s) / (6.0 * s)), 0.0) * lat_f
        th_u = np.where(g_u > 0, (phi_u - phi_meet) * g_u, 0.0)
        th_l = np.where(g_l > 0, (phi_meet - phi_l) * g_l, 0.0)
        A_u = float(max(th_u.max(), 1e-3))
        A_l = float(max(th_l.max(), 1e-3))
        w[f"lid_upper.{side}"] = _dqs_weight(th_u, A_u)
        w[f"lid_lower.{side}"] = _dqs_weight(th_l, A_l)
        lid_angles[side] = (A_u, A_l)
        lid_region = np.maximum(lid_region, np.maximum(g_u, g_l))

    free = 1.0 - lid_region

    # ---- brows (frontalis / corrugator regions), partition of unity across inner/mid/outer
    for side, sgn in SIDES:
        idx = [22, 23, 24, 25, 26] if side == "L" else [21, 20, 19, 18, 17]
        bx, by = L[idx, 0] * sgn, L[idx, 1]
        xs_ = x * sgn
        ybrow = np.interp(xs_, bx, by)
        dyb = y - ybrow
        vert = np.where(dyb >= 0, 1.0 - smoothstep((dyb - 4.0 * s) / (36.0 * s)),
                        1.0 - smoothstep(-dyb / (9.0 * s)))
        lat = (1.0 - smoothstep((xs_ - bx[-1]) / (14.0 * s))) * smoothstep((xs_ + 7.0 * s) / (14.0 * s))
        E = a.eye_centre[side]
        frontal = smoothstep((z - (E[2] - 25.0 * s)) / (15.0 * s))
        mask = vert * lat * frontal * free
        parts = {}
        for part, k in (("inner", 0), ("mid", 2), ("outer", 4)):
            parts[part] = np.exp(-(((xs_ - bx[k]) / (9.0 * s)) ** 2))
        tot = sum(parts.values()) + 1e-9
        for part in parts:
            w[f"brow_{part}.{side}"] = mask * parts[part] / tot

    # ---- cheeks, nose, nostrils
    heads = bone_heads(a)
    for side, _ in SIDES:
        w[f"cheek.{side}"] = ell(heads[f"cheek.{side}"], 20.0 * s, 17.0 * s, 22.0 * s) * free * (1 - below)
        n = L[35] if side == "L" else L[31]
        w[f"nostril.{side}"] = ell(n, 8.0 * s, 8.0 * s, 12.0 * s)
    w["nose"] = ell(0.5 * (L[29] + L[30]), 11.0 * s, 20.0 * s, 20.0 * s) * (1 - below)

    # ---- normalise: the lids keep their exact share, the rest shares what is left
    lid_names = [k for k in w if k.startswith("lid_")]
    other = [k for k in w if not k.startswith("lid_")]
    lid_sum = sum(w[k] for k in lid_names)
    oth_sum = sum(w[k] for k in other)
    room = np.clip(1.0 - lid_sum, 0.0, 1.0)
    fac = np.where(oth_sum > room, room / np.maximum(oth_sum, 1e-12), 1.0)
    for k in other:
        w[k] = w[k] * fac
    total = sum(w.values())
    w["head"] = np.clip(1.0 - total, 0.0, 1.0)
    return w, lid_angles


# --------------------------------------------------------------------------- drivers

DEG = math.pi / 180.0
MM = 1e-3
EASE = {
    "lin": "{c}",
    "out": "{c}*(2-{c})",  # early: fast start, settles at the apex
    "in": "{c}*{c}*{c}",  # late
    "bump": "4*{c}*(1-{c})",
}
# channel keys: ("loc", i) metres per unit, ("rot", i) radians per unit; i = X/Y/Z.
# Values below in mm / degrees for the subject's LEFT side (mirrored for the right).


def _motions() -> dict:
    """bone -> {(kind, axis): [(control, amount, ease), ...]} (mm / degrees; left side)."""
    M: dict = {}

    def add(bone, kind, axis, control, amount, ease):
        M.setdefault(bone, {}).setdefault((kind, axis), []).append((control, amount, ease))

    # jaw: rotation about the hinge (early) then forward-and-down glide (late)
    add("jaw", "rot", 0, "surprise", 11.0, "out")
    add("jaw", "loc", 1, "surprise", -5.0, "in")
    add("jaw", "loc", 2, "surprise", -2.0, "in")
    add("jaw", "rot", 0, "sadness", -0.6, "out")
    add("jaw", "rot", 0, "anger", -0.5, "out")
    add("jaw", "rot", 0, "joy", 0.8, "out")
    # lips (Y negative = forward)
    add("lip_lower", "loc", 2, "anger", 1.6, "out")
    add("lip_lower", "loc", 1, "anger", 1.4, "in")
    add("lip_lower", "loc", 2, "disgust", 1.2, "out")
    add("lip_lower", "loc", 1, "disgust", -1.2, "in")
    add("lip_lower", "loc", 2, "sadness", 1.2, "out")
    add("lip_lower", "loc", 1, "sadness", -1.5, "in")
    add("lip_upper", "loc", 2, "anger", -1.4, "out")
    add("lip_upper", "loc", 1, "anger", 1.4, "in")
    add("lip_upper", "loc", 2, "disgust", 5.0, "out")
    add("lip_upper", "loc", 1, "disgust", -3.2, "in")
    add("lip_upper", "loc", 2, "joy", 1.0, "out")
    add("lip_upper", "loc", 1, "joy", 1.5, "in")
    c = 1.0 / (1.0 - CORNER_SHARE_JAW)  # the corner bone holds only part of the corner's weight
    for ax, amt, ease in ((2, 6.5, "out"), (0, 4.5, "in"), (1, 5.0, "in")):
        add("lip_corner", "loc", ax, "joy", amt * c, ease)
    for ax, amt, ease in ((2, -4.5, "out"), (0, 2.0, "in"), (1, 1.5, "in")):
        add("lip_corner", "loc", ax, "sadness", amt * c, ease)
    for ax, amt, ease in ((0, -1.8, "out"), (1, 1.0, "in")):
        add("lip_corner", "loc", ax, "anger", amt * c, ease)
    for ax, amt, ease in ((2, 1.5, "out"), (0, 0.6, "in")):
        add("lip_corner", "loc", ax, "disgust", amt * c, ease)
    for ax, amt, ease in ((0, -2.5, "out"), (2, -1.0, "in")):
        add("lip_corner", "loc", ax, "surprise", amt * c, ease)
    # cheeks, nose
    add("cheek", "loc", 2, "joy", 4.5, "out")
    add("cheek", "loc", 1, "joy", -2.0, "in")
    add("cheek", "loc", 2, "disgust", 2.0, "out")
    add("nose", "loc", 2, "disgust", 1.6, "out")
    add("nose", "loc", 1, "disgust", 0.6, "in")
    add("nostril", "loc", 2, "disgust", 3.0, "out")
    add("nostril", "loc", 0, "disgust", 1.5, "in")
    add("nostril", "loc", 0, "joy", 0.8, "in")
    add("nostril", "loc", 0, "anger", 1.0, "in")
    # brows: rotation about the deep pivot (-X raises) early, sideways glide late
    for part, raise_deg, lat_mm in (("inner", 7.0, 1.0), ("mid", 7.5, 1.5), ("outer", 5.5, 2.0)):
        add(f"brow_{part}", "rot", 0, "surprise", -raise_deg, "out")
        add(f"brow_{part}", "loc", 0, "surprise", lat_mm, "in")
    for part, down_deg, in_mm in (("inner", 4.5, -4.5), ("mid", 3.0, -2.8), ("outer", 1.2, -1.2)):
        add(f"brow_{part}", "rot", 0, "anger", down_deg, "out")
        add(f"brow_{part}", "loc", 0, "anger", in_mm, "in")
    for part, down_deg, in_mm in (("inner", 2.2, -1.8), ("mid", 1.8, -1.0), ("outer", 1.0, -0.5)):
        add(f"brow_{part}", "rot", 0, "disgust", down_deg, "out")
        add(f"brow_{part}", "loc", 0, "disgust", in_mm, "in")
    for part, deg, in_mm in (("inner", -5.0, -2.5), ("mid", -1.2, -0.8), ("outer", 1.0, 0.0)):
        add(f"brow_{part}", "rot", 0, "sadness", deg, "out")
        if in_mm:
            add(f"brow_{part}", "loc", 0, "sadness", in_mm, "in")
    return M


#: lid terms other than closure (degrees; +X closes the upper lid / lowers the lower lid)
LID_UPPER_TERMS = (("surprise", -9.0, "out"), ("anger", 5.0, "out"), ("sadness", 3.0, "out"),
                   ("joy", 2.0, "out"), ("disgust", 3.0, "out"))
LID_LOWER_TERMS = (("joy", -6.0, "out"), ("anger", -4.0, "out"), ("disgust", -3.0, "out"))
LID_DRIFT_DEG = 6.0  # nasal drift of the upper lid mid-blink (about the vertical axis)


def _term(control, coef, ease):
    return f"{coef:.7g}*({EASE[ease].format(c=control)})"


def _channel_expressions(lid_angles: dict) -> dict:
    """(bone, data_path, index) -> (expression, controls used)."""
    out = {}
    for bone, chans in _motions().items():
        names = [f"{bone}.{sd}" for sd, _ in SIDES] if bone in _SIDED else [bone]
        for name in names:
            sgn = -1.0 if name.endswith(".R") else 1.0
            for (kind, axis), terms in chans.items():
                mirror = sgn if (kind == "loc" and axis == 0) or (kind == "rot" and axis in (1, 2)) else 1.0
                unit = MM if kind == "loc" else DEG
                expr = " + ".join(_term(c, amt * unit * mirror, e) for c, amt, e in terms)
                path = "location" if kind == "loc" else "rotation_euler"
                out[(name, path, axis)] = (expr, sorted({t[0] for t in terms}))
    for side, sgn in SIDES:
        A_u, A_l = lid_angles[side]
        cl = f"min(1, eyes_close + blink_{'left' if side == 'L' else 'right'})"
        ctrls_u = sorted({"eyes_close", f"blink_{'left' if side == 'L' else 'right'}"}
                         | {t[0] for t in LID_UPPER_TERMS})
        others = " + ".join(_term(c, d * DEG, e) for c, d, e in LID_UPPER_TERMS)
        out[(f"lid_upper.{side}", "rotation_euler", 0)] = (
            f"{cl}*{A_u:.7g} + (1 - {cl})*({others})", ctrls_u)
        # the upper margin drifts nasally mid-closure and is back at the apex (rotation about
        # the vertical axis through the eyeball centre, so it still slides on the sphere)
        out[(f"lid_upper.{side}", "rotation_euler", 2)] = (
            f"{-sgn * LID_DRIFT_DEG * DEG:.7g}*4*{cl}*(1 - {cl})",
            sorted({"eyes_close", f"blink_{'left' if side == 'L' else 'right'}"}))
        ctrls_l = sorted({"eyes_close", f"blink_{'left' if side == 'L' else 'right'}"}
                         | {t[0] for t in LID_LOWER_TERMS})
        others_l = " + ".join(_term(c, d * DEG, e) for c, d, e in LID_LOWER_TERMS)
        out[(f"lid_lower.{side}", "rotation_euler", 0)] = (
            f"-{cl}*{A_l:.7g} + (1 - {cl})*({others_l})", ctrls_l)
    return out


_SIDED = {"lip_corner", "cheek", "nostril", "brow_inner", "brow_mid", "brow_outer"}


# --------------------------------------------------------------------------- FaceRig


class FaceRig:
    """A rigged face in the current bpy scene (see the module docstring)."""

    def __init__(self, root, skin, objects, landmark_vertex_indices, anchors=None):
        self.root = root
        self.skin = skin
        self.objects = list(objects)
        self.landmark_vertex_indices = np.asarray(landmark_vertex_indices, dtype=np.int64)
        self.anchors = anchors
        if self.landmark_vertex_indices.shape != (N_LANDMARKS,):
            raise InputError(f"landmark_vertex_indices: expected ({N_LANDMARKS},), "
                             f"got {self.landmark_vertex_indices.shape}")

    # ---- controls
    @staticmethod
    def _check(values: dict) -> dict:
        out = {}
        for k, v in dict(values).items():
            if k not in CONTROLS:
                raise InputError(f"unknown expression control {k!r} (known: {', '.join(CONTROLS)})")
            v = float(v)
            if not (0.0 <= v <= 1.0) or not math.isfinite(v):
                raise InputError(f"activation of {k!r} must be in [0, 1], got {v}")
            out[k] = v
        return out

    def activations(self) -> dict:
        return {k: float(self.root[k]) for k in CONTROLS}

    def set_activations(self, values: dict) -> None:
        """Set controls (others keep their value). Drivers update on the next evaluation."""
        for k, v in self._check(values).items():
            self.root[k] = v
        # custom-property writes from Python tag nothing: ask for the drivers to re-run. An
        # animation-only tag is enough and about 1.5 ms cheaper per frame than a full tag.
        self.root.update_tag(refresh={"TIME"})

    def insert_keyframes(self, frame: int, values: dict) -> None:
        """Key the given controls at ``frame`` (they animate through the drivers)."""
        vals = self._check(values)
        for k, v in vals.items():
            self.root[k] = v
            self.root.keyframe_insert(data_path=f'["{k}"]', frame=frame)
        self.root.update_tag(refresh={"TIME"})

    # ---- geometry
    def _local_to_root(self, ob_eval):
        root_inv = np.array(self.root.matrix_world.inverted())
        return root_inv @ np.array(ob_eval.matrix_world)

    @staticmethod
    def _read_positions(me, buf: np.ndarray) -> None:
        """Vertex positions into a float32 buffer (the position attribute's fast path)."""
        pos = me.attributes.get("position")
        if pos is not None and pos.data_type == "FLOAT_VECTOR":
            pos.data.foreach_get("vector", buf)  # ~4 us for 4k vertices
        else:
            me.vertices.foreach_get("co", buf)  # ~200x slower on evaluated meshes

    def skin_vertices_head_mm(self, depsgraph=None) -> np.ndarray:
        """All evaluated (deformed) skin vertices (V, 3), head frame mm."""
        import bpy

        dg = depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get()
        ob = self.skin.evaluated_get(dg)
        me = ob.data
        buf = np.empty(len(me.vertices) * 3, dtype=np.float32)
        self._read_positions(me, buf)
        co = buf.reshape(-1, 3).astype(np.float64)
        M = self._local_to_root(ob)
        return head_mm_from_local_m(co @ M[:3, :3].T + M[:3, 3])

    def landmarks_head_mm(self, depsgraph=None) -> np.ndarray:
        """(42, 3) evaluated landmark positions, head frame mm (facemanifold.landmarks order)."""
        import bpy

        dg = depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get()
        ob = self.skin.evaluated_get(dg)
        me = ob.data
        n = len(me.vertices)
        if getattr(self, "_buf", None) is None or self._buf.shape[0] != 3 * n:
            self._buf = np.empty(3 * n, dtype=np.float32)  # the native type: no conversion
        self._read_positions(me, self._buf)
        co = self._buf.reshape(-1, 3)[self.landmark_vertex_indices].astype(np.float64)
        M = self._local_to_root(ob)
        return head_mm_from_local_m(co @ M[:3, :3].T + M[:3, 3])

    def neutral_mesh_head_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Undeformed skin: vertices (V, 3) head frame mm, triangles (F, 3) int."""
        me = self.skin.data
        buf = np.empty(len(me.vertices) * 3, dtype=np.float64)
        me.vertices.foreach_get("co", buf)
        M = self._local_to_root(self.skin)  # skin object -> root: the undeformed placement
        co = buf.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
        me.calc_loop_triangles()
        tris = np.empty(len(me.loop_triangles) * 3, dtype=np.int64)
        me.loop_triangles.foreach_get("vertices", tris)
        return head_mm_from_local_m(co), tris.reshape(-1, 3)


# --------------------------------------------------------------------------- building


def _add_controls(root) -> None:
    for k in CONTROLS:
        root[k] = 0.0
        ui = root.id_properties_ui(k)
        ui.update(min=0.0, max=1.0, soft_min=0.0, soft_max=1.0, default=0.0,
                  description=f"expression control '{k}' (0 = neutral, 1 = apex)")


def create_armature(name: str, anchors: Anchors, collection=None):
    """Armature object (at the identity: its frame is the head frame) with the face bones."""
    import bpy

    scene = bpy.context.scene
    coll = collection or scene.collection
    arm = bpy.data.armatures.new(f"{name}_armature")
    root = bpy.data.objects.new(f"{name}_root", arm)
    coll.objects.link(root)
    heads = bone_heads(anchors)
    view_layer = bpy.context.view_layer
    prev_active = view_layer.objects.active
    view_layer.objects.active = root
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        ebones = {}
        for bname in BONE_PARENTS:
            eb = arm.edit_bones.new(bname)
            h = local_m_from_head_mm(heads[bname][None])[0]
            eb.head = h.tolist()
            eb.tail = (h + np.array([0.0, BONE_LEN_M, 0.0])).tolist()
            eb.roll = 0.0
            eb.use_deform = True
            ebones[bname] = eb
        for bname, parent in BONE_PARENTS.items():
            if parent:
                ebones[bname].parent = ebones[parent]
                ebones[bname].use_connect = False
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = prev_active
    for pb in root.pose.bones:
        pb.rotation_mode = "XYZ"
    _add_controls(root)
    return root


def add_drivers(root, lid_angles: dict) -> int:
    """Drivers from the eight controls to the pose channels; returns how many."""
    n = 0
    for (bone, path, index), (expr, ctrls) in _channel_expressions(lid_angles).items():
        pb = root.pose.bones[bone]
        fc = pb.driver_add(path, index)
        drv = fc.driver
        drv.type = "SCRIPTED"
        for c in ctrls:
            var = drv.variables.new()
            var.name = c
            var.type = "SINGLE_PROP"
            var.targets[0].id_type = "OBJECT"
            var.targets[0].id = root
            var.targets[0].data_path = f'["{c}"]'
        drv.expression = expr
        if not drv.is_simple_expression:
            raise RuntimeError(f"driver for {bone}.{path}[{index}] is not a simple expression: {expr}")
        n += 1
    return n


def rig_skin(skin, root, verts_mm: np.ndarray, anchors: Anchors) -> dict:
    """Vertex groups with computed weights + a dual-quaternion Armature modifier on ``skin``."""
    weights, lid_angles = compute_weights(verts_mm, anchors)
    idx = np.arange(len(verts_mm))
    for bname in BONE_PARENTS:
        vg = skin.vertex_groups.new(name=bname)
        wv = weights.get(bname, np.zeros(len(verts_mm)))
        nz = wv > 1e-4
        if bname == "head":  # fully static vertices get no group at all: the modifier skips them
            nz &= wv < 1.0 - 1e-6
        for i, val in zip(idx[nz].tolist(), wv[nz].tolist()):
            vg.add([i], val, "REPLACE")
    mod = skin.modifiers.new("face_rig", "ARMATURE")
    mod.object = root
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mod.use_deform_preserve_volume = True  # DQS: partial weights rotate about the bone head
    skin.parent = root
    return lid_angles


def rig_face(name: str, skin, verts_mm: np.ndarray, anchors: Anchors,
             landmark_vertex_indices: np.ndarray, extra_objects=(), collection=None) -> FaceRig:
    """Build the armature, weights and drivers for ``skin`` (undeformed, in head frame mm)."""
    root = create_armature(name, anchors, collection)
    lid_angles = rig_skin(skin, root, verts_mm, anchors)
    add_drivers(root, lid_angles)
    rig = FaceRig(root, skin, [skin, *extra_objects], landmark_vertex_indices, anchors)
    rig.lid_angles = lid_angles
    return rig


def ibug68_to_42(arr68) -> np.ndarray:
    """Pick the 42 facemanifold landmarks out of a 68-long array."""
    return np.asarray(arr68)[list(IBUG68_INDICES)]
