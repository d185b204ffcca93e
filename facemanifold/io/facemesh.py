"""MediaPipe FaceMesh tracks (format ``mediapipe478``): the 478 points (468 without the
refined irises) per frame, a typed :class:`FaceMeshTrack`, reader and writers (numpy and
stdlib only).

Points are FaceMesh's own topology, in OpenCV pixels (centre of the top-left pixel =
(0, 0)): from MediaPipe's normalised landmarks, ``x_px = x * W - 0.5``, ``y_px = y * H -
0.5``; an optional third coordinate is MediaPipe's ``z * W`` (relative depth, pixels).
Frames are 0-based video frame numbers.

- **CSV**, one row per video frame: ``frame, x_0..x_477, y_0..y_477``, optionally
  ``z_0..z_477`` and ``success`` (0/1; default: the row has points); a frame without a face
  has ``success`` 0 or empty / ``nan`` cells.
- **NPZ**: ``points`` (F, 478 | 468, 2 | 3) float (or the file's one such array),
  optionally ``frame`` (F,) int, ``success`` (F,) bool, ``image_size`` (2,) ``[W, H]`` and
  ``video_sha256`` (a string). Never pickled.

Scored as iBUG points only where FaceMesh has an equivalent: the 35 of
:data:`facemanifold.peers.mapping.IBUG68_SUBSET` (chin 8; nose 27, 30, 32-35; eyes; outer
lips; inner-lip corners and midpoints), never as 68.
"""

from __future__ import annotations

import csv
import io
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.atomic import atomic_open, write_text
from facemanifold.io.landmark_track import (
    LandmarkTrack,
    csv_header,
    frame_numbers,
    point_set_name,
    read_csv_columns,
)
from facemanifold.peers.mapping import (
    FACEMESH_INDICES,
    IBUG68_SUBSET,
    N_FACEMESH,
    N_FACEMESH_REFINED,
)

POINT_COUNTS = (N_FACEMESH, N_FACEMESH_REFINED)


@dataclass(frozen=True)
class FaceMeshTrack:
    """FaceMesh points over F frames.

    frame : (F,) int 0-based; points : (F, N, d) px (N 468 or 478, d 2 or 3), NaN where none
    success : (F,) bool; image_size : (W, H) or None; video_sha256 : str or None (NPZ only)
    """

    frame: np.ndarray
    points: np.ndarray
    success: np.ndarray
    image_size: tuple[int, int] | None = None
    video_sha256: str | None = None
    layout: str = "csv"
    source: str | None = None

    def __post_init__(self):
        F = len(self.frame)
        p = np.shape(self.points)
        if len(p) != 3 or p[0] != F or p[1] not in POINT_COUNTS or p[2] not in (2, 3):
            raise InputError(f"FaceMeshTrack: points must be ({F}, 468 | 478, 2 | 3), got {p}")
        if np.shape(self.success) != (F,):
            raise InputError(f"FaceMeshTrack: success must be ({F},), got {np.shape(self.success)}")

    @property
    def n_frames(self) -> int:
        return len(self.frame)

    def to_landmark_track(self, tracker: str = "mediapipe") -> LandmarkTrack:
        """The 35 iBUG points FaceMesh has (facemanifold.peers.mapping)."""
        ok = np.asarray(self.success, bool)
        lm = self.points[:, list(FACEMESH_INDICES), :2]
        return LandmarkTrack(
            tracker=tracker, format="mediapipe478", points=tuple(IBUG68_SUBSET),
            subset=point_set_name(IBUG68_SUBSET), frame=np.asarray(self.frame, np.int64),
            success=ok, landmarks_2d=np.where(ok[:, None, None], lm, np.nan),
            image_size=self.image_size, video_sha256=self.video_sha256, source=self.source,
            meta={"layout": self.layout, "facemesh_points": int(self.points.shape[1])})


def _check_pixels(points: np.ndarray, path) -> None:
    fin = points[..., :2][np.isfinite(points[..., :2])]
    if fin.size and np.abs(fin).max() <= 1.0:
        raise FileFormatError(f"{path}: the points look normalised (all within 0-1); write "
                              "pixels: x * W - 0.5, y * H - 0.5")


# ------------------------------------------------------------------------ reading
def read_facemesh(path: str | os.PathLike) -> FaceMeshTrack:
    """A ``.csv`` or ``.npz`` FaceMesh track. Raises FileFormatError."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        return read_facemesh_npz(path)
    return read_facemesh_csv(path)


def read_facemesh_csv(path: str | os.PathLike) -> FaceMeshTrack:
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"track not found: {path}")
    top = max((int(m.group(1)) for h in csv_header(path)
               if (m := re.fullmatch(r"x_(\d+)", h))), default=-1)
    n = top + 1
    if n not in POINT_COUNTS:
        raise FileFormatError(f"{path}: columns x_0..x_{top}: expected 468 or 478 FaceMesh "
                              "points")
    names = [f"{a}_{i}" for a in "xy" for i in range(n)]
    cols = read_csv_columns(path, ("frame", *names))
    has_z = all(f"z_{i}" in cols for i in range(n))
    if has_z:
        names += [f"z_{i}" for i in range(n)]
    frame = frame_numbers(cols["frame"], path)
    F, d = len(frame), 3 if has_z else 2
    pts = np.column_stack([cols[c] for c in names]).reshape(F, d, n).transpose(0, 2, 1)
    _check_pixels(pts, path)
    has = np.any(np.isfinite(pts[..., :2]).all(2), 1)
    success = has if "success" not in cols else (np.nan_to_num(cols["success"]) > 0.5) & has
    return FaceMeshTrack(frame=frame, points=pts, success=success, layout="csv", source=str(path))


def read_facemesh_npz(path: str | os.PathLike) -> FaceMeshTrack:
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"track not found: {path}")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a readable .npz without pickles ({exc})") from None
    with z:
        key = "points" if "points" in z.files else None
        if key is None:
            cands = [k for k in z.files if z[k].ndim == 3 and z[k].shape[1] in POINT_COUNTS]
            if len(cands) != 1:
                raise FileFormatError(f"{path}: no 'points' array (F, 478, 2 | 3)")
            key = cands[0]
        pts = np.asarray(z[key], dtype=float)
        if pts.ndim != 3 or pts.shape[1] not in POINT_COUNTS or pts.shape[2] not in (2, 3):
            raise FileFormatError(f"{path}: {key} has shape {pts.shape}, expected "
                                  "(F, 478 | 468, 2 | 3)")
        F = len(pts)
        frame = (frame_numbers(z["frame"], path) if "frame" in z.files
                 else np.arange(F, dtype=np.int64))
        if frame.shape != (F,):
            raise FileFormatError(f"{path}: frame has shape {frame.shape}, expected ({F},)")
        has = np.any(np.isfinite(pts[..., :2]).all(2), 1)
        success = has
        if "success" in z.files:
            s = z["success"]
            if s.shape != (F,):
                raise FileFormatError(f"{path}: success has shape {s.shape}, expected ({F},)")
            success = has & s.astype(bool)
        size = None
        if "image_size" in z.files:
            s = np.asarray(z["image_size"]).ravel()
            if s.shape != (2,):
                raise FileFormatError(f"{path}: image_size must be [W, H]")
            size = (int(s[0]), int(s[1]))
        sha = str(z["video_sha256"]) if "video_sha256" in z.files else None
    _check_pixels(pts, path)
    return FaceMeshTrack(frame=frame, points=pts, success=success, image_size=size,
                         video_sha256=sha, layout="npz", source=str(path))


# ------------------------------------------------------------------------ writing
def _num(v) -> str:
    v = float(v)
    return "nan" if not np.isfinite(v) else f"{v:.6g}"


def write_facemesh_csv(path: str | os.PathLike, rec: FaceMeshTrack) -> None:
    """The CSV layout, atomically (6 significant digits; ``z_k`` when the record has a
    third coordinate)."""
    F, n, d = rec.points.shape
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "success", *(f"{a}_{i}" for a in "xyz"[:d] for i in range(n))])
    for f in range(F):
        w.writerow([str(int(rec.frame[f])), str(int(bool(rec.success[f]))),
                    *(_num(v) for a in range(d) for v in rec.points[f, :, a])])
    write_text(path, buf.getvalue())


def write_facemesh_npz(path: str | os.PathLike, rec: FaceMeshTrack) -> None:
    """The NPZ layout, atomically (compressed, no pickles)."""
    arrays = {"points": np.asarray(rec.points, float), "frame": np.asarray(rec.frame, np.int64),
              "success": np.asarray(rec.success, bool)}
    if rec.image_size is not None:
        arrays["image_size"] = np.asarray(rec.image_size, np.int64)
    if rec.video_sha256 is not None:
        arrays["video_sha256"] = np.asarray(rec.video_sha256)
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
