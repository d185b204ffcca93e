"""Back-projection of 2-D landmarks onto the posed neutral face mesh.

For each landmark pixel the camera ray is intersected with the neutral face mesh
posed by ``theta = (R, t)``; the hit, mapped back to the head frame, gives the
noisy 3-D shape ``S~`` and the observation ``X~ = S~ - S0`` of paper section 4.
Rays that miss the mesh fall back to the point of the ray closest to the current
3-D estimate of that landmark.

Ray casting is local: each landmark owns the triangles within ``radius`` mm of its
neutral position and takes the nearest hit among them; only rays missing their patch
are cast on the whole mesh (first hit, as trimesh's ray caster finds it). Both casts are
one vectorised Moller-Trumbore in numpy after exact culling by bounding balls (each
triangle's, and those of fixed-size kd-ordered groups of triangles); the whole-mesh cast
stops where the ray leaves the ``max_jump`` ball around the reference (a first hit
beyond it would be rejected anyway).

References
----------
Liao & Medioni, CVPR 2008, section 4 ("X~ can be computed by backprojecting u into
3D using a 3D face model") and Algorithm 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from facemanifold.errors import InputError
from facemanifold.geometry import backproject_rays, check_points


@dataclass
class BackprojectResult:
    """points : (n, 3) head-frame mm; hit : (n,) bool (True: on the mesh, False: fallback);
    rays : (n, 3) the unit ray directions cast, head frame (each point lies on the ray
    from the camera centre ``-R^T t`` along its row)."""

    points: np.ndarray
    hit: np.ndarray
    rays: np.ndarray


class FaceSurface:
    """The neutral face mesh with per-landmark ray-casting patches and normals.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Neutral face, head frame (mm).
    neutral_shape : (n, 3) float
        ``S0``, the landmarks on the neutral mesh.
    radius : float
        Patch radius (mm) around each neutral landmark.
    max_offset : float
        Largest allowed distance (mm) from a landmark of ``S0`` to the mesh; beyond it the
        model and the mesh do not belong together and :class:`InputError` is raised.
    max_jump : float
        A whole-mesh hit farther than this (mm) from the landmark's reference position is
        rejected (the ray fell through a hole onto another part of the head) and the miss
        fallback is used.
    """

    def __init__(self, mesh: trimesh.Trimesh, neutral_shape: np.ndarray, *, radius: float = 15.0,
                 max_offset: float = 3.0, max_jump: float = 25.0):
        S0 = check_points(neutral_shape, 3, "neutral_shape")
        self.max_jump = float(max_jump)
        self.mesh = mesh
        self.neutral_shape = S0
        V = np.asarray(mesh.vertices, dtype=float)
        F = np.asarray(mesh.faces, dtype=np.int64)
        closest, dist, tri_id = trimesh.proximity.closest_point(mesh, S0)
        if np.max(dist) > max_offset:
            worst = int(np.argmax(dist))
            raise InputError(
                f"model/face mesh mismatch: landmark {worst} of the model's neutral shape is "
                f"{dist[worst]:.1f} mm from the face mesh (tolerance {max_offset} mm)"
            )
        # landmark normals: area-weighted face normals within 3 mm of the landmark
        fn = np.asarray(mesh.face_normals, dtype=float)
        centers = V[F].mean(axis=1)
        areas = np.asarray(mesh.area_faces, dtype=float)
        normals = np.zeros_like(S0)
        patches = []
        for i, s in enumerate(S0):
            d = np.linalg.norm(centers - s, axis=1)
            near = d < 3.0
            near[tri_id[i]] = True
            nv = (fn[near] * areas[near, None]).sum(axis=0)
            normals[i] = nv / max(np.linalg.norm(nv), 1e-12)
            vd = np.min(np.linalg.norm(V[F] - s, axis=2), axis=1)
            patches.append(np.nonzero(vd < radius)[0])
        if np.mean(normals[:, 2]) < 0:  # winding flipped: normals must point out of the face
            normals = -normals
        self.normals = normals
        # Triangle table, one row per triangle: bounding-ball centre (the centroid), the
        # Moller-Trumbore form v0, e1, e2, and the ball's squared radius (farthest vertex,
        # padded for rounding). The extra last row is a degenerate triangle (never hit,
        # radius^2 -1) that index -1 of the padded groups below points to.
        T = V[F]
        rad = np.max(np.linalg.norm(T - centers[:, None], axis=2), axis=1)
        rad = rad * (1.0 + 1e-6) + 1e-6
        tab = np.zeros((len(F) + 1, 13))
        tab[:-1, 0:3] = centers
        tab[:-1, 3:6] = T[:, 0]
        tab[:-1, 6:9] = T[:, 1] - T[:, 0]
        tab[:-1, 9:12] = T[:, 2] - T[:, 0]
        tab[:-1, 12] = rad**2
        tab[-1, 12] = -1.0
        self._tab = tab
        # two-level culling (exact: a ray meets a triangle only inside its ball, and each
        # group's ball holds its triangles' balls): the triangles of every landmark patch,
        # and of the whole mesh, in kd-tree order cut into fixed-size groups
        groups, owner = [], []
        for i, sel in enumerate(patches):
            g = _kd_groups(centers, sel, _PATCH_GROUP)
            groups.append(g)
            owner.append(np.full(len(g), i))
        self._pg = np.concatenate(groups) if groups else np.zeros((0, _PATCH_GROUP), np.int64)
        self._pg_owner = np.concatenate(owner).astype(np.int64) if owner else np.zeros(0, np.int64)
        self._pg_c, self._pg_r2 = _group_balls(self._pg, centers, rad)
        self._wg = _kd_groups(centers, np.arange(len(F)), _MESH_GROUP)
        self._wg_c, self._wg_r2 = _group_balls(self._wg, centers, rad)
        self._wg_r = np.sqrt(self._wg_r2)

    @property
    def n_landmarks(self) -> int:
        return len(self.neutral_shape)

    def backproject(self, pixels: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                    reference: np.ndarray | None = None) -> BackprojectResult:
        """Intersect the rays of ``pixels`` (n, 2) with the mesh posed by ``(R, t)``.

        Parameters
        ----------
        pixels : (n, 2) float
            Landmark pixels, one per landmark of ``neutral_shape``.
        R, t : (3, 3), (3,) float
            Head -> camera pose.
        K : (3, 3) float
            Intrinsics.
        reference : (n, 3) float, optional
            Current 3-D landmark estimate (head frame) for the miss fallback; default ``S0``.

        Returns
        -------
        BackprojectResult
            ``points`` (n, 3) in the head frame, and the ``rays`` cast.
        """
        pixels = check_points(pixels, 2, "pixels")
        n = self.n_landmarks
        if len(pixels) != n:
            raise InputError(f"expected {n} landmark pixels, got {len(pixels)}")
        ref = self.neutral_shape if reference is None else check_points(reference, 3, "reference")
        R = np.asarray(R, float)
        t = np.asarray(t, float).ravel()
        K = np.asarray(K, float)
        d_cam = backproject_rays(pixels, K)
        o = -R.T @ t  # camera centre in the head frame
        d = d_cam @ R  # = (R^T d_cam^T)^T
        s = self._patch_hits(o, d)
        hit = np.isfinite(s)
        pts = o[None] + np.where(hit, s, 0.0)[:, None] * d
        miss = np.nonzero(~hit)[0]
        if len(miss):
            # first hit on the whole mesh (what trimesh's ``intersects_location`` with
            # ``multiple_hits=False`` returns, see ``mesh_first_hits``)
            # only a hit within max_jump of the reference is kept, so the search along each
            # ray can stop where the ray leaves that ball (a first hit beyond it is rejected
            # anyway); a ray passing farther than max_jump from the reference is not cast
            dm = d[miss]
            s_ref = np.einsum("ij,ij->i", ref[miss] - o, dm)
            off2 = np.einsum("ij,ij->i", ref[miss] - o, ref[miss] - o) - s_ref**2
            reach = self.max_jump**2 - off2
            cast = np.nonzero(reach >= 0)[0]
            if len(cast):
                s_max = s_ref[cast] + np.sqrt(reach[cast])
                sm = self.mesh_first_hits(o, dm[cast], s_max=s_max)
                loc = o + np.where(np.isfinite(sm), sm, 0.0)[:, None] * dm[cast]
                j = miss[cast]
                # a hit far from the landmark is another part of the head (the ray went
                # through a hole of the mesh, e.g. an eye opening): not this landmark
                ok = np.isfinite(sm) & (np.linalg.norm(loc - ref[j], axis=1) <= self.max_jump)
                pts[j[ok]] = loc[ok]
                hit[j[ok]] = True
            still = miss[~hit[miss]]
            if len(still):
                # closest point on the ray to the reference landmark
                sj = np.maximum(np.sum((ref[still] - o) * d[still], axis=1), 0.0)
                pts[still] = o + sj[:, None] * d[still]
        return BackprojectResult(points=pts, hit=hit, rays=d)

    @staticmethod
    def _moller_trumbore(o, dd, v0, e1, e2) -> np.ndarray:
        """Ray parameter of each (ray, triangle) pair (rows of ``dd``, ``v0``, ``e1``,
        ``e2``; common origin ``o``); inf where the ray misses the triangle."""
        # cross products written out: np.cross is several times slower on small arrays
        px = dd[:, 1] * e2[:, 2] - dd[:, 2] * e2[:, 1]
        py = dd[:, 2] * e2[:, 0] - dd[:, 0] * e2[:, 2]
        pz = dd[:, 0] * e2[:, 1] - dd[:, 1] * e2[:, 0]
        det = e1[:, 0] * px + e1[:, 1] * py + e1[:, 2] * pz
        ok = np.abs(det) > 1e-12
        inv = 1.0 / np.where(ok, det, 1.0)
        tv = o[None] - v0
        u = (tv[:, 0] * px + tv[:, 1] * py + tv[:, 2] * pz) * inv
        qx = tv[:, 1] * e1[:, 2] - tv[:, 2] * e1[:, 1]
        qy = tv[:, 2] * e1[:, 0] - tv[:, 0] * e1[:, 2]
        qz = tv[:, 0] * e1[:, 1] - tv[:, 1] * e1[:, 0]
        v = (dd[:, 0] * qx + dd[:, 1] * qy + dd[:, 2] * qz) * inv
        s = (e2[:, 0] * qx + e2[:, 1] * qy + e2[:, 2] * qz) * inv
        eps = 1e-9
        good = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (s > 0)
        return np.where(good, s, np.inf)

    def _pair_hits(self, o: np.ndarray, d: np.ndarray, tri: np.ndarray, ray: np.ndarray,
                   n_rays: int, s_max: np.ndarray | None = None) -> np.ndarray:
        """Nearest positive ray parameter per ray (inf: none) over candidate (triangle, ray)
        pairs: triangle-ball test, then Moller-Trumbore on the survivors. With ``s_max``
        (per ray) triangles whose ball starts beyond it along the ray are skipped."""
        out = np.full(n_rays, np.inf)
        if len(tri) == 0:
            return out
        T = np.take(self._tab, tri, axis=0)
        dd = np.take(d, ray, axis=0)
        w = T[:, 0:3] - o
        tp = np.einsum("ij,ij->i", w, dd)
        r2 = T[:, 12]
        keep = np.einsum("ij,ij->i", w, w) - tp * tp <= r2
        if s_max is not None:
            keep &= tp <= s_max[ray] + np.sqrt(np.maximum(r2, 0.0))
        k = np.nonzero(keep)[0]
        if len(k) == 0:
            return out
        T, dd, ray = T[k], dd[k], ray[k]
        s = self._moller_trumbore(o, dd, T[:, 3:6], T[:, 6:9], T[:, 9:12])
        np.minimum.at(out, ray, s)
        return out

    def _patch_hits(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Nearest positive ray parameter per landmark within its patch (inf for a miss);
        ``d`` (n, 3) unit rows, one ray per landmark."""
        dg = np.take(d, self._pg_owner, axis=0)
        w = self._pg_c - o
        tp = np.einsum("ij,ij->i", w, dg)
        g = np.nonzero(np.einsum("ij,ij->i", w, w) - tp * tp <= self._pg_r2)[0]
        B = self._pg.shape[1]
        return self._pair_hits(o, d, self._pg[g].ravel(), np.repeat(self._pg_owner[g], B),
                               self.n_landmarks)

    def mesh_first_hits(self, o: np.ndarray, d: np.ndarray, s_max: np.ndarray | None = None
                        ) -> np.ndarray:
        """Ray parameter of the first hit on the whole mesh (inf: none) for rays from ``o``
        along the unit rows of ``d`` (m, 3), as trimesh's ``intersects_location`` with
        ``multiple_hits=False`` finds it (tested), by exact ball culling + Moller-Trumbore.

        ``s_max`` (m,), optional: search each ray only up to there; a ray whose first hit
        lies beyond it may return that hit or inf.
        """
        d = np.atleast_2d(np.asarray(d, dtype=float))
        o = np.asarray(o, dtype=float)
        w = self._wg_c - o
        tp = w @ d.T  # (G, m)
        ww = np.einsum("ij,ij->i", w, w)
        near = ww[:, None] - tp * tp <= self._wg_r2[:, None]
        if s_max is not None:
            s_max = np.asarray(s_max, dtype=float).ravel()
            near &= tp <= s_max[None] + self._wg_r[:, None]
        gi, ri = np.nonzero(near)
        B = self._wg.shape[1]
        return self._pair_hits(o, d, self._wg[gi].ravel(), np.repeat(ri, B), len(d), s_max)


_PATCH_GROUP = 8  # triangles per culling group of a landmark patch
_MESH_GROUP = 32  # triangles per culling group of the whole mesh


def _kd_groups(centers: np.ndarray, idx: np.ndarray, size: int) -> np.ndarray:
    """Triangle indices ``idx`` in kd-tree order of their centroids (median splits along
    the widest axis), cut into groups of ``size``: (G, size), short groups padded with -1."""
    out: list[np.ndarray] = []

    def split(ix: np.ndarray) -> None:
        if len(ix) <= size:
            out.append(ix)
            return
        p = centers[ix]
        order = ix[np.argsort(p[:, int(np.argmax(np.ptp(p, axis=0)))], kind="stable")]
        half = size * int(np.ceil(len(ix) / (2 * size)))
        split(order[:half])
        split(order[half:])

    if len(idx):
        split(np.asarray(idx, dtype=np.int64))
    G = np.full((len(out), size), -1, dtype=np.int64)
    for g, ix in enumerate(out):
        G[g, :len(ix)] = ix
    return G


def _group_balls(groups: np.ndarray, centers: np.ndarray, rad: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Centre (G, 3) and squared radius (G,) of a ball holding every member's ball."""
    c = np.zeros((len(groups), 3))
    r2 = np.zeros(len(groups))
    for g, row in enumerate(groups):
        m = row[row >= 0]
        c[g] = centers[m].mean(axis=0)
        r = np.max(np.linalg.norm(centers[m] - c[g], axis=1) + rad[m])
        r2[g] = (r * (1.0 + 1e-9) + 1e-9) ** 2
    return c, r2
