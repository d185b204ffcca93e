"""Eq. 10 by robust LM: a known pose from noisy projections with 20% gross outliers."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import InputError
from facemanifold.geometry import (
    euler_to_rotation,
    intrinsics,
    project_head,
    rotation_angle_deg,
)
from facemanifold.testing.video import SyntheticFace
from facemanifold.tracking.pose import estimate_pose, visibility_weights

S0 = SyntheticFace().neutral_shape
K = intrinsics(600.0, 640, 480)


def _problem(seed, yaw=18.0, pitch=-7.0, roll=5.0, noise=0.5, outlier_frac=0.2):
    rng = np.random.default_rng(seed)
    R = euler_to_rotation(yaw, pitch, roll)
    t = np.array([15.0, -10.0, 600.0])
    p = project_head(S0, R, t, K) + rng.normal(0, noise, (len(S0), 2))
    n_out = int(round(outlier_frac * len(S0)))
    out = rng.choice(len(S0), n_out, replace=False)
    p[out] += rng.uniform(15, 40, (n_out, 2)) * rng.choice([-1, 1], (n_out, 2))
    return R, t, p, out


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("start", ["pnp", "previous"])
def test_recovers_pose_with_outliers(seed, start):
    R, t, p, out = _problem(seed)
    kw = {}
    if start == "previous":  # last frame's pose: a few degrees and mm off
        kw = dict(R0=R @ euler_to_rotation(4.0, -3.0, 2.0) @ euler_to_rotation(0, 0, 0).T,
                  t0=t + [5.0, -4.0, 20.0])
    res = estimate_pose(S0, p, K, **kw)
    assert rotation_angle_deg(res.R, R) < 0.5
    assert np.linalg.norm(res.t - t) < 8.0
    assert np.all(res.weights[out] < 0.05)  # outliers rejected by the redescending loss
    assert res.rms < 1.0


def test_huber_and_weights():
    R, t, p, out = _problem(3, outlier_frac=0.0, noise=0.2)
    w = np.ones(len(S0))
    w[:5] = 0.0
    p[:5] += 100.0  # zero-weight points are ignored entirely
    res = estimate_pose(S0, p, K, weights=w, loss="huber", R0=R, t0=t + 10)
    assert rotation_angle_deg(res.R, R) < 0.3


def test_visibility_self_occlusion():
    from facemanifold.testing.video import SyntheticFace
    from facemanifold.tracking.backproject import FaceSurface

    face = SyntheticFace()
    surf = FaceSurface(face.mesh(step=3.0), face.neutral_shape)
    t = np.array([0.0, 0.0, 600.0])
    assert visibility_weights(surf.normals, S0, euler_to_rotation(0, 0, 0), t).all()
    v = visibility_weights(surf.normals, S0, euler_to_rotation(75, 0, 0), t)
    # turned far to the subject's left: the left outer eye corner (x > 0) turns away,
    # the right one faces the camera
    assert v[27] == 0 and v[18] == 1


def test_bad_input():
    R, t, p, _ = _problem(0)
    with pytest.raises(InputError):
        estimate_pose(S0, p[:-1], K)
    with pytest.raises(InputError):
        estimate_pose(S0, p, K, weights=np.zeros(len(S0)))
    with pytest.raises(InputError):
        estimate_pose(S0, p, K, loss="cauchy", R0=R, t0=t)
