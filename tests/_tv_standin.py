"""A tiny Tensor Voting stand-in for tests only (ball-vote local PCA), used when
``facemanifold.tensor_voting`` is not importable yet. Same API as the engine:
``fit(X)``, ``dimensions_``, ``sigma_``, ``query(Y, dim)`` -> tangents (m, D, d),
dimensions (m,), saliency (m,)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


class StandinTV:
    def __init__(self, *, sigma=None, **_):
        self.sigma = sigma

    def fit(self, X):
        self.X_ = np.asarray(X, float)
        if self.sigma is None:
            d = np.linalg.norm(self.X_[:, None] - self.X_[None], axis=-1)
            d.sort(axis=1)
            self.sigma_ = float(max(np.median(d[:, min(4, len(d) - 1)]) * 2.0, 1e-6))
        else:
            self.sigma_ = float(self.sigma)
        q = self.query(self.X_, dim=1)
        self.dimensions_ = q.dimensions
        return self

    def _tensors(self, Y):
        V = self.X_[None] - Y[:, None]  # (m, n, D)
        l2 = (V**2).sum(-1)
        w = np.exp(-l2 / self.sigma_**2) * (l2 > 1e-18)
        U = V / np.sqrt(np.where(l2 > 1e-18, l2, 1.0))[..., None]
        return U * np.sqrt(w)[..., None], w

    def query(self, Y, dim=1):
        Y = np.atleast_2d(np.asarray(Y, float))
        A, w = self._tensors(Y)  # (m, n, D)
        m, n, D = A.shape
        G = np.einsum("mnd,mkd->mnk", A, A)  # Gram: same nonzero spectrum as sum w u u^T
        lam, U = np.linalg.eigh(G)  # ascending
        lam, U = lam[:, ::-1].clip(0.0), U[:, :, ::-1]
        tot = np.maximum(w.sum(1), 1e-300)
        top = np.einsum("mnd,mn->md", A, U[:, :, 0])
        top /= np.maximum(np.linalg.norm(top, axis=1, keepdims=True), 1e-300)
        # ball-vote tensor T = W I - sum w u u^T; normalised eigenvalues, descending
        full = np.zeros((m, D))
        full[:, : min(n, D)] = lam[:, : min(n, D)]
        ev = np.sort((tot[:, None] - full) / tot[:, None], axis=1)[:, ::-1]
        ev = np.concatenate([ev, np.zeros((m, 1))], axis=1)
        gaps = ev[:, :-1] - ev[:, 1:]
        dims = D - (np.argmax(gaps, axis=1) + 1)
        sal = (lam[:, 0] - (lam[:, 1] if n > 1 else 0.0)) / tot
        return SimpleNamespace(tangents=top[:, :, None], dimensions=dims, saliency=sal)
