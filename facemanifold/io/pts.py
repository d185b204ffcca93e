"""``.pts``: the iBUG / 300-W landmark file (one image's points, numpy and stdlib only).

::

    version: 1
    n_points:  68
    {
    x_0 y_0
    ...
    }

Coordinates in the file are 1-based, as the iBUG annotations (and menpo's reader) take
them: the centre of the top-left pixel is ``(1, 1)``. The reader returns OpenCV pixels
(centre of the top-left pixel = ``(0, 0)``) and the writer converts back; pass
``one_based=False`` for files written with 0-based coordinates. The points are in the
order of the annotation scheme (iBUG-68: jaw 0-16, brows 17-26, nose 27-35, eyes 36-47,
mouth 48-67, 0-based).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.atomic import write_text

_HEADER = re.compile(r"^\s*(version|n_points)\s*:\s*(\S+)\s*$")


def read_pts(path: str | os.PathLike, *, one_based: bool = True) -> np.ndarray:
    """Read a ``.pts`` file -> points (n, 2) float, OpenCV pixels.

    Raises FileFormatError for a missing or unreadable file, a version other than 1, a
    missing ``n_points`` or braces, a point count that disagrees with ``n_points``, a row
    that is not two numbers, or NaN/inf.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"landmark file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: not a readable text file ({exc})") from None
    head, brace, rest = text.partition("{")
    body, close, _ = rest.partition("}")
    if not brace or not close:
        raise FileFormatError(f"{path}: no '{{ ... }}' block of points")
    fields = {}
    for line in head.splitlines():
        if not line.strip():
            continue
        m = _HEADER.match(line)
        if m is None:
            raise FileFormatError(f"{path}: unexpected header line {line.strip()!r}")
        fields[m.group(1)] = m.group(2)
    if fields.get("version", "1") != "1":
        raise FileFormatError(f"{path}: .pts version {fields['version']!r}, expected 1")
    try:
        n = int(fields["n_points"])
    except KeyError:
        raise FileFormatError(f"{path}: no n_points line") from None
    except ValueError:
        raise FileFormatError(f"{path}: n_points is not an integer "
                              f"({fields['n_points']!r})") from None
    rows = [line.split() for line in body.splitlines() if line.strip()]
    if len(rows) != n:
        raise FileFormatError(f"{path}: n_points says {n}, the file lists {len(rows)} points")
    bad = next((i for i, r in enumerate(rows) if len(r) != 2), None)
    if bad is not None:
        raise FileFormatError(f"{path}: point {bad} is not 'x y' ({' '.join(rows[bad])!r})")
    try:
        pts = np.array(rows, dtype=float).reshape(n, 2)
    except ValueError:
        raise FileFormatError(f"{path}: a point is not numeric") from None
    if not np.all(np.isfinite(pts)):
        raise FileFormatError(f"{path}: points contain NaN or inf")
    return pts - 1.0 if one_based else pts


def write_pts(path: str | os.PathLike, points: np.ndarray, *, one_based: bool = True) -> None:
    """Write points (n, 2), OpenCV pixels, as a version-1 ``.pts`` file, atomically.
    Raises InputError for a wrong shape or NaN/inf (``.pts`` has no missing points)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise InputError(f"write_pts: points must be (n, 2) with n >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("write_pts: points contain NaN or inf (.pts cannot mark a point missing)")
    if one_based:
        pts = pts + 1.0
    lines = ["version: 1", f"n_points: {len(pts)}", "{",
             *(f"{x:.6f} {y:.6f}" for x, y in pts), "}"]
    write_text(path, "\n".join(lines) + "\n")
