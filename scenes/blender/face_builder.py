"""The built-in rigged face, made by code (runs under bpy).

    from scenes.blender.face_builder import build_face
    rig = build_face()        # a FaceRig (scenes/blender/face_rig.py) in bpy.context.scene

The skin is one closed surface (head + neck) that is star-shaped about a centre ``C``
inside the head: a vertex's direction from ``C`` gives its 2-D parameter (azimuthal
equidistant about the face's forward direction) and an analytic radius function gives
its distance (skull superellipsoid + displacement fields for brow ridge, eye sockets,
nose, cheeks, lips, chin, jaw, ears, neck). The parameter plane is triangulated once
with Blender's constrained Delaunay (``mathutils.geometry.delaunay_2d_cdt``), with the
eye openings and the mouth slit as holes and the vermilion borders as constraint
edges, so the landmark vertices sit exactly on the lid margins and lip contours. Near
the eyes the surface is the lid sphere about the eyeball centre, so the lid margins lie
on a sphere of radius ``MARGIN_R`` (just outside the eyeball) and slide over it when the
rig rotates them. Round each inner eye corner the skin is pulled back under a shallow
funnel (``_canthus_funnel``) so the corner is not tucked under the lid/nose skin: all 42
landmarks are visible frontally and at +-30 degrees of yaw.

Measured (2-core shared CPU, bpy 5.0.1): 3488 skin vertices / ~6.9k triangles; building
the face takes ~2 s; one ground-truth step (move the root, set two controls, evaluate the
depsgraph, read the 42 landmarks) ~1.8 ms, of which reading the landmarks is ~0.1 ms.
``scripts/face_stills.py`` renders the face at each expression apex for a visual check.

All geometry here is numpy in the facemanifold head frame (mm: x subject's left, y up,
z out of the face, origin between the eyeball centres); conversion to Blender happens
once, in ``face_rig.local_m_from_head_mm``. Deterministic: the geometry has no randomness at
all; ``build_face(seed=...)`` varies only the skin texture's noise (``seed=None``: the default).
"""

from __future__ import annotations

import numpy as np

from scenes.blender import face_materials as fmat
from scenes.blender.face_rig import (
    FaceRig,
    compute_anchors,
    ibug68_to_42,
    local_m_from_head_mm,
    rig_face,
    smoothstep,
)

# --------------------------------------------------------------------------- dimensions (mm)

EYE_X = 32.0  # eyeball centres at (+-EYE_X, 0, 0): 64 mm apart
EYE_R = 12.0  # eyeball radius
MARGIN_R = 12.6  # lid margins lie on this sphere about the eyeball centre
LID_THICK = 1.4  # lid skin stands this far off the margin sphere
C = np.array([0.0, -10.0, -78.0])  # star centre of the head surface
# eye opening, in (dx, dy) about the eye centre, dx positive = lateral (towards the ear)
EYE_INNER = (-9.8, -0.6)
EYE_OUTER = (11.6, 1.2)
EYE_UPPER = 4.5  # upper lid arc height above the corner line
EYE_LOWER = 3.4
EYE_SEG = 18  # segments per lid arc (landmarks at 1/3 and 2/3)
MOUTH_Y = -63.0
MOUTH_HALF = 24.0  # corners at x = +-24
MOUTH_SEG = 24  # segments per lip along the slit (landmarks at 1/4, 1/2, 3/4)
MOUTH_GAP = 0.6  # neutral slit height at the centre (lips touch at the corners)
CHIN_Y = -118.0


# --------------------------------------------------------------------------- parameter map


def dir_from_q(q: np.ndarray) -> np.ndarray:
    """(n, 2) azimuthal parameter (radians) -> (n, 3) unit directions from C (0 = +z)."""
    q = np.atleast_2d(q)
    rho = np.linalg.norm(q, axis=1)
    s = np.where(rho > 1e-12, np.sin(rho) / np.maximum(rho, 1e-12), 1.0)
    return np.column_stack([q[:, 0] * s, q[:, 1] * s, np.cos(rho)])


def q_from_point(P: np.ndarray) -> np.ndarray:
    """(n, 3) points -> (n, 2) parameter of their direction from C."""
    d = np.atleast_2d(P) - C
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    rho = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
    h = np.hypot(d[:, 0], d[:, 1])
    f = np.where(h > 1e-12, rho / np.maximum(h, 1e-12), 0.0)
    return np.column_stack([d[:, 0] * f, d[:, 1] * f])


# --------------------------------------------------------------------------- features


def eye_contour(side: float, lids: tuple[float, float] = (1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower lid margins (EYE_SEG + 1, 3) inner -> outer, at the same x values;
    ``lids`` scales the upper and lower arcs' heights (``EYE_UPPER``, ``EYE_LOWER``)."""
    t = np.linspace(0.0, 1.0, EYE_SEG + 1)
    dx = EYE_INNER[0] + t * (EYE_OUTER[0] - EYE_INNER[0])
    base = EYE_INNER[1] + t * (EYE_OUTER[1] - EYE_INNER[1])
    up = base + lids[0] * EYE_UPPER * np.sin(np.pi * t**0.85) ** 0.95  # peak a little nasal of centre
    lo = base - lids[1] * EYE_LOWER * np.sin(np.pi * t**1.15) ** 1.1  # lowest a little lateral
    out = []
    for dy in (up, lo):
        z = np.sqrt(np.maximum(MARGIN_R**2 - dx**2 - dy**2, 0.0))
        out.append(np.column_stack([side * (EYE_X + dx), dy, z]))
    return out[0], out[1]


def _lip_profiles(x):
    """Slit (upper inner, lower inner) and vermilion borders (upper, lower) heights at x."""
    u = np.clip(np.abs(x) / MOUTH_HALF, 0.0, 1.0)
    bow = 1.0 - u**2
    y_ui = MOUTH_Y + 0.25 + 1.4 * bow  # slit bows slightly upwards
    y_li = y_ui - MOUTH_GAP * bow
    h_up = 8.4 * bow**0.75 - 1.4 * np.exp(-((x / 2.6) ** 2)) * bow  # cupid's bow dip
    h_lo = 9.6 * bow**0.62
    return y_ui, y_li, y_ui + h_up, y_li - h_lo


def landmark_targets(lids: tuple[float, float] = (1.0, 1.0)) -> dict:
    """iBUG-68 index -> approximate 3-D target on the face (exact for eyes and lips' x)."""
    T = {}
    # jaw line 0..16: face outline from the right ear-level to the left
    for k in range(17):
        a = np.pi * k / 16.0
        T[k] = np.array([-68.0 * np.cos(a) * (1 - 0.28 * np.sin(a) ** 4),
                         -12.0 + (CHIN_Y + 12.0) * np.sin(a),
                         -40.0 + 52.0 * np.sin(a) ** 2])
    # brows 17..26 (right outer -> right inner, left inner -> left outer)
    bx = np.array([48.0, 40.0, 30.5, 21.0, 12.5])
    by = np.array([13.5, 17.5, 19.0, 18.0, 15.0])
    for j in range(5):
        T[17 + j] = np.array([-bx[j], by[j], 20.0])
        T[26 - j] = np.array([bx[j], by[j], 20.0])
    # nose 27..35
    for k, yy in zip((27, 28, 29, 30), (3.0, -9.0, -21.0, -33.0)):
        T[k] = np.array([0.0, yy, 40.0])
    for k, xx, yy in ((31, -12.5, -42.0), (32, -6.5, -44.5), (33, 0.0, -45.5), (34, 6.5, -44.5),
                      (35, 12.5, -42.0)):
        T[k] = np.array([xx, yy, 30.0])
    # eyes 36..47 (exact, from the lid margins)
    for side, (inner, up_i, up_o, outer, lo_o, lo_i) in (
            (-1.0, (39, 38, 37, 36, 41, 40)), (1.0, (42, 43, 44, 45, 46, 47))):
        up, lo = eye_contour(side, lids)
        k1, k2 = EYE_SEG // 3, 2 * EYE_SEG // 3
        T[inner], T[outer] = up[0], up[-1]
        T[up_i], T[up_o], T[lo_i], T[lo_o] = up[k1], up[k2], lo[k1], lo[k2]
    # outer lips 48..59 and inner lips 60..67
    xo = {48: -MOUTH_HALF, 49: -15.0, 50: -6.0, 51: 0.0, 52: 6.0, 53: 15.0, 54: MOUTH_HALF,
          55: 15.0, 56: 6.0, 57: 0.0, 58: -6.0, 59: -15.0}
    for k, xx in xo.items():
        y_ui, y_li, y_uo, y_lo = _lip_profiles(np.array([xx]))
        yy = y_uo[0] if 49 <= k <= 53 else (y_lo[0] if 55 <= k <= 59 else y_ui[0])
        T[k] = np.array([xx, yy, 25.0])
    xi = {60: -MOUTH_HALF, 61: -12.0, 62: 0.0, 63: 12.0, 64: MOUTH_HALF, 65: 12.0, 66: 0.0, 67: -12.0}
    for k, xx in xi.items():
        y_ui, y_li, _, _ = _lip_profiles(np.array([xx]))
        T[k] = np.array([xx, y_ui[0] if 61 <= k <= 63 else y_li[0], 25.0])
    return T


def _base_radius(d: np.ndarray) -> np.ndarray:
    """Skull + face mass: a superellipsoid about C with per-octant semi-axes."""
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    ay = np.where(dy > 0, 123.0, 106.0)
    az = np.where(dz > 0, 95.0, 97.0)
    ax = 78.0 * (1.0 - 0.20 * smoothstep(-dy / 0.9)) * (1.0 - 0.04 * smoothstep(dy / 0.9))
    ax = ax * (1.0 - 0.06 * smoothstep(dz / 0.9))  # the face is a little narrower than the skull
    p = 2.5 + 0.6 * smoothstep(dy / 0.6)  # a broader, rounder crown
    s = np.abs(dx / ax) ** p + np.abs(dy / ay) ** p + np.abs(dz / az) ** p
    return s ** (-1.0 / p)


def _g(u):
    return np.exp(-u * u)


def _face_radius(d: np.ndarray) -> np.ndarray:
    """Radius along unit directions d (n, 3): base + displacement fields (mm)."""
    r0 = _base_radius(d)
    front = smoothstep((d[:, 2] - 0.05) / 0.55)
    # the fields are functions of the displaced point's (x, y): two fixed-point passes
    D = np.zeros(len(d))
    for _ in range(3):
        D = _displacement(C + (r0 + D * front)[:, None] * d)
    r = r0 + D * front
    B = C + r0[:, None] * d
    Y, Z = B[:, 1], B[:, 2]
    # ears (on the sides, not frontal)
    side = smoothstep((np.abs(d[:, 0]) - 0.6) / 0.3)
    ear = np.exp(-np.abs((Y + 6.0) / 26.0) ** 3 - ((Z + 84.0) / 12.0) ** 2)
    r += 12.0 * side * ear
    # neck: a vertical cylinder, smooth-max'ed with the head
    r_neck = _neck_radius(d)
    k = 3.0
    r = k * np.logaddexp(r / k, r_neck / k)
    return r


def _displacement(B: np.ndarray) -> np.ndarray:
    """Face displacement fields (mm, along the ray from C) at points B (n, 3)."""
    X, Y = B[:, 0], B[:, 1]
    ax_ = np.abs(X)
    D = np.zeros(len(B))
    # lower face forward: maxilla + mandible + chin
    D += 10.0 * smoothstep((-Y - 20.0) / 60.0) * _g(X / 50.0) * (1 - smoothstep((-Y - 112) / 20))
    D += 6.0 * _g(X / 34.0) * _g((Y + 60.0) / 20.0)  # muzzle over the teeth
    D += 10.0 * _g(X / 20.0) * _g((Y + 99.0) / 13.0)  # chin
    D -= 2.2 * _g(X / 16.0) * _g((Y + 80.0) / 4.5)  # mentolabial sulcus
    D += 4.0 * _g(X / 60.0) * _g((Y + 108.0) / 10.0)  # jaw line / chin bottom
    # brow ridge, glabella, forehead
    D += 5.5 * _g((Y - 15.5 + 0.0015 * X**2) / 7.5) * np.exp(-((X / 52.0) ** 4))
    D += 1.0 * _g(X / 10.0) * _g((Y - 14.0) / 6.0) - 3.0 * _g(X / 9.0) * _g((Y - 3.0) / 5.0)  # glabella, nasion
    # eye sockets and cheeks
    D -= 1.5 * _g((ax_ - EYE_X) / 12.0) * _g((Y - 11.0) / 4.0)  # sulcus under the orbital rim
    D += 5.0 * _g((ax_ - 40.0) / 16.0) * _g((Y + 24.0) / 14.0)  # zygomatic / cheek
    D += 2.0 * _g((ax_ - 55.0) / 12.0) * _g((Y + 10.0) / 10.0)  # cheekbone outer
    D -= 1.6 * _g((ax_ - 46.0) / 10.0) * _g((Y + 52.0) / 18.0)  # under the cheekbone
    # nose: ridge from the nasion to the tip, columella, alae
    t = np.clip((4.0 - Y) / 37.0, 0.0, 1.0)  # 0 at the nasion, 1 at the tip (y = -33)
    h = 3.0 + 21.0 * t**1.7
    below = np.clip((-33.0 - Y) / 12.0, 0.0, 1.0)  # tip -> subnasale
    h = h * (1.0 - below**1.6) + 4.0 * below
    wid = 5.0 + 5.5 * t**1.5 + 1.5 * below
    on = smoothstep((Y + 47.0) / 4.0) * smoothstep((12.0 - Y) / 8.0)
    D += on * h * np.exp(-((X / wid) ** 2) * (1.0 + 0.4 * t))
    D += 7.0 * _g((ax_ - 11.5) / 6.0) * _g((Y + 40.5) / 5.0)  # alae
    D -= 2.0 * _g((ax_ - 5.5) / 3.0) * _g((Y + 44.0) / 2.0)  # nostril shadow dip
    # philtrum: two ridges and a groove
    D += 0.8 * _g((ax_ - 4.0) / 2.0) * _g((Y + 52.0) / 6.0) - 0.5 * _g(X / 2.0) * _g((Y + 52.0) / 6.0)
    # lips
    y_ui, y_li, y_uo, y_lo = _lip_profiles(X)
    u = np.clip(np.abs(X) / MOUTH_HALF, 0.0, 1.3)
    taper = np.sqrt(np.clip(1.0 - (u / 1.08) ** 2, 0.0, 1.0))
    hu = np.maximum(y_uo - y_ui, 0.3)
    hl = np.maximum(y_li - y_lo, 0.3)
    fu = (Y - y_ui) / hu  # 0 at the slit, 1 at the upper vermilion border
    fl = (y_li - Y) / hl
    D += 3.4 * taper * _g((fu - 0.5) / 0.55) * (fu > -0.3)
    D += 3.0 * taper * _g((fl - 0.45) / 0.55) * (fl > -0.3)
    D += 0.6 * taper * _g((fu - 1.0) / 0.12)  # white roll at the vermilion border
    slit_d = np.where(Y > y_ui, Y - y_ui, np.where(Y < y_li, y_li - Y, 0.0))
    D -= 1.5 * _g(slit_d / 1.0) * np.sqrt(np.clip(1 - u**2, 0, 1))
    D -= 1.2 * _g((ax_ - 27.0) / 3.0) * _g((Y - MOUTH_Y) / 4.0)  # corner dimples
    D += 1.0 * _g((ax_ - 31.0) / 6.0) * _g((Y + 44.0 - 0.4 * (ax_ - 31)) / 10.0)  # nasolabial
    return D


def _neck_radius(d: np.ndarray) -> np.ndarray:
    """Distance from C along d to a neck cylinder (axis x = 0, z = -85, r = 56, y >= -235)."""
    ox, oz = C[0], C[2] + 85.0
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = 2 * (ox * d[:, 0] + oz * d[:, 2])
    c = ox**2 + oz**2 - 56.0**2
    disc = np.maximum(b * b - 4 * a * c, 0.0)
    t_cyl = (-b + np.sqrt(disc)) / np.maximum(2 * a, 1e-9)
    t_plane = np.where(d[:, 1] < -1e-6, (-235.0 - C[1]) / np.minimum(d[:, 1], -1e-6), 1e9)
    t = np.minimum(t_cyl, t_plane)
    # fade the neck out for directions that point up (it is only below the head)
    return np.where(d[:, 1] < -0.2, t, 0.0)


def _eye_distance(P: np.ndarray, contours: dict) -> tuple[np.ndarray, np.ndarray]:
    """Distance (mm) of points to the nearest eye opening, and its side (+1/-1)."""
    best = np.full(len(P), np.inf)
    side_of = np.zeros(len(P))
    for side, (up, lo) in contours.items():
        ring = np.vstack([up, lo[1:-1]])
        dd = np.linalg.norm(P[:, None, :2] - ring[None, :, :2], axis=2).min(axis=1)
        sel = dd < best
        best = np.where(sel, dd, best)
        side_of = np.where(sel, side, side_of)
    return best, side_of


def surface_points(q: np.ndarray, contours: dict) -> np.ndarray:
    """(n, 2) parameters -> (n, 3) skin points (head frame, mm)."""
    d = dir_from_q(q)
    r = _face_radius(d)
    P = C + r[:, None] * d
    dist, side = _eye_distance(P, contours)
    w_eye = 1.0 - smoothstep((dist - 2.5) / 8.5)
    sel = w_eye > 0
    if np.any(sel):
        # blend towards the lid sphere: the face point projected radially from the eye centre
        E = np.column_stack([side[sel] * EYE_X, np.zeros(sel.sum()), np.zeros(sel.sum())])
        R = MARGIN_R + LID_THICK * smoothstep(dist[sel] / 2.5)
        v = P[sel] - E
        P_sph = E + R[:, None] * v / np.linalg.norm(v, axis=1, keepdims=True)
        w = w_eye[sel][:, None]
        P[sel] = (1 - w) * P[sel] + w * P_sph
    return _canthus_funnel(P, contours)


CANTHUS_RISE = 0.3  # mm the skin may stand in front of an inner corner right next to it
CANTHUS_SLOPE = 0.85  # ... plus this much per mm of frontal distance from the corner
CANTHUS_REACH = 7.0  # mm: beyond this the funnel lets the skin alone
CANTHUS_SOFT = 0.8  # mm: softness of the minimum (no crease where the funnel takes over)


def _canthus_funnel(P: np.ndarray, contours: dict) -> np.ndarray:
    """Keep the skin round each inner eye corner from overhanging it (returns P, changed in place).

    On the lid sphere the inner corner lies far round the eyeball (its normal points mostly
    medially), so the lid thickness and the nose-side skin stood 3-5 mm in front of it along
    a frontal line of sight and buried the landmark. Here the skin near the corner is pulled
    back along its ray from ``C`` (so the parameterisation's order is kept in a frontal view)
    under a funnel: depth at most ``CANTHUS_RISE + CANTHUS_SLOPE * r`` in front of the corner
    at frontal distance ``r``, through a smooth minimum that fades out by ``CANTHUS_REACH``.
    The corner itself stays on the margin sphere at the bottom of a shallow, open recess, as a
    real medial canthus: seen frontally and from the side, hidden only by the nose at large yaw.
    """
    for up, _lo in contours.values():
        c = up[0]
        near = (np.linalg.norm(P[:, :2] - c[:2], axis=1) < CANTHUS_REACH + 2.0) & (P[:, 2] > c[2] - 20.0)
        if not np.any(near):
            continue
        Q = P[near]
        dvec = Q - C
        rho0 = np.linalg.norm(dvec, axis=1)
        dvec /= rho0[:, None]
        rho = rho0.copy()
        for _ in range(4):  # the limit depends on the frontal position, which moves with rho
            X = C + rho[:, None] * dvec
            r = np.linalg.norm(X[:, :2] - c[:2], axis=1)
            z0 = C[2] + rho0 * dvec[:, 2]
            lim = c[2] + CANTHUS_RISE + CANTHUS_SLOPE * r
            # C1 smooth min(z, limit): skin more than CANTHUS_SOFT under the limit is untouched
            k = CANTHUS_SOFT
            e = np.clip(z0 - lim + k, 0.0, 2.0 * k)
            soft = z0 - e * e / (4.0 * k) - np.maximum(z0 - lim - k, 0.0)
            fade = 1.0 - smoothstep((r - (CANTHUS_REACH - 3.0)) / 3.0)
            z = z0 + fade * (soft - z0)
            rho = (z - C[2]) / dvec[:, 2]
        P[near] = C + rho[:, None] * dvec
    return P


# --------------------------------------------------------------------------- sampling


def _offset_loop(qloop: np.ndarray, dist_q: float) -> np.ndarray:
    """Offset a closed CCW-or-CW loop outward (away from its centroid) by dist_q."""
    prev, nxt = np.roll(qloop, 1, axis=0), np.roll(qloop, -1, axis=0)
    t = nxt - prev
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-12
    nrm = np.column_stack([t[:, 1], -t[:, 0]])
    cen = qloop.mean(axis=0)
    flip = ((qloop - cen) * nrm).sum(axis=1) < 0
    nrm[flip] *= -1
    return qloop + dist_q * nrm


def _resample_loop(loop: np.ndarray, n: int) -> np.ndarray:
    closed = np.vstack([loop, loop[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.linspace(0, s[-1], n, endpoint=False)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


FACE_SPACING_MM = 3.5  # background vertex spacing over the face (finer rings at eyes and lips)


def _spacing_mm(rho: np.ndarray) -> np.ndarray:
    f = FACE_SPACING_MM / 3.0
    return np.interp(rho, [0.0, 0.5, 0.85, 1.25, 1.9, 2.5, np.pi],
                     [3.0 * f, 3.2 * f, 4.2 * f, 7.0 * f, 12.0, 16.0, 16.0])


def build_neutral_mesh(hair_style: tuple[float, float, float] = (0.0, 0.0, 1.0),
                       lids: tuple[float, float] = (1.0, 1.0),
                       beard: tuple[str, float] = ("none", 0.0)) -> dict:
    """The skin as numpy arrays (head frame mm) plus its landmarks and feature masks
    (``hair_style``, ``beard``: see ``_feature_masks``; ``lids``: see ``eye_contour``)."""
    from mathutils import Vector
    from mathutils.geometry import delaunay_2d_cdt

    R_APPROX = 100.0  # mm per radian of the parameter, for spacing only
    contours = {s: eye_contour(s, lids) for s in (1.0, -1.0)}
    targets = landmark_targets(lids)

    holes: list[list[int]] = []
    edges: list[tuple[int, int]] = []
    n_fixed = 0
    pts_q: list[np.ndarray] = []
    exact: dict[int, np.ndarray] = {}

    def add_points(q, P=None):
        nonlocal n_fixed
        start = n_fixed
        for i, qq in enumerate(q):
            pts_q.append(qq)
            if P is not None:
                exact[start + i] = P[i]
        n_fixed += len(q)
        return list(range(start, start + len(q)))

    # eye openings: one loop each (upper inner->outer, lower outer->inner), exact on the sphere
    eye_rings = {}
    for side, (up, lo) in contours.items():
        loopP = np.vstack([up, lo[-2:0:-1]])
        loop_q = q_from_point(loopP)
        ids = add_points(loop_q, loopP)
        holes.append(ids)
        eye_rings[side] = (ids, loop_q)
    # mouth slit: upper inner right->left, lower inner left->right (corners shared)
    xs = np.linspace(-MOUTH_HALF, MOUTH_HALF, MOUTH_SEG + 1)
    y_ui, y_li, y_uo, y_lo = _lip_profiles(xs)
    zq = 24.0
    slitP = np.vstack([np.column_stack([xs, y_ui, np.full_like(xs, zq)]),
                       np.column_stack([xs[-2:0:-1], y_li[-2:0:-1], np.full(MOUTH_SEG - 1, zq)])])
    slit_q = q_from_point(slitP)
    slit_ids = add_points(slit_q)
    holes.append(slit_ids)
    # vermilion borders as constraint polylines (from corner to corner)
    xb = np.linspace(-MOUTH_HALF, MOUTH_HALF, 17)[1:-1]
    _, _, yb_u, yb_l = _lip_profiles(xb)
    for yb in (yb_u, yb_l):
        bq = q_from_point(np.column_stack([xb, yb, np.full_like(xb, zq)]))
        ids = add_points(bq)
        chain = [slit_ids[0]] + ids + [slit_ids[MOUTH_SEG]]
        edges += list(zip(chain[:-1], chain[1:]))
    nb = len(xb)
    border_ids = list(range(n_fixed - 2 * nb, n_fixed))
    # the lips' polygon in the parameter plane: right corner, upper border, left corner, lower
    lip_poly_ids = ([slit_ids[0]] + border_ids[:nb] + [slit_ids[MOUTH_SEG]]
                    + border_ids[nb:][::-1])

    # refinement rings around the openings (mm offsets)
    ring_q = []
    for side in contours:
        _, lq = eye_rings[side]
        for off, n in ((0.7, 36), (1.6, 36), (2.8, 36), (4.3, 34), (6.2, 32), (8.6, 30), (11.5, 28)):
            ring_q.append(_resample_loop(_offset_loop(lq, off / R_APPROX), n))
    for off, n in ((0.8, 52), (1.8, 52), (3.0, 52), (4.4, 50), (6.0, 48), (7.8, 46), (10.0, 44),
                   (12.6, 42), (15.5, 40)):
        ring_q.append(_resample_loop(_offset_loop(slit_q, off / R_APPROX), n))
    ring_q = np.vstack(ring_q)

    # landmark targets not already placed (brows, nose, jaw line, outer lips)
    lm_vertex = {}
    k1, k2 = EYE_SEG // 3, 2 * EYE_SEG // 3
    nU = EYE_SEG + 1

    def eye_loop_index(arc, k):  # arc: "up" or "lo", k along inner->outer
        if arc == "up":
            return k
        return nU + (EYE_SEG - 1 - k)  # lower stored outer->inner after the upper arc

    for side, (inner, up_i, up_o, outer, lo_o, lo_i) in (
            (-1.0, (39, 38, 37, 36, 41, 40)), (1.0, (42, 43, 44, 45, 46, 47))):
        ids = eye_rings[side][0]
        lm_vertex[inner] = ids[0]
        lm_vertex[outer] = ids[EYE_SEG]
        lm_vertex[up_i] = ids[eye_loop_index("up", k1)]
        lm_vertex[up_o] = ids[eye_loop_index("up", k2)]
        lm_vertex[lo_i] = ids[eye_loop_index("lo", k1)]
        lm_vertex[lo_o] = ids[eye_loop_index("lo", k2)]
    # mouth: corners and inner lips are slit vertices
    def slit_at(x, upper):
        j = int(round((x + MOUTH_HALF) / (2 * MOUTH_HALF) * MOUTH_SEG))
        if j in (0, MOUTH_SEG) or upper:
            return slit_ids[j]
        return slit_ids[MOUTH_SEG + (MOUTH_SEG - j)]

    for k, xx, upper in ((48, -MOUTH_HALF, True), (54, MOUTH_HALF, True), (60, -MOUTH_HALF, True),
                         (64, MOUTH_HALF, True), (61, -12.0, True), (62, 0.0, True), (63, 12.0, True),
                         (65, 12.0, False), (66, 0.0, False), (67, -12.0, False)):
        lm_vertex[k] = slit_at(xx, upper)
    # outer lip landmarks: border vertices at the right x
    xb_list = list(np.round(xb, 6))
    base_u = n_fixed - 2 * len(xb)
    for k, xx, upper in ((49, -15.0, True), (50, -6.0, True), (51, 0.0, True), (52, 6.0, True),
                         (53, 15.0, True), (55, 15.0, False), (56, 6.0, False), (57, 0.0, False),
                         (58, -6.0, False), (59, -15.0, False)):
        j = int(np.argmin(np.abs(np.array(xb_list) - xx)))
        lm_vertex[k] = base_u + j + (0 if upper else len(xb))
    # the rest: free landmark points (projected radially onto the surface)
    free = [k for k in range(68) if k not in lm_vertex]
    fq = q_from_point(np.array([targets[k] for k in free]))
    fids = add_points(fq)
    for k, i in zip(free, fids):
        lm_vertex[k] = i

    special_q = np.array(pts_q)
    # background rings over the whole sphere
    bg = [np.zeros((1, 2))]
    rho = 0.0
    while True:
        h = _spacing_mm(np.array([rho]))[0] / R_APPROX
        rho += 0.87 * h
        if rho > np.pi - 0.05:
            break
        n = max(6, int(round(2 * np.pi * np.sin(rho) / h)))
        a = np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.5 * (len(bg) % 2) * 2 * np.pi / n
        bg.append(np.column_stack([rho * np.cos(a), rho * np.sin(a)]))
    last_rho = rho - 0.87 * h
    n_last = len(bg[-1])
    bg = np.vstack(bg)
    loose = np.vstack([ring_q, bg])
    # drop loose points too close to special points, to other loose points, or inside holes
    hloc = _spacing_mm(np.linalg.norm(loose, axis=1)) / R_APPROX
    dsp = np.sqrt(((loose[:, None, :] - special_q[None, :, :]) ** 2).sum(-1)).min(axis=1)
    keep = dsp > 0.45 * np.minimum(hloc, 2.0 / R_APPROX)
    for ids in holes:
        poly = special_q[ids]
        keep &= ~_inside(loose, poly)
    loose = loose[keep]
    # greedy thinning among loose points (rings first: they are finer)
    kept = []
    grid = {}
    cell = 0.6 / R_APPROX
    for i, p in enumerate(loose):
        hh = 0.5 * min(_spacing_mm(np.array([np.hypot(*p)]))[0], 3.0) / R_APPROX
        cx, cy = int(np.floor(p[0] / cell)), int(np.floor(p[1] / cell))
        rng = int(np.ceil(hh / cell))
        ok = True
        for gx in range(cx - rng, cx + rng + 1):
            for gy in range(cy - rng, cy + rng + 1):
                for j in grid.get((gx, gy), ()):
                    if np.hypot(*(loose[j] - p)) < hh:
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            kept.append(i)
            grid.setdefault((cx, cy), []).append(i)
    loose = loose[kept]
    all_q = np.vstack([special_q, loose])
    n_special = len(special_q)

    # outer boundary: the last background ring (it is convex, so the hull is that ring)
    res = delaunay_2d_cdt([Vector(p) for p in all_q], edges, holes, 0, 1e-9, True)
    out_verts, _, out_faces, orig_verts, _, _ = res
    if len(out_verts) != len(all_q):
        raise RuntimeError(f"CDT merged or added vertices ({len(out_verts)} vs {len(all_q)})")
    new_to_old = np.array([ov[0] for ov in orig_verts])
    faces = np.array([[new_to_old[i] for i in f] for f in out_faces], dtype=np.int64)
    # remove triangles inside the holes
    cent = all_q[faces].mean(axis=1)
    inside = np.zeros(len(faces), bool)
    for ids in holes:
        inside |= _inside(cent, all_q[ids])
    faces = faces[~inside]
    # orientation: CCW in the parameter plane = outward normals (x right, y up, viewed from +z)
    a, b, c = all_q[faces[:, 0]], all_q[faces[:, 1]], all_q[faces[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    faces[cross < 0] = faces[cross < 0][:, ::-1]
    # 3-D positions
    P = surface_points(all_q, contours)
    for i, p in exact.items():
        P[i] = p
    # close the back: a fan from the antipode to the last ring
    rho_all = np.linalg.norm(all_q, axis=1)
    last = np.nonzero(np.abs(rho_all - last_rho) < 1e-9)[0]
    last = last[np.argsort(np.arctan2(all_q[last, 1], all_q[last, 0]))]
    if len(last) != n_last:
        raise RuntimeError("back ring incomplete")
    back = len(P)
    d_back = np.array([[0.0, 0.0, -1.0]])
    P = np.vstack([P, C + _face_radius(d_back)[:, None] * d_back])
    fan = np.array([[back, last[(i + 1) % n_last], last[i]] for i in range(n_last)])
    faces = np.vstack([faces, fan])
    # the outward test for the fan: the back vertex is behind, so CW in q == outward there
    lm68 = np.array([lm_vertex[k] for k in range(68)], dtype=np.int64)
    # which side of the mouth slit each vertex is on (exact between the corners)
    up_ids = slit_ids[:MOUTH_SEG + 1]
    lo_ids = [slit_ids[0]] + slit_ids[MOUTH_SEG + 1:][::-1] + [slit_ids[MOUTH_SEG]]
    xu, yu = P[up_ids, 0], P[up_ids, 1]
    yl = P[lo_ids, 1]
    mid = np.interp(P[:, 0], xu, 0.5 * (yu + yl))
    inside = np.abs(P[:, 0]) < MOUTH_HALF - 0.5
    mouth_below = np.where(inside, (P[:, 1] < mid).astype(float), np.nan)
    mouth_below[up_ids[1:-1]] = 0.0
    mouth_below[lo_ids[1:-1]] = 1.0
    masks = _feature_masks(P, hair_style, beard)
    lip_poly = all_q[lip_poly_ids]
    lip = _inside(all_q, lip_poly).astype(float)
    lip[lip_poly_ids] = 1.0
    masks["lip"] = np.concatenate([lip, [0.0]]) if len(lip) < len(P) else lip
    masks["lash"] = _lash_mask(P, contours)
    return {"verts": P, "faces": faces, "lm68_idx": lm68, "contours": contours,
            "n_special": n_special, "masks": masks, "mouth_below": mouth_below}


def _beard_mask(P: np.ndarray, kind: str) -> np.ndarray:
    """(n,) facial hair of one style on the built-in face: moustache (upper lip), goatee
    (moustache + chin), full (cheeks, jaw and chin down to the neck) and stubble (full)."""
    X, Y, Z = P[:, 0], P[:, 1], P[:, 2]
    ax = np.abs(X)
    front = smoothstep((Z + 20.0) / 20.0)
    _, _, y_uo, y_lo = _lip_profiles(X)
    moustache = (smoothstep((28.0 - ax) / 4.0) * smoothstep((Y - (y_uo + 0.8)) / 1.5)
                 * smoothstep((-46.5 - Y) / 2.0) * front)
    chin = (smoothstep((22.0 - ax) / 5.0) * smoothstep(((y_lo - 2.0) - Y) / 2.0)
            * smoothstep((Y + 124.0) / 4.0) * front)
    if kind == "moustache":
        return moustache
    if kind == "goatee":
        return np.maximum(moustache, chin)
    # full / stubble: below the cheekbones, round the jaw, not the neck's front far below
    cheeks = (smoothstep((-30.0 - Y + 0.25 * np.maximum(ax - 30.0, 0.0)) / 6.0)
              * smoothstep((Y + 138.0 - 0.3 * np.maximum(ax - 20.0, 0.0)) / 6.0)
              * smoothstep((Z + 75.0) / 10.0))
    cheeks *= 1.0 - smoothstep((y_lo - 1.0 - Y) / 1.0) * smoothstep((Y - y_uo) / 1.0) * (ax < 26)
    return np.maximum(np.maximum(moustache, chin), cheeks)


def _inside(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon for (n, 2) points and an (m, 2) closed polygon."""
    x, y = pts[:, 0][:, None], pts[:, 1][:, None]
    x1, y1 = poly[:, 0][None], poly[:, 1][None]
    x2, y2 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    cond = (y1 > y) != (y2 > y)
    xint = x1 + (y - y1) * (x2 - x1) / np.where(y2 == y1, 1e-30, y2 - y1)
    return (np.sum(cond & (x < xint), axis=1) % 2) == 1


def _lash_mask(P: np.ndarray, contours: dict) -> np.ndarray:
    """Dark lash line along the lid margins (upper strong, lower light)."""
    out = np.zeros(len(P))
    for up, lo in contours.values():
        for arc, strength, width in ((up, 1.0, 1.9), (lo, 0.6, 1.0)):
            dense = np.vstack([np.linspace(arc[i], arc[i + 1], 4, endpoint=False)
                               for i in range(len(arc) - 1)] + [arc[-1:]])
            d = np.linalg.norm(P[:, None, :] - dense[None, :, :], axis=2).min(axis=1)
            out = np.maximum(out, strength * smoothstep((width - d) / (0.8 * width)))
    return out


def _feature_masks(P: np.ndarray, hair_style: tuple[float, float, float] = (0.0, 0.0, 1.0),
                   beard: tuple[str, float] = ("none", 0.0)) -> dict:
    """Per-vertex colour masks in [0, 1]: lips, brows, nostrils, blush, hair.

    ``hair_style``: (hairline raised by mm, temples receding by mm, hair cover 0..1) as in
    ``facemanifold.identity.HAIR_STYLES``; cover 0 leaves a fringe round the back and sides.
    ``beard``: (a ``facemanifold.identity.BEARD_STYLES`` name, cover 0..1): facial hair,
    painted into the hair mask (same strands and colour).
    """
    X, Y, Z = P[:, 0], P[:, 1], P[:, 2]
    y_ui, y_li, y_uo, y_lo = _lip_profiles(X)
    inside_x = np.abs(X) < MOUTH_HALF + 0.5
    e = 0.35
    lip = inside_x * smoothstep((y_uo + e - Y) / (2 * e)) * smoothstep((Y - (y_lo - e)) / (2 * e))
    lip *= (Z > 5.0)
    # brows: a band along the brow arch, thicker medially
    brow = np.zeros(len(P))
    bx = np.array([12.5, 21.0, 30.5, 40.0, 48.0])
    by = np.array([15.0, 18.0, 19.0, 17.5, 13.5])
    for sgn in (1.0, -1.0):
        xs = X * sgn
        yc = np.interp(xs, bx, by) + 0.5
        half = np.interp(xs, bx, [4.2, 3.6, 3.0, 2.4, 1.4])
        lat = smoothstep((xs - 10.0) / 4.0) * smoothstep((51.0 - xs) / 4.0)
        brow = np.maximum(brow, lat * smoothstep((half - np.abs(Y - yc)) / 1.2))
    brow *= Z > 0.0
    nostril = np.zeros(len(P))
    for sgn in (1.0, -1.0):
        nostril = np.maximum(nostril, np.exp(-(((X - 6.0 * sgn) / 2.2) ** 2 + ((Y + 44.6) / 1.0) ** 2)))
    nostril *= Z > 15.0
    blush = np.exp(-(((np.abs(X) - 40.0) / 14.0) ** 2 + ((Y + 28.0) / 12.0) ** 2)) * (Z > -20)
    # short hair: above a hairline that runs from the forehead down over the temples to the ears
    # and round the back of the head to the nape
    back = smoothstep((-Z - 40.0) / 60.0)  # 0 at the face, 1 at the back of the head
    side = smoothstep((np.abs(X) - 35.0) / 30.0)
    raise_mm, recede_mm, cover = hair_style
    temple = np.exp(-(((np.abs(X) - 32.0) / 14.0) ** 2)) * (1 - back)
    hairline = (60.0 - 4.0e-3 * X**2 - 18.0 * side * (1 - back) - 115.0 * back
                + (raise_mm + recede_mm * temple) * (1 - back))
    hairline = np.maximum(hairline, -65.0)
    ear = np.exp(-(((Y + 5.0) / 30.0) ** 2 + ((Z + 82.0) / 18.0) ** 2)) * smoothstep((np.abs(X) - 60) / 8)
    hair = smoothstep((Y - hairline) / 5.0) * (1.0 - ear)
    if cover <= 0.0:  # bald: a fringe round the back and over the ears
        hair = hair * smoothstep((40.0 - Y) / 15.0) * np.maximum(back, side)
    elif cover < 1.0:
        hair = hair * cover
    kind, beard_cover = beard
    if kind != "none" and beard_cover > 0.0:
        hair = np.maximum(hair, beard_cover * _beard_mask(P, kind) * (1.0 - np.clip(lip * 3.0, 0, 1)))
    return {"lip": lip, "brow": brow, "nostril": nostril, "blush": blush, "hair": hair}


# --------------------------------------------------------------------------- extra objects


def _mesh_object(name, verts_mm, faces, collection, smooth=True):
    import bpy

    me = bpy.data.meshes.new(name)
    me.from_pydata(local_m_from_head_mm(verts_mm).tolist(), [], [list(map(int, f)) for f in faces])
    me.update()
    if smooth:
        me.shade_smooth()
    ob = bpy.data.objects.new(name, me)
    collection.objects.link(ob)
    return ob


def _uv_sphere(centre, radii, n_u=32, n_v=16, axis_forward=True):
    """Sphere vertices/faces (head mm), pole along +z (towards the camera) when axis_forward."""
    verts = []
    for i in range(1, n_v):
        th = np.pi * i / n_v
        for j in range(n_u):
            ph = 2 * np.pi * j / n_u
            verts.append([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    verts = np.array([[0, 0, 1.0]] + verts + [[0, 0, -1.0]])
    faces = []
    for j in range(n_u):
        faces.append([0, 1 + j, 1 + (j + 1) % n_u])
    for i in range(n_v - 2):
        for j in range(n_u):
            a = 1 + i * n_u + j
            b = 1 + i * n_u + (j + 1) % n_u
            faces.append([a, a + n_u, b + n_u, b])
    last = len(verts) - 1
    base = 1 + (n_v - 2) * n_u
    for j in range(n_u):
        faces.append([base + j, last, base + (j + 1) % n_u])
    return np.asarray(centre) + verts * np.asarray(radii), faces


def _teeth_arch(y_top, height, z_front, half_w, depth, n=24):
    """A horseshoe slab of teeth (head mm) following the dental arch (parabola)."""
    verts, faces = [], []
    t = np.linspace(-1, 1, n + 1)
    for th in (0.0, 2.2):  # outer surface and a slightly inner one (thickness)
        for yy in (y_top, y_top - height):
            for tt in t:
                x = half_w * tt
                zf = z_front - depth * tt**2 - th
                verts.append([x * (1 - th / half_w), yy, zf])
    m = n + 1
    def v(layer, row, k):
        return (layer * 2 + row) * m + k
    for k in range(n):
        faces.append([v(0, 0, k), v(0, 1, k), v(0, 1, k + 1), v(0, 0, k + 1)])  # front
        faces.append([v(1, 0, k + 1), v(1, 1, k + 1), v(1, 1, k), v(1, 0, k)])  # back
        faces.append([v(1, 0, k), v(0, 0, k), v(0, 0, k + 1), v(1, 0, k + 1)])  # top
        faces.append([v(0, 1, k), v(1, 1, k), v(1, 1, k + 1), v(0, 1, k + 1)])  # bottom
    return np.array(verts), faces


# --------------------------------------------------------------------------- build_face


def build_face(name: str = "face", collection=None, seed: int | None = None,
               identity=None) -> FaceRig:
    """Add the built-in rigged face to ``bpy.context.scene`` and return its FaceRig.

    ``seed``: ``None`` (default) -> the default skin texture; an int -> the same face with the
    skin's procedural noise patterns shifted by a seed-drawn offset (geometry, landmarks, rig
    and feature masks do not depend on it).
    ``identity``: a ``facemanifold.identity.Identity`` -> that person of the family: the
    skin, eyes, teeth and mouth warped by ``face_identity.IdentityWarp``, its skin, eye and
    hair colours and hairline, its texture seed (``seed`` is then ignored), and the rig
    placed from its warped landmarks. ``None``: the built-in face itself.
    """
    import bpy

    from scenes.blender.face_identity import IdentityWarp

    coll = collection or bpy.context.scene.collection
    warp = IdentityWarp(identity) if identity is not None else None
    data = (build_neutral_mesh() if identity is None else
            build_neutral_mesh(identity.hair_style(), identity.lid_heights(), identity.beard()))
    P0, F = data["verts"], data["faces"]
    P = warp(P0) if warp is not None else P0
    skin = _mesh_object(f"{name}_skin", P, F, coll)
    me = skin.data
    rest = me.attributes.new("rest_mm", "FLOAT_VECTOR", "POINT")  # texture space: the built-in face
    rest.data.foreach_set("vector", P0.astype(np.float32).ravel())
    for k, m in data["masks"].items():
        at = me.attributes.new(f"mask_{k}", "FLOAT", "POINT")
        at.data.foreach_set("value", m.astype(np.float32))
    if identity is None:
        me.materials.append(fmat.skin_material(f"{name}_skin", seed=seed))
    else:
        me.materials.append(fmat.skin_material(
            f"{name}_skin", tone=identity.skin_rgb(), seed=int(identity["texture_seed"]),
            hair_rgb=identity.hair_rgb(), lips_rgb=identity.lips_rgb(),
            freckles=float(identity["freckles"]),
            brow_strength=1.0 + float(identity["brow_thickness"]),
            brow_drop_mm=fmat.BROW_UPPER_EDGE_DROP_MM))

    eye_centre = ({s_: np.array([s_ * EYE_X, 0.0, 0.0]) for s_ in (1.0, -1.0)} if warp is None
                  else warp.eye_centre)
    eye_scale = 1.0 if warp is None else warp.eye_scale
    eye_r, margin_r = EYE_R * eye_scale, MARGIN_R * eye_scale
    contours = data["contours"]
    if warp is not None:
        contours = {s_: tuple(warp.eye_similarity(s_, c) for c in pair)
                    for s_, pair in contours.items()}
    extra = []
    # eyeballs (parented to the root, rigid with the head)
    eyes = []
    eye_mat = (fmat.eye_material(f"{name}_eye", iris_radius_m=0.0064, pupil_radius_m=0.0025)
               if identity is None else
               fmat.eye_material(f"{name}_eye", iris_radius_m=0.0064 * eye_scale,
                                 pupil_radius_m=0.0025 * eye_scale, iris=identity.iris_rgb()))
    for side, tag in ((1.0, "L"), (-1.0, "R")):
        v, f = _uv_sphere((0.0, 0.0, 0.0), (eye_r, eye_r, eye_r), 40, 20)
        ob = _mesh_object(f"{name}_eye.{tag}", v, f, coll)  # origin at the eyeball centre
        ob.location = local_m_from_head_mm(eye_centre[side][None])[0].tolist()
        ob.data.materials.append(eye_mat)
        eyes.append(ob)
    extra += eyes
    # teeth: upper fixed, lower on the jaw
    def warped(v):
        return warp(np.asarray(v, float)) if warp is not None else v

    tv, tf = _teeth_arch(MOUTH_Y + 7.5, 8.5, 17.5, 23.0, 20.0)
    upper = _mesh_object(f"{name}_teeth_upper", warped(tv), tf, coll, smooth=False)
    tv2, tf2 = _teeth_arch(MOUTH_Y - 0.8, 8.0, 16.0, 21.0, 19.0)
    lower = _mesh_object(f"{name}_teeth_lower", warped(tv2), tf2, coll, smooth=False)
    tm = fmat.teeth_material(f"{name}_teeth")
    upper.data.materials.append(tm)
    lower.data.materials.append(tm)
    # mouth cavity: a dark bag behind the lips
    cv_, cf = _uv_sphere((0.0, MOUTH_Y - 4.0, -8.0), (27.0, 20.0, 26.0), 24, 12)
    cavity = _mesh_object(f"{name}_mouth", warped(cv_), cf, coll)
    cavity.data.materials.append(fmat.mouth_material(f"{name}_mouth"))
    extra += [upper, lower, cavity]

    lm68_mm = P[data["lm68_idx"]]
    anchors_extra = {"mouth_below": data["mouth_below"]}
    anchors = compute_anchors(
        lm68_mm, eye_centres={"L": eye_centre[1.0], "R": eye_centre[-1.0]},
        eye_radius=eye_r, margin_radius=margin_r,
        lid_contours={"L": {"upper": contours[1.0][0], "lower": contours[1.0][1]},
                      "R": {"upper": contours[-1.0][0], "lower": contours[-1.0][1]}})
    anchors.extra.update(anchors_extra)
    rig = rig_face(name, skin, P, anchors, ibug68_to_42(data["lm68_idx"]), extra, coll)
    for ob in [*eyes, upper, cavity]:
        ob.parent = rig.root
    lower.parent = rig.root
    lower.parent_type = "BONE"
    lower.parent_bone = "jaw"
    # bone parenting puts the child at the bone's tail; compensate so it stays put at rest
    bone = rig.root.data.bones["jaw"]
    lower.matrix_parent_inverse = (rig.root.matrix_world @ bone.matrix_local.copy()
                                   @ _translation(bone.length)).inverted()
    lm68 = data["lm68_idx"].copy()
    for k, i in outline_cheek_vertices(P0).items():  # the 68-point truth's (not the rig's)
        lm68[k] = i
    rig.lm68_vertex_indices = lm68
    rig.outline_candidates = outline_candidates(P0, lm68)
    rig.eye_objects = eyes
    rig.eye_radius_mm = eye_r
    rig.margin_radius_mm = margin_r
    bpy.context.view_layer.update()
    return rig


#: iBUG outline points found per view (the others are fixed vertices: the jaw and chin, 5-11,
#: whose outline is the jaw's edge against the neck, not a silhouette against the background)
OUTLINE_MARCHING = (0, 1, 2, 3, 4, 12, 13, 14, 15, 16)
OUTLINE_BAND_MM = 2.5  # half-width of a cross-section's band of vertices
OUTLINE_MIN_Z = -62.0  # the face, not the ear or the back of the head
OUTLINE_CENTRE = np.array([0.0, -45.0])  # (x, y) mm: the cheeks' rays start here
OUTLINE_TOP_Y = 1.0  # points 0 and 16 at the height of the outer eye corners
OUTLINE_CHEEKS = (0, 1, 2, 3, 13, 14, 15, 16)  # on the cheeks' silhouette (the rest: jaw, chin)
OUTLINE_VIEW_MM = 650.0  # the frontal view the cheeks' points are the silhouette of


def outline_cheek_vertices(P0: np.ndarray) -> dict:
    """iBUG index -> skin vertex, for the cheeks' outline points (``OUTLINE_CHEEKS``) of the
    built-in face: along rays in the image plane from ``OUTLINE_CENTRE`` (as if the 17
    outline points ran evenly from the temples at the eye corners' height round the chin),
    the vertex of the ray's band of skin (the face, not the ear) that projects furthest out
    in a frontal view from ``OUTLINE_VIEW_MM``: the cheek's silhouette. The jaw's and chin's
    points (4-12) stay the face's own landmark vertices, on the front of the jaw."""
    a = np.pi * np.arange(17) / 16.0
    targets = np.column_stack([-70.0 * np.cos(a), OUTLINE_TOP_Y + (CHIN_Y - OUTLINE_TOP_Y) * np.sin(a)])
    img = P0[:, :2] * (OUTLINE_VIEW_MM / (OUTLINE_VIEW_MM - P0[:, 2:3]))  # pinhole at z = D
    rel = P0[:, :2] - OUTLINE_CENTRE
    out = {}
    for k in OUTLINE_CHEEKS:
        u = (targets[k] - OUTLINE_CENTRE) / np.linalg.norm(targets[k] - OUTLINE_CENTRE)
        band = np.nonzero((np.abs(rel @ np.array([-u[1], u[0]])) < OUTLINE_BAND_MM)
                          & (rel @ u > 0.0) & (P0[:, 2] > OUTLINE_MIN_Z))[0]
        if len(band) == 0:
            raise RuntimeError(f"outline point {k}: no skin along its ray")
        out[k] = int(band[np.argmax((img[band] - OUTLINE_CENTRE) @ u)])
    return out


def outline_candidates(P0: np.ndarray, lm68: np.ndarray) -> dict:
    """iBUG index -> (skin vertices across its horizontal cross-section of the face, outward
    direction (3,) in the head frame), from the built-in face's vertices ``P0`` (n, 3) mm:
    the vertices within ``OUTLINE_BAND_MM`` of the landmark's height, on its side, from 20
    mm inside it to the ear (z > ``OUTLINE_MIN_Z``)."""
    out = {}
    for k in OUTLINE_MARCHING:
        T = P0[lm68[k]]
        side = np.sign(T[0])
        sel = ((np.abs(P0[:, 1] - T[1]) < OUTLINE_BAND_MM) & (np.sign(P0[:, 0]) == side)
               & (np.abs(P0[:, 0]) > abs(T[0]) - 20.0) & (P0[:, 2] > OUTLINE_MIN_Z)
               & (P0[:, 2] < T[2] + 30.0))
        rows = np.union1d(np.nonzero(sel)[0], [lm68[k]]).astype(np.int64)
        out[k] = (rows, np.array([side, 0.0, 0.0]))
    return out


def _translation(length):
    from mathutils import Matrix

    return Matrix.Translation((0.0, length, 0.0))
