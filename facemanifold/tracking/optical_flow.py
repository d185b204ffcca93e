"""Pyramidal Lucas-Kanade point tracking with a forward-backward check.

The classic robust pattern (Kalal et al. 2010, "Forward-Backward Error"): track
points from frame A to B, track the results back from B to A, and reject points
whose round trip misses the start by more than ``fb_threshold`` pixels.

Pixels follow the OpenCV convention (origin at the centre of the top-left pixel).

References
----------
Liao & Medioni, CVPR 2008, section 4 and Algorithm 3 ("u~ <- Lucas-Kanade feature
trackers").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from facemanifold.errors import InputError
from facemanifold.geometry import check_points


@dataclass
class FlowResult:
    """Result of :func:`track_points`.

    points : (n, 2) float
        Tracked positions in the next frame (the input position where ``ok`` is False).
    ok : (n,) bool
        Tracked in both directions, forward-backward error <= threshold, inside the image.
    fb_error : (n,) float
        Forward-backward round-trip error in pixels (inf where either pass failed).
    """

    points: np.ndarray
    ok: np.ndarray
    fb_error: np.ndarray


def to_gray(image: np.ndarray) -> np.ndarray:
    """(h, w) or (h, w, 3) BGR uint8 image -> (h, w) uint8 gray."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 2:
        return image if image.dtype == np.uint8 else np.clip(image, 0, 255).astype(np.uint8)
    raise InputError(f"expected a gray (h, w) or BGR (h, w, 3) image, got shape {image.shape}")


def track_points(
    prev: np.ndarray,
    next_: np.ndarray,
    points: np.ndarray,
    *,
    win_size: int = 21,
    max_level: int = 3,
    fb_threshold: float = 1.0,
    max_iter: int = 30,
    eps: float = 0.01,
) -> FlowResult:
    """Track ``points`` from image ``prev`` to image ``next_`` with a forward-backward check.

    Parameters
    ----------
    prev, next_ : (h, w) uint8 or (h, w, 3) BGR uint8
        Consecutive frames of the same size.
    points : (n, 2) float
        Pixel positions in ``prev``.
    win_size, max_level : int
        LK window (pixels) and number of pyramid levels above the base.
    fb_threshold : float
        Maximum forward-backward error (pixels) of an accepted point.

    Returns
    -------
    FlowResult
    """
    pts = check_points(points, 2)
    a, b = to_gray(prev), to_gray(next_)
    if a.shape != b.shape:
        raise InputError(f"frames differ in size: {a.shape} vs {b.shape}")
    if fb_threshold <= 0:
        raise InputError(f"fb_threshold must be > 0, got {fb_threshold}")
    n = len(pts)
    if n == 0:
        return FlowResult(pts.copy(), np.zeros(0, bool), np.zeros(0))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, max_iter, eps)
    p0 = pts.astype(np.float32).reshape(-1, 1, 2)
    kw = dict(winSize=(win_size, win_size), maxLevel=max_level, criteria=crit)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **kw)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **kw)
    p1 = p1.reshape(-1, 2).astype(float)
    fb = np.linalg.norm(p0b.reshape(-1, 2) - pts, axis=1)
    both = (st1.ravel() == 1) & (st2.ravel() == 1) & np.all(np.isfinite(p1), axis=1)
    fb = np.where(both, fb, np.inf)
    h, w = a.shape
    inside = (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
    ok = both & (fb <= fb_threshold) & inside
    out = np.where(ok[:, None], p1, pts)
    return FlowResult(out, ok, fb)
