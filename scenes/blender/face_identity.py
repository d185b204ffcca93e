"""The geometry of an identity: a smooth warp of the built-in face's head frame (numpy only,
no bpy).

    warp = IdentityWarp(identity)          # facemanifold.identity.Identity
    P2 = warp(P)                           # (n, 3) head-frame mm -> (n, 3)
    warp.eye_centre[+1.0], warp.eye_scale  # the moved eyeball (subject's left: +1)

The warp is a sum of displacement fields, each a named parameter of
``facemanifold.identity.PARAMETERS`` times a smooth window on a feature of the built-in
face (its dimensions are in ``scenes/blender/face_builder.py``: eyes at (+-32, 0, 0),
brows at y ~ 15, nose tip at y ~ -33, mouth at y = -63, chin at y ~ -118). Round each eye
it becomes a similarity (the eye's own shift, scale ``1 + eye_size`` and tilt), blended
into the fields from ``EYE_RIGID_MM`` to ``EYE_RIGID_MM + EYE_BLEND_MM``: the lid margins
stay on a sphere about the moved eyeball, so the rig's lids still slide over it. The rig
is then placed from the warped landmarks (``face_rig.compute_anchors``), so every
identity has all eight expressions. Texture and colour masks are computed on the built-in
face before the warp and travel with the surface.
"""

from __future__ import annotations

import numpy as np

from scenes.blender.face_rig import smoothstep as _s

EYE_CENTRES = {1.0: np.array([32.0, 0.0, 0.0]), -1.0: np.array([-32.0, 0.0, 0.0])}
EYE_RIGID_MM = 14.2  # within this of an eyeball centre the warp is the eye's similarity
EYE_BLEND_MM = 8.0  # ... blended into the face's fields over this much further


def _g(u):
    return np.exp(-u * u)


def _rz(deg):
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: the identity's own local shape: this many seeded bumps over the face
DETAIL_BUMPS = 64


def _detail_bumps(seed: int, amplitude_mm: float):
    """(centres (k, 2) mm in x, y; radii (k,) mm; amplitudes (k,) mm) or None when 0."""
    if amplitude_mm == 0.0:
        return None
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB0B5]))
    c = np.column_stack([rng.uniform(-62.0, 62.0, DETAIL_BUMPS), rng.uniform(-125.0, 35.0, DETAIL_BUMPS)])
    r = rng.uniform(7.0, 18.0, DETAIL_BUMPS)
    a = rng.normal(0.0, amplitude_mm, DETAIL_BUMPS)
    return c, r, a


class IdentityWarp:
    """The identity's warp of head-frame points (mm); see the module docstring."""

    def __init__(self, identity):
        self.v = {k: float(v) for k, v in identity.as_dict().items()
                  if isinstance(v, int | float) and not isinstance(v, bool)}
        self.eye_scale = 1.0 + self.v["eye_size"]
        self._detail = _detail_bumps(int(self.v["shape_seed"]), self.v["shape_detail"])
        self.eye_centre = {s: self._fields(c[None])[0] for s, c in EYE_CENTRES.items()}
        self._eye_rot = {s: _rz(s * self.v["eye_tilt"]) for s in EYE_CENTRES}

    # ----------------------------------------------------------------- face fields
    def _fields(self, P: np.ndarray) -> np.ndarray:
        v = self.v
        X, Y, Z = P[:, 0], P[:, 1], P[:, 2]
        ax = np.abs(X)
        sx = np.sign(X)
        front = _s((Z + 10.0) / 30.0)  # the face, not the back of the head
        D = np.zeros_like(P)
        # whole head width
        D[:, 0] += v["head_width"] * X
        # face below the eyes longer, forehead above the brows higher (neck follows the chin)
        D[:, 1] += v["face_length"] * np.minimum(Y, 0.0) * _s(-Y / 30.0)
        D[:, 1] += v["forehead_height"] * np.maximum(Y - 18.0, 0.0) * _s((Y - 18.0) / 20.0)
        # jaw width: lower face wider/narrower, fading above the mouth and down the neck
        jaw = _s((-Y - 45.0) / 45.0) * (1.0 - _s((-Y - 140.0) / 30.0))
        D[:, 0] += v["jaw_width"] * X * jaw * _s((Z + 60.0) / 40.0)
        # chin: down and forward
        chin = _g(X / 30.0) * _s((-Y - 78.0) / 28.0) * (1.0 - _s((-Y - 150.0) / 25.0))
        D[:, 1] -= v["chin_length"] * chin * front
        D[:, 2] += v["chin_projection"] * _g(X / 24.0) * _g((Y + 104.0) / 16.0) * front
        # cheekbones and cheeks, outwards along the ray from the head's centre
        radial = P - np.array([0.0, -10.0, -78.0])
        radial /= np.linalg.norm(radial, axis=1, keepdims=True) + 1e-9
        cheek = v["cheekbones"] * _g((ax - 50.0) / 14.0) * _g((Y + 18.0) / 11.0)
        cheek += v["cheek_fullness"] * _g((ax - 44.0) / 17.0) * _g((Y + 66.0) / 19.0)
        age = float(np.clip((v["age"] - 30.0) / 45.0, 0.0, 1.0))
        cheek = cheek + self._detail_field(P)
        D += (cheek * front)[:, None] * radial
        # age: jowls sag, the lower cheeks drop a little
        D[:, 1] -= 4.0 * age * _g((ax - 42.0) / 14.0) * _g((Y + 92.0) / 16.0) * front
        # brow ridge forward
        D[:, 2] += v["brow_ridge"] * _g((Y - 16.0) / 7.0) * np.exp(-((X / 50.0) ** 4)) * front
        # eye sockets: the skin round each eye (lids excepted) set back or forward
        for E in EYE_CENTRES.values():
            de = np.linalg.norm(P - E, axis=1)
            D[:, 2] -= v["eye_socket"] * _g((de - 19.0) / 7.0) * front
        # brows: the brow region up, its outer half arched
        brow = _g((Y - 17.0) / 8.0) * _g((ax - 30.0) / 22.0) * front
        D[:, 1] += (v["brow_height"] + v["brow_arch"] * _s((ax - 22.0) / 18.0)) * brow
        # nose: projection (bridge), length (tip and alae down), width at the alae
        nose_y = _s((Y + 52.0) / 6.0) * _s((10.0 - Y) / 8.0)
        nose = _g(X / 17.0) * nose_y * front
        D[:, 2] += v["nose_bridge"] * np.maximum(Z - 28.0, 0.0) * nose
        D[:, 1] -= v["nose_length"] * 33.0 * np.clip(-Y / 33.0, 0.0, 1.0) ** 1.5 * nose \
            * (1.0 - _s((-Y - 40.0) / 14.0) * 0.6)
        D[:, 0] += v["nose_width"] * X * _g(X / 20.0) * _g((Y + 40.0) / 10.0) * nose_y * front
        # eye spacing: each eye's region moves outwards
        D[:, 0] += v["eye_spacing"] * sx * _g((ax - 32.0) / 16.0) * _g(Y / 16.0)
        # mouth width and lip thickness (about the slit at y = -63)
        mouth = _g((Y + 63.0) / 13.0) * (1.0 - _s((ax - 30.0) / 18.0)) * front
        D[:, 0] += v["mouth_width"] * X * mouth
        lips = _g((Y + 63.0) / 11.0) * _g(X / 30.0) * front
        D[:, 1] += v["lip_thickness"] * 0.9 * (Y + 63.0) * lips
        D[:, 2] += v["lip_thickness"] * 3.0 * lips * _g((Y + 63.0) / 8.0)
        # ears: bigger and standing out (about their root at |x| ~ 70, y ~ -6, z ~ -84)
        ear = _s((ax - 62.0) / 10.0) * _g((Y + 6.0) / 30.0) * _g((Z + 84.0) / 18.0)
        D[:, 0] += v["ear_size"] * 14.0 * sx * ear
        D[:, 1] += v["ear_size"] * 0.4 * (Y + 6.0) * ear
        return P + D

    def _detail_field(self, P: np.ndarray) -> np.ndarray:
        """(n,) mm: the sum of the identity's seeded bumps (its own local shape)."""
        if self._detail is None:
            return np.zeros(len(P))
        c, r, a = self._detail
        d2 = ((P[:, None, :2] - c[None]) ** 2).sum(-1) / (r[None] ** 2)
        return (a[None] * np.exp(-d2)).sum(axis=1)

    # ----------------------------------------------------------------- the warp
    def eye_similarity(self, side: float, P: np.ndarray) -> np.ndarray:
        """(n, 3): the similarity that carries the built-in eye ``side`` onto this identity's."""
        E = EYE_CENTRES[side]
        return self.eye_centre[side] + self.eye_scale * (P - E) @ self._eye_rot[side].T

    def __call__(self, P: np.ndarray) -> np.ndarray:
        P = np.asarray(P, dtype=float)
        out = self._fields(P)
        for side, E in EYE_CENTRES.items():
            d = np.linalg.norm(P - E, axis=1)
            w = 1.0 - _s((d - EYE_RIGID_MM) / EYE_BLEND_MM)
            sel = w > 0
            if np.any(sel):
                out[sel] = (1.0 - w[sel, None]) * out[sel] + w[sel, None] * self.eye_similarity(
                    side, P[sel])
        return out
