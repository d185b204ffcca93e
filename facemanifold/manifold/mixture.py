"""The mixture likelihood of one manifold and the posterior over manifolds (eq. 8, 9, 11).

Eq. 8, for manifold c with M components::

    P(X, L | c) = sum_m w_m N(X; f_TV(L; c), Sigma_m) N(L; mu_m, sigma_m^2)

with Sigma_m diagonal. The components are a 1-D Gaussian mixture over the
manifold coordinate L (EM on the training coordinates); each one carries the
diagonal covariance of the residuals X - f_TV(L) of the samples it is
responsible for.

How observation noise enters Sigma
----------------------------------
Rendered training frames lie exactly on the manifold, so residuals of the
training samples themselves are ~0 and Sigma would collapse (the posterior
would then be decided by numerical noise). Three terms therefore make up the
covariance used at inference::

    Sigma_m,eff = max(Sigma_m, var_floor) + noise_var

- ``Sigma_m`` is fitted on *perturbed* training samples: every sample plus
  isotropic Gaussian noise of ``fit_noise`` mm per coordinate, projected with
  Algorithm 2; the residuals X_pert - X_hat give Sigma_m (the model's own
  projection error at that noise, per coordinate and per L-range).
- ``var_floor`` (mm^2) is an explicit floor per coordinate.
- ``noise_var`` (mm^2) is the caller's observation-noise variance, e.g. the
  tracker's back-projection noise, or the known perturbation of the Figure-7
  protocol; 0 when unknown.

References
----------
Liao & Medioni, CVPR 2008, section 3.2, eq. 8-9 and 11.
"""

from __future__ import annotations

import numpy as np

from facemanifold.errors import InputError, NotFittedError

_LOG2PI = float(np.log(2.0 * np.pi))


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    mx = np.max(a, axis=axis, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    return np.squeeze(mx, axis) + np.log(np.sum(np.exp(a - mx), axis=axis))


class ManifoldMixture:
    """Eq. 8 for one manifold.

    Parameters
    ----------
    n_components : int
        M, the number of mixture components along L.
    var_floor : float
        Floor of every diagonal entry of Sigma_m, mm^2.
    sd_floor : float
        Floor of sigma_m relative to the training range of L.
    n_iter : int
        EM iterations for the 1-D mixture over L.

    Attributes (after ``fit``)
    ----------
    weights_ : (M,)  mu_ : (M,)  sd_ : (M,)  var_ : (M, D)
    """

    def __init__(self, *, n_components: int = 3, var_floor: float = 0.01,
                 sd_floor: float = 0.02, n_iter: int = 100) -> None:
        self.n_components = n_components
        self.var_floor = var_floor
        self.sd_floor = sd_floor
        self.n_iter = n_iter

    def fit(self, L: np.ndarray, residuals: np.ndarray) -> ManifoldMixture:
        """``L`` (n,) manifold coordinates, ``residuals`` (n, D) = X - f_TV(L)."""
        L = np.asarray(L, dtype=float).ravel()
        R = np.asarray(residuals, dtype=float)
        if R.ndim != 2 or len(R) != len(L) or len(L) < 1:
            raise InputError(f"mixture: L {L.shape} and residuals {R.shape} do not match")
        M = max(1, min(self.n_components, len(L)))
        span = max(float(np.ptp(L)), 1e-9)
        sd_min = self.sd_floor * span
        mu = np.quantile(L, (np.arange(M) + 0.5) / M)
        sd = np.full(M, max(span / (2 * M), sd_min))
        w = np.full(M, 1.0 / M)
        for _ in range(self.n_iter):
            logp = np.log(w)[None] - 0.5 * ((L[:, None] - mu) / sd) ** 2 - np.log(sd) - 0.5 * _LOG2PI
            resp = np.exp(logp - _logsumexp(logp, 1)[:, None])
            nk = resp.sum(0) + 1e-12
            w = nk / nk.sum()
            mu_new = (resp * L[:, None]).sum(0) / nk
            sd = np.sqrt(np.maximum((resp * (L[:, None] - mu_new) ** 2).sum(0) / nk, sd_min**2))
            if np.allclose(mu_new, mu, atol=1e-9 * span):
                mu = mu_new
                break
            mu = mu_new
        self.weights_, self.mu_, self.sd_ = w, mu, sd
        self.var_ = np.maximum((resp.T @ R**2) / nk[:, None], self.var_floor)
        return self

    def _check(self) -> None:
        if not hasattr(self, "var_"):
            raise NotFittedError("ManifoldMixture is not fitted")

    def log_likelihood(self, X: np.ndarray, L: np.ndarray, f_L: np.ndarray,
                       noise_var: float = 0.0) -> np.ndarray:
        """log P(X, L | c) (eq. 8): X, f_L (m, D), L (m,) -> (m,)."""
        self._check()
        var = self.var_ + float(noise_var)  # (M, D)
        R2 = (np.asarray(X) - np.asarray(f_L)) ** 2  # (m, D)
        logx = -0.5 * (R2 @ (1.0 / var).T) - 0.5 * np.log(var).sum(1)[None] \
            - 0.5 * var.shape[1] * _LOG2PI  # (m, M)
        L = np.asarray(L, dtype=float).reshape(-1, 1)
        logl = -0.5 * ((L - self.mu_) / self.sd_) ** 2 - np.log(self.sd_) - 0.5 * _LOG2PI
        return _logsumexp(np.log(self.weights_)[None] + logx + logl, 1)


class StackedMixture:
    """Eq. 8 for C manifolds at once, with the padded tables built once (and the
    noise-dependent terms kept for the last ``noise_var``): what the per-frame inference
    calls; :func:`stacked_log_likelihood` is the one-shot form."""

    def __init__(self, mixtures: list[ManifoldMixture]) -> None:
        for mx in mixtures:
            mx._check()
        C, D = len(mixtures), mixtures[0].var_.shape[1]
        M = max(len(mx.weights_) for mx in mixtures)
        logw = np.full((C, M), -np.inf)
        mu, sd, var = np.zeros((C, M)), np.ones((C, M)), np.ones((C, M, D))
        for c, mx in enumerate(mixtures):
            k = len(mx.weights_)
            logw[c, :k], mu[c, :k], sd[c, :k], var[c, :k] = (np.log(mx.weights_), mx.mu_,
                                                             mx.sd_, mx.var_)
        self.logw, self.mu, self.sd, self.var = logw[None], mu[None], sd[None], var
        self.D = D
        self._logsd = np.log(sd)[None]
        self._noise: float | None = None

    def _noise_terms(self, noise_var: float) -> tuple[np.ndarray, np.ndarray]:
        if self._noise != noise_var:
            var = self.var + noise_var
            self._ivar, self._half_logdet = 1.0 / var, 0.5 * np.log(var).sum(-1)[None]
            self._noise = noise_var
        return self._ivar, self._half_logdet

    def log_likelihood(self, X: np.ndarray, L: np.ndarray, f_L: np.ndarray,
                       noise_var: float = 0.0) -> np.ndarray:
        """X (m, D), L (m, C), f_L (m, C, D) -> log P(X, L | c) (m, C)."""
        ivar, half_logdet = self._noise_terms(float(noise_var))
        R2 = (np.asarray(X)[:, None] - f_L) ** 2  # (m, C, D)
        logx = -0.5 * np.einsum("mcd,cjd->mcj", R2, ivar) - half_logdet - 0.5 * self.D * _LOG2PI
        logl = -0.5 * ((np.asarray(L)[..., None] - self.mu) / self.sd) ** 2 - self._logsd \
            - 0.5 * _LOG2PI
        return _logsumexp(self.logw + logx + logl, 2)


def stacked_log_likelihood(mixtures: list[ManifoldMixture], X: np.ndarray, L: np.ndarray,
                           f_L: np.ndarray, noise_var: float = 0.0) -> np.ndarray:
    """Eq. 8 for C manifolds at once: X (m, D), L (m, C), f_L (m, C, D) -> (m, C).

    Same values as ``mixtures[c].log_likelihood`` column by column; components are
    padded to the largest M with zero weight.
    """
    return StackedMixture(mixtures).log_likelihood(X, L, f_L, noise_var)


def posterior(log_lik: np.ndarray, prior: np.ndarray | None = None) -> np.ndarray:
    """Eq. 9: P(c | X, L) from log P(X, L | c), (m, C) -> (m, C) rows summing to 1."""
    ll = np.asarray(log_lik, dtype=float)
    if prior is not None:
        ll = ll + np.log(np.asarray(prior, dtype=float))[None]
    return np.exp(ll - _logsumexp(ll, 1)[:, None])


def posterior_mean(post: np.ndarray, X_per: np.ndarray) -> np.ndarray:
    """Eq. 11: X_hat = sum_c P(c | X, L_c) X_hat_c; (m, C), (m, C, D) -> (m, D)."""
    return np.einsum("mc,mcd->md", post, X_per)
