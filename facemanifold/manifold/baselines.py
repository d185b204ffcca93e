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
the total (90 %, 85 %, 75 % in the paper).
"""

from __future__ import annotations

import numpy as np

from facemanifold.errors import InputError, NotFittedError


class PCABaseline:
    """Naive (``shrinkage=False``) or shrinkage PCA estimator.

    Attributes (after ``fit``): ``mean_`` (D,), ``components_`` (k, D), ``eigenvalues_`` (k,),
    ``residual_energy_`` float, ``n_components_`` int.
    """

    def __init__(self, *, energy: float = 0.9, shrinkage: bool = False) -> None:
        self.energy = energy
        self.shrinkage = shrinkage

    @property
    def name(self) -> str:
        return f"{'SPCA' if self.shrinkage else 'NPCA'} {round(100 * self.energy)}%"

    def fit(self, X: np.ndarray) -> PCABaseline:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or len(X) < 2 or not np.all(np.isfinite(X)):
            raise InputError(f"PCA: expected finite (n >= 2, D) samples, got {X.shape}")
        if not 0.0 < self.energy <= 1.0:
            raise InputError(f"PCA: energy must be in (0, 1], got {self.energy}")
        self.mean_ = X.mean(axis=0)
        _, s, vt = np.linalg.svd(X - self.mean_, full_matrices=False)
        lam = s**2 / (len(X) - 1)
        cum = np.cumsum(lam) / max(lam.sum(), 1e-300)
        k = int(np.searchsorted(cum, self.energy - 1e-12) + 1)
        k = min(k, len(lam))
        self.n_components_ = k
        self.components_ = vt[:k]
        self.eigenvalues_ = lam[:k]
        self.residual_energy_ = float(lam[k:].sum())
        return self

    def project(self, X: np.ndarray) -> np.ndarray:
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
