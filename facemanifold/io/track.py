"""``track.csv`` and ``track.json`` (``facemanifold track``): the schema, the writer, the
reader and the typed :class:`Track` (numpy and stdlib only).

``track.csv`` has one row per frame, OpenFace-style, columns in this order
(:func:`track_columns`):

- ``frame``, ``timestamp`` (s), ``success`` (0/1), ``confidence``;
- ``pose_Tx pose_Ty pose_Tz`` (mm) and ``pose_Rx pose_Ry pose_Rz`` (axis-angle, radians):
  the head -> camera pose, ``X_cam = R X_head + T``; ``yaw pitch roll`` (degrees,
  facemanifold.geometry);
- ``x_k``, then ``y_k`` (pixels), then ``X_k``, ``Y_k``, ``Z_k`` (camera frame, mm), k = 0..41;
- per expression ``e``: ``p_e`` (the eq. 9 posterior), ``L_e`` (the manifold coordinate
  scaled by its training maximum), ``Lraw_e`` (unscaled), ``A_e`` (the activation
  estimate: within-group posterior x ``L_e``, facemanifold.manifold.groups).

Numbers are written with 6 significant digits, NaN as ``nan`` (a lost frame). ``track.json``
beside it holds the run's metadata (video, camera, inputs, timings, versions).

The Blender add-on reads tracks with this module too (``facemanifold addon build`` vendors
it: it needs numpy and the standard library only).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError
from facemanifold.io.atomic import write_json, write_text
from facemanifold.landmarks import N_LANDMARKS

TRACK_FORMAT = "facemanifold.track"
TRACK_VERSION = 1
FRAME_COLUMNS = ("frame", "timestamp", "success", "confidence")
POSE_COLUMNS = ("pose_Tx", "pose_Ty", "pose_Tz", "pose_Rx", "pose_Ry", "pose_Rz")
EULER_COLUMNS = ("yaw", "pitch", "roll")
#: per-expression column prefixes, in file order: posterior, scaled L, raw L, activation
EXPRESSION_PREFIXES = ("p", "L", "Lraw", "A")
#: what the columns hold, for track.json
COLUMNS_NOTE = ("pose_T mm and pose_R axis-angle radians of the head->camera pose "
                "(X_cam = R X_head + T); yaw/pitch/roll degrees (geometry.py); x/y "
                "pixels; X/Y/Z camera-frame mm; p_ posterior; L_ scaled activation "
                "(L / L_max of training); Lraw_ manifold coordinate; A_ activation estimate "
                "(within-group posterior x L_, see facemanifold.manifold.groups)")


def landmark_2d_columns(n: int = N_LANDMARKS) -> tuple[str, ...]:
    """``x_0 .. x_{n-1}, y_0 .. y_{n-1}``."""
    return tuple(f"{a}_{i}" for a in "xy" for i in range(n))


def landmark_3d_columns(n: int = N_LANDMARKS) -> tuple[str, ...]:
    """``X_0 .. X_{n-1}, Y_0 .., Z_0 ..``."""
    return tuple(f"{a}_{i}" for a in "XYZ" for i in range(n))


def expression_columns(expressions: Iterable[str]) -> tuple[str, ...]:
    """``p_e`` for every e, then ``L_e``, ``Lraw_e``, ``A_e``."""
    expressions = tuple(expressions)
    return tuple(f"{pre}_{e}" for pre in EXPRESSION_PREFIXES for e in expressions)


def track_columns(expressions: Iterable[str], n: int = N_LANDMARKS) -> list[str]:
    """The header of ``track.csv``, in order."""
    return [*FRAME_COLUMNS, *POSE_COLUMNS, *EULER_COLUMNS, *landmark_2d_columns(n),
            *landmark_3d_columns(n), *expression_columns(expressions)]


@dataclass(frozen=True)
class Track:
    """A tracked video, F frames, n landmarks, E expressions.

    frame : (F,) int; timestamp : (F,) s; success : (F,) bool; confidence : (F,)
    t : (F, 3) mm and rvec : (F, 3) axis-angle radians, the head -> camera pose
    euler_deg : (F, 3) yaw, pitch, roll
    landmarks_2d : (F, n, 2) px; landmarks_3d_camera : (F, n, 3) camera-frame mm
    expressions : the E expression names of the columns below
    posterior : (F, E) eq. 9; L : (F, E) manifold coordinate / its training maximum;
    Lraw : (F, E) manifold coordinate; activation : (F, E) activation estimate
    meta : ``track.json`` when read from a folder that has one, else None

    Values are NaN where a frame was lost or a column is absent; ``L``, ``Lraw`` and
    ``activation`` are None when the file has none of their columns.
    """

    frame: np.ndarray
    timestamp: np.ndarray
    success: np.ndarray
    confidence: np.ndarray
    t: np.ndarray
    rvec: np.ndarray
    euler_deg: np.ndarray
    landmarks_2d: np.ndarray
    landmarks_3d_camera: np.ndarray
    expressions: tuple[str, ...]
    posterior: np.ndarray
    L: np.ndarray | None
    Lraw: np.ndarray | None
    activation: np.ndarray | None
    meta: dict | None = None

    @property
    def n_frames(self) -> int:
        return len(self.frame)

    def per_expression(self, values: np.ndarray | None, expressions: Sequence[str]) -> np.ndarray:
        """(F, len(expressions)) columns of ``values`` (one of this track's (F, E) arrays) in
        the order of ``expressions``; NaN for an expression the track lacks."""
        out = np.full((self.n_frames, len(expressions)), np.nan)
        if values is not None:
            for k, e in enumerate(expressions):
                if e in self.expressions:
                    out[:, k] = values[:, self.expressions.index(e)]
        return out


# ------------------------------------------------------------------------------- writing
def _num(v) -> str:
    v = float(v)
    return "nan" if not math.isfinite(v) else f"{v:.6g}"


def write_track_csv(path: str | os.PathLike, track: Track) -> None:
    """Write ``track.csv`` atomically (every array of ``track`` is needed; ``meta`` is not
    written here: :func:`write_track_json`)."""
    F, E = track.n_frames, len(track.expressions)
    n = np.shape(track.landmarks_2d)[1] if F else N_LANDMARKS
    groups = {"posterior": track.posterior, "L": track.L, "Lraw": track.Lraw,
              "activation": track.activation}
    for name, a in groups.items():
        if a is None or np.shape(a) != (F, E):
            raise ValueError(f"write_track_csv: {name} must be ({F}, {E}), got "
                             f"{None if a is None else np.shape(a)}")
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(track_columns(track.expressions, n))
    for f in range(F):
        row = [str(int(track.frame[f])), f"{float(track.timestamp[f]):.6f}",
               str(int(bool(track.success[f]))), _num(track.confidence[f])]
        row += [_num(v) for v in track.t[f]] + [_num(v) for v in track.rvec[f]]
        row += [_num(v) for v in track.euler_deg[f]]
        l2, l3 = track.landmarks_2d[f], track.landmarks_3d_camera[f]
        row += [_num(v) for a in range(2) for v in l2[:, a]]
        row += [_num(v) for a in range(3) for v in l3[:, a]]
        for a in groups.values():
            row += [_num(v) for v in a[f]]
        wr.writerow(row)
    write_text(path, buf.getvalue())


def write_track_json(path: str | os.PathLike, meta: dict) -> None:
    """Write ``track.json`` atomically: the format tag, then ``meta``."""
    write_json(path, {"format": TRACK_FORMAT, "version": TRACK_VERSION, **meta})


# ------------------------------------------------------------------------------- reading
def read_track_csv(path: str | os.PathLike, required: Iterable[str] = ("frame",)
                   ) -> dict[str, np.ndarray]:
    """``track.csv`` (a file, or a folder holding one) -> {column: (F,) float array}.

    Blank lines are skipped and empty cells read as NaN. Raises FileFormatError for a
    missing or unreadable file, no rows, a missing ``required`` column, a ragged row or a
    non-numeric cell.
    """
    path = _csv_path(path)
    if not path.is_file():
        raise FileFormatError(f"track not found: {path}")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise FileFormatError(f"{path}: unreadable ({exc})") from None
    if not rows:
        raise FileFormatError(f"{path}: empty")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        shown = ", ".join(missing[:6]) + (" ..." if len(missing) > 6 else "")
        raise FileFormatError(f"{path}: not a facemanifold track.csv (missing columns: {shown})")
    body = [r for r in rows[1:] if r and any(x.strip() for x in r)]
    if not body:
        raise FileFormatError(f"{path}: no frames")
    if any(len(r) != len(header) for r in body):
        raise FileFormatError(f"{path}: ragged rows")
    try:
        data = np.array([[float(v) if v.strip() else np.nan for v in r] for r in body])
    except ValueError as exc:
        raise FileFormatError(f"{path}: non-numeric value ({exc})") from None
    return {c: data[:, k] for k, c in enumerate(header)}


#: the columns :func:`read_track` requires unless told otherwise: all but the expressions'
DEFAULT_REQUIRED = (*FRAME_COLUMNS, *POSE_COLUMNS, *EULER_COLUMNS, *landmark_2d_columns(),
                    *landmark_3d_columns())


def read_track(path: str | os.PathLike, required: Iterable[str] = DEFAULT_REQUIRED) -> Track:
    """``track.csv`` (a file, or a folder holding one) and, when present beside it,
    ``track.json`` -> :class:`Track`.

    ``frame`` and ``success`` are always required, besides ``required``; other absent
    columns read as NaN. ``track.json`` is read only beside a file named ``track.csv``. Expressions are those with a ``p_`` column, in file order.
    Raises FileFormatError as :func:`read_track_csv` does, for a non-integer frame
    number, and for an unreadable ``track.json``.
    """
    path = _csv_path(path)
    cols = read_track_csv(path, ["frame", "success", *(c for c in required
                                                       if c not in ("frame", "success"))])
    F = len(cols["frame"])
    frame = cols["frame"]
    if not np.all(np.isfinite(frame) & (frame == np.round(frame))):
        raise FileFormatError(f"{path}: the frame column must hold integers")
    nan = np.full(F, np.nan)

    def stack(names) -> np.ndarray:  # (F, len(names))
        return np.column_stack([cols.get(c, nan) for c in names])

    n = N_LANDMARKS
    exprs = tuple(c[2:] for c in cols if c.startswith("p_"))

    def group(prefix: str) -> np.ndarray | None:
        names = [f"{prefix}_{e}" for e in exprs]
        return stack(names) if exprs and any(c in cols for c in names) else None

    posterior = group("p")
    return Track(
        frame=frame.astype(np.int64),
        timestamp=cols.get("timestamp", nan),
        success=np.nan_to_num(cols["success"], nan=0.0) > 0.5,
        confidence=cols.get("confidence", nan),
        t=stack(POSE_COLUMNS[:3]), rvec=stack(POSE_COLUMNS[3:]), euler_deg=stack(EULER_COLUMNS),
        landmarks_2d=stack(landmark_2d_columns(n)).reshape(F, 2, n).transpose(0, 2, 1),
        landmarks_3d_camera=stack(landmark_3d_columns(n)).reshape(F, 3, n).transpose(0, 2, 1),
        expressions=exprs,
        posterior=posterior if posterior is not None else np.zeros((F, 0)),
        L=group("L"), Lraw=group("Lraw"), activation=group("A"),
        meta=_read_meta(path.with_name("track.json")) if path.name == "track.csv" else None,
    )


def _csv_path(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path / "track.csv" if path.is_dir() else path


def _read_meta(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: unreadable ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != TRACK_FORMAT:
        raise FileFormatError(f"{path}: not a facemanifold track.json")
    return meta
