"""Back-projection of 2-D landmarks onto the posed neutral face mesh.

For each landmark pixel the camera ray is intersected with the neutral face mesh
posed by ``theta = (R, t)``; the hit, mapped back to the head frame, gives the
noisy 3-D shape ``S~`` and the observation ``X~ = S~ - S0`` of paper section 4.
Rays that miss the mesh fall back to the point of the ray closest to the current
3-D estimate of that landmark.

Ray casting is local: each landmark owns the triangles within ``radius`` mm of its
neutral position (vectorised Moller-Trumbore, a fraction of a millisecond for 42
rays); only rays missing their patch go to trimesh's whole-mesh ray caster.

References
----------
Liao & Medioni, CVPR 2008, section 4 ("X~ can be computed by backprojecting u into
3D using a 3D face model") and Algorithm 3.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from facemanifold.errors import FileFormatError, InputError
from facemanifold.geometry import check_points


def load_face_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Read the neutral face mesh (``face.ply``; head frame, millimetres)."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"face mesh not found: {path}")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise FileFormatError(f"{path}: not a readable mesh ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise FileFormatError(f"{path}: no triangles in the face mesh")
    if not np.all(np.isfinite(mesh.vertices)):
        raise FileFormatError(f"{path}: mesh vertices contain NaN or inf")
    return mesh


@dataclass
class BackprojectResult:
    """points : (n, 3) head-frame mm; hit : (n,) bool (True: on the mesh, False: fallback)."""

    points: np.ndarray
    hit: np.ndarray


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
        tris0, tris1, tris2, owner = [], [], [], []
        for i, s in enumerate(S0):
            d = np.linalg.norm(centers - s, axis=1)
            near = d < 3.0
            near[tri_id[i]] = True
            nv = (fn[near] * areas[near, None]).sum(axis=0)
            normals[i] = nv / max(np.linalg.norm(nv), 1e-12)
            vd = np.min(np.linalg.norm(V[F] - s, axis=2), axis=1)
            sel = np.nonzero(vd < radius)[0]
            tris0.append(V[F[sel, 0]])
            tris1.append(V[F[sel, 1]])
            tris2.append(V[F[sel, 2]])
            owner.append(np.full(len(sel), i))
        if np.mean(normals[:, 2]) < 0:  # winding flipped: normals must point out of the face
            normals = -normals
        self.normals = normals
        self._v0 = np.concatenate(tris0)
        self._e1 = np.concatenate(tris1) - self._v0
        self._e2 = np.concatenate(tris2) - self._v0
        self._owner = np.concatenate(owner)
        self._counts = np.array([len(o) for o in owner])
        self._starts = np.concatenate([[0], np.cumsum(self._counts)[:-1]])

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
            ``points`` (n, 3) in the head frame.
        """
        pixels = check_points(pixels, 2, "pixels")
        n = self.n_landmarks
        if len(pixels) != n:
            raise InputError(f"expected {n} landmark pixels, got {len(pixels)}")
        ref = self.neutral_shape if reference is None else check_points(reference, 3, "reference")
        R = np.asarray(R, float)
        t = np.asarray(t, float).ravel()
        K = np.asarray(K, float)
        # rays through the pixels (K upper triangular with K[2] = [0, 0, 1])
        yc = (pixels[:, 1] - K[1, 2]) / K[1, 1]
        xc = (pixels[:, 0] - K[0, 2] - K[0, 1] * yc) / K[0, 0]
        d_cam = np.column_stack([xc, yc, np.ones(n)])
        d_cam /= np.sqrt(np.sum(d_cam**2, axis=1, keepdims=True))
        o = -R.T @ t  # camera centre in the head frame
        d = d_cam @ R  # = (R^T d_cam^T)^T
        s = self._patch_hits(o, d)
        hit = np.isfinite(s)
        pts = o[None] + np.where(hit, s, 0.0)[:, None] * d
        miss = np.nonzero(~hit)[0]
        if len(miss):
            locs, ray_idx, _ = self.mesh.ray.intersects_location(
                np.repeat(o[None], len(miss), axis=0), d[miss], multiple_hits=False
            )
            for loc, k in zip(locs, ray_idx):
                j = miss[k]
                # a hit far from the landmark is another part of the head (the ray went
                # through a hole of the mesh, e.g. an eye opening): not this landmark
                if np.linalg.norm(loc - ref[j]) <= self.max_jump:
                    pts[j] = loc
                    hit[j] = True
            still = miss[~hit[miss]]
            if len(still):
                # closest point on the ray to the reference landmark
                sj = np.maximum(np.sum((ref[still] - o) * d[still], axis=1), 0.0)
                pts[still] = o + sj[:, None] * d[still]
        return BackprojectResult(points=pts, hit=hit)

    def _patch_hits(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Nearest positive ray parameter per landmark (inf for a miss), Moller-Trumbore."""
        dd = d[self._owner]
        e1, e2 = self._e1, self._e2
        # cross products written out: np.cross is several times slower on small arrays
        px = dd[:, 1] * e2[:, 2] - dd[:, 2] * e2[:, 1]
        py = dd[:, 2] * e2[:, 0] - dd[:, 0] * e2[:, 2]
        pz = dd[:, 0] * e2[:, 1] - dd[:, 1] * e2[:, 0]
        det = e1[:, 0] * px + e1[:, 1] * py + e1[:, 2] * pz
        ok = np.abs(det) > 1e-12
        inv = 1.0 / np.where(ok, det, 1.0)
        tv = o[None] - self._v0
        u = (tv[:, 0] * px + tv[:, 1] * py + tv[:, 2] * pz) * inv
        qx = tv[:, 1] * e1[:, 2] - tv[:, 2] * e1[:, 1]
        qy = tv[:, 2] * e1[:, 0] - tv[:, 0] * e1[:, 2]
        qz = tv[:, 0] * e1[:, 1] - tv[:, 1] * e1[:, 0]
        v = (dd[:, 0] * qx + dd[:, 1] * qy + dd[:, 2] * qz) * inv
        s = (e2[:, 0] * qx + e2[:, 1] * qy + e2[:, 2] * qz) * inv
        eps = 1e-9
        good = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (s > 0)
        s = np.where(good, s, np.inf)
        out = np.full(self.n_landmarks, np.inf)
        has = self._counts > 0
        out[has] = np.minimum.reduceat(s, self._starts[has])
        return out


def backproject_landmarks(pixels: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                          surface: FaceSurface) -> np.ndarray:
    """Functional twin of :meth:`FaceSurface.backproject`: ``X~ = S~ - S0`` as (3n,)."""
    res = surface.backproject(pixels, R, t, K)
    return (res.points - surface.neutral_shape).ravel()
