"""Additive mode (beyond the paper): simultaneous expressions as a sum over manifolds.

Eq. 11 explains an observation by *one* manifold at a time (a posterior-weighted
average of per-manifold projections), so smiling while blinking is explained by
either the smile or the blink. The additive model is::

    X ~ sum_c f_c(L_c)

with f_c the learned Algorithm-1 curve of manifold c (f_c(0) = 0: a manifold
that is not active contributes nothing). It is fitted by backfitting (alternating
projections, Gauss-Seidel): for each c in turn, the partial residual
``X - sum_{c' != c} f_c'(L_c')`` is projected onto manifold c with Algorithm 2,
until no L_c moves by more than ``tol`` (relative to the manifold's range).

References
----------
Hastie & Tibshirani, Generalized Additive Models (1990), the backfitting algorithm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facemanifold.manifold.expression_manifold import Curve


@dataclass
class AdditiveResult:
    """``L`` (m, C) per-manifold coordinates; ``parts`` (m, C, D) the f_c(L_c);
    ``X_hat`` (m, D) their sum; ``n_sweeps`` the sweeps run."""

    L: np.ndarray
    parts: np.ndarray
    X_hat: np.ndarray
    n_sweeps: int


def backfit(curve: Curve, X: np.ndarray, *, max_sweeps: int = 30, tol: float = 1e-4
            ) -> AdditiveResult:
    """Fit X (m, D) as a sum of points of the C manifolds in ``curve``."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    m, D = X.shape
    C = curve.n_manifolds
    subs = [Curve(curve.L[c], curve.X[c], curve.H[c]) for c in range(C)]
    span = np.maximum(curve.L[:, -1] - curve.L[:, 0], 1e-12)
    # start every manifold at its point nearest to L = 0 (neutral)
    L = np.zeros((m, C))
    L0 = np.clip(np.zeros(C), curve.L[:, 0], curve.L[:, -1])
    L[:] = L0
    parts = curve.evaluate(L)
    sweeps = 0
    for sweeps in range(1, max_sweeps + 1):  # noqa: B007
        biggest = 0.0
        for c in range(C):
            partial = X - (parts.sum(axis=1) - parts[:, c])
            Lc, Fc = subs[c].project(partial)
            biggest = max(biggest, float(np.max(np.abs(Lc[:, 0] - L[:, c]) / span[c])))
            L[:, c], parts[:, c] = Lc[:, 0], Fc[:, 0]
        if biggest < tol:
            break
    return AdditiveResult(L=L, parts=parts, X_hat=parts.sum(axis=1), n_sweeps=sweeps)
