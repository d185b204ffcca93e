"""The face-outline landmarks (iBUG 0-4 and 12-16) on a side turned away from the camera
are the silhouette, as annotators mark them, checked against the rendered pixels: just
outside each such point the frame shows the backdrop, just inside it shows the face. The
side turned towards the camera, and the chin (5-11), keep their fixed vertices."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _render_fixtures import write_spec

from facemanifold.cli import main
from facemanifold.geometry import project
from facemanifold.io.groundtruth import load_groundtruth

pytestmark = pytest.mark.blender

SPEC = """\
frames = 3
seed = 2
quality = "preview"
[face]
identity_seed = 11
[camera]
resolution = [320, 240]
[world]
color = [0.02, 0.02, 0.02]
[[pose]]
frame = 0
yaw = 0
[[pose]]
frame = 1
yaw = 30
[[pose]]
frame = 2
yaw = -30
"""
#: outline points below the ears (the ears stand outside the face's outline above)
BELOW_EARS = (2, 3, 4, 12, 13, 14)
STEP_PX = 3.0


def _patch(img: np.ndarray, xy: np.ndarray) -> float:
    """Median grey of the 3x3 pixels round ``xy`` (preview frames have a few dark specks)."""
    x, y = int(round(xy[0])), int(round(xy[1]))
    return float(np.median(img[y - 1:y + 2, x - 1:x + 2]))


@pytest.fixture(scope="module")
def render(tmp_path_factory):
    root = tmp_path_factory.mktemp("outline")
    out = root / "out"
    assert main(["render", str(write_spec(root, "outline", SPEC)), "--out", str(out),
                 "--frames-png", "--no-progress"]) == 0
    return out


def test_outline_points_lie_on_the_silhouette(render):
    gt = load_groundtruth(render)
    frames = sorted((render / "frames").glob("*.png"))
    assert len(frames) == gt.n_frames == 3
    checked = 0
    for f, png in enumerate(frames):
        img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE).astype(float)
        backdrop = float(np.median(img[:8, :8]))
        R = gt.head_R[f]
        for k in BELOW_EARS:
            if not gt.visible68[f, k]:
                continue
            p = gt.landmarks68_2d[f, k]
            side = 1.0 if k >= 12 else -1.0  # subject's left (+x) for 12-16
            X = gt.landmarks68_3d_camera[f, k]
            if np.dot(R @ np.array([side, 0.0, 0.0]), X) < 0:  # the near side: fixed vertex
                continue
            d = project((X + R @ np.array([side * 10.0, 0, 0]))[None], gt.camera.K)[0] - p
            d /= np.linalg.norm(d)
            out = _patch(img, p + STEP_PX * d)
            inside = _patch(img, p - STEP_PX * d)
            assert abs(out - backdrop) < 12, f"frame {f} point {k}: backdrop {backdrop}, outside {out}"
            assert inside - backdrop > 25, f"frame {f} point {k}: backdrop {backdrop}, inside {inside}"
            checked += 1
    # frontal: both sides are outline; turned: the far side (3 points) of each
    assert checked == len(BELOW_EARS) + 2 * 3


def test_the_outline_moves_over_the_skin_and_the_chin_does_not(render):
    """Turning the head moves the far side's outline points over the surface (their
    head-frame positions change); the chin's fixed vertices keep theirs."""
    gt = load_groundtruth(render)
    H = gt.landmarks68_3d_head
    # a turn moves the outline on both sides (towards the ear on one, round the cheek on
    # the other)
    assert np.linalg.norm(H[1, 2] - H[0, 2]) > 2.0
    assert np.linalg.norm(H[2, 14] - H[0, 14]) > 2.0
    np.testing.assert_allclose(H[1, 5:12], H[0, 5:12], atol=1e-6)
