"""Reading ``track.csv`` (``facemanifold track``): one row per frame, named float columns.

The Blender add-on keeps its own reader (``blender_addon/track_io.py``) so that it installs
without this package.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError


def read_track_csv(path: str | os.PathLike, required: Iterable[str] = ("frame",)
                   ) -> dict[str, np.ndarray]:
    """``track.csv`` (a file, or a folder holding one) -> {column: (F,) float array}.

    Blank lines are skipped and empty cells read as NaN. Raises FileFormatError for a
    missing or unreadable file, no rows, a missing ``required`` column, a ragged row or a
    non-numeric cell.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "track.csv"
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
