"""A plain 68-point track (any iBUG-68 tracker's output): three layouts, one typed record
:class:`Ibug68Track`, readers and writers (numpy and stdlib only).

Points are the 68 iBUG points in iBUG order (0-based indices: jaw 0-16, brows 17-26, nose
27-35, eyes 36-47, mouth 48-67), in OpenCV pixels (centre of the top-left pixel = (0, 0));
frames are 0-based video frame numbers.

- **CSV**, one row per video frame: ``frame, x_0..x_67, y_0..y_67``, optionally
  ``success`` (0/1; default: the row has a point), ``visible_0..visible_67`` (0/1, the
  tracker's own occlusion flags) and ``yaw, pitch, roll`` (degrees, facemanifold's
  convention: facemanifold.geometry). A frame without a face: ``success`` 0 or empty /
  ``nan`` cells.
- **NPZ**: ``landmarks`` (F, 68, 2) float (or the file's one (F, 68, 2) array), optionally
  ``frame`` (F,) int (default 0..F-1), ``success`` (F,) bool, ``visible`` (F, 68) bool,
  ``euler_deg`` (F, 3), ``image_size`` (2,) int ``[W, H]`` and ``video_sha256`` (a
  string): the last two let ``evaluate tracking`` check that the track and the render
  belong together. Never pickled.
- **a folder of .pts files** (facemanifold.io.pts: 1-based coordinates, as iBUG's), one
  per frame with a face; the frame number is the last number in the file name
  (``00012.pts``, ``frame_12.pts``: frame 12). A frame without a file has no face.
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
    N_IBUG68,
    LandmarkTrack,
    frame_numbers,
    point_set_name,
    read_csv_columns,
)
from facemanifold.io.pts import read_pts, write_pts

XY_COLUMNS = tuple(f"{a}_{i}" for a in "xy" for i in range(N_IBUG68))
VISIBLE_COLUMNS = tuple(f"visible_{i}" for i in range(N_IBUG68))
EULER_COLUMNS = ("yaw", "pitch", "roll")


@dataclass(frozen=True)
class Ibug68Track:
    """A 68-point track, F frames.

    frame : (F,) int 0-based; landmarks : (F, 68, 2) px, NaN where none; success : (F,) bool
    visible : (F, 68) bool or None; euler_deg : (F, 3) yaw, pitch, roll or None
    image_size : (W, H) or None; video_sha256 : str or None (NPZ only)
    layout : "csv", "npz" or "pts"; source : where it was read from
    """

    frame: np.ndarray
    landmarks: np.ndarray
    success: np.ndarray
    visible: np.ndarray | None = None
    euler_deg: np.ndarray | None = None
    image_size: tuple[int, int] | None = None
    video_sha256: str | None = None
    layout: str = "csv"
    source: str | None = None

    def __post_init__(self):
        F = len(self.frame)
        for name, a, shape in (("landmarks", self.landmarks, (F, N_IBUG68, 2)),
                               ("success", self.success, (F,)),
                               ("visible", self.visible, (F, N_IBUG68)),
                               ("euler_deg", self.euler_deg, (F, 3))):
            if a is not None and np.shape(a) != shape:
                raise InputError(f"Ibug68Track: {name} has shape {np.shape(a)}, expected {shape}")

    @property
    def n_frames(self) -> int:
        return len(self.frame)

    def to_landmark_track(self, tracker: str = "ibug68") -> LandmarkTrack:
        from facemanifold.geometry import euler_to_rotation

        ok = np.asarray(self.success, bool)
        rot = None
        if self.euler_deg is not None:
            rot = np.full((self.n_frames, 3, 3), np.nan)
            for f in np.nonzero(ok & np.all(np.isfinite(self.euler_deg), 1))[0]:
                rot[f] = euler_to_rotation(*self.euler_deg[f])
        pts = tuple(range(N_IBUG68))
        return LandmarkTrack(
            tracker=tracker, format="ibug68", points=pts, subset=point_set_name(pts),
            frame=np.asarray(self.frame, np.int64), success=ok,
            landmarks_2d=np.where(ok[:, None, None], self.landmarks, np.nan),
            visible=self.visible, rotation=rot, image_size=self.image_size,
            video_sha256=self.video_sha256, source=self.source, meta={"layout": self.layout})


# ------------------------------------------------------------------------ reading
def read_ibug68(path: str | os.PathLike) -> Ibug68Track:
    """A ``.csv``, a ``.npz`` or a folder of ``.pts`` files -> :class:`Ibug68Track`.
    Raises FileFormatError naming the file and the problem."""
    path = Path(path)
    if path.is_dir():
        return read_ibug68_pts_folder(path)
    if path.suffix.lower() == ".npz":
        return read_ibug68_npz(path)
    return read_ibug68_csv(path)


def read_ibug68_csv(path: str | os.PathLike) -> Ibug68Track:
    path = Path(path)
    cols = read_csv_columns(path, ("frame", *XY_COLUMNS))
    frame = frame_numbers(cols["frame"], path)
    F = len(frame)
    lm = np.column_stack([cols[c] for c in XY_COLUMNS]).reshape(F, 2, N_IBUG68).transpose(0, 2, 1)
    has = np.any(np.isfinite(lm).all(2), 1)
    success = has if "success" not in cols else (np.nan_to_num(cols["success"]) > 0.5) & has
    vis = None
    if any(c in cols for c in VISIBLE_COLUMNS):
        missing = [c for c in VISIBLE_COLUMNS if c not in cols]
        if missing:
            raise FileFormatError(f"{path}: visible columns are partial (no {missing[0]})")
        vis = np.column_stack([np.nan_to_num(cols[c]) > 0.5 for c in VISIBLE_COLUMNS])
    eul = None
    if any(c in cols for c in EULER_COLUMNS):
        if not all(c in cols for c in EULER_COLUMNS):
            raise FileFormatError(f"{path}: give all of yaw, pitch, roll or none")
        eul = np.column_stack([cols[c] for c in EULER_COLUMNS])
    return Ibug68Track(frame=frame, landmarks=lm, success=success, visible=vis, euler_deg=eul,
                       layout="csv", source=str(path))


def _npz_array(z, key: str, path: Path, shape=None, dtype=float):
    a = z[key]
    if shape is not None and a.shape != shape:
        raise FileFormatError(f"{path}: {key} has shape {a.shape}, expected {shape}")
    try:
        return a.astype(dtype)
    except (TypeError, ValueError):
        raise FileFormatError(f"{path}: {key} is not {np.dtype(dtype).name}") from None


def read_ibug68_npz(path: str | os.PathLike) -> Ibug68Track:
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"track not found: {path}")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a readable .npz without pickles ({exc})") from None
    with z:
        key = "landmarks" if "landmarks" in z.files else None
        if key is None:
            cands = [k for k in z.files if z[k].ndim == 3 and z[k].shape[1:] == (N_IBUG68, 2)]
            if len(cands) != 1:
                raise FileFormatError(f"{path}: no 'landmarks' array (F, 68, 2)")
            key = cands[0]
        lm = _npz_array(z, key, path)
        if lm.ndim != 3 or lm.shape[1:] != (N_IBUG68, 2):
            raise FileFormatError(f"{path}: {key} has shape {lm.shape}, expected (F, 68, 2)")
        F = len(lm)
        frame = (frame_numbers(_npz_array(z, "frame", path, (F,)), path) if "frame" in z.files
                 else np.arange(F, dtype=np.int64))
        has = np.any(np.isfinite(lm).all(2), 1)
        success = has & (_npz_array(z, "success", path, (F,), bool) if "success" in z.files
                         else True)
        vis = _npz_array(z, "visible", path, (F, N_IBUG68), bool) if "visible" in z.files else None
        eul = _npz_array(z, "euler_deg", path, (F, 3)) if "euler_deg" in z.files else None
        size = None
        if "image_size" in z.files:
            s = _npz_array(z, "image_size", path, (2,), np.int64)
            size = (int(s[0]), int(s[1]))
        sha = str(z["video_sha256"]) if "video_sha256" in z.files else None
    return Ibug68Track(frame=frame, landmarks=lm, success=np.asarray(success, bool), visible=vis,
                       euler_deg=eul, image_size=size, video_sha256=sha, layout="npz",
                       source=str(path))


_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def read_ibug68_pts_folder(folder: str | os.PathLike) -> Ibug68Track:
    folder = Path(folder)
    files = sorted(folder.glob("*.pts"))
    if not files:
        raise FileFormatError(f"{folder}: no .pts files")
    numbered = []
    for p in files:
        m = _NUMBER.search(p.stem)
        if m is None:
            raise FileFormatError(f"{p}: no frame number in the file name")
        numbered.append((int(m.group(1)), p))
    numbered.sort()
    frames = [f for f, _ in numbered]
    dup = next((f for a, f in zip(frames, frames[1:]) if a == f), None)
    if dup is not None:
        raise FileFormatError(f"{folder}: two .pts files for frame {dup}")
    lm = []
    for _, p in numbered:
        pts = read_pts(p)
        if pts.shape != (N_IBUG68, 2):
            raise FileFormatError(f"{p}: {len(pts)} points, expected 68")
        lm.append(pts)
    return Ibug68Track(frame=np.array(frames, np.int64), landmarks=np.stack(lm),
                       success=np.ones(len(lm), bool), layout="pts", source=str(folder))


# ------------------------------------------------------------------------ writing
def _num(v) -> str:
    v = float(v)
    return "nan" if not np.isfinite(v) else f"{v:.6g}"


def write_ibug68_csv(path: str | os.PathLike, rec: Ibug68Track) -> None:
    """The CSV layout, atomically (6 significant digits; ``success`` always written;
    ``visible_k`` and ``yaw, pitch, roll`` when the record has them)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["frame", "success", *XY_COLUMNS]
    header += list(VISIBLE_COLUMNS) if rec.visible is not None else []
    header += list(EULER_COLUMNS) if rec.euler_deg is not None else []
    w.writerow(header)
    for f in range(rec.n_frames):
        row = [str(int(rec.frame[f])), str(int(bool(rec.success[f])))]
        row += [_num(v) for a in range(2) for v in rec.landmarks[f, :, a]]
        if rec.visible is not None:
            row += [str(int(bool(v))) for v in rec.visible[f]]
        if rec.euler_deg is not None:
            row += [_num(v) for v in rec.euler_deg[f]]
        w.writerow(row)
    write_text(path, buf.getvalue())


def write_ibug68_npz(path: str | os.PathLike, rec: Ibug68Track) -> None:
    """The NPZ layout, atomically (compressed, no pickles)."""
    arrays = {"landmarks": np.asarray(rec.landmarks, float),
              "frame": np.asarray(rec.frame, np.int64),
              "success": np.asarray(rec.success, bool)}
    if rec.visible is not None:
        arrays["visible"] = np.asarray(rec.visible, bool)
    if rec.euler_deg is not None:
        arrays["euler_deg"] = np.asarray(rec.euler_deg, float)
    if rec.image_size is not None:
        arrays["image_size"] = np.asarray(rec.image_size, np.int64)
    if rec.video_sha256 is not None:
        arrays["video_sha256"] = np.asarray(rec.video_sha256)
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def write_ibug68_pts_folder(folder: str | os.PathLike, rec: Ibug68Track) -> list[Path]:
    """One ``NNNNN.pts`` per frame with a face and all 68 points (others: no file).
    Returns the files written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for f in range(rec.n_frames):
        if rec.success[f] and np.all(np.isfinite(rec.landmarks[f])):
            p = folder / f"{int(rec.frame[f]):05d}.pts"
            write_pts(p, rec.landmarks[f])
            out.append(p)
    return out
