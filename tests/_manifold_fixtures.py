"""Shared, cached fixtures of the manifold tests: the synthetic eight-manifold model."""

from __future__ import annotations

import functools

import numpy as np

from facemanifold.landmarks import EXPRESSIONS
from facemanifold.manifold.model import ExpressionModel
from facemanifold.testing.shapes import neutral_face, training_set

try:  # the real engine; the stand-in only while it is missing
    from facemanifold.tensor_voting import TensorVoting as ENGINE
except ImportError:  # pragma: no cover
    from _tv_standin import StandinTV as ENGINE


@functools.cache
def synthetic_data(n_frames: int = 40):
    return training_set(n_frames)


@functools.cache
def synthetic_model() -> ExpressionModel:
    data = synthetic_data()
    return ExpressionModel(engine=ENGINE).fit({e: data[e][0] for e in EXPRESSIONS},
                                              S0=neutral_face(), provenance={"test": True})


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)
