"""NPCA / SPCA baselines (eq. 12-13) and the eq. 8 mixture."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import InputError, NotFittedError
from facemanifold.manifold.baselines import PCABaseline, paper_baselines
from facemanifold.manifold.mixture import ManifoldMixture, posterior, posterior_mean


def _planted(n=200, D=12, seed=0):
    g = np.random.default_rng(seed)
    basis = np.linalg.qr(g.normal(size=(D, 3)))[0].T  # 3 orthonormal directions
    b = g.normal(size=(n, 3)) * np.array([5.0, 2.0, 0.5])
    return 3.0 + b @ basis, basis


def test_energy_selects_components_and_npca_is_a_projector():
    X, basis = _planted()
    for energy, k in ((0.75, 1), (0.9, 2), (0.999, 3)):
        p = PCABaseline(energy=energy).fit(X)
        assert p.n_components_ == k
    p = PCABaseline(energy=0.999).fit(X)
    assert np.allclose(p.project(X), X, atol=1e-8)  # 3 components span the data exactly
    Y = X[:5] + np.random.default_rng(1).normal(size=(5, 12))
    once = p.project(Y)
    assert np.allclose(p.project(once), once)  # idempotent
    assert p.project(Y[0]).shape == (12,)
    assert p.name == "NPCA 100%"


def test_spca_shrinks_towards_the_mean_by_lambda_over_lambda_plus_sigma():
    X, _ = _planted()
    n, s = PCABaseline(energy=0.9).fit(X), PCABaseline(energy=0.9, shrinkage=True).fit(X)
    Y = X[:10]
    bn = (n.project(Y) - n.mean_) @ n.components_.T
    bs = (s.project(Y) - s.mean_) @ s.components_.T
    beta = s.eigenvalues_ / (s.eigenvalues_ + s.residual_energy_)
    assert np.allclose(bs, bn * beta)
    assert np.all(beta < 1) and s.residual_energy_ > 0


def test_paper_baselines_order_and_errors():
    X, _ = _planted()
    names = [b.name for b in paper_baselines(X)]
    assert names == ["NPCA 90%", "NPCA 85%", "NPCA 75%", "SPCA 90%", "SPCA 85%", "SPCA 75%"]
    with pytest.raises(NotFittedError):
        PCABaseline().project(X)
    with pytest.raises(InputError):
        PCABaseline(energy=1.5).fit(X)
    with pytest.raises(InputError):
        PCABaseline().fit(X[:1])


def test_mixture_likelihood_floor_and_posterior():
    g = np.random.default_rng(0)
    L = np.concatenate([g.normal(1.0, 0.1, 100), g.normal(5.0, 0.3, 100)])
    R = np.zeros((200, 4))  # noise-free residuals: Sigma would collapse without the floor
    mix = ManifoldMixture(n_components=2, var_floor=0.01).fit(L, R)
    assert np.allclose(np.sort(mix.mu_), [1.0, 5.0], atol=0.1)
    assert np.all(mix.var_ == 0.01)
    f = np.zeros((3, 4))
    X = np.array([[0, 0, 0, 0], [0.1, 0, 0, 0], [1.0, 0, 0, 0]], float)
    ll = mix.log_likelihood(X, np.full(3, 1.0), f)
    assert ll[0] > ll[1] > ll[2]
    # observation noise widens Sigma: a far point is less improbable
    assert mix.log_likelihood(X, np.ones(3), f, noise_var=1.0)[2] > ll[2]
    post = posterior(np.array([[0.0, np.log(3.0)], [-1000.0, 0.0]]))
    assert np.allclose(post, [[0.25, 0.75], [0.0, 1.0]])
    Xp = np.stack([np.zeros((2, 4)), np.ones((2, 4))], axis=1)
    assert np.allclose(posterior_mean(post, Xp)[0], 0.75)


def test_stacked_likelihood_matches_per_manifold():
    from facemanifold.manifold.mixture import stacked_log_likelihood

    g = np.random.default_rng(5)
    mixes = [ManifoldMixture(n_components=k, var_floor=0.01).fit(g.uniform(0, 3, 50),
                                                                 g.normal(0, 0.3, (50, 6)))
             for k in (1, 2, 3)]
    X, L, F = g.normal(size=(4, 6)), g.uniform(0, 3, (4, 3)), g.normal(size=(4, 3, 6))
    got = stacked_log_likelihood(mixes, X, L, F, noise_var=0.2)
    want = np.column_stack([m.log_likelihood(X, L[:, c], F[:, c], 0.2) for c, m in enumerate(mixes)])
    assert np.allclose(got, want)
