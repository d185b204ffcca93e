"""Appearance math (no Blender): colour temperature, backdrops, compositing, sensor noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from facemanifold import appearance as ap
from facemanifold.errors import InputError

LUMA = np.array([0.2126729, 0.7151522, 0.0721750])


def test_blackbody_colours_have_unit_luminance_and_the_right_tint():
    white = np.array(ap.blackbody_rgb(6500))
    warm, cool = np.array(ap.blackbody_rgb(3000)), np.array(ap.blackbody_rgb(9000))
    for c in (white, warm, cool):
        assert c @ LUMA == pytest.approx(1.0, abs=1e-9) and np.all(c >= 0)
    assert np.abs(white - 1).max() < 0.06  # D65 is near 6500 K
    assert warm[0] > warm[1] > warm[2] and warm[0] / warm[2] > 4  # tungsten: orange
    assert cool[2] > cool[1] > cool[0]  # shade: blue
    reds = [ap.blackbody_rgb(T)[0] / ap.blackbody_rgb(T)[2] for T in (2000, 3000, 5000, 8000, 12000)]
    assert np.all(np.diff(reds) < 0)  # the hotter, the bluer
    with pytest.raises(InputError, match="colour temperature"):
        ap.blackbody_rgb(500)


def test_solid_and_gradient_backdrops():
    img = ap.solid_image((1.0, 0.5, 0.0), 8, 6)
    assert img.shape == (6, 8, 3) and img.dtype == np.uint8
    assert tuple(img[3, 4]) == (0, 128, 255)  # BGR
    g = ap.gradient_image(((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), 0.0, 40, 30)
    col = g[:, 20, 0].astype(int)
    assert col[0] < 10 and col[-1] > 245 and np.all(np.diff(col) >= 0)  # top -> bottom
    assert np.ptp(g[10, :, 0]) == 0  # constant along a row
    h = ap.gradient_image(((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), 90.0, 40, 30)
    assert h[15, 0, 0] < 10 and h[15, -1, 0] > 245 and np.ptp(h[:, 10, 0]) == 0  # left -> right


def test_procedural_texture_is_seeded_and_cluttered():
    a, b, c = (ap.procedural_texture(s, 160, 120) for s in (3, 3, 4))
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c).mean() > 10
    # texture a tracker can lock onto: edges and a spread of grey levels, no clipping
    grey = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    assert grey.std() > 8 and np.abs(cv2.Sobel(grey, cv2.CV_64F, 1, 0)).mean() > 5
    # the same layout at another resolution
    big = cv2.resize(ap.procedural_texture(3, 320, 240), (160, 120), interpolation=cv2.INTER_AREA)
    assert np.abs(big.astype(int) - a).mean() < 12


def test_image_backdrop_covers_the_frame(tmp_path):
    src = np.zeros((100, 300, 3), np.uint8)
    src[:, :150] = (255, 0, 0)
    src[:, 150:] = (0, 0, 255)
    cv2.imwrite(str(tmp_path / "wide.png"), src)
    img = ap.image_backdrop(tmp_path / "wide.png", 64, 48)  # scaled to 48 high, centre crop
    assert img.shape == (48, 64, 3)
    assert tuple(img[24, 2]) == (255, 0, 0) and tuple(img[24, 61]) == (0, 0, 255)
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match="background.image: cannot read bad.png"):
        ap.image_backdrop(tmp_path / "bad.png", 64, 48)


def test_alpha_over_and_blur():
    fg = np.zeros((4, 4, 4), np.uint8)
    fg[..., :3] = 200
    fg[0, 0, 3], fg[0, 1, 3], fg[0, 2, 3] = 255, 0, 128
    bg = np.full((4, 4, 3), 100, np.uint8)
    out = ap.alpha_over(fg, bg)
    assert out[0, 0, 0] == 200 and out[0, 1, 0] == 100 and out[0, 2, 0] == 150
    img = ap.procedural_texture(1, 64, 48)
    assert ap.blur(img, 0) is img and ap.blur(img, 2.0).std() < img.std()


def test_sensor_noise_is_seeded_per_frame_with_the_given_sigma():
    img = np.full((200, 200, 3), 128, np.uint8)
    a = ap.sensor_noise(img, 4.0, seed=1, frame=0)
    np.testing.assert_array_equal(a, ap.sensor_noise(img, 4.0, seed=1, frame=0))
    assert not np.array_equal(a, ap.sensor_noise(img, 4.0, seed=1, frame=1))
    assert not np.array_equal(a, ap.sensor_noise(img, 4.0, seed=2, frame=0))
    d = a.astype(float) - 128
    assert abs(d.mean()) < 0.05 and d.std() == pytest.approx(4.0, rel=0.03)
    assert ap.sensor_noise(img, 0.0, seed=1, frame=0) is img
    sat = ap.sensor_noise(np.full((10, 10, 3), 254, np.uint8), 5.0, seed=0, frame=0)
    assert sat.dtype == np.uint8 and sat.max() == 255  # clipped, not wrapped
