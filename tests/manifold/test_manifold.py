"""Expression manifolds on planted synthetic curves: dimension, L, Algorithms 1-2,
posterior, eq. 11 vs PCA."""

from __future__ import annotations

import numpy as np
import pytest
from _manifold_fixtures import ENGINE, rng, synthetic_data, synthetic_model
from scipy.stats import spearmanr

from facemanifold.errors import InputError, NotFittedError
from facemanifold.evaluation.synthesis import roundtrip_px
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.manifold import ExpressionManifold
from facemanifold.manifold.baselines import paper_baselines
from facemanifold.manifold.expression_manifold import scale_rule
from facemanifold.testing.shapes import deformation, neutral_face


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


@pytest.mark.parametrize("expression", EXPRESSIONS)
def test_tensor_voting_classifies_samples_1d(model, expression):
    m = model.manifolds_[expression]
    assert m.dimensions_.shape == (len(m.samples_),)
    assert np.mean(m.dimensions_ == 1) >= 0.9


@pytest.mark.parametrize("expression", EXPRESSIONS)
def test_manifold_coordinate_monotone_in_activation(model, expression):
    m = model.manifolds_[expression]
    X, a = synthetic_data()[expression]
    assert m.L_[0] == 0.0 and np.allclose(m.samples_[0], 0.0)
    L = m.L_[1:]
    on = a > 0
    assert spearmanr(L[on], a[on]).statistic >= 0.98
    assert np.all(np.abs(L[~on]) < 1e-6)  # neutral frames sit at L = 0
    assert np.isclose(m.scale(L).max(), 1.0)
    # L is arc length: the curve's length between neutral and apex
    dense = deformation(expression, np.linspace(0, 1, 2001))
    arc = np.linalg.norm(np.diff(dense, axis=0), axis=1).sum()
    assert m.L_max_ == pytest.approx(arc, rel=0.02)


@pytest.mark.parametrize("expression", EXPRESSIONS)
def test_algorithm1_reproduces_training_and_planted_curve(model, expression):
    m = model.manifolds_[expression]
    assert np.abs(m.map_L(m.L_) - m.samples_).max() < 0.02  # mm
    assert roundtrip_px(model, expression) < 0.5
    # between the samples, f_TV(L) follows the planted curve
    a = np.linspace(0.05, 0.95, 9)
    truth = deformation(expression, a)
    _, L = m.project(truth)
    assert np.abs(m.map_L(L) - truth).max() < 0.1
    # the live traversal agrees with the table
    Xt = m.map_L(L[::3], method="traverse")
    assert np.abs(Xt - m.map_L(L[::3])).max() < 0.1


@pytest.mark.parametrize("method", ["table", "traverse"])
def test_algorithm2_denoises_and_recovers_L(model, method):
    g = rng(1)
    for expression in ("joy", "surprise", "blink_left"):
        m = model.manifolds_[expression]
        a = np.linspace(0.2, 1.0, 6)
        truth = deformation(expression, a)
        _, L_true = m.project(truth)
        noisy = truth + g.normal(0.0, 0.5, truth.shape)
        X_hat, L_hat = m.project(noisy, method=method)
        err_in = np.linalg.norm(noisy - truth, axis=1)
        err_out = np.linalg.norm(X_hat - truth, axis=1)
        assert np.all(err_out < 0.5 * err_in)
        assert np.abs(L_hat - L_true).max() < 0.1 * m.L_max_
        assert spearmanr(L_hat, a).statistic >= 0.98


def test_posterior_picks_generating_manifold(model):
    g = rng(2)
    hits = []
    for expression in EXPRESSIONS:
        truth = deformation(expression, np.linspace(0.5, 1.0, 6))
        inf = model.infer_batch(truth + g.normal(0.0, 0.5, truth.shape), noise_mm=0.5)
        assert np.allclose(inf.posterior.sum(axis=1), 1.0)
        hits += [p == expression for p in inf.expression]
    assert np.mean(hits) >= 0.95
    one = model.infer(deformation("joy", 0.9))
    assert one.expression == "joy" and one.posterior[EXPRESSIONS.index("joy")] > 0.9
    assert one.X_hat.shape == (126,) and one.X_per_expression.shape == (8, 126)
    assert one.L.shape == one.L_scaled.shape == (8,)
    assert one.L_scaled[EXPRESSIONS.index("joy")] == pytest.approx(
        one.L[EXPRESSIONS.index("joy")] / model.L_max["joy"])


def test_eq11_beats_pca_at_high_noise(model):
    g = rng(3)
    truth = np.vstack([deformation(e, np.linspace(0.2, 1.0, 5)) for e in EXPRESSIONS])
    truth = np.repeat(truth, 4, axis=0)
    s_mm = 5.0 / model.projection_.px_per_mm  # 5 px
    noisy = truth + g.normal(0.0, s_mm, truth.shape)

    def px_err(X):
        P = model.projection_.project
        return np.linalg.norm(P(model.shape(X)) - P(model.shape(truth)), axis=-1).mean()

    tv = px_err(model.project(noisy, noise_mm=s_mm))
    pca = min(px_err(b.project(noisy)) for b in paper_baselines(model.training_samples()))
    assert tv < 0.75 * pca < px_err(noisy)


def test_synthesize_sweeps_neutral_to_apex(model):
    X = model.synthesize("blink_left", np.linspace(0, 1, 5), scaled=True)
    assert X.shape == (5, 126)
    assert np.allclose(X[0], 0.0, atol=1e-9)
    apex = model.manifolds_["blink_left"].samples_[np.argmax(model.manifolds_["blink_left"].L_)]
    assert np.abs(X[-1] - apex).max() < 0.02
    assert model.synthesize("joy", 1.0).shape == (126,)


def test_engine_injection_and_scale_rule():
    from _tv_standin import StandinTV

    X, a = synthetic_data()["joy"]
    m = ExpressionManifold(engine=StandinTV).fit(X)
    assert np.mean(m.dimensions_ == 1) >= 0.9
    assert spearmanr(m.L_[1:][a > 0], a[a > 0]).statistic >= 0.98
    distinct = np.unique(np.round(m.samples_, 9), axis=0)
    assert m.sigma_ == pytest.approx(scale_rule(distinct, 2))
    m2 = ExpressionManifold(engine=ENGINE, sigma=3.0).fit(X)
    assert m2.sigma_ == 3.0


def test_rounding_noise_on_repeated_frames_does_not_change_the_scale():
    """Held frames of a posed head differ by float rounding (~1e-4 mm): still one shape."""
    X, _ = synthetic_data()["joy"]
    X = np.concatenate([X, np.repeat(X[:1], 10, axis=0), np.repeat(X[-1:], 10, axis=0)])
    jitter = np.random.default_rng(3).normal(0.0, 1.2e-4, X.shape)
    clean = ExpressionManifold(engine=ENGINE).fit(X)
    noisy = ExpressionManifold(engine=ENGINE).fit(X + jitter)
    assert noisy.sigma_ == pytest.approx(clean.sigma_, rel=1e-3)
    assert np.mean(noisy.dimensions_ == 1) == pytest.approx(np.mean(clean.dimensions_ == 1))


def test_bad_input_and_unfitted():
    m = ExpressionManifold(engine=ENGINE)
    with pytest.raises(NotFittedError):
        m.project(np.zeros(126))
    with pytest.raises(InputError):
        m.fit(np.zeros((2, 126)))
    with pytest.raises(InputError):
        m.fit(np.full((5, 126), np.nan))
    model = synthetic_model()
    with pytest.raises(InputError):
        model.infer(np.zeros(125))
    with pytest.raises(InputError):
        model.infer(np.zeros((2, 126)))
    with pytest.raises(InputError):
        model.synthesize("smirk", 0.5)
    with pytest.raises(InputError):
        model.manifolds_["joy"].map_L(0.5, method="magic")
    assert neutral_face().shape == (42, 3)


def _reference_project(curve, X, tol=1e-4, max_iter=20):
    """Algorithm 2 on the table written on the D-dimensional f, f', f'' (the search the
    polynomial form of ``Curve.project`` must reproduce)."""
    lo, hi = curve.L[None, :, 0], curve.L[None, :, -1]
    d2 = curve._sq[None] - 2.0 * np.einsum("md,ckd->mck", X, curve.X)
    L = curve.L[np.arange(curve.L.shape[0])[None], np.argmin(d2, axis=2)]
    F, d1, dd = curve._hermite(L, 1)
    R = X[:, None] - F
    err = np.einsum("mcd,mcd->mc", R, R)
    a = np.ones(L.shape)
    for _ in range(max_iter):
        g = np.einsum("mcd,mcd->mc", d1, R)
        n2 = np.einsum("mcd,mcd->mc", d1, d1)
        hess = n2 - np.einsum("mcd,mcd->mc", dd, R)
        step = a * np.where(hess > 0.2 * n2, g / np.where(hess > 0, hess, 1.0), g / n2)
        L_try = np.clip(L + step, lo, hi)
        if np.all(np.abs(L_try - L) < tol * curve.step[None]):
            break
        F_t, d1_t, dd_t = curve._hermite(L_try, 1)
        R_t = X[:, None] - F_t
        err_t = np.einsum("mcd,mcd->mc", R_t, R_t)
        ok = err_t <= err * (1.0 + 1e-12) + 1e-300
        okd = ok[..., None]
        L = np.where(ok, L_try, L)
        F, d1, dd = np.where(okd, F_t, F), np.where(okd, d1_t, d1), np.where(okd, dd_t, dd)
        R, err = np.where(okd, R_t, R), np.where(ok, err_t, err)
        a = np.where(ok, 1.0, a * 0.5)
    return L, F


def test_table_projection_matches_vector_reference(model):
    """The scalar-polynomial Gauss-Newton search gives the vector form's L and X_hat, and
    one frame at a time gives what a batch gives (both up to the stopping tolerance)."""
    g = rng(7)
    truth = np.vstack([deformation(e, np.linspace(0.1, 1.0, 4)) for e in EXPRESSIONS])
    X = np.vstack([truth + g.normal(0.0, s, truth.shape) for s in (0.05, 0.5, 2.0)])
    curve = model.curve_
    L, F = curve.project(X)
    L_ref, F_ref = _reference_project(curve, X)
    # equal up to the search's own stopping tolerance (1e-4 node steps): the two forms
    # round |X - f|^2 differently, which can flip the acceptance of a last, tiny step
    tol = 2e-4 * curve.step.max()
    assert np.mean(np.abs(L - L_ref) < 1e-9) > 0.98
    np.testing.assert_allclose(L, L_ref, rtol=0, atol=tol)
    np.testing.assert_allclose(F, F_ref, rtol=0, atol=tol)
    one = [model.infer(x, noise_mm=0.5) for x in X[:12]]
    batch = model.infer_batch(X[:12], noise_mm=0.5)
    # a batch iterates until all its frames have converged, so it refines further
    np.testing.assert_allclose([o.X_hat for o in one], batch.X_hat, rtol=0, atol=tol)
    np.testing.assert_allclose([o.posterior for o in one], batch.posterior, rtol=0, atol=1e-4)
