"""Linear-subspace baselines of the paper's Figure 7 (section 5.1, eq. 12-13).

Both are learned on all training samples of all expressions (a person-specific
model) and share the manifold model's projection interface: ``project(X)``
maps noisy deformations (m, D) or (D,) to estimates of the same shape.

- Naive PCA (eq. 12): X_hat = X_mean + Phi Phi^T (X - X_mean).
- Shrinkage PCA (eq. 13, Gu & Kanade 2006): b = Phi^T (X - X_mean),
  b_i <- b_i lambda_i / (lambda_i + sigma) with sigma the residual energy (the sum
  of the discarded eigenvalues); X_hat = X_mean + Phi b. (Eq. 13 writes Phi b
  without the mean; the mean is the obvious intent since b is centred.)

Phi keeps the fewest leading components whose eigenvalues reach ``energy`` of
the total (90 %, 85 %, 75 % in the paper), or ``n_components`` of them.

Beyond the paper, the strongest linear priors, their size chosen by held-out validation
on the training samples (:func:`validate_components`: k-fold over each training
sequence's frames, never the evaluation data):

- validated shrinkage PCA: eq. 13 with the component count that denoises the held-out
  folds best at the noise level in use;
- :class:`PerExpressionPCA`: one probabilistic PCA subspace per expression (Tipping &
  Bishop 1999), the linear counterpart of the eight manifolds with the same inference
  (eq. 8-9 and 11 with a Gaussian per subspace instead of a manifold).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from facemanifold.errors import InputError, NotFittedError


class PCABaseline:
    """Naive (``shrinkage=False``) or shrinkage PCA estimator.

    ``n_components`` (when given) overrides ``energy``. Attributes (after ``fit``):
    ``mean_`` (D,), ``components_`` (k, D), ``eigenvalues_`` (k,), ``residual_energy_``
    float, ``n_components_`` int, ``energy_`` the share of the total energy kept.
    """

    def __init__(self, *, energy: float = 0.9, shrinkage: bool = False,
                 n_components: int | None = None) -> None:
        self.energy = energy
        self.shrinkage = shrinkage
        self.n_components = n_components

    @property
    def name(self) -> str:
        kind = "SPCA" if self.shrinkage else "NPCA"
        if self.n_components is not None:
            return f"{kind} k={self.n_components}"
        return f"{kind} {round(100 * self.energy)}%"

    def fit(self, X: np.ndarray) -> PCABaseline:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or len(X) < 2 or not np.all(np.isfinite(X)):
            raise InputError(f"PCA: expected finite (n >= 2, D) samples, got {X.shape}")
        if not 0.0 < self.energy <= 1.0:
            raise InputError(f"PCA: energy must be in (0, 1], got {self.energy}")
        if self.n_components is not None and self.n_components < 1:
            raise InputError(f"PCA: n_components must be >= 1, got {self.n_components}")
        self.mean_ = X.mean(axis=0)
        _, s, vt = np.linalg.svd(X - self.mean_, full_matrices=False)
        lam = s**2 / (len(X) - 1)
        cum = np.cumsum(lam) / max(lam.sum(), 1e-300)
        if self.n_components is not None:
            k = int(self.n_components)
        else:
            k = int(np.searchsorted(cum, self.energy - 1e-12) + 1)
        k = min(k, len(lam))
        self.n_components_ = k
        self.components_ = vt[:k]
        self.eigenvalues_ = lam[:k]
        self.residual_energy_ = float(lam[k:].sum())
        self.energy_ = float(cum[k - 1])
        return self

    def project(self, X: np.ndarray, *, noise_mm: float | None = None) -> np.ndarray:
        """(m, D) or (D,) -> the same shape (``noise_mm`` is ignored: eq. 12-13 have no
        noise model)."""
        if not hasattr(self, "components_"):
            raise NotFittedError(f"{self.name} is not fitted")
        Xa = np.atleast_2d(np.asarray(X, dtype=float))
        b = (Xa - self.mean_) @ self.components_.T
        if self.shrinkage:
            b = b * (self.eigenvalues_ / (self.eigenvalues_ + self.residual_energy_))[None]
        out = self.mean_ + b @ self.components_
        return out[0] if np.ndim(X) == 1 else out


def paper_baselines(X_train: np.ndarray, energies=(0.90, 0.85, 0.75)) -> list[PCABaseline]:
    """NPCA and SPCA at each energy (Figure 7 order: NPCA 90/85/75, SPCA 90/85/75)."""
    return [PCABaseline(energy=e, shrinkage=s).fit(X_train) for s in (False, True) for e in energies]


# ------------------------------------------------------------------ held-out validation
#: folds of the validation: frame i of each training sequence is in fold i mod FOLDS
FOLDS = 5
#: noise levels (mm per coordinate) the tracker's priors are validated at
TRACKER_NOISE_MM = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
#: validation errors within this share of the least count as a tie
TIE_SHARE = 0.01
#: component counts tried per expression subspace
PER_EXPRESSION_CANDIDATES = (1, 2, 3, 4, 5, 6)


@dataclass(frozen=True)
class Validation:
    """A component count chosen per noise level by held-out validation.

    ``errors_mm`` (levels, candidates): mean 3-D landmark error (mm) of the held-out
    folds' noisy samples after projection, against the clean samples; ``best`` at each
    level of ``noise_mm``, the smallest candidate whose error is within ``TIE_SHARE`` of
    the least (the simpler model where the validation cannot tell them apart).
    """

    noise_mm: tuple[float, ...]
    candidates: tuple[int, ...]
    errors_mm: np.ndarray
    folds: int

    @property
    def best(self) -> tuple[int, ...]:
        out = []
        for row in self.errors_mm:
            ok = np.nonzero(row <= row.min() * (1.0 + TIE_SHARE))[0]
            out.append(int(self.candidates[ok[np.argmin(np.asarray(self.candidates)[ok])]]))
        return tuple(out)

    def pick(self, noise_mm: float | None) -> int:
        """The count chosen at the validated level nearest ``noise_mm`` (log scale; None:
        the lowest level)."""
        if noise_mm is None or noise_mm <= 0:
            return self.best[0]
        i = int(np.argmin(np.abs(np.log(np.asarray(self.noise_mm)) - np.log(noise_mm))))
        return self.best[i]

    def to_dict(self) -> dict:
        return {"noise_mm": list(self.noise_mm), "candidates": list(self.candidates),
                "best": list(self.best), "folds": self.folds,
                "errors_mm": np.round(self.errors_mm, 5).tolist()}


def _landmark_error(X_hat: np.ndarray, X: np.ndarray) -> float:
    d = X_hat - X
    if d.shape[-1] % 3 == 0:
        return float(np.linalg.norm(d.reshape(len(d), -1, 3), axis=-1).mean())
    return float(np.abs(d).mean())


def validate_components(fit: Callable[[dict[str, np.ndarray], int], object],
                        samples: Mapping[str, np.ndarray], candidates: Sequence[int],
                        noise_mm: Sequence[float], *, folds: int = FOLDS, repeats: int = 2,
                        seed: int = 0) -> Validation:
    """Choose a component count per noise level by k-fold validation on training samples.

    ``samples``: expression -> (n_e, D) training deformations in frame order; frame i of
    each is in fold ``i mod folds`` (neighbouring frames go to different folds, so a held-out
    frame lies between training frames, like the held-out renders). For each fold,
    ``fit(training samples of the other folds, k)`` is projected (``project(X, noise_mm=)``)
    on the fold's samples plus isotropic Gaussian noise of each level (``repeats`` draws,
    the same for every candidate); the error is the mean 3-D landmark distance (mm) to the
    clean samples.
    """
    cands = tuple(int(k) for k in candidates)
    levels = tuple(float(s) for s in noise_mm)
    if not cands or not levels:
        raise InputError("validation: needs candidates and noise levels")
    if folds < 2:
        raise InputError(f"validation: folds must be >= 2, got {folds}")
    arrays = {e: np.asarray(X, float) for e, X in samples.items()}
    labels = {e: np.arange(len(X)) % folds for e, X in arrays.items()}
    rng = np.random.default_rng(seed)
    err = np.zeros((len(levels), len(cands)))
    total = 0
    for f in range(folds):
        held = np.vstack([X[labels[e] == f] for e, X in arrays.items()])
        if len(held) == 0:
            continue
        train = {e: X[labels[e] != f] for e, X in arrays.items()}
        truth = np.repeat(held, repeats, axis=0)
        noisy = [truth + rng.normal(0.0, s, truth.shape) for s in levels]
        for j, k in enumerate(cands):
            est = fit(train, k)
            for i, s in enumerate(levels):
                err[i, j] += _landmark_error(est.project(noisy[i], noise_mm=s), truth) * len(held)
        total += len(held)
    if total == 0:
        raise InputError("validation: no samples")
    return Validation(levels, cands, err / total, folds)


def _with_neutral(samples: Mapping[str, np.ndarray]) -> np.ndarray:
    """All expressions' samples stacked, with the zero deformation (neutral) once."""
    rows = [np.asarray(X, float) for X in samples.values()]
    return np.vstack([np.zeros((1, rows[0].shape[1])), *rows])


class ValidatedSPCA:
    """Shrinkage PCA (eq. 13) with the component count that held-out validation chose for
    the noise level in use (:class:`Validation`); the same ``project`` interface.

    ``fit(X)`` fits one :class:`PCABaseline` per chosen count on X (n, D)."""

    name = "SPCA validated"
    shrinkage = True

    def __init__(self, validation: Validation) -> None:
        self.validation = validation

    def fit(self, X: np.ndarray) -> ValidatedSPCA:
        self.fits_ = {k: PCABaseline(n_components=k, shrinkage=True).fit(X)
                      for k in sorted(set(self.validation.best))}
        return self

    def n_components_for(self, noise_mm: float | None) -> int:
        return self.fits_[self.validation.pick(noise_mm)].n_components_

    def project(self, X: np.ndarray, *, noise_mm: float | None = None) -> np.ndarray:
        if not hasattr(self, "fits_"):
            raise NotFittedError(f"{self.name} is not fitted")
        return self.fits_[self.validation.pick(noise_mm)].project(X)


def validated_spca(samples: Mapping[str, np.ndarray], noise_mm: Sequence[float] = TRACKER_NOISE_MM,
                   *, max_components: int = 60, folds: int = FOLDS, seed: int = 0
                   ) -> ValidatedSPCA:
    """Shrinkage PCA of all expressions' training samples (``samples``: expression -> (n_e,
    D) in frame order; the neutral added once), its component count validated per level of
    ``noise_mm`` (:func:`validate_components`, 1 .. ``max_components``)."""
    X = _with_neutral(samples)
    rank = int(np.linalg.matrix_rank(X - X.mean(0)))
    cands = range(1, max(1, min(max_components, rank)) + 1)
    val = validate_components(
        lambda train, k: PCABaseline(n_components=k, shrinkage=True).fit(_with_neutral(train)),
        samples, cands, noise_mm, folds=folds, seed=seed)
    return ValidatedSPCA(val).fit(X)


# ------------------------------------------------------------------ per-expression PCA
@dataclass(frozen=True)
class _Subspace:
    mean: np.ndarray        # (D,)
    components: np.ndarray  # (k, D)
    eigenvalues: np.ndarray  # (k,) variance along each component, >= residual
    residual: float         # variance per coordinate outside the subspace (floored)


def _subspace(X: np.ndarray, k: int, var_floor: float) -> _Subspace:
    mean = X.mean(axis=0)
    _, s, vt = np.linalg.svd(X - mean, full_matrices=False)
    lam = s**2 / max(len(X) - 1, 1)
    k = max(1, min(int(k), len(lam)))
    D = X.shape[1]
    resid = float(lam[k:].sum() / max(D - k, 1))
    resid = max(resid, var_floor)
    return _Subspace(mean, vt[:k], np.maximum(lam[:k], resid), resid)


class PerExpressionPCA:
    """One probabilistic PCA subspace per expression (Tipping & Bishop 1999): the linear
    counterpart of the eight manifolds, with the same inference interface.

    Expression c is the Gaussian N(mu_c, Phi_c^T diag(lambda_c - v_c) Phi_c + v_c I) of its
    training deformations (k leading components, ``v_c`` the mean discarded eigenvalue,
    floored at ``var_floor_mm2``); an observation X~ = X + noise (``noise_mm`` per
    coordinate, s^2 = noise_mm^2) gets, per expression, the posterior mean

        X_hat_c = mu_c + Phi_c^T (b * lambda / (lambda + s^2)) + v_c / (v_c + s^2) r_perp,
        b = Phi_c (X~ - mu_c),  r_perp = X~ - mu_c - Phi_c^T b,

    the log-likelihood of X~ under N(mu_c, C_c + s^2 I) (the eq. 8 counterpart), and the
    coordinate L_c = |X_hat_c| (mm from neutral; ``L_max`` its training maximum). Eq. 9
    and eq. 11 mix them as for the manifolds (:meth:`infer`, :meth:`project`);
    :class:`~facemanifold.manifold.groups.GroupedPrior` wraps it like the manifold model.

    ``n_components``: an int, or a :class:`Validation` (the count chosen for the noise
    level in use). ``noise_mm``: the observation noise when a call gives none.
    """

    name = "PCA per expression"

    def __init__(self, *, n_components: int | Validation = 1, var_floor_mm2: float = 1e-4,
                 noise_mm: float = 0.5) -> None:
        self.n_components = n_components
        self.var_floor_mm2 = var_floor_mm2
        self.noise_mm = noise_mm

    def fit(self, samples: Mapping[str, np.ndarray], *, S0: np.ndarray | None = None
            ) -> PerExpressionPCA:
        """``samples``: expression -> training deformations (n_e >= 2, D)."""
        if not samples:
            raise InputError("PerExpressionPCA: no samples")
        arrays = {}
        for e, X in samples.items():
            X = np.asarray(X, float)
            if X.ndim != 2 or len(X) < 2 or not np.all(np.isfinite(X)):
                raise InputError(f"PerExpressionPCA: samples[{e!r}] must be finite (n >= 2, D), "
                                 f"got {X.shape}")
            arrays[e] = X
        self.expressions_ = tuple(arrays)
        ks = (sorted(set(self.n_components.best)) if isinstance(self.n_components, Validation)
              else [int(self.n_components)])
        self.subspaces_ = {k: [_subspace(arrays[e], k, self.var_floor_mm2)
                               for e in self.expressions_] for k in ks}
        self.L_max_ = np.array([max(float(np.linalg.norm(X, axis=1).max()), 1e-9)
                                for X in arrays.values()])
        self.S0_ = None if S0 is None else np.asarray(S0, float)
        return self

    # the model interface GroupedPrior and the tracker use
    @property
    def expressions(self) -> tuple[str, ...]:
        self._check()
        return self.expressions_

    @property
    def L_max(self) -> dict[str, float]:
        self._check()
        return {e: float(v) for e, v in zip(self.expressions_, self.L_max_)}

    @property
    def neutral_shape(self) -> np.ndarray | None:
        return getattr(self, "S0_", None)

    def _check(self) -> None:
        if not hasattr(self, "subspaces_"):
            raise NotFittedError(f"{self.name} is not fitted")

    @property
    def validation(self) -> Validation | None:
        """The validation that chose the component count (None: a fixed count)."""
        return self.n_components if isinstance(self.n_components, Validation) else None

    def n_components_for(self, noise_mm: float | None) -> int:
        if isinstance(self.n_components, Validation):
            return self.n_components.pick(self.noise_mm if noise_mm is None else noise_mm)
        return int(self.n_components)

    def infer_per_manifold(self, X: np.ndarray, *, noise_mm: float | None = None):
        """X (m, D) -> ``ManifoldProjections`` (L (m, E) mm, X_per_expression (m, E, D),
        log_likelihood (m, E)): each subspace on its own."""
        from facemanifold.manifold.model import ManifoldProjections

        self._check()
        X = np.atleast_2d(np.asarray(X, float))
        noise = self.noise_mm if noise_mm is None else float(noise_mm)
        s2 = noise**2
        subs = self.subspaces_[self.n_components_for(noise_mm)]
        m, D = X.shape
        X_per = np.empty((m, len(subs), D))
        ll = np.empty((m, len(subs)))
        for c, sp in enumerate(subs):
            Y = X - sp.mean
            b = Y @ sp.components.T
            r = Y - b @ sp.components
            out_var = sp.residual + s2
            shrink = sp.eigenvalues / (sp.eigenvalues + s2)
            X_per[:, c] = sp.mean + (b * shrink) @ sp.components + (sp.residual / out_var) * r
            in_var = sp.eigenvalues + s2
            k = len(in_var)
            quad = np.sum(b**2 / in_var, axis=1) + np.sum(r**2, axis=1) / out_var
            logdet = np.sum(np.log(in_var)) + (D - k) * np.log(out_var)
            ll[:, c] = -0.5 * (quad + logdet + D * np.log(2 * np.pi))
        L = np.linalg.norm(X_per, axis=2)
        return ManifoldProjections(L, X_per, ll)

    def infer_batch(self, X_tilde: np.ndarray, *, noise_mm: float | None = None):
        """Eq. 9 and 11 over the subspaces for m frames -> ``BatchInference``."""
        from facemanifold.manifold.mixture import posterior, posterior_mean
        from facemanifold.manifold.prior import BatchInference

        L, X_per, ll = self.infer_per_manifold(X_tilde, noise_mm=noise_mm)
        post = posterior(ll)
        best = np.argmax(post, axis=1)
        return BatchInference(X_hat=posterior_mean(post, X_per), posterior=post, L=L,
                              L_scaled=L / self.L_max_[None], X_per_expression=X_per,
                              log_likelihood=ll,
                              expression=[self.expressions_[i] for i in best])

    def infer(self, X_tilde: np.ndarray, *, noise_mm: float | None = None):
        """One frame X~ (D,) -> ``Inference`` (the :class:`~.prior.Prior` protocol)."""
        X = np.asarray(X_tilde, float)
        if X.ndim != 1:
            raise InputError(f"X_tilde: infer takes one frame (D,), got {X.shape}")
        return self.infer_batch(X[None], noise_mm=noise_mm)[0]

    def project(self, X: np.ndarray, *, noise_mm: float | None = None) -> np.ndarray:
        """The eq. 11 counterpart: (m, D) or (D,) -> the same shape."""
        out = self.infer_batch(np.atleast_2d(X), noise_mm=noise_mm).X_hat
        return out[0] if np.ndim(X) == 1 else out


def validated_per_expression_pca(samples: Mapping[str, np.ndarray],
                                 noise_mm: Sequence[float] = TRACKER_NOISE_MM, *,
                                 candidates: Sequence[int] = PER_EXPRESSION_CANDIDATES,
                                 S0: np.ndarray | None = None, folds: int = FOLDS,
                                 seed: int = 0) -> PerExpressionPCA:
    """:class:`PerExpressionPCA` of ``samples`` (expression -> (n_e, D) in frame order),
    its component count (one for all subspaces) validated per level of ``noise_mm``."""
    val = validate_components(lambda train, k: PerExpressionPCA(n_components=k).fit(train),
                              samples, candidates, noise_mm, folds=folds, seed=seed)
    return PerExpressionPCA(n_components=val).fit(samples, S0=S0)


def model_samples(model) -> dict[str, np.ndarray]:
    """An :class:`~facemanifold.manifold.model.ExpressionModel`'s training deformations per
    expression, (n_e, 126) in frame order (its manifolds' ``samples_`` without the leading
    neutral)."""
    return {e: np.asarray(model.manifolds_[e].samples_[1:], float) for e in model.expressions}
