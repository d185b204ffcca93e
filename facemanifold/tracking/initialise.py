"""Automatic initialisation from pixels alone (first frame, and after a loss of track).

1. Find the face region: OpenCV's Haar frontal-face cascade, falling back to the largest
   skin-coloured blob (YCrCb thresholds) when the cascade finds nothing.
2. Pose search: for a few yaw and scale hypotheses, place the neutral 3-D shape so that
   its projection fills the face box, then alternate detector search (wide, then
   narrow windows) and robust pose fitting (RANSAC PnP, then eq. 10 by LM). The
   hypothesis with the highest mean detector confidence wins.

References
----------
Liao & Medioni, CVPR 2008, section 5.2 (the paper initialises by automatic 2-D ASM
fitting; here the landmark detectors drive a 3-D pose search instead).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from facemanifold.errors import InputError
from facemanifold.geometry import euler_to_rotation, project_head, rotation_to_euler
from facemanifold.tracking.backproject import FaceSurface
from facemanifold.tracking.detectors import LandmarkDetectors
from facemanifold.tracking.optical_flow import to_gray
from facemanifold.tracking.pose import estimate_pose, pnp_initial_pose, visibility_weights

_CASCADE: cv2.CascadeClassifier | None = None


@dataclass
class InitResult:
    """R (3, 3), t (3,) head pose; points (n, 2) landmark pixels; confidence (n,); score."""

    R: np.ndarray
    t: np.ndarray
    points: np.ndarray
    confidence: np.ndarray
    score: float
    box: tuple[int, int, int, int]


def _cascade() -> cv2.CascadeClassifier:
    global _CASCADE
    if _CASCADE is None:
        _CASCADE = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    return _CASCADE


def find_face(image: np.ndarray) -> tuple[int, int, int, int] | None:
    """Face box ``(x, y, w, h)`` in pixels, or None. ``image``: BGR (h, w, 3) or gray."""
    gray = to_gray(image)
    H, W = gray.shape
    min_side = max(24, min(H, W) // 12)
    cas = _cascade()
    if not cas.empty():
        faces = cas.detectMultiScale(gray, scaleFactor=1.1, minNeighbors=5,
                                     minSize=(min_side, min_side))
        if len(faces):
            x, y, w, h = max(faces, key=lambda b: b[2] * b[3])
            return int(x), int(y), int(w), int(h)
    if image.ndim == 3:
        ycc = cv2.cvtColor(image, cv2.COLOR_BGR2YCrCb)
        mask = cv2.inRange(ycc, (40, 135, 77), (255, 180, 127))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask)
        if n > 1:
            k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            x, y, w, h, area = stats[k]
            if area >= min_side * min_side:
                return int(x), int(y), int(w), int(h)
    return None


def agreement(detected: np.ndarray, projected: np.ndarray, visible: np.ndarray,
              tol_px: float) -> float:
    """Fraction of visible landmarks whose detection lies within ``tol_px`` of the shape's
    projection: the fit-quality score of initialisation and of loss-of-track detection."""
    close = np.linalg.norm(detected - projected, axis=1) < tol_px
    return float(np.sum(close * visible) / max(float(np.sum(visible)), 1.0))


def _fit_2d(image, u, detectors, radii):
    """Coarse 2-D stage: detector search + robust similarity of the reference shape."""
    ref = detectors.ref_shape_
    for rad in radii:
        det = detectors.detect(image, u, search_radius=rad)
        thr = max(2.0, 0.3 * rad / det.canonical_scale)
        M, inl = cv2.estimateAffinePartial2D(ref, det.points, method=cv2.RANSAC,
                                             ransacReprojThreshold=thr, maxIters=500)
        if M is None or inl is None or inl.sum() < 8:
            return None
        u = ref @ M[:, :2].T + M[:, 2]
    return u


def _refine(image, u, detectors, surface, K, radii, tol_px=2.5, min_psr=0.0):
    """3-D stage: detections -> RANSAC PnP -> robust LM, alternating; None on failure.

    Returns ``(R, t, u, conf, score)``.
    """
    S0 = surface.neutral_shape
    R = t = None
    vis = np.ones(len(S0))
    det = None
    for rad in radii:
        yaw = 0.0 if R is None else rotation_to_euler(R)[0]
        det = detectors.detect(image, u, search_radius=rad, yaw_deg=yaw, weights=vis + 1e-3)
        w = vis * np.maximum(det.confidence, 0.05)
        try:
            if R is None:
                sel = w > 0
                R, t = pnp_initial_pose(S0[sel], det.points[sel], K, ransac=True,
                                        reproj_px=max(2.0, 0.3 * rad / det.canonical_scale))
            pose = estimate_pose(S0, det.points, K, R0=R, t0=t, weights=w)
        except InputError:
            return None
        R, t = pose.R, pose.t
        if t[2] <= 0:
            return None
        u = project_head(S0, R, t, K)
        vis = visibility_weights(surface.normals, S0, R, t)
    score = agreement(det.points, u, vis, tol_px / max(det.canonical_scale, 1e-6))
    psr = float(np.median(det.psr[vis > 0])) if vis.any() else 0.0
    if psr < min_psr:
        score = 0.0
    return R, t, u, det.confidence, score


def initialise(image: np.ndarray, detectors: LandmarkDetectors, surface: FaceSurface,
               K: np.ndarray, *, yaw_hypotheses=(0.0, -25.0, 25.0),
               scale_hypotheses=(1.0, 0.8, 1.25), min_score: float = 0.5,
               prior_pose: tuple[np.ndarray, np.ndarray] | None = None,
               box_width_ratio: float = 1.6, min_psr: float = 0.0) -> InitResult | None:
    """Find the face and fit the neutral shape's pose; None when no face is found.

    Parameters
    ----------
    image : (h, w, 3) BGR or (h, w) uint8
    detectors, surface : the trained detectors and the neutral face surface
    K : (3, 3) intrinsics
    prior_pose : (R, t), optional
        An extra hypothesis (the last pose before a loss of track).
    box_width_ratio : float
        Face-box width over the landmarks' projected width (Haar boxes are wider).
    min_psr : float
        Reject fits whose median detector peak-to-sidelobe ratio is lower.
    """
    S0 = surface.neutral_shape
    hyps: list[tuple[np.ndarray, np.ndarray]] = []
    box = find_face(image)
    if box is not None:
        x, y, w, h = box
        width_mm = float(np.ptp(S0[:, 0]))
        fx = float(K[0, 0])
        cx, cy = x + w / 2.0, y + h / 2.0
        c_head = S0.mean(0)
        for sc in scale_hypotheses:
            z = fx * width_mm * box_width_ratio / (w * sc)
            for yaw in yaw_hypotheses:
                R = euler_to_rotation(yaw, 0.0, 0.0)
                ray = np.linalg.solve(K, [cx, cy, 1.0])
                t = ray * z - R @ c_head
                hyps.append((R, t))
    if prior_pose is not None:
        hyps.insert(0, (np.asarray(prior_pose[0], float), np.asarray(prior_pose[1], float)))
    if not hyps:
        return None
    r = detectors.train_radius
    best = None
    for R, t in hyps:
        u0 = project_head(S0, R, t, K)
        u = _fit_2d(image, u0, detectors, (int(round(2.5 * r)), 2 * r, r))
        if u is None:
            continue
        res = _refine(image, u, detectors, surface, K, (r, r, r), min_psr=min_psr)
        if res is not None and (best is None or res[4] > best[4]):
            best = res
        if best is not None and best[4] > 0.8:
            break
    if best is None or best[4] < min_score:
        return None
    R, t, u, conf, score = best
    return InitResult(R=R, t=t, points=u, confidence=conf, score=score,
                      box=box if box is not None else (0, 0, 0, 0))
