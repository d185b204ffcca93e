"""Shared output helpers of the evaluations: atomic CSV/JSON/PNG, model loading."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from facemanifold.io.atomic import atomic_temp_path, write_json, write_text


def write_csv(path: str | os.PathLike, rows: list[dict], columns: list[str]) -> Path:
    """Rows as CSV with exactly ``columns``, atomically; floats with 6 significant digits."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in columns])
    write_text(path, buf.getvalue())
    return Path(path)


def save_figure(fig, path: str | os.PathLike, **kwargs) -> Path:
    """Save a matplotlib figure atomically and close it."""
    import matplotlib.pyplot as plt

    with atomic_temp_path(path) as tmp:
        fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png", **kwargs)
    plt.close(fig)
    return Path(path)


def pyplot():
    """matplotlib.pyplot on the Agg back end (headless)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def load_model(path):
    from facemanifold.manifold.model import ExpressionModel

    return ExpressionModel.load(path)


__all__ = ["write_csv", "save_figure", "pyplot", "write_json", "load_model"]
