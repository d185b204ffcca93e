"""Helpers of the render tests (tests/blender/): scene specs in a folder, and the marker
centroid test that checks the ground truth against rendered pixels."""

from __future__ import annotations

import textwrap
from pathlib import Path

import cv2
import numpy as np


def write_spec(folder: Path, name: str, text: str) -> Path:
    p = folder / f"{name}.toml"
    p.write_text(textwrap.dedent(text))
    return p


def marker_centroids(frame_png: Path, backdrop: np.ndarray | None = None,
                     threshold: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Coverage-weighted centroids (n, 2) px and pixel areas (n,) of the white emissive
    marker blobs in a markers-mode frame. Over a ``backdrop`` (H, W, 3) BGR the coverage of a
    pixel is (frame - backdrop) / (255 - backdrop): exact for white markers alpha-composited
    onto it."""
    img = cv2.imread(str(frame_png), cv2.IMREAD_COLOR).astype(float)
    if backdrop is None:
        a = img.mean(axis=2) / 255.0
    else:
        bg = backdrop.astype(float)
        a = ((img - bg) / np.maximum(255.0 - bg, 1.0)).mean(axis=2)
    n, lab = cv2.connectedComponents((a > threshold).astype(np.uint8), connectivity=8)
    cents, areas = [], []
    for k in range(1, n):
        ys, xs = np.nonzero(lab == k)
        w = a[ys, xs]
        cents.append((np.sum(xs * w) / w.sum(), np.sum(ys * w) / w.sum()))
        areas.append(len(xs))
    return np.array(cents).reshape(-1, 2), np.array(areas)


def marker_errors(points_2d: np.ndarray, centroids: np.ndarray, min_gap_px: float,
                  image_size: tuple[int, int] | None = None, keep=None) -> np.ndarray:
    """For every landmark (n, 2) with no other within ``min_gap_px`` (blobs closer than that
    merge) and, given the ``image_size`` (W, H), at least ``min_gap_px`` / 2 inside the frame
    (a cut blob's centroid moves): the distance (px) to the nearest marker centroid.
    ``keep`` (n,) bool, optional: report only these landmarks (the others still count as
    neighbours)."""
    P = np.asarray(points_2d, float)
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.fill_diagonal(D, np.inf)
    isolated = D.min(axis=1) > min_gap_px
    if image_size is not None:
        m = min_gap_px / 2
        isolated &= np.all((P > m) & (P < np.asarray(image_size) - 1 - m), axis=1)
    if keep is not None:
        isolated &= np.asarray(keep, bool)
    if len(centroids) == 0:
        return np.full(int(isolated.sum()), np.inf)
    return np.linalg.norm(centroids[None] - P[isolated][:, None], axis=2).min(axis=1)
