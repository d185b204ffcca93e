"""Read the tracker's ``track.csv`` and turn head poses into object transforms (numpy only).

Columns used: ``frame, success, pose_Tx, pose_Ty, pose_Tz`` (mm, OpenCV camera
frame), ``pose_Rx, pose_Ry, pose_Rz`` (axis-angle radians, head -> camera) and
``L_<expr>`` (manifold coordinate scaled to [0, 1] by the training maximum).

Pose convention (facemanifold.geometry): ``X_cam = R_h X_head + t_h`` (mm); the scene
camera gives ``X_cam = R_c X_world + t_c`` (OpenCV axes, world in mm, from the Blender
camera's ``matrix_world`` via ``scenes/blender/conventions.camera_extrinsics``); the
face mesh's local coordinates map to the head frame by ``X_head = H X_local + h0``.
Then the mesh's ``matrix_world`` is::

    X_world_m = 1e-3 R_c^T (R_h (H X_local + h0) + t_h - t_c)
"""

from __future__ import annotations

import csv
import os

import numpy as np

from ._compat import geometry, landmarks

POSE_COLUMNS = ("pose_Tx", "pose_Ty", "pose_Tz", "pose_Rx", "pose_Ry", "pose_Rz")


class TrackFileError(ValueError):
    """A file that is not a readable track.csv (message is shown in the UI)."""


def read_track(path: str | os.PathLike) -> dict:
    """-> dict(frame (n,) int, success (n,) bool, pose (n, 6), L {expr: (n,)}) of all rows."""
    path = os.fspath(path)
    name = os.path.basename(path)
    if not os.path.isfile(path):
        raise TrackFileError(f"no such file: {path}")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TrackFileError(f"{name}: cannot read as CSV ({exc})") from exc
    if not rows:
        raise TrackFileError(f"{name} is empty")
    head = [h.strip() for h in rows[0]]
    col = {h: i for i, h in enumerate(head)}
    missing = [c for c in ("frame", "success", *POSE_COLUMNS) if c not in col]
    if missing:
        raise TrackFileError(f"{name} is not a facemanifold track.csv (missing columns: {', '.join(missing)})")
    body = [r for r in rows[1:] if r and any(x.strip() for x in r)]
    if not body:
        raise TrackFileError(f"{name} has no rows")

    def num(c: str) -> np.ndarray:
        try:
            return np.array([float(r[col[c]]) if r[col[c]].strip() else np.nan for r in body])
        except (ValueError, IndexError) as exc:
            raise TrackFileError(f"{name}: column {c}: {exc}") from exc

    def flag(c: str) -> np.ndarray:
        out = []
        for r in body:
            v = r[col[c]].strip().lower() if col[c] < len(r) else ""
            out.append(v in ("1", "1.0", "true", "yes"))
        return np.array(out, dtype=bool)

    frame = num("frame")
    if np.any(~np.isfinite(frame)):
        raise TrackFileError(f"{name}: empty frame numbers")
    pose = np.column_stack([num(c) for c in POSE_COLUMNS])
    success = flag("success") & np.all(np.isfinite(pose), axis=1)
    L = {e: np.clip(np.nan_to_num(num(f"L_{e}"), nan=0.0), 0.0, 1.0)
         for e in landmarks.EXPRESSIONS if f"L_{e}" in col}
    p = {e: np.clip(np.nan_to_num(num(f"p_{e}"), nan=0.0), 0.0, 1.0)
         for e in landmarks.EXPRESSIONS if f"p_{e}" in col}
    uv = None
    if all(f"{c}_{i}" in col for c in "xy" for i in range(landmarks.N_LANDMARKS)):
        uv = np.stack([np.column_stack([num(f"{c}_{i}") for i in range(landmarks.N_LANDMARKS)])
                       for c in "xy"], axis=2)  # (n, 42, 2) the tracker's 2-D landmarks
    return {"frame": frame.astype(np.int64), "success": success, "pose": pose, "L": L, "p": p,
            "uv": uv}


#: How track.csv's per-manifold results become the eight slider values.
ACTIVATION_MODES = (
    ("ALL", "All manifolds", "Every slider gets its manifold's L (L / L_max, clipped to [0, 1])"),
    ("WEIGHTED", "Posterior-weighted", "Every slider gets P(c | X) L_c: the eq. 11 mixture, "
     "linearised (a manifold the tracker rules out contributes nothing)"),
    ("MAP", "Most probable", "Only the most probable expression's slider is set (to its L)"),
)


def activations(track: dict, mode: str = "WEIGHTED") -> dict:
    """expression -> (n,) slider values in [0, 1] from a ``read_track`` result.

    ``WEIGHTED`` (the default) reproduces the tracker's own shape estimate (eq. 11,
    X_hat = sum_c P(c) f_c(L_c)) exactly where the posterior is one-hot and closely
    elsewhere; ``ALL`` adds every manifold's projection and overshoots (the closed-loop
    test in tests/blender/test_addon.py measures both against the tracker's 2-D landmarks).
    """
    L = track["L"]
    if mode == "ALL" or not track["p"]:
        return {e: v.copy() for e, v in L.items()}
    exprs = [e for e in L if e in track["p"]]
    P = np.column_stack([track["p"][e] for e in exprs])
    if mode == "WEIGHTED":
        return {e: np.clip(P[:, k] * L[e], 0.0, 1.0) for k, e in enumerate(exprs)}
    if mode == "MAP":
        best = np.argmax(P, axis=1)
        return {e: np.where(best == k, L[e], 0.0) for k, e in enumerate(exprs)}
    raise ValueError(f"unknown activation mode {mode!r}")


def mesh_matrix_world(pose6: np.ndarray, R_cam: np.ndarray, t_cam: np.ndarray,
                      H: np.ndarray, h0: np.ndarray) -> np.ndarray:
    """(4, 4) world matrix (metres) of a mesh whose local -> head map is (H, h0) (module doc)."""
    R_h = geometry.rodrigues(pose6[3:6])
    t_h = np.asarray(pose6[:3], dtype=float)
    Rc = np.asarray(R_cam, dtype=float)
    M = np.eye(4)
    M[:3, :3] = 1e-3 * Rc.T @ R_h @ np.asarray(H, dtype=float)
    M[:3, 3] = 1e-3 * Rc.T @ (R_h @ np.asarray(h0, dtype=float) + t_h - np.asarray(t_cam, dtype=float))
    return M
