"""``.ljson``: menpo's landmark JSON (one image's landmark groups, numpy and stdlib only).

Version 3 (what menpo writes)::

    {"version": 3,
     "groups": {"<group>": {"landmarks": {"points": [[y, x], ...], "connectivity": [[i, j], ...]},
                            "labels": [{"label": "jaw", "mask": [0, 1, ...]}, ...]}}}

Version 2 holds one group at the top level (``"landmarks"`` and ``"labels"``). Points are
stored row-first (``[y, x]``), 0-based, the centre of the top-left pixel at ``[0, 0]``;
``null`` marks a missing point. The reader returns OpenCV pixels ``(x, y)`` with NaN for
missing points; the writer stores version 3.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.atomic import write_json


@dataclass(frozen=True)
class LandmarkGroup:
    """points : (n, 2) float OpenCV pixels (x, y), NaN where missing; labels : {name: indices}."""

    points: np.ndarray
    labels: dict[str, list[int]] = field(default_factory=dict)
    connectivity: list[tuple[int, int]] = field(default_factory=list)


def read_ljson(path: str | os.PathLike) -> dict[str, LandmarkGroup]:
    """Read a menpo ``.ljson`` file -> {group name: LandmarkGroup} (version 2 gives one group,
    ``"LJSON"``). Raises FileFormatError for a missing file, bad JSON, an unknown version,
    points that are not [y, x] pairs, or a label index out of range."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"landmark file not found: {path}")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise FileFormatError(f"{path}: not a landmark JSON object")
    version = doc.get("version")
    if version == 3:
        groups = doc.get("groups")
        if not isinstance(groups, dict) or not groups:
            raise FileFormatError(f"{path}: version 3 needs a non-empty 'groups' object")
    elif version == 2:
        groups = {"LJSON": doc}
    else:
        raise FileFormatError(f"{path}: landmark JSON version {version!r}, expected 2 or 3")
    return {str(name): _group(path, str(name), g) for name, g in groups.items()}


def _group(path: Path, name: str, g) -> LandmarkGroup:
    where = f"{path}: group {name!r}"
    try:
        raw = g["landmarks"]["points"]
    except (KeyError, TypeError):
        raise FileFormatError(f"{where}: no landmarks.points") from None
    if not isinstance(raw, list) or not raw:
        raise FileFormatError(f"{where}: landmarks.points must be a non-empty list")
    rows = []
    for i, p in enumerate(raw):
        if p is None or (isinstance(p, list) and len(p) == 2 and all(v is None for v in p)):
            rows.append((np.nan, np.nan))
            continue
        if (not isinstance(p, list) or len(p) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)):
            raise FileFormatError(f"{where}: point {i} is not a [y, x] pair of numbers")
        rows.append((float(p[1]), float(p[0])))  # [y, x] -> (x, y)
    pts = np.array(rows, dtype=float)
    if np.any(np.isinf(pts)):
        raise FileFormatError(f"{where}: points contain inf")
    labels = {}
    for lab in g.get("labels") or []:
        try:
            mask = [int(i) for i in lab["mask"]]
            label = str(lab["label"])
        except (KeyError, TypeError, ValueError):
            raise FileFormatError(f"{where}: a label needs 'label' and an integer 'mask'") from None
        if any(i < 0 or i >= len(pts) for i in mask):
            raise FileFormatError(f"{where}: label {label!r} indexes past the {len(pts)} points")
        labels[label] = mask
    conn = [(int(a), int(b)) for a, b in (g["landmarks"].get("connectivity") or [])]
    return LandmarkGroup(points=pts, labels=labels, connectivity=conn)


def write_ljson(path: str | os.PathLike, groups: dict[str, LandmarkGroup]) -> None:
    """Write ``groups`` as a version-3 ``.ljson`` file, atomically (NaN points as null).
    Raises InputError for no group or points that are not (n, 2)."""
    if not groups:
        raise InputError("write_ljson: at least one landmark group is needed")
    out = {}
    for name, g in groups.items():
        pts = np.asarray(g.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
            raise InputError(f"write_ljson: group {name!r} points must be (n, 2), got {pts.shape}")
        if np.any(np.isinf(pts)):
            raise InputError(f"write_ljson: group {name!r} points contain inf")
        out[str(name)] = {
            "landmarks": {
                "points": [None if np.isnan(p).any() else [float(p[1]), float(p[0])] for p in pts],
                "connectivity": [[int(a), int(b)] for a, b in g.connectivity],
            },
            "labels": [{"label": k, "mask": [int(i) for i in v]} for k, v in g.labels.items()],
        }
    write_json(path, {"version": 3, "groups": out})
