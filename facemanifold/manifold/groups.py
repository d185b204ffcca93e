"""Grouped inference (beyond the paper): one face expression and one eye action at a time.

Eq. 9-11 explain an observation by *one* manifold, so a smile while blinking is read
either as the smile or as the blink (scenes/test.toml has such stretches). Eye closure is
an action of its own (FACS AU 43/45), independent of the brow and mouth expressions, so
the manifolds are split into two groups, G_face = {surprise, anger, joy, disgust, sadness}
and G_eye = {eyes_close, blink_left, blink_right}, and an observation is explained as
one member of each::

    X ~ X_face + X_eye,   X_g = sum_{c in g} P_g(c | X - X_other) f_c(L_c)     (eq. 11 per g)

with P_g the eq. 9 posterior normalised within the group, fitted by backfitting between
the two groups (Gauss-Seidel; Hastie & Tibshirani 1990): X_face starts as the face group's
share of the paper's eq. 11 estimate on X, then the eye group is fitted on X - X_face, the
face group on X - X_eye, the eye group again, ... (``sweeps`` face/eye rounds).

Outputs per expression c in group g: ``L`` (its coordinate on the partial residual),
``activation`` = P_g(c) L_c / L_max_c (the posterior-mean activation within the group:
what a user plots against time), and ``posterior``, the plain eq. 9 posterior over all
eight manifolds on X (the paper's; its argmax is the dominant expression).
"""

from __future__ import annotations

import numpy as np

from facemanifold.errors import InputError
from facemanifold.manifold.mixture import posterior
from facemanifold.manifold.prior import Inference

#: the eye-action group; every other expression is in the face group
EYE_GROUP = ("eyes_close", "blink_left", "blink_right")


def _softmax(ll: np.ndarray) -> np.ndarray:
    z = np.exp(ll - np.max(ll))
    return z / z.sum()


class GroupedPrior:
    """Wrap an :class:`~facemanifold.manifold.model.ExpressionModel` for grouped inference;
    a :class:`~facemanifold.manifold.prior.Prior`.

    Parameters
    ----------
    model : ExpressionModel (fitted); only its public ``expressions``, ``L_max``,
        ``neutral_shape`` and ``infer_per_manifold`` are used
    eye_group : expressions of the eye group (the rest form the face group)
    sweeps : face/eye backfitting rounds after the first eye-group pass (0: one pass each;
        each round costs two Algorithm-2 projections onto all manifolds)
    tol_mm : a round stops early when no coordinate of X_face moved by more than this
    skip_mm : no rounds when the eye group's share stays below this everywhere (mm): two
        Algorithm-2 passes instead of four on most frames
    """

    def __init__(self, model, *, eye_group=EYE_GROUP, sweeps: int = 1,
                 tol_mm: float = 0.01, skip_mm: float = 0.1) -> None:
        exprs = tuple(model.expressions)
        unknown = [e for e in eye_group if e not in exprs]
        if unknown:
            raise InputError(f"eye_group: unknown expressions {unknown}; expected of {exprs}")
        if sweeps < 0:
            raise InputError(f"sweeps must be >= 0, got {sweeps}")
        self.model = model
        self.expressions = exprs
        self.eye = np.array([e in eye_group for e in exprs])
        self.sweeps = int(sweeps)
        self.tol_mm = float(tol_mm)
        self.skip_mm = float(skip_mm)
        self.L_max = np.array([model.L_max[e] for e in exprs], float)

    @property
    def neutral_shape(self) -> np.ndarray:
        return self.model.neutral_shape

    def _pass(self, X: np.ndarray, noise_mm, group: np.ndarray):
        """Eq. 8-11 within ``group`` (bool mask) on X (126,): (X_g, P_g, L_g, eq.-9 posterior,
        eq.-9 posterior mean of the group's share)."""
        L, X_per, ll = self.model.infer_per_manifold(X[None], noise_mm=noise_mm)
        post = posterior(ll)
        p = _softmax(ll[0, group])
        return p @ X_per[0, group], p, L[0, group], post[0], post[0, group] @ X_per[0, group]

    def infer(self, X_tilde: np.ndarray, *, noise_mm: float | None = None) -> Inference:
        """One frame: X_tilde (126,) mm -> :class:`~facemanifold.manifold.prior.Inference`
        with ``activation`` = P_g(c) L_c / L_max_c and ``group_posterior`` = P_g(c);
        ``noise_mm`` as in :meth:`ExpressionModel.infer`."""
        X = np.asarray(X_tilde, dtype=float).ravel()
        face, eye = ~self.eye, self.eye
        n = len(self.expressions)
        L, P = np.zeros(n), np.zeros(n)
        # start from the paper's estimate (eq. 11 on X), split by group: a lone expression
        # then lands in its own group at once instead of being shared out over the sweeps
        X_face_on_X, P[face], L[face], post, X_face = self._pass(X, noise_mm, face)
        X_eye, P[eye], L[eye], _, _ = self._pass(X - X_face, noise_mm, eye)
        if np.max(np.abs(X_eye)) < self.skip_mm:
            # no eye action: the face pass on X - X_eye is (to skip_mm) the one on X
            X_face = X_face_on_X
        else:
            for _ in range(self.sweeps):
                X_prev = X_face
                X_face, P[face], L[face], _, _ = self._pass(X - X_eye, noise_mm, face)
                if np.max(np.abs(X_face - X_prev)) < self.tol_mm:
                    break  # the eye pass would see the same residual
                X_eye, P[eye], L[eye], _, _ = self._pass(X - X_face, noise_mm, eye)
        Ls = L / self.L_max
        return Inference(X_hat=X_face + X_eye, posterior=post, L=L, L_scaled=Ls,
                         activation=P * Ls, group_posterior=P,
                         expression=self.expressions[int(np.argmax(post))])
