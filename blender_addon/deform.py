"""Spread the 42 landmark displacements over a whole face mesh (numpy only; no bpy).

The displacement of every vertex is a fixed linear blend of the landmark
displacements, ``d_v = sum_j W[v, j] D_j``, so one weight matrix ``W`` (n, 42),
computed once from the rest mesh, turns each baked Algorithm 1 output into a
shape key.

``W`` is compactly supported radial-basis interpolation (Wendland's C2 function
phi(r) = (1 - r)^5_+ (5 r + 1), positive definite in up to 5 dimensions) in a
*lifted* space: each vertex is the 5-vector ``(x, y, z, lift_eyes, lift_mouth)``.
The lifts separate the parts that touch but must move apart (Liao & Medioni's
landmarks have an upper and a lower lid per eye and an upper and a lower lip):
near an eye (mouth) the lift is ``+lambda`` above the line through its corners,
``-lambda`` below it and 0 at the corners, fading smoothly to 0 away from the
eye (mouth). An upper-lid vertex is then ``2 lambda`` away from every lower-lid
landmark in the lifted space and follows the upper-lid landmarks (and the
corners, which sit at lift 0 and are shared). The side is taken from the vertex
averaged with its one-ring, so coincident seam vertices of a closed mouth or
eye still fall on the side they are connected to.

Properties: exact at the landmarks (``W[lm] = I``), smooth (C2 in the lifted
coordinates, which are smooth functions of position), zero beyond the support
radius (back of the head, neck), zero on mesh islands that carry no landmark
(eyeballs, teeth).
"""

from __future__ import annotations

import numpy as np

from ._compat import landmarks

_POS = {i: k for k, i in enumerate(landmarks.IBUG68_INDICES)}
# (corner a, corner b) per part, iBUG-68 indices.
_EYES = ((36, 39), (42, 45))
_MOUTH = ((48, 54),)


def wendland(r: np.ndarray) -> np.ndarray:
    """phi(r) = (1 - r)^5 (5 r + 1) for r < 1, else 0 (C2, positive definite in R^5)."""
    r = np.clip(r, 0.0, 1.0)
    return (1.0 - r) ** 5 * (5.0 * r + 1.0)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def ring_mean(P: np.ndarray, edges: np.ndarray | None) -> np.ndarray:
    """(n, 3): mean of each vertex's neighbours (the vertex itself where it has none)."""
    if edges is None or len(edges) == 0:
        return P.copy()
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    acc = np.zeros_like(P)
    cnt = np.zeros(len(P))
    for a, b in ((0, 1), (1, 0)):
        np.add.at(acc, e[:, a], P[e[:, b]])
        np.add.at(cnt, e[:, a], 1.0)
    out = P.copy()
    has = cnt > 0
    out[has] = acc[has] / cnt[has, None]
    return out


def components(n: int, edges: np.ndarray | None) -> np.ndarray:
    """(n,) connected-component label of each vertex (smallest vertex index in it)."""
    lab = np.arange(n)
    if edges is None or len(edges) == 0:
        return lab
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    while True:
        m = np.minimum(lab[e[:, 0]], lab[e[:, 1]])
        new = lab.copy()
        np.minimum.at(new, e[:, 0], m)
        np.minimum.at(new, e[:, 1], m)
        new = new[new]  # pointer jumping: converges in O(log diameter) rounds
        if np.array_equal(new, lab):
            return lab
        lab = new


def part_lifts(P: np.ndarray, L: np.ndarray, P_side: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Lift coordinates (n, 2) mm (eyes, mouth) of points P (n, 3), and the face scale (mm).

    ``L`` (42, 3): the landmarks of the rest mesh, head frame mm (x left, y up, z out).
    ``P_side``: positions used to decide the side (default P; see module docstring).
    """
    P_side = P if P_side is None else P_side
    scale = float(np.linalg.norm(L[_POS[45]] - L[_POS[36]]))  # outer eye corners, ~90 mm
    if not np.isfinite(scale) or scale < 1e-6:
        raise ValueError("the outer eye corner landmarks coincide: cannot size the face")
    lam = 0.14 * scale  # separation of the two sides (mm)
    width = 0.014 * scale  # sharpness of the seam (mm)
    up = np.array([0.0, 1.0, 0.0])
    out = np.zeros((len(P), 2))
    for col, parts, h_in, h_out, margin in ((0, _EYES, 0.07, 0.16, 0.5), (1, _MOUTH, 0.09, 0.2, 0.25)):
        for ia, ib in parts:
            a, b = L[_POS[ia]], L[_POS[ib]]
            m, u = 0.5 * (a + b), b - a
            half = 0.5 * float(np.linalg.norm(u))
            u = u / (2.0 * half)
            n = up - (up @ u) * u
            n /= np.linalg.norm(n)
            t = (P - m) @ u
            h = (P_side - m) @ n
            g_t = 1.0 - _smoothstep((np.abs(t) - half) / (margin * half))
            g_h = 1.0 - _smoothstep((np.abs(h) - h_in * scale) / ((h_out - h_in) * scale))
            out[:, col] += lam * np.tanh(h / width) * g_t * g_h
    return out, scale


def deformation_weights(P: np.ndarray, lm_idx: np.ndarray, edges: np.ndarray | None = None, *,
                        support: float = 0.5, mask_islands: bool = True) -> np.ndarray:
    """Weights W (n, 42): vertex displacement = W @ landmark displacement.

    Parameters
    ----------
    P : (n, 3) float
        Rest vertex positions, head frame mm.
    lm_idx : (42,) int
        Vertex index of each landmark, in ``facemanifold.landmarks`` order.
    edges : (m, 2) int, optional
        Mesh edges: side decision for seam vertices and island masking.
    support : float
        Kernel radius as a fraction of the outer-eye-corner distance (~45 mm).
    """
    P = np.asarray(P, dtype=float)
    lm_idx = np.asarray(lm_idx, dtype=np.int64).reshape(-1)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"vertices: expected (n, 3), got {P.shape}")
    if lm_idx.size != landmarks.N_LANDMARKS:
        raise ValueError(f"expected {landmarks.N_LANDMARKS} landmark vertices, got {lm_idx.size}")
    if lm_idx.min() < 0 or lm_idx.max() >= len(P):
        raise ValueError("landmark vertex index out of range for this mesh")
    if np.unique(lm_idx).size != lm_idx.size:
        raise ValueError("landmark vertex indices must be 42 distinct vertices")
    L = P[lm_idx]
    side = 0.5 * (P + ring_mean(P, edges))
    lift, scale = part_lifts(P, L, side)
    Q = np.hstack([P, lift])
    S = support * scale
    Ql = Q[lm_idx]
    A = wendland(np.linalg.norm(Ql[:, None] - Ql[None], axis=2) / S)
    W = np.empty((len(P), lm_idx.size))
    for lo in range(0, len(P), 4096):  # chunks keep the (chunk, 42, 5) temporary small
        q = Q[lo : lo + 4096]
        W[lo : lo + 4096] = wendland(np.linalg.norm(q[:, None] - Ql[None], axis=2) / S)
    W = np.linalg.solve(A.T, W.T).T  # W = Phi A^-1 (A symmetric positive definite)
    if mask_islands and edges is not None and len(edges):
        comp = components(len(P), edges)
        W[~np.isin(comp, comp[lm_idx])] = 0.0
    W[lm_idx] = np.eye(lm_idx.size)  # exact (removes round-off)
    return W
