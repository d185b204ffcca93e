"""Appearance math of a render, without Blender: light colour temperature, the backdrop
image behind the face, and seeded sensor noise (scene spec keys in scenes/README.md).

Images are BGR uint8 (H, W, 3), OpenCV's order; colours given by a spec are display
(sRGB) values in [0, 1], red first.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from facemanifold.errors import InputError

#: the range of ``blackbody_rgb`` (Krystek's approximation holds from 1000 K to 15000 K)
KELVIN_RANGE = (1000.0, 15000.0)


def blackbody_rgb(kelvin: float) -> tuple[float, float, float]:
    """Linear Rec.709 RGB (Blender's scene linear) of a black body at ``kelvin``, scaled to
    unit luminance (Y = 1), so that a colour change does not change a light's brightness.

    The chromaticity is Krystek's (1985) rational fit of the Planckian locus in CIE 1960
    (u, v), then CIE xyY -> XYZ -> linear sRGB (D65). About (1, 1, 1) at 6500 K, orange at
    3000 K, blue at 9000 K.
    """
    T = float(kelvin)
    if not KELVIN_RANGE[0] <= T <= KELVIN_RANGE[1]:
        raise InputError(f"colour temperature must be in [{KELVIN_RANGE[0]:g}, "
                         f"{KELVIN_RANGE[1]:g}] K, got {T:g}")
    u = (0.860117757 + 1.54118254e-4 * T + 1.28641212e-7 * T * T) / (
        1.0 + 8.42420235e-4 * T + 7.08145163e-7 * T * T)
    v = (0.317398726 + 4.22806245e-5 * T + 4.20481691e-8 * T * T) / (
        1.0 - 2.89741816e-5 * T + 1.61456053e-7 * T * T)
    d = 2.0 * u - 8.0 * v + 4.0
    x, y = 3.0 * u / d, 2.0 * v / d
    XYZ = np.array([x / y, 1.0, (1.0 - x - y) / y])
    M = np.array([[3.2404542, -1.5371385, -0.4985314],
                  [-0.9692660, 1.8760108, 0.0415560],
                  [0.0556434, -0.2040259, 1.0572252]])
    rgb = np.clip(M @ XYZ, 0.0, None)
    rgb /= rgb @ np.array([0.2126729, 0.7151522, 0.0721750])  # unit luminance
    return tuple(float(c) for c in rgb)


# --------------------------------------------------------------------------- backdrops


def _srgb_to_bgr8(rgb) -> np.ndarray:
    """(..., 3) sRGB [0, 1], red first -> (..., 3) float BGR in [0, 255]."""
    return np.asarray(rgb, dtype=float)[..., ::-1] * 255.0


def solid_image(color, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 BGR of one sRGB ``color``."""
    px = np.clip(np.rint(_srgb_to_bgr8(color)), 0, 255).astype(np.uint8)
    return np.broadcast_to(px, (height, width, 3)).copy()


def gradient_image(colors, angle_deg: float, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 BGR: a linear ramp from ``colors[0]`` to ``colors[1]`` (sRGB) across
    the frame along the direction ``angle_deg`` (0: top to bottom, 90: left to right)."""
    a = np.deg2rad(angle_deg)
    d = np.array([np.sin(a), np.cos(a)])  # (x, y) image direction, y down
    y, x = np.mgrid[0:height, 0:width].astype(float)
    xn, yn = (x + 0.5) / width - 0.5, (y + 0.5) / height - 0.5
    s = xn * d[0] + yn * d[1]
    corners = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]]) @ d
    s = (s - corners.min()) / max(corners.max() - corners.min(), 1e-12)
    c0, c1 = _srgb_to_bgr8(colors[0]), _srgb_to_bgr8(colors[1])
    img = (1.0 - s)[..., None] * c0 + s[..., None] * c1
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def procedural_texture(seed: int, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 BGR: a seeded cluttered backdrop (a room seen slightly out of focus):
    multi-octave value noise between two muted colours of one hue family, overlaid with
    12-30 soft-edged, mostly axis-aligned rectangles (shelves, frames, doors) and ellipses
    (lamps, plants) in muted colours, and a fine grain. Shapes are placed in frame-relative
    units: one seed gives the same layout at every resolution."""
    import colorsys

    import cv2

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E87]))
    hue = rng.uniform()

    def muted() -> np.ndarray:  # sRGB: mostly near the scene's hue, low saturation
        h = (hue + rng.normal(0.0, 0.12)) % 1.0 if rng.uniform() < 0.75 else rng.uniform()
        return np.array(colorsys.hsv_to_rgb(h, rng.uniform(0.05, 0.5), rng.uniform(0.15, 0.85)))

    def value_noise(cells: int) -> np.ndarray:
        grid = rng.uniform(0.0, 1.0, size=(cells + 1, int(np.ceil(cells * width / height)) + 1))
        return cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)

    noise = sum(0.5 ** o * value_noise(3 * 2 ** o) for o in range(4))
    noise = (noise - noise.min()) / max(float(np.ptp(noise)), 1e-12)
    c0, c1 = muted(), muted()
    img = (1.0 - noise)[..., None] * c0 + noise[..., None] * c1
    shade = 1.0 + 0.15 * (value_noise(6) - 0.5)  # uneven lighting across the shapes
    edge = 1.5 / height  # soft edges: ~1.5 px at any resolution
    for _ in range(int(rng.integers(12, 31))):
        colour = muted()
        cx, cy = rng.uniform(0, width / height), rng.uniform(0, 1)
        hw, hh = np.exp(rng.uniform(np.log(0.015), np.log(0.3), size=2))
        opacity = rng.uniform(0.6, 1.0)
        rect = rng.uniform() < 0.75  # else an ellipse
        # only the pixels the shape can touch (frame-height units -> pixel box)
        c0 = max(0, int((cx - hw - 2 * edge) * height))
        c1 = min(width, int(np.ceil((cx + hw + 2 * edge) * height)) + 1)
        r0 = max(0, int((cy - hh - 2 * edge) * height))
        r1 = min(height, int(np.ceil((cy + hh + 2 * edge) * height)) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        yn, xn = (np.mgrid[r0:r1, c0:c1].astype(float) + 0.5) / height
        if rect:
            dist = np.maximum(np.abs(xn - cx) - hw, np.abs(yn - cy) - hh)
        else:  # a distance proxy in units of the smaller half-axis
            dist = (np.sqrt(((xn - cx) / hw) ** 2 + ((yn - cy) / hh) ** 2) - 1.0) * min(hw, hh)
        w = (opacity * np.clip(0.5 - dist / edge, 0.0, 1.0))[..., None]
        box = img[r0:r1, c0:c1]
        img[r0:r1, c0:c1] = box * (1.0 - w) + w * shade[r0:r1, c0:c1, None] * colour
    grain = value_noise(max(8, height // 4)) - 0.5  # fine surface texture, ~4 px
    img = img * (1.0 + 0.12 * grain[..., None])
    return np.clip(np.rint(_srgb_to_bgr8(np.clip(img, 0.0, 1.0))), 0, 255).astype(np.uint8)


def image_backdrop(path: str | os.PathLike, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 BGR: the image file scaled to cover the frame and centre-cropped."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"background.image: cannot read {Path(path).name} as an image")
    h, w = img.shape[:2]
    s = max(width / w, height / h)
    sw, sh = max(width, int(np.ceil(w * s))), max(height, int(np.ceil(h * s)))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC
    img = cv2.resize(img, (sw, sh), interpolation=interp)
    x0, y0 = (sw - width) // 2, (sh - height) // 2
    return np.ascontiguousarray(img[y0:y0 + height, x0:x0 + width])


def blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of sigma ``sigma_px`` (a defocused backdrop); 0 returns ``img``."""
    import cv2

    if sigma_px <= 0:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigmaX=float(sigma_px), borderType=cv2.BORDER_REFLECT)


# --------------------------------------------------------------------------- compositing


def alpha_over(rgba: np.ndarray, backdrop: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 BGR: the render ``rgba`` (H, W, 4) BGRA uint8, straight alpha, as
    Blender writes PNGs) over ``backdrop`` (H, W, 3)."""
    a = rgba[..., 3:4].astype(np.float32) * (1.0 / 255.0)
    out = rgba[..., :3].astype(np.float32) * a + backdrop.astype(np.float32) * (1.0 - a)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def sensor_noise(img: np.ndarray, sigma: float, seed: int, frame: int) -> np.ndarray:
    """``img`` (H, W, 3) uint8 plus Gaussian noise of ``sigma`` grey levels, independent per
    pixel and channel, rounded and clipped to uint8. Seeded by (seed, frame): the same
    frame of the same spec always gets the same noise, each frame its own."""
    if sigma <= 0:
        return img
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(frame), 0x5E45]))
    noise = rng.standard_normal(img.shape, dtype=np.float32) * np.float32(sigma)
    return np.clip(np.rint(img.astype(np.float32) + noise), 0, 255).astype(np.uint8)
