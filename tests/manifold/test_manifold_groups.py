"""Grouped inference: a face expression and an eye action at once (manifold/groups.py)."""

from __future__ import annotations

import numpy as np
import pytest
from _manifold_fixtures import synthetic_model

from facemanifold.errors import InputError
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.manifold.groups import GroupedPrior


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


def _mixed(model, parts: dict[str, float]) -> np.ndarray:
    return sum(model.synthesize(e, a, scaled=True) for e, a in parts.items())


def test_joy_and_blink_are_both_read(model):
    X = _mixed(model, {"joy": 0.8, "blink_left": 0.9})
    g = GroupedPrior(model).infer(X)
    act = dict(zip(EXPRESSIONS, g.activation))
    assert act["joy"] == pytest.approx(0.8, abs=0.1)
    assert act["blink_left"] == pytest.approx(0.9, abs=0.1)
    assert max(act["eyes_close"], act["blink_right"], act["surprise"], act["anger"]) < 0.15
    # the single-manifold eq. 11 explains it by one of them; the groups by both
    plain = model.infer(X)
    assert np.linalg.norm(g.X_hat - X) < 0.5 * np.linalg.norm(plain.X_hat - X)
    np.testing.assert_allclose(g.posterior, plain.posterior)  # p_ stays the paper's eq. 9


def test_single_expression_matches_the_plain_inference(model):
    X = model.synthesize("surprise", 0.7, scaled=True)
    g = GroupedPrior(model).infer(X)
    plain = model.infer(X)
    assert g.expression == plain.expression == "surprise"
    assert dict(zip(EXPRESSIONS, g.activation))["surprise"] == pytest.approx(0.7, abs=0.08)
    assert np.max(g.activation[[EXPRESSIONS.index(e) for e in
                                ("eyes_close", "blink_left", "blink_right")]]) < 0.1
    assert np.linalg.norm(g.X_hat - X) <= np.linalg.norm(plain.X_hat - X) + 0.05


def test_both_eyes_closed_is_eyes_close_not_a_blink(model):
    g = GroupedPrior(model).infer(model.synthesize("eyes_close", 1.0, scaled=True))
    act = dict(zip(EXPRESSIONS, g.activation))
    assert act["eyes_close"] > 0.85 and max(act["blink_left"], act["blink_right"]) < 0.15


def test_bad_groups(model):
    with pytest.raises(InputError, match="unknown"):
        GroupedPrior(model, eye_group=("wink",))
    with pytest.raises(InputError, match="sweeps"):
        GroupedPrior(model, sweeps=-1)
