"""Head pose from 2-D/3-D correspondences: the paper's eq. 10 by robust Levenberg-Marquardt.

``theta = argmin sum_i w_i rho(|F(P_i; theta) - p_i|)`` over the axis-angle rotation and the
translation of the head (head -> camera, ``X_cam = R X_head + t``, mm; see
:mod:`facemanifold.geometry`). ``rho`` is Huber or Tukey's biweight, solved by iteratively
reweighted least squares inside LM; ``w_i`` are per-landmark weights (detector confidence,
self-occlusion visibility).

References
----------
Liao & Medioni, CVPR 2008, eq. 10 ("can be solved by ... Gauss-Newton").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from facemanifold.errors import InputError
from facemanifold.geometry import check_points, rodrigues, rotation_to_rodrigues

#: Tuning constants (in units of the robust residual scale) for 95% Gaussian efficiency.
HUBER_C = 1.345
TUKEY_C = 4.685


@dataclass
class PoseResult:
    """Result of :func:`estimate_pose`.

    R : (3, 3) float       head -> camera rotation
    t : (3,) float          head -> camera translation (mm)
    rvec : (3,) float       axis-angle of ``R`` (radians)
    weights : (n,) float    final total weights (input weight x robust weight)
    residuals : (n,) float  final reprojection error per point (pixels)
    rms : float             weighted RMS reprojection error (pixels)
    scale : float           robust residual scale used (pixels)
    n_iter : int
    converged : bool
    """

    R: np.ndarray
    t: np.ndarray
    rvec: np.ndarray
    weights: np.ndarray
    residuals: np.ndarray
    rms: float
    scale: float
    n_iter: int
    converged: bool


def robust_weights(r: np.ndarray, scale: float, loss: str) -> np.ndarray:
    """IRLS weights psi(r)/r for residual norms ``r`` (n,) at residual ``scale`` (scalar or (n,))."""
    u = np.abs(r) / np.maximum(scale, 1e-12)
    if loss == "l2":
        return np.ones_like(u)
    if loss == "huber":
        return np.where(u <= HUBER_C, 1.0, HUBER_C / np.maximum(u, 1e-12))
    if loss == "tukey":
        return np.where(u < TUKEY_C, (1.0 - (u / TUKEY_C) ** 2) ** 2, 0.0)
    raise InputError(f"unknown robust loss {loss!r} (use 'l2', 'huber' or 'tukey')")


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    keep = w > 0
    x, w = x[keep], w[keep]
    if len(x) == 0:
        return 0.0
    o = np.argsort(x)
    cw = np.cumsum(w[o])
    return float(x[o][np.searchsorted(cw, 0.5 * cw[-1])])


def project_with_jacobian(P: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray):
    """Pixels (n, 2) of head points ``P`` (n, 3) and the Jacobian (n, 2, 6) with respect to
    a left rotation increment ``omega`` (``R <- exp(omega) R``) and ``t``.

    Returns ``(uv, J, z)`` with ``z`` (n,) the camera depths.
    """
    RP = P @ R.T
    Xc = RP + t
    uvw = Xc @ K.T
    z = uvw[:, 2]
    uv = uvw[:, :2] / z[:, None]
    # d(uv)/d(Xc) = (K[:2] - uv K[2]) / w
    dU = (K[None, :2, :] - uv[:, :, None] * K[None, 2:3, :]) / z[:, None, None]  # (n,2,3)
    # d(Xc)/d(omega) = -[RP]_x, and a^T (-[q]_x) = (q x a)^T
    # (RP x dU) written out for both rows: np.cross is several times slower on small arrays
    x, y, z = (RP[:, k, None] for k in range(3))
    J = np.empty((len(P), 2, 6))
    J[:, :, 0] = y * dU[:, :, 2] - z * dU[:, :, 1]
    J[:, :, 1] = z * dU[:, :, 0] - x * dU[:, :, 2]
    J[:, :, 2] = x * dU[:, :, 1] - y * dU[:, :, 0]
    J[:, :, 3:] = dU
    return uv, J, Xc[:, 2]


def pnp_initial_pose(P: np.ndarray, p: np.ndarray, K: np.ndarray, *, ransac: bool = True,
                     reproj_px: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form/RANSAC start for :func:`estimate_pose` (OpenCV SQPnP or EPnP).

    Returns ``(R, t)``; raises InputError when no pose is found.
    """
    P = check_points(P, 3).astype(np.float64)
    p = check_points(p, 2).astype(np.float64)
    if len(P) < 6:
        raise InputError(f"PnP needs >= 6 points, got {len(P)}")
    dist = np.zeros(4)
    ok = False
    if ransac:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            P, p, K, dist, iterationsCount=200, reprojectionError=reproj_px,
            confidence=0.999, flags=cv2.SOLVEPNP_EPNP,
        )
        if ok and (inl is None or len(inl) < 6):
            ok = False
        if ok:
            idx = inl.ravel()
            ok, rvec, tvec = cv2.solvePnP(P[idx], p[idx], K, dist, rvec, tvec, True,
                                          flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(P, p, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise InputError("PnP failed: no pose fits the correspondences")
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.ravel()


def estimate_pose(
    P: np.ndarray,
    p: np.ndarray,
    K: np.ndarray,
    *,
    R0: np.ndarray | None = None,
    t0: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    loss: str = "tukey",
    min_scale: float = 0.5,
    max_iter: int = 30,
    tol: float = 1e-7,
    groups: np.ndarray | None = None,
) -> PoseResult:
    """Robust Levenberg-Marquardt for eq. 10 (head pose from landmarks).

    Parameters
    ----------
    P : (n, 3) float
        Landmarks in the head frame (mm), e.g. ``S0 + X_hat``.
    p : (n, 2) float
        Observed pixels.
    K : (3, 3) float
        Camera intrinsics.
    R0, t0 : (3, 3), (3,) float, optional
        Start (the previous frame's pose). Without them a RANSAC PnP start is used.
    weights : (n,) float, optional
        Per-point prior weights >= 0 (0 drops a point: occluded, lost).
    loss : {'tukey', 'huber', 'l2'}
        Robust loss. 'tukey' runs Huber IRLS first, then redescends (needs a sane start).
    min_scale : float
        Floor (pixels) for the robust residual scale (MAD of the residuals).
    groups : (n,) int, optional
        Points in different groups get their own robust scale (e.g. the landmarks and a
        down-weighted anchor copy whose residuals live on another scale).

    Returns
    -------
    PoseResult
    """
    P = check_points(P, 3, "object points")
    p = check_points(p, 2, "image points")
    K = np.asarray(K, dtype=float)
    if len(P) != len(p):
        raise InputError(f"{len(P)} object points but {len(p)} image points")
    if K.shape != (3, 3):
        raise InputError(f"K must be (3, 3), got {K.shape}")
    w0 = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=float).ravel()
    if w0.shape != (len(P),) or np.any(~np.isfinite(w0)) or np.any(w0 < 0):
        raise InputError("weights must be finite, >= 0, one per point")
    if np.count_nonzero(w0 > 0) < 4:
        raise InputError(f"pose needs >= 4 weighted points, got {np.count_nonzero(w0 > 0)}")
    gid = np.zeros(len(P), int) if groups is None else np.asarray(groups, int).ravel()
    if gid.shape != (len(P),):
        raise InputError("groups must hold one integer per point")
    group_sets = [gid == g for g in np.unique(gid)]

    def robust_scale(rn):
        sc = np.empty(len(rn))
        for m in group_sets:
            sc[m] = max(1.4826 * _weighted_median(rn[m], w0[m]), min_scale)
        return sc

    if R0 is None or t0 is None:
        sel = w0 > 0
        R, t = pnp_initial_pose(P[sel], p[sel], K, ransac=loss != "l2")
    else:
        R, t = np.asarray(R0, float).copy(), np.asarray(t0, float).ravel().copy()

    uv, J, z = project_with_jacobian(P, R, t, K)
    if np.any(z <= 0):
        raise InputError("initial pose puts points behind the camera")
    rn = np.sqrt(np.sum((uv - p) ** 2, axis=1))
    lam = 1e-3
    converged = False
    n_huber = 3 if loss == "tukey" else max_iter
    it = 0
    scale = robust_scale(rn)
    for it in range(1, max_iter + 1):
        cur_loss = "huber" if (loss == "tukey" and it <= n_huber) else loss
        res = uv - p
        w = w0 * robust_weights(rn, scale, cur_loss)
        if np.count_nonzero(w > 0) < 4:
            w = w0 * robust_weights(rn, scale, "huber")
        cost = float(np.sum(w * rn**2))
        Jf = J.reshape(-1, 6)
        wf = np.repeat(w, 2)
        H = Jf.T @ (Jf * wf[:, None])
        g = Jf.T @ (wf * res.ravel())
        step_ok = False
        delta = np.zeros(6)
        dH = np.maximum(np.diag(H), 1e-9)
        for _ in range(8):
            try:
                delta = -np.linalg.solve(H + lam * np.diag(dH), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            R_new = rodrigues(delta[:3]) @ R
            t_new = t + delta[3:]
            uv_n, J_n, z_n = project_with_jacobian(P, R_new, t_new, K)
            if np.all(z_n > 1e-6):
                rn_n = np.sqrt(np.sum((uv_n - p) ** 2, axis=1))
                cost_n = float(np.sum(w * rn_n**2))  # same weights: the IRLS subproblem
                if cost_n <= cost:
                    R, t, uv, J, rn = R_new, t_new, uv_n, J_n, rn_n
                    lam = max(lam / 10, 1e-9)
                    step_ok = True
                    break
            lam *= 10
        scale = robust_scale(rn)
        small = (not step_ok) or (np.abs(delta[:3]).max() < tol and np.abs(delta[3:]).max() < tol * 1e3)
        if small and it > n_huber:
            converged = True
            break
    # orthonormalise
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    uv, _, _ = project_with_jacobian(P, R, t, K)
    rn = np.linalg.norm(uv - p, axis=1)
    w = w0 * robust_weights(rn, scale, loss)
    rms = float(np.sqrt(np.sum(w * rn**2) / max(np.sum(w), 1e-12)))
    return PoseResult(R=R, t=t, rvec=rotation_to_rodrigues(R), weights=w, residuals=rn,
                      rms=rms, scale=float(np.median(scale)), n_iter=it, converged=converged)


def visibility_weights(normals: np.ndarray, points: np.ndarray, R: np.ndarray, t: np.ndarray,
                       *, min_cos: float = 0.05) -> np.ndarray:
    """1 where a landmark's surface normal faces the camera under pose ``(R, t)``, else 0.

    normals, points : (n, 3) head frame (normals unit, pointing out of the face).
    A point faces the camera when ``n_cam . (-X_cam / |X_cam|) > min_cos``.
    """
    normals = check_points(normals, 3, "normals")
    points = check_points(points, 3)
    Xc = points @ R.T + t
    nc = normals @ R.T
    view = -Xc / np.linalg.norm(Xc, axis=1, keepdims=True)
    return (np.sum(nc * view, axis=1) > min_cos).astype(float)
