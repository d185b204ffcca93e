"""Expression-manifold models for the add-on: load a model file, evaluate Algorithm 1,
choose the knots to bake (numpy only; no bpy).

Two back ends give the same thing, ``displacement(expression, s)``: the landmark
displacement (42, 3) head-frame mm from neutral at slider value ``s`` in [0, 1]
(``L = s * L_max``, the paper's "L scaled into [0, 1] by the maximum value in the
training set", section 5):

- ``facemanifold`` importable (the project's venv): ``ExpressionModel.load(path)``
  and its ``synthesize(expression, L)`` (Algorithm 1, Tensor Voting at every step).
- stock Blender (numpy, no scipy, no facemanifold): the synthesis table stored in
  the model file, interpolated linearly in ``L``. Table format, per expression ``e``
  (NPZ arrays, written by the model's ``save``)::

      synthesis_L_<e>      (K,)       increasing manifold coordinates, 0 .. L_max
      synthesis_table_<e>  (K, 126)   Algorithm 1 output f_TV(L) at those L

References
----------
Liao & Medioni, CVPR 2008, Algorithm 1 (map L to X) and section 5 (L scaled to [0, 1]).
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field

import numpy as np

from ._compat import expression_model_class, landmarks

N_LM = landmarks.N_LANDMARKS


class ModelFileError(ValueError):
    """A file that is not a readable expression model (message is shown in the UI)."""


@dataclass
class ManifoldSource:
    """Algorithm 1 behind one interface, whichever back end computes it."""

    path: str
    backend: str  # "facemanifold" or "table"
    expressions: tuple[str, ...]
    L_max: dict[str, float]
    neutral_shape: np.ndarray | None  # (42, 3) mm, or None when the file has none
    _synth: object = field(repr=False, default=None)  # callable (expr, L) -> (126,)
    _cache: dict = field(repr=False, default_factory=dict)

    def X(self, expression: str, L: float) -> np.ndarray:
        """Algorithm 1: manifold coordinate L -> deformation X (126,) mm."""
        key = (expression, float(L))
        if key not in self._cache:
            X = np.asarray(self._synth(expression, float(L)), dtype=float).reshape(-1)
            if X.shape != (3 * N_LM,) or not np.all(np.isfinite(X)):
                raise ModelFileError(f"{expression}: synthesis returned shape {X.shape} or non-finite values")
            self._cache[key] = X
        return self._cache[key]

    def displacement(self, expression: str, s: float) -> np.ndarray:
        """(42, 3) mm: f_TV(s L_max) - f_TV(0), so that s = 0 is exactly the rest mesh."""
        self._check(expression)
        L = float(np.clip(s, 0.0, 1.0)) * self.L_max[expression]
        return (self.X(expression, L) - self.X(expression, 0.0)).reshape(N_LM, 3)

    def _check(self, expression: str) -> None:
        if expression not in self.expressions:
            raise ModelFileError(f"model has no expression {expression!r} (has {', '.join(self.expressions)})")


# --------------------------------------------------------------------------- loading
def load_model(path: str | os.PathLike, *, prefer: str | None = None) -> ManifoldSource:
    """Read a model file; raise ``ModelFileError`` with a readable message if it is not one.

    ``prefer``: ``"auto"`` (facemanifold if importable, else the table), ``"table"``
    (numpy-only reader, what stock Blender runs) or ``"facemanifold"``. The default is
    the environment variable ``FACEMANIFOLD_ADDON_BACKEND``, else ``"auto"`` (the
    variable lets the project's venv exercise the stock-Blender path).
    """
    prefer = prefer or os.environ.get("FACEMANIFOLD_ADDON_BACKEND", "auto")
    if prefer not in ("auto", "table", "facemanifold"):
        raise ModelFileError(f"unknown model back end {prefer!r} (auto, table or facemanifold)")
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ModelFileError(f"no such file: {path}")
    if not zipfile.is_zipfile(path):
        raise ModelFileError(f"{os.path.basename(path)} is not an expression model (expected an NPZ file)")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except Exception as exc:  # corrupt zip, pickled object arrays, ...
        raise ModelFileError(f"{os.path.basename(path)}: cannot read as NPZ ({exc})") from exc
    meta = _metadata(path, arrays)
    cls = expression_model_class() if prefer in ("auto", "facemanifold") else None
    if prefer == "facemanifold" and cls is None:
        raise ModelFileError("facemanifold is not importable in this Python")
    if cls is not None:
        return _from_facemanifold(cls, path)
    return _from_table(path, arrays, meta)


def _metadata(path: str, arrays: dict) -> dict:
    """The model file's JSON metadata: ``meta_json``, UTF-8 bytes as a uint8 array (what
    ``ExpressionModel.save`` writes), with ``format``, ``version``, ``expressions`` and
    ``landmark_names``."""
    name = os.path.basename(path)
    raw = arrays.get("meta_json")
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise ModelFileError(f"{name} is not a facemanifold expression model (no meta_json)")
    try:
        doc = json.loads(raw.tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError):
        raise ModelFileError(f"{name}: meta_json is not valid UTF-8 JSON") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFileError(f"{name} is not a facemanifold expression model (format "
                             f"{doc.get('format') if isinstance(doc, dict) else None!r})")
    exprs = doc.get("expressions")
    if not isinstance(exprs, list) or not all(isinstance(e, str) for e in exprs):
        raise ModelFileError(f"{name}: the metadata lists no expressions")
    return doc


def _neutral(arrays: dict) -> np.ndarray | None:
    a = arrays.get("neutral_shape")
    if a is not None:
        a = np.asarray(a, dtype=float)
        if a.size == 3 * N_LM and np.all(np.isfinite(a)):
            return a.reshape(N_LM, 3)
    return None


#: ``format`` in the metadata of ``ExpressionModel.save`` files.
FORMAT = "facemanifold.expression_model"


def _from_table(path: str, arrays: dict, meta: dict) -> ManifoldSource:
    name = os.path.basename(path)
    names = meta.get("landmark_names")
    if names is not None and list(names) != list(landmarks.LANDMARK_NAMES):
        raise ModelFileError(f"{name}: its landmarks differ from the 42-landmark model of this add-on")
    exprs = tuple(meta["expressions"])
    tables: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}
    for e in exprs:
        kL, kT, kH = f"synthesis_L_{e}", f"synthesis_table_{e}", f"synthesis_H_{e}"
        if kL not in arrays or kT not in arrays or f"L_max_{e}" not in arrays:
            raise ModelFileError(f"{name}: no synthesis table for {e!r} ({kL}, {kT}, L_max_{e})")
        L = np.asarray(arrays[kL], dtype=float).reshape(-1)
        T = np.asarray(arrays[kT], dtype=float)
        H = np.asarray(arrays[kH], dtype=float) if kH in arrays else None
        if T.ndim != 2 or T.shape != (L.size, 3 * N_LM) or L.size < 2:
            raise ModelFileError(f"{name}: {kT} has shape {T.shape}, expected ({L.size}, {3 * N_LM})")
        if H is not None and H.shape != T.shape:
            raise ModelFileError(f"{name}: {kH} has shape {H.shape}, expected {T.shape}")
        if not (np.all(np.isfinite(L)) and np.all(np.isfinite(T)) and np.all(np.diff(L) > 0)
                and (H is None or np.all(np.isfinite(H)))):
            raise ModelFileError(f"{name}: {kL} must be finite and increasing, {kT} / {kH} finite")
        tables[e] = (L, T, H)

    def synth(e: str, Lq: float) -> np.ndarray:
        return table_eval(*tables[e], Lq)

    L_max = {e: float(arrays[f"L_max_{e}"]) for e in tables}
    bad = [e for e, v in L_max.items() if not (np.isfinite(v) and v > 0)]
    if bad:
        raise ModelFileError(f"{name}: L_max of {', '.join(bad)} must be positive")
    src = ManifoldSource(path=path, backend="table", expressions=tuple(tables), L_max=L_max,
                         neutral_shape=_neutral(arrays), _synth=synth)
    # a linear table's own knots make the baked blend exact; a Hermite table is curved between
    src.table_L = {e: tables[e][0] for e in tables if tables[e][2] is None}
    return src


def _from_facemanifold(cls, path: str) -> ManifoldSource:
    name = os.path.basename(path)
    try:
        model = cls.load(path)
    except Exception as exc:  # the library's own message says what is wrong
        raise ModelFileError(f"{name} is not a facemanifold expression model: {exc}") from exc
    L_max = {e: float(model.L_max[e]) for e in model.expressions}
    neutral = np.asarray(model.neutral_shape, dtype=float).reshape(N_LM, 3)
    src = ManifoldSource(path=path, backend="facemanifold", expressions=tuple(model.expressions),
                         L_max=L_max, neutral_shape=neutral, _synth=model.synthesize)
    src.model = model
    return src


def table_eval(L: np.ndarray, T: np.ndarray, H: np.ndarray | None, Lq: float) -> np.ndarray:
    """f_TV(Lq) from an Algorithm-1 table: linear, or cubic Hermite where the unit tangents
    H = dX/dL (L is arc length) are given (as ``ExpressionManifold``'s ``Curve.evaluate``)."""
    Lq = float(np.clip(Lq, L[0], L[-1]))
    j = int(np.clip(np.searchsorted(L, Lq, side="right") - 1, 0, L.size - 2))
    h = L[j + 1] - L[j]
    t = (Lq - L[j]) / h
    if H is None:
        return (1.0 - t) * T[j] + t * T[j + 1]
    t2, t3 = t * t, t * t * t
    return ((2 * t3 - 3 * t2 + 1) * T[j] + (t3 - 2 * t2 + t) * h * H[j]
            + (-2 * t3 + 3 * t2) * T[j + 1] + (t3 - t2) * h * H[j + 1])


# --------------------------------------------------------------------------- knots
def bake_knots(src: ManifoldSource, expression: str, *, n0: int = 17, max_knots: int = 48,
               tol_mm: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Slider knots s (K,) in [0, 1] and landmark displacements D (K, 42, 3) mm to bake.

    Starts from ``n0`` uniform knots and halves every interval whose midpoint departs
    from the chord by more than ``tol_mm`` (largest landmark error), until
    ``max_knots``. A table back end with few enough rows uses the table's own knots:
    the piecewise-linear blend is then exact.
    """
    src._check(expression)
    table_L = getattr(src, "table_L", {}).get(expression)
    if table_L is not None and table_L.size <= max_knots:
        s = np.clip(table_L / src.L_max[expression], 0.0, 1.0)
        s = np.unique(np.concatenate([[0.0], s[s < 1.0], [1.0]]))
    else:
        s = np.linspace(0.0, 1.0, n0)
        while s.size < max_knots:
            mids = 0.5 * (s[:-1] + s[1:])
            err = np.array([_chord_error(src, expression, a, b, m) for a, b, m in zip(s[:-1], s[1:], mids)])
            bad = np.argsort(-err)[: max_knots - s.size]
            bad = bad[err[bad] > tol_mm]
            if bad.size == 0:
                break
            s = np.sort(np.concatenate([s, mids[bad]]))
    D = np.stack([src.displacement(expression, float(v)) for v in s])
    return s, D


def _chord_error(src, e, a, b, m) -> float:
    Da, Db, Dm = (src.displacement(e, float(v)) for v in (a, b, m))
    w = (m - a) / (b - a)
    return float(np.max(np.linalg.norm(Dm - ((1 - w) * Da + w * Db), axis=1)))


def hat_weights(s_knots: np.ndarray, s: float) -> np.ndarray:
    """(K,) weights of the knots at slider value s: piecewise-linear hat functions.

    The same functions the drivers evaluate (``driver_expression``); knot 0 is the rest mesh.
    """
    s_knots = np.asarray(s_knots, dtype=float)
    s = float(np.clip(s, s_knots[0], s_knots[-1]))
    w = np.zeros(s_knots.size)
    j = int(np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, s_knots.size - 2))
    t = (s - s_knots[j]) / (s_knots[j + 1] - s_knots[j])
    w[j], w[j + 1] = 1.0 - t, t
    return w


def driver_expression(s_knots: np.ndarray, k: int, var: str = "s") -> str:
    """Blender simple-expression (no Python) for the hat function of knot ``k`` >= 1."""
    s_knots = np.asarray(s_knots, dtype=float)
    a, b = float(s_knots[k - 1]), float(s_knots[k])
    rise = f"({var} - {a!r}) * {1.0 / (b - a)!r}"
    if k == s_knots.size - 1:
        return f"max(0.0, min(1.0, {rise}))"
    c = float(s_knots[k + 1])
    fall = f"({c!r} - {var}) * {1.0 / (c - b)!r}"
    return f"max(0.0, min({rise}, {fall}))"
