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
near an eye (mouth) the lift is ``+lambda`` on the upper lid (lip), ``-lambda`` on
the lower one and 0 at the corners, fading smoothly to 0 away from the eye
(mouth). The side comes from path lengths along the mesh to the upper and to the
lower landmarks (Dijkstra over the edges): across an eye opening or the mouth
slit the other side is only reachable around the corners, so seam vertices that
nearly touch still fall on the side they are connected to. An upper-lid vertex
is then ``2 lambda`` away from every lower-lid landmark in the lifted space and
follows the upper-lid landmarks (and the corners, which sit at lift 0 and are
shared).

Properties: exact at the landmarks (``W[lm] = I``), smooth (C2 in the lifted
coordinates, which are smooth functions of position), zero beyond the support
radius (back of the head, neck), zero on mesh islands that carry no landmark
(eyeballs, teeth).
"""

from __future__ import annotations

import numpy as np

from ._compat import landmarks

_POS = {i: k for k, i in enumerate(landmarks.IBUG68_INDICES)}


def wendland(r: np.ndarray) -> np.ndarray:
    """phi(r) = (1 - r)^5 (5 r + 1) for r < 1, else 0 (C2, positive definite in R^5)."""
    r = np.clip(r, 0.0, 1.0)
    return (1.0 - r) ** 5 * (5.0 * r + 1.0)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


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


def graph_distance(P: np.ndarray, edges: np.ndarray | None, sources: np.ndarray,
                   limit: float = np.inf) -> np.ndarray:
    """(n,) shortest-path length along mesh edges from the nearest of ``sources`` (Dijkstra),
    ``inf`` beyond ``limit``; straight-line distance where there are no edges."""
    sources = np.asarray(sources, dtype=np.int64)
    if edges is None or len(edges) == 0:
        d = np.linalg.norm(P[:, None] - P[sources][None], axis=2).min(axis=1)
        return np.where(d <= limit, d, np.inf)
    import heapq

    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    e = np.concatenate([e, e[:, ::-1]])
    order = np.argsort(e[:, 0], kind="stable")
    nbr = e[order, 1]
    w = np.linalg.norm(P[e[order, 0]] - P[nbr], axis=1)
    start = np.searchsorted(e[order, 0], np.arange(len(P) + 1))
    dist = np.full(len(P), np.inf)
    dist[sources] = 0.0
    heap = [(0.0, int(v)) for v in sources]
    heapq.heapify(heap)
    while heap:
        d, v = heapq.heappop(heap)
        if d > dist[v] or d > limit:
            continue
        for k in range(start[v], start[v + 1]):
            nd = d + w[k]
            u = nbr[k]
            if nd < dist[u] and nd <= limit:
                dist[u] = nd
                heapq.heappush(heap, (nd, int(u)))
    return dist


# (upper landmarks, lower landmarks), iBUG-68 indices; corners belong to neither
_SIDES = {
    "eyes": ((37, 38, 43, 44), (40, 41, 46, 47), (36, 39, 42, 45)),
    "mouth": ((49, 50, 51, 52, 53), (55, 56, 57, 58, 59), (48, 54)),
}


def part_lifts(P: np.ndarray, lm_idx: np.ndarray, edges: np.ndarray | None = None
               ) -> tuple[np.ndarray, float]:
    """Lift coordinates (n, 2) mm (eyes, mouth) of the mesh vertices, and the face scale (mm).

    A vertex's side is decided by its distance along the mesh to the upper and to the
    lower landmarks of the part: across an eye opening or the mouth slit the lower lid
    (lip) is only reachable around the corners, so even coincident seam vertices fall on
    the side they are connected to. ``lift = lambda tanh((d_lower - d_upper) / w) c g``:
    ``c`` rises from 0 at the corners (where the lids or lips meet and must stay closed)
    to 1, ``g`` fades from 1 to 0 with the distance to the part.
    """
    L = P[lm_idx]
    scale = float(np.linalg.norm(L[_POS[45]] - L[_POS[36]]))  # outer eye corners, ~90 mm
    if not np.isfinite(scale) or scale < 1e-6:
        raise ValueError("the outer eye corner landmarks coincide: cannot size the face")
    lam = 0.14 * scale  # separation of the two sides (mm)
    width = 0.03 * scale  # how fast the side saturates (mm of path-length difference)
    out = np.zeros((len(P), 2))
    parts = (("eyes", 0.07, 0.16, 0.04), ("mouth", 0.09, 0.2, 0.1))
    for col, (part, r_in, r_out, r_corner) in enumerate(parts):
        up, lo, corners = _SIDES[part]
        limit = 3.0 * r_out * scale
        d_up = graph_distance(P, edges, lm_idx[[_POS[i] for i in up]], limit)
        d_lo = graph_distance(P, edges, lm_idx[[_POS[i] for i in lo]], limit)
        near = np.minimum(d_up, d_lo)
        g = 1.0 - _smoothstep((near - r_in * scale) / ((r_out - r_in) * scale))
        big = 50.0 * width  # beyond the search radius: saturated, whichever side was reached
        diff = np.clip(np.nan_to_num(d_lo, posinf=1e9) - np.nan_to_num(d_up, posinf=1e9), -big, big)
        side = np.tanh(diff / width)
        # where the lids (lips) meet, both sides move with the corner: the seam stays closed
        d_c = graph_distance(P, edges, lm_idx[[_POS[i] for i in corners]], limit)
        side = side * _smoothstep(np.where(np.isfinite(d_c), d_c, np.inf) / (r_corner * scale))
        out[:, col] = np.where(np.isfinite(near), lam * side * g, 0.0)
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
    lift, scale = part_lifts(P, lm_idx, edges)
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
