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


# ------------------------------------------------------------------ validated linear priors
def _two_expressions(n=40, D=12, seed=0):
    """Two expressions, each a 2-D subspace through the origin (neutral), in frame order."""
    g = np.random.default_rng(seed)
    out = {}
    for e in ("a", "b"):
        basis = np.linalg.qr(g.normal(size=(D, 2)))[0].T
        t = np.sin(np.linspace(0, np.pi, n))  # neutral -> apex -> neutral
        coef = np.stack([4.0 * t, 1.0 * t**2], axis=1)
        out[e] = coef @ basis
    return out


def test_n_components_overrides_energy_and_names_the_count():
    X, _ = _planted()
    p = PCABaseline(n_components=2, shrinkage=True).fit(X)
    assert p.n_components_ == 2 and p.name == "SPCA k=2"
    assert 0.8 < p.energy_ < 1.0
    with pytest.raises(InputError):
        PCABaseline(n_components=0).fit(X)


def test_validation_picks_the_planted_rank_and_fewer_components_under_more_noise():
    from facemanifold.manifold.baselines import validate_components

    X, _ = _planted(n=300)
    samples = {"all": X}
    val = validate_components(
        lambda train, k: PCABaseline(n_components=k, shrinkage=True).fit(train["all"]),
        samples, range(1, 8), [0.01, 3.0])
    assert val.errors_mm.shape == (2, 7)
    assert val.best[0] == 3  # the planted rank at low noise
    assert val.best[1] < val.best[0]  # the weak direction is not worth it under heavy noise
    assert val.pick(0.02) == val.best[0] and val.pick(10.0) == val.best[1]
    assert val.pick(None) == val.best[0]
    d = val.to_dict()
    assert d["best"] == list(val.best) and d["folds"] == 5
    with pytest.raises(InputError):
        validate_components(lambda t, k: None, samples, [], [1.0])


def test_validated_spca_uses_the_count_of_the_noise_level():
    from facemanifold.manifold.baselines import validated_spca

    v = validated_spca(_two_expressions(), [0.01, 2.0], max_components=6)
    assert v.n_components_for(0.01) == v.validation.best[0]
    assert v.n_components_for(2.0) == v.validation.best[1]
    assert v.n_components_for(0.01) >= v.n_components_for(2.0)
    Y = np.zeros((3, 12))
    assert v.project(Y, noise_mm=2.0).shape == (3, 12)


def test_per_expression_pca_recognises_and_denoises():
    from facemanifold.manifold.baselines import PerExpressionPCA, validated_per_expression_pca

    S = _two_expressions()
    p = PerExpressionPCA(n_components=2).fit(S)
    assert p.expressions == ("a", "b")
    assert set(p.L_max) == {"a", "b"}
    # a sample of b plus a little noise: b is the most probable, the estimate is close to it
    g = np.random.default_rng(3)
    x = S["b"][15]
    y = x + g.normal(0, 0.05, x.shape)
    inf = p.infer(y, noise_mm=0.05)
    assert inf.expression == "b" and inf.posterior[1] > 0.99
    assert np.linalg.norm(inf.X_hat - x) < np.linalg.norm(y - x)
    assert np.isclose(inf.L_scaled[1], np.linalg.norm(inf.X_per_expression[1]) / p.L_max["b"])
    # no noise: the posterior mean keeps the observation (nothing to remove)
    np.testing.assert_allclose(p.project(y, noise_mm=0.0), y, atol=1e-6)
    # GroupedPrior and eq. 9/11 use its per-manifold results like the manifold model's
    per = p.infer_per_manifold(np.stack([y, S["a"][10]]), noise_mm=0.05)
    assert per.L.shape == (2, 2) and per.X_per_expression.shape == (2, 2, 12)
    assert np.argmax(per.log_likelihood[1]) == 0
    v = validated_per_expression_pca(S, [0.05, 1.0], candidates=(1, 2, 3))
    assert v.validation is not None and v.n_components_for(0.05) == v.validation.best[0]
    assert PerExpressionPCA(n_components=2).validation is None
    with pytest.raises(NotFittedError):
        PerExpressionPCA().project(y)
    with pytest.raises(InputError, match="samples\\['a'\\]"):
        PerExpressionPCA().fit({"a": S["a"][:1]})
