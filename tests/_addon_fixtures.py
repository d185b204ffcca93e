"""Fixtures of the add-on tests that need no Blender: a face-like mesh whose landmark
vertices sit at the synthetic neutral landmarks, and a model file in the add-on's table
format on a known deformation."""

from __future__ import annotations

from pathlib import Path

import numpy as np

L_MAX = 20.0  # raw manifold coordinate of the fake model's apex (the slider's 1.0)


def face_geometry(step: float = 2.5):
    """A face-like height field (head frame mm) with eye holes and a mouth slit, whose 42
    landmark vertices sit exactly at the synthetic neutral landmarks.

    -> (P (n, 3) mm, quads (m, 4), landmark vertex indices (42,))
    """
    from facemanifold.testing.shapes import neutral_face

    L = neutral_face()
    xs = np.arange(-80, 80 + 1e-9, step)
    ys = np.arange(-110, 60 + 1e-9, step)
    X, Y = np.meshgrid(xs, ys)
    Z = 30 * np.exp(-(X**2 / 60**2 + (Y + 20) ** 2 / 90**2)) - 15
    P = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    nx = len(xs)
    quads = []
    for j in range(len(ys) - 1):
        for i in range(nx - 1):
            q = [j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i]
            c = P[q].mean(0)
            if min(((c[0] - ex) / 11.5) ** 2 + ((c[1] - 0.5) / 3.0) ** 2 for ex in (-32, 32)) < 1:
                continue  # eye opening
            if abs(c[1] + 62) < 1.5 and abs(c[0]) < 24:
                continue  # mouth slit
            quads.append(q)
    quads = np.array(quads)
    used = np.unique(quads)
    remap = -np.ones(len(P), int)
    remap[used] = np.arange(len(used))
    P, quads = P[used], remap[quads]
    idx: list[int] = []
    for p in L:
        d = np.linalg.norm(P[:, :2] - p[:2], axis=1)
        d[idx] = np.inf
        k = int(np.argmin(d))
        idx.append(k)
        P[k] = p
    return P, quads, np.array(idx)


def write_fake_model(path: Path, *, n_rows: int = 201, hermite: bool = False) -> Path:
    """The part of the model file format the add-on's numpy reader reads (``meta_json``,
    ``neutral_shape``, per expression ``synthesis_L_<e>`` (K,), ``synthesis_table_<e>``
    (K, 126), optionally ``synthesis_H_<e>``, and ``L_max_<e>``), on a known deformation."""
    import json

    from facemanifold.landmarks import EXPRESSIONS, LANDMARK_NAMES
    from facemanifold.manifold.model import FORMAT, VERSION
    from facemanifold.testing.shapes import deformation, neutral_face

    meta = {"format": FORMAT, "version": VERSION, "expressions": list(EXPRESSIONS),
            "landmark_names": list(LANDMARK_NAMES)}
    arrays = {"meta_json": np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8),
              "neutral_shape": neutral_face()}
    L = np.linspace(0.0, L_MAX, n_rows)
    for e in EXPRESSIONS:
        arrays[f"synthesis_L_{e}"] = L
        arrays[f"synthesis_table_{e}"] = deformation(e, L / L_MAX)
        arrays[f"L_max_{e}"] = np.asarray(L_MAX)
        if hermite:
            h = 1e-4
            dX = (deformation(e, np.clip(L / L_MAX + h, 0, 1.0001)) - deformation(e, np.clip(L / L_MAX - h, 0, None)))
            arrays[f"synthesis_H_{e}"] = dX / (2 * h * L_MAX)
    np.savez(path, **arrays)
    return path


def truth(e: str, s: float) -> np.ndarray:
    """Algorithm 1 of the fake model at slider s: (42, 3) mm displacement from neutral."""
    from facemanifold.testing.shapes import deformation

    return deformation(e, float(s)).reshape(42, 3)
