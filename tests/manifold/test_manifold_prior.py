"""The prior protocol (manifold/prior.py): every prior implements it with one Inference
type; the per-manifold results the grouped prior builds on are the model's public API."""

from __future__ import annotations

import numpy as np
import pytest
from _manifold_fixtures import synthetic_model

from facemanifold.errors import InputError
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.manifold.groups import GroupedPrior
from facemanifold.manifold.mixture import posterior, posterior_mean
from facemanifold.manifold.prior import BatchInference, Inference, NoPrior, Prior, SubspacePrior


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


def _priors(model):
    from facemanifold.manifold.baselines import model_samples, validated_per_expression_pca

    by_expr = model_samples(model)
    per_expr = validated_per_expression_pca(by_expr, S0=model.neutral_shape)
    return {"model": model, "grouped": GroupedPrior(model),
            "spca": SubspacePrior(model.training_samples()),
            "spca_validated": SubspacePrior.validated(by_expr), "none": NoPrior(),
            "pca_per_expression": per_expr, "pca_grouped": GroupedPrior(per_expr)}


@pytest.mark.parametrize("kind", ["model", "grouped", "spca", "spca_validated", "none",
                                  "pca_per_expression", "pca_grouped"])
def test_every_prior_implements_the_protocol(model, kind):
    prior = _priors(model)[kind]
    assert isinstance(prior, Prior)
    assert tuple(prior.expressions) == EXPRESSIONS
    X = model.synthesize("joy", 0.6, scaled=True)
    for noise in (None, 0.5):  # every prior takes noise_mm (ignored where meaningless)
        inf = prior.infer(X, noise_mm=noise)
        assert type(inf) is Inference
        assert inf.X_hat.shape == (126,)
        for a in (inf.posterior, inf.L, inf.L_scaled, inf.activation):
            assert a.shape == (8,)
    if kind in ("spca", "spca_validated", "none"):  # no posteriors or coordinates
        assert np.all(np.isnan(inf.posterior)) and np.all(np.isnan(inf.activation))
        assert np.array_equal(inf.X_hat, X) == (kind == "none")
    else:
        assert inf.expression == "joy" and np.isclose(inf.posterior.sum(), 1.0)
    if kind == "model":  # the paper's activation: posterior x L / L_max
        np.testing.assert_array_equal(inf.activation, inf.posterior * inf.L_scaled)
        assert inf.X_per_expression.shape == (8, 126) and inf.log_likelihood.shape == (8,)
    if kind in ("grouped", "pca_grouped"):
        assert inf.group_posterior.shape == (8,)
        np.testing.assert_array_equal(inf.activation, inf.group_posterior * inf.L_scaled)


def test_noise_changes_the_manifold_posterior(model):
    X = model.synthesize("joy", 0.3, scaled=True) + model.synthesize("anger", 0.3, scaled=True)
    a, b = model.infer(X, noise_mm=0.05), model.infer(X, noise_mm=3.0)
    assert not np.allclose(a.posterior, b.posterior)
    assert np.array_equal(model.infer(X).posterior, model.infer(X, noise_mm=None).posterior)


def test_infer_per_manifold_is_what_eq_9_and_11_mix(model):
    rng = np.random.default_rng(0)
    X = np.vstack([model.synthesize(e, 0.7, scaled=True) for e in EXPRESSIONS])
    X = X + rng.normal(0.0, 0.3, X.shape)
    per = model.infer_per_manifold(X, noise_mm=0.4)
    assert per.L.shape == (8, 8) and per.X_per_expression.shape == (8, 8, 126)
    assert per.log_likelihood.shape == (8, 8)
    batch = model.infer_batch(X, noise_mm=0.4)
    assert isinstance(batch, BatchInference)
    post = posterior(per.log_likelihood)
    np.testing.assert_array_equal(post, batch.posterior)
    np.testing.assert_array_equal(posterior_mean(post, per.X_per_expression), batch.X_hat)
    np.testing.assert_array_equal(per.L, batch.L)
    one = batch[3]
    assert type(one) is Inference and one.expression == batch.expression[3]
    np.testing.assert_array_equal(one.activation, batch.posterior[3] * batch.L_scaled[3])
    with pytest.raises(InputError, match="infer_per_manifold takes"):
        model.infer_per_manifold(X[0])
    with pytest.raises(InputError, match="NaN"):
        model.infer_per_manifold(np.full((2, 126), np.nan))


def test_grouped_prior_uses_only_the_public_model_api(model):
    """GroupedPrior wraps anything with the model's public per-manifold API."""

    class PublicModel:
        def __init__(self, m):
            self.expressions = m.expressions
            self.L_max = m.L_max
            self.neutral_shape = m.neutral_shape
            self.infer_per_manifold = m.infer_per_manifold

    X = model.synthesize("joy", 0.8, scaled=True) + model.synthesize("blink_left", 0.9,
                                                                       scaled=True)
    a = GroupedPrior(model).infer(X, noise_mm=0.3)
    b = GroupedPrior(PublicModel(model)).infer(X, noise_mm=0.3)
    for field in ("X_hat", "posterior", "L", "L_scaled", "activation", "group_posterior"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_inference_activation_default():
    inf = Inference(X_hat=np.zeros(126), posterior=np.array([0.25, 0.75]),
                    L=np.array([1.0, 2.0]), L_scaled=np.array([0.5, 1.0]))
    np.testing.assert_array_equal(inf.activation, [0.125, 0.75])
    given = Inference(X_hat=np.zeros(126), posterior=np.ones(2), L=np.ones(2),
                      L_scaled=np.ones(2), activation=np.array([0.1, 0.2]))
    np.testing.assert_array_equal(given.activation, [0.1, 0.2])
