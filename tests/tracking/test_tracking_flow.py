"""LK with the forward-backward check: known shifts are recovered, occluded points rejected."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from facemanifold.errors import InputError
from facemanifold.tracking.optical_flow import track_points


def _texture(h=160, w=200, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 2.0)
    img = (img - img.min()) / np.ptp(img) * 255
    return img.astype(np.uint8)


@pytest.mark.parametrize("shift", [(2.5, -1.5), (-4.0, 3.25), (0.0, 0.0)])
def test_known_shift_recovered(shift):
    a = _texture()
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    b = cv2.warpAffine(a, M, (a.shape[1], a.shape[0]), flags=cv2.INTER_CUBIC,
                       borderMode=cv2.BORDER_REFLECT)
    ys, xs = np.mgrid[40:121:20, 40:161:20]
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    res = track_points(a, b, pts, fb_threshold=0.5)
    assert res.ok.all()
    err = np.linalg.norm(res.points - (pts + shift), axis=1)
    assert err.max() < 0.1
    assert np.all(res.fb_error < 0.1)


def test_occluded_point_rejected():
    a = _texture()
    b = np.roll(a, (1, 2), axis=(0, 1))
    pts = np.array([[60.0, 60.0], [140.0, 100.0], [100.0, 80.0]])
    # occlude the third point with unrelated texture
    occ = _texture(40, 40, seed=7)
    b = b.copy()
    b[62:102, 82:122] = occ
    res = track_points(a, b, pts, fb_threshold=1.0)
    assert res.ok[:2].all()
    assert not res.ok[2]
    np.testing.assert_allclose(res.points[:2], pts[:2] + [2, 1], atol=0.1)
    np.testing.assert_array_equal(res.points[2], pts[2])  # rejected points stay put


def test_bad_input():
    a = _texture()
    with pytest.raises(InputError):
        track_points(a, a[:-1], np.zeros((1, 2)))
    with pytest.raises(InputError):
        track_points(a, a, np.zeros((3, 3)))
    with pytest.raises(InputError):
        track_points(a, a, np.array([[np.nan, 1.0]]))
    assert track_points(a, a, np.zeros((0, 2))).ok.shape == (0,)
