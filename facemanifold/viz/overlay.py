"""The tracker's overlay (``overlay.mp4``), like the paper's Figure 8: landmarks, a head-pose
arrow from the nose tip and one probability bar per expression."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from facemanifold.landmarks import LANDMARK_NAMES

NOSE_TIP = LANDMARK_NAMES.index("nose_tip")
ARROW_MM = 60.0  # length of the head-pose arrow along the head's +z (out of the face)
VISIBLE_BGR = (0, 0, 255)
HIDDEN_BGR = (0, 128, 255)


def draw_overlay(frame: np.ndarray, *, index: int, success: bool, landmarks_2d: np.ndarray,
                 visible: np.ndarray, shape_head: np.ndarray, R: np.ndarray, t: np.ndarray,
                 K: np.ndarray, posterior: np.ndarray, expressions: Sequence[str]) -> np.ndarray:
    """One overlay frame (a copy of ``frame``, BGR uint8 (H, W, 3)).

    landmarks_2d : (n, 2) px, drawn red (orange where ``visible`` (n,) is False);
    shape_head : (n, 3) head-frame mm, whose nose tip the arrow starts from; R (3, 3), t (3,)
    mm: the head -> camera pose; K (3, 3) px; posterior : (E,) drawn as bars labelled with
    ``expressions`` (NaN: an empty bar). A frame that is not a ``success`` shows "LOST".
    """
    import cv2

    img = frame.copy()
    h, w = img.shape[:2]
    sc = max(1, int(round(min(h, w) / 480)))
    if success:
        for (x, y), v in zip(landmarks_2d, visible):
            cv2.circle(img, (int(round(x)), int(round(y))), 2 * sc,
                       VISIBLE_BGR if v else HIDDEN_BGR, -1, cv2.LINE_AA)
        nose = shape_head[NOSE_TIP]
        tip = nose + np.array([0.0, 0.0, ARROW_MM])
        P = np.array([nose, tip]) @ R.T + t
        if np.all(P[:, 2] > 0):
            uv = (P @ K.T)[:, :2] / P[:, 2:3]
            a, b = (tuple(int(round(c)) for c in p) for p in uv)
            cv2.arrowedLine(img, a, b, (0, 255, 0), 2 * sc, cv2.LINE_AA, tipLength=0.25)
    else:
        cv2.putText(img, "LOST", (10, 30 * sc), cv2.FONT_HERSHEY_SIMPLEX, sc, (0, 0, 255), 2 * sc)
    bw, bh, x0 = 60 * sc, 10 * sc, w - 62 * sc - 70 * sc
    for k, e in enumerate(expressions):
        y0 = 8 * sc + k * (bh + 4 * sc)
        p = float(posterior[k]) if k < len(posterior) else float("nan")
        cv2.rectangle(img, (x0, y0), (x0 + bw, y0 + bh), (80, 80, 80), 1)
        if np.isfinite(p):
            cv2.rectangle(img, (x0, y0), (x0 + int(round(bw * p)), y0 + bh), (0, 200, 255), -1)
        cv2.putText(img, e[:11], (x0 + bw + 4 * sc, y0 + bh - 1), cv2.FONT_HERSHEY_PLAIN,
                    0.8 * sc, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(img, f"{index}", (10, h - 10 * sc), cv2.FONT_HERSHEY_PLAIN, sc,
                (255, 255, 255), 1, cv2.LINE_AA)
    return img
