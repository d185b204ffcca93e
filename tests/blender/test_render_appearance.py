"""Appearance and camera settings in real renders: the ground truth stays exact (rendered
markers on the 68 points) at 1920x1080 under a hard side light over a textured backdrop
and under motion blur; noise, backdrop, codec and the record in render.json are what the
spec asked for; the ground truth does not depend on lighting, background or video settings.
Small frames and few of them: the file stays under a minute."""

from __future__ import annotations

import json

import av
import cv2
import numpy as np
import pytest
from _render_fixtures import marker_centroids, marker_errors, write_spec

from facemanifold.io.groundtruth import load_groundtruth
from facemanifold.render import render_scene
from facemanifold.scenespec import load_spec

#: the 68 points that are fixed skin points (not the outline's 0-4 and 12-16)
SURFACE_POINTS = np.array([not (k <= 4 or 12 <= k <= 16) for k in range(68)])

pytestmark = pytest.mark.blender


@pytest.fixture(autouse=True)
def _blender_home(blender_env):
    return blender_env


def test_markers_at_1920x1080_under_a_side_light_over_a_texture(tmp_path):
    spec = write_spec(tmp_path, "hd", """
        frames = 1
        seed = 4
        [camera]
        resolution = [1920, 1080]
        [lighting]
        rig = "side"
        [background]
        kind = "texture"
        texture_seed = 7
        blur_px = 2.0
        [[pose]]
        frame = 0
        yaw = 25
        pitch = -8
        roll = 5
        translation_mm = [10, -20, 0]
        """)
    res = render_scene(spec, tmp_path / "out", markers=True, frames_png=True, progress=False)
    gt = load_groundtruth(tmp_path / "out")
    assert gt.image_size == (1920, 1080)
    backdrop = load_spec(spec).background.backdrop(1920, 1080)
    cents, _ = marker_centroids(tmp_path / "out" / "frames" / "00000.png", backdrop)
    err = marker_errors(gt.landmarks68_2d[0], cents, min_gap_px=20.0, image_size=gt.image_size)
    assert len(err) >= 45  # markers ~8 px wide here
    assert err.max() < 0.25, f"marker centroid off by {err.max():.3f} px"
    look = res.info["appearance"]
    assert look["camera"]["resolution"] == [1920, 1080]
    assert look["lighting"]["rig"] == "side"
    assert look["background"]["kind"] == "texture" and look["background"]["texture_seed"] == 7


def test_markers_under_motion_blur_at_rest_and_in_motion(tmp_path):
    """A shutter of half a frame centred on each frame: at rest frames (the pose keys) the
    markers sit on the ground truth; in motion their blur streaks are centred on it (a shutter
    opening at the frame would move them by ~1.6 px here)."""
    text = """
        frames = 5
        seed = 2
        [camera]
        resolution = [320, 240]
        focal_mm = 100.0
        [background]
        kind = "gradient"
        colors = [[0.15, 0.15, 0.2], [0.45, 0.4, 0.35]]
        [video]
        motion_blur = 0.5
        [[pose]]
        frame = 0
        yaw = -12
        translation_mm = [0, -45, 0]
        [[pose]]
        frame = 4
        yaw = 0
        pitch = 4
        translation_mm = [8, -45, 0]
        [[expressions]]
        frame = 0
        [[expressions]]
        frame = 4
        surprise = 1
        """
    spec = write_spec(tmp_path, "blur", text)
    res = render_scene(spec, tmp_path / "out", markers=True, frames_png=True, progress=False)
    assert not res.info["border_render"] and res.info["appearance"]["video"]["motion_blur"] == 0.5
    gt = load_groundtruth(tmp_path / "out")
    backdrop = load_spec(spec).background.backdrop(320, 240)
    speed = np.linalg.norm(gt.landmarks68_2d[3] - gt.landmarks68_2d[1], axis=1) / 2
    assert np.median(speed) > 3.0  # px per frame at frame 2: the test can see the shutter
    areas = {}
    for f in range(gt.n_frames):
        cents, area = marker_centroids(tmp_path / "out" / "frames" / f"{f:05d}.png", backdrop)
        areas[f] = np.median(area)
        # streaks of markers closer than 10 px merge
        # the outline points (0-4, 12-16) are no fixed skin point: they step from vertex to
        # vertex of the silhouette over the shutter, so their streaks are not centred
        err = marker_errors(gt.landmarks68_2d[f], cents, min_gap_px=10.0, image_size=gt.image_size,
                            keep=SURFACE_POINTS)
        assert len(err) >= 20
        limit = 0.25 if f in (0, 4) else 0.3
        assert err.max() < limit, f"frame {f}: marker centroid off by {err.max():.3f} px"
    assert areas[2] > 1.2 * areas[0] and areas[2] > 1.2 * areas[4]  # blurred in motion only
    # the keyed motion leaves the ground truth as without blur (float32 keys: < 1e-5 mm)
    render_scene(spec, tmp_path / "gt", gt_only=True, progress=False)
    sharp = write_spec(tmp_path, "sharp", text.replace("motion_blur = 0.5", "motion_blur = 0.0"))
    render_scene(sharp, tmp_path / "sharp", gt_only=True, progress=False)
    a, b = (json.loads((tmp_path / d / "groundtruth.json").read_text()) for d in ("out", "gt"))
    a["scene"]["markers"] = False
    assert a == b  # the blurred render's truth is the blurred gt-only truth, exactly
    g, s = load_groundtruth(tmp_path / "gt"), load_groundtruth(tmp_path / "sharp")
    np.testing.assert_allclose(g.landmarks68_3d_camera, s.landmarks68_3d_camera, atol=2e-5)
    np.testing.assert_allclose(g.landmarks68_2d, s.landmarks68_2d, atol=2e-5)


def test_noise_backdrop_codec_and_record(tmp_path):
    looks = """
        [lighting]
        rig = "warm"
        jitter = 0.05
        [background]
        kind = "gradient"
        colors = [[0.3, 0.35, 0.4], [0.6, 0.55, 0.5]]
        angle_deg = 20
        [video]
        noise_sigma = 3.0
        crf = 23
        """
    base = """
        name = "looks"
        frames = 2
        seed = 6
        [camera]
        resolution = [320, 240]
        [[pose]]
        frame = 1
        yaw = 10
        """
    spec = write_spec(tmp_path, "looks", base + looks)
    res = render_scene(spec, tmp_path / "out", frames_png=True, progress=False)
    backdrop = load_spec(spec).background.backdrop(320, 240)
    frames = [cv2.imread(str(tmp_path / "out" / "frames" / f"{f:05d}.png")) for f in range(2)]
    corner = (slice(0, 50), slice(0, 50))  # backdrop only
    for img in frames:
        d = img[corner].astype(float) - backdrop[corner]
        assert abs(d.mean()) < 0.3 and d.std() == pytest.approx(3.0, rel=0.15)
    assert not np.array_equal(frames[0][corner], frames[1][corner])  # fresh noise per frame
    with av.open(str(tmp_path / "out" / "video.mp4")) as c:
        assert c.streams.video[0].codec_context.name == "h264"
        assert sum(1 for _ in c.decode(video=0)) == 2
    look = res.info["appearance"]
    assert look["video"] == {"codec": "h264", "pix_fmt": "yuv420p", "crf": 23, "preset": "medium",
                             "noise_sigma": 3.0, "motion_blur": 0.0, "motion_blur_position": "center"}
    assert look["lighting"]["rig"] == "warm" and len(look["lighting"]["lights"]) == 2
    key = look["lighting"]["lights"][0]
    assert key["color"][0] == 1.0 and key["color"][2] < 0.3  # tungsten
    assert look["background"]["kind"] == "gradient" and look["background"]["composited"]
    assert res.info["border_render"]
    # the ground truth does not depend on lights, background or video settings
    plain = write_spec(tmp_path, "plain", base)
    render_scene(plain, tmp_path / "plain", gt_only=True, progress=False)
    assert ((tmp_path / "out" / "groundtruth.json").read_bytes()
            == (tmp_path / "plain" / "groundtruth.json").read_bytes())
