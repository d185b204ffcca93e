"""The expression prior: what the tracker asks of a model in Algorithm 3, "Estimate X".

A prior maps the observed deformation X~ (126,) = S~ - S0 (head frame, mm; the 42
landmarks' x, y, z in order) to an estimate X^ (126,) and, per expression c of its
``expressions`` (E of them), the eq. 9 posterior P(c | X~, L_c), the manifold
coordinate L_c and an activation estimate. The protocol is :class:`Prior`; the result
is :class:`Inference` (:class:`BatchInference` for m frames at once).

Implementations:

- :class:`facemanifold.manifold.model.ExpressionModel`: the paper's eight Tensor Voting
  manifolds, eq. 8-11;
- :class:`facemanifold.manifold.groups.GroupedPrior`: that model explaining a frame by
  one face expression plus one eye action;
- :class:`SubspacePrior`: shrinkage PCA (eq. 13), the paper's linear baseline, at a fixed
  energy or with its component count validated per noise level;
- :class:`facemanifold.manifold.baselines.PerExpressionPCA`: one probabilistic PCA subspace
  per expression (the linear counterpart of the manifolds; grouped like them);
- :class:`NoPrior`: X^ = X~.

Priors without posteriors or coordinates (the last two) report NaN for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from facemanifold.landmarks import EXPRESSIONS


@dataclass
class Inference:
    """One frame's inference (E expressions).

    ``X_hat`` (126,) the estimate (eq. 11 for the manifold model), mm; ``posterior``
    (E,) eq. 9; ``L`` (E,) manifold coordinates (arc length, mm); ``L_scaled`` (E,)
    L / its training maximum; ``activation`` (E,) the activation estimate in [0, 1]
    (default ``posterior * L_scaled``; the grouped prior's is its within-group
    posterior times ``L_scaled``). NaN where the prior has no such notion.

    Optional, where the prior has them: ``expression`` the argmax of ``posterior``;
    ``X_per_expression`` (E, 126) the Algorithm-2 projections on each manifold;
    ``log_likelihood`` (E,) eq. 8; ``group_posterior`` (E,) the posterior normalised
    within each expression group (:mod:`facemanifold.manifold.groups`).
    """

    X_hat: np.ndarray
    posterior: np.ndarray
    L: np.ndarray
    L_scaled: np.ndarray
    activation: np.ndarray | None = None
    expression: str | None = None
    X_per_expression: np.ndarray | None = None
    log_likelihood: np.ndarray | None = None
    group_posterior: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.activation is None:
            self.activation = (np.asarray(self.posterior, dtype=float)
                               * np.asarray(self.L_scaled, dtype=float))


@dataclass
class BatchInference:
    """:class:`Inference` for m frames: every array with a leading frame axis (``X_hat``
    (m, 126), ``posterior`` (m, E), ...), ``expression`` a list of m names; item ``i`` is
    frame i's :class:`Inference`."""

    X_hat: np.ndarray
    posterior: np.ndarray
    L: np.ndarray
    L_scaled: np.ndarray
    X_per_expression: np.ndarray
    log_likelihood: np.ndarray
    expression: list[str] = field(default_factory=list)
    activation: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.activation is None:
            self.activation = self.posterior * self.L_scaled

    def __getitem__(self, i: int) -> Inference:
        return Inference(X_hat=self.X_hat[i], posterior=self.posterior[i], L=self.L[i],
                         L_scaled=self.L_scaled[i], activation=self.activation[i],
                         expression=self.expression[i],
                         X_per_expression=self.X_per_expression[i],
                         log_likelihood=self.log_likelihood[i])


@runtime_checkable
class Prior(Protocol):
    """What the tracker needs from an expression prior.

    ``expressions``: the E expression names, in the order of every per-expression array;
    ``infer(X_tilde, *, noise_mm=None)``: X~ (126,) mm -> :class:`Inference`, where
    ``noise_mm`` is the observation noise (mm per coordinate) the tracker estimates for
    this frame (None: the prior's own default; a prior without a noise model ignores it).
    """

    expressions: tuple[str, ...]

    def infer(self, X_tilde: np.ndarray, *, noise_mm: float | None = None) -> Inference:
        ...


def _no_coordinates(n: int) -> dict[str, np.ndarray]:
    nan = np.full(n, np.nan)
    return {"posterior": nan, "L": nan.copy(), "L_scaled": nan.copy()}


class NoPrior:
    """The 'no prior' baseline: ``X_hat = X_tilde``; posteriors, L and activations NaN."""

    expressions: tuple[str, ...] = EXPRESSIONS

    def infer(self, X_tilde: np.ndarray, *, noise_mm: float | None = None) -> Inference:
        """X~ (126,) -> :class:`Inference` with ``X_hat`` a copy of X~ (``noise_mm`` ignored)."""
        X = np.asarray(X_tilde, dtype=float).ravel().copy()
        return Inference(X_hat=X, **_no_coordinates(len(self.expressions)))


class SubspacePrior:
    """The shrinkage-PCA baseline as a prior (eq. 13, Gu & Kanade 2006): ``X_hat`` is the
    SPCA estimate of X~ from PCA of ``samples`` (n, 126) at ``energy``, or from ``pca`` (any
    fitted estimator with ``project(X, noise_mm=)``, e.g. the validated SPCA of
    :meth:`validated`); no posteriors or L (NaN). The linear alternative to the manifold
    prior."""

    def __init__(self, samples: np.ndarray | None = None, *, energy: float = 0.9,
                 expressions: tuple[str, ...] = EXPRESSIONS, pca=None) -> None:
        from facemanifold.manifold.baselines import PCABaseline

        if pca is None:
            if samples is None:
                raise ValueError("SubspacePrior: give samples or a fitted pca")
            pca = PCABaseline(energy=energy, shrinkage=True).fit(samples)
        self.pca = pca
        self.expressions = tuple(expressions)

    @classmethod
    def validated(cls, samples: dict[str, np.ndarray], *, noise_mm=None,
                  expressions: tuple[str, ...] = EXPRESSIONS) -> SubspacePrior:
        """SPCA of the training samples (expression -> (n_e, 126) in frame order) whose
        component count is the one 5-fold validation on them chose for the frame's noise
        level (``noise_mm``: the validated levels, default
        ``facemanifold.manifold.baselines.TRACKER_NOISE_MM``)."""
        from facemanifold.manifold.baselines import TRACKER_NOISE_MM, validated_spca

        pca = validated_spca(samples, TRACKER_NOISE_MM if noise_mm is None else noise_mm)
        return cls(pca=pca, expressions=expressions)

    def infer(self, X_tilde: np.ndarray, *, noise_mm: float | None = None) -> Inference:
        """X~ (126,) -> :class:`Inference` with the eq. 13 estimate (``noise_mm`` picks the
        validated component count; a fixed-energy SPCA ignores it)."""
        X = np.asarray(X_tilde, dtype=float).ravel()
        return Inference(X_hat=self.pca.project(X, noise_mm=noise_mm),
                         **_no_coordinates(len(self.expressions)))
