"""The tracker's shape prior from an expression model file (``facemanifold track --prior``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError, InputError
from facemanifold.landmarks import N_LANDMARKS
from facemanifold.manifold.prior import NoPrior, SubspacePrior
from facemanifold.tracking import PRIORS


def load_prior(model: str | os.PathLike | None, kind: str = "tv"):
    """The prior of ``kind`` (one of ``PRIORS``) from the model file ``model``.

    ``None``/``'none'`` (or ``kind='none'``) -> NoPrior; else ``ExpressionModel.load(path)``
    (``kind='tv'``) or shrinkage PCA fitted to that model's training samples
    (``kind='spca'``). Returns (prior, the model's neutral shape (42, 3) mm or None).
    """
    if kind not in PRIORS:
        raise InputError(f"unknown prior {kind!r}; expected one of {PRIORS}")
    if model is None or str(model).lower() == "none":
        if kind == "spca":
            raise InputError("the SPCA prior is fitted to a model's training samples: pass --model")
        return NoPrior(), None
    path = Path(model)
    if not path.is_file():
        raise FileFormatError(f"model not found: {path}")
    from facemanifold.manifold.model import ExpressionModel

    m = ExpressionModel.load(path)
    S0 = np.asarray(m.neutral_shape, float)
    if S0.shape != (N_LANDMARKS, 3):
        raise InputError(f"model {path}: neutral shape {S0.shape}, expected ({N_LANDMARKS}, 3)")
    if kind == "none":
        return NoPrior(), S0
    if kind == "spca":
        return SubspacePrior(m.training_samples(), expressions=m.expressions), S0
    return m, S0
