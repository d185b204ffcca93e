"""Scene-spec appearance and camera settings (pure Python): lighting rigs, backgrounds,
camera bounds, [video], and field-named errors for each."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import InputError
from facemanifold.scenespec import (
    DEFAULT_LIGHTS,
    LIGHTING_RIGS,
    load_spec,
    loads_spec,
    rig_lights,
)

MINIMAL = "frames = 5\n"


def test_no_lighting_is_the_default_rig_and_todays_lights():
    spec = loads_spec(MINIMAL)
    assert spec.lighting.rig == "default" and spec.lights == DEFAULT_LIGHTS
    assert [ls.position_mm for ls in DEFAULT_LIGHTS] == [(350.0, -250.0, 50.0), (-400.0, -100.0, 100.0)]
    assert [(ls.power_w, ls.size_mm) for ls in DEFAULT_LIGHTS] == [(20.0, 400.0), (8.0, 500.0)]
    assert loads_spec(MINIMAL + '[lighting]\nrig = "default"\n').lights == DEFAULT_LIGHTS
    assert not spec.background.composited and spec.video.crf == 17
    assert spec.video.noise_sigma == 0 and spec.video.motion_blur == 0


@pytest.mark.parametrize("rig", LIGHTING_RIGS)
def test_every_rig_places_its_lights_around_the_head(rig):
    near = loads_spec(MINIMAL + f'[lighting]\nrig = "{rig}"\n')
    far = loads_spec(MINIMAL + f'[lighting]\nrig = "{rig}"\n[camera]\ndistance_mm = 1200\n')
    assert near.lighting.rig == rig and len(near.lights) >= 1
    for a, b in zip(near.lights, far.lights):  # the rig follows the head
        np.testing.assert_allclose(np.subtract(b.position_mm, a.position_mm), [0, 0, 550])
        assert a.power_w > 0 and max(a.color) == pytest.approx(1.0)
    assert near.lights == rig_lights(rig, 650.0)


def test_rig_characters():
    lights = {r: rig_lights(r, 650.0) for r in LIGHTING_RIGS}
    side = lights["side"]
    assert len(side) == 1 and side[0].type == "point" and side[0].size_mm <= 10  # one hard light
    head_to_light = np.subtract(side[0].position_mm, (0, 0, 650))
    assert abs(head_to_light[0]) > 4 * abs(head_to_light[2])  # from the side, not the front
    assert len(lights["studio"]) == 3
    assert any(ls.position_mm[2] > 650 for ls in lights["studio"])  # a rim light behind the head
    over = max(lights["overhead"], key=lambda ls: ls.power_w)
    assert over.position_mm[1] < -500  # above (camera y is down)
    assert lights["warm"][0].color[0] > lights["warm"][0].color[2]
    assert lights["cool"][0].color[2] > lights["cool"][0].color[0]
    for a, d in zip(lights["default"], lights["dim"]):
        assert d.power_w == a.power_w / 4 and d.position_mm == a.position_mm
    # warm/cool keep the brightness: power x colour luminance = the default's power
    luma = np.array([0.2126729, 0.7151522, 0.0721750])
    for rig in ("warm", "cool"):
        for a, w in zip(lights["default"], lights[rig]):
            assert w.power_w * (np.array(w.color) @ luma) == pytest.approx(a.power_w, rel=1e-9)


def test_rig_combines_with_jitter_and_explicit_lights_still_work():
    spec = loads_spec("seed = 2\n" + MINIMAL + '[lighting]\nrig = "studio"\njitter = 0.2\n')
    assert len(spec.light_jitter()) == 3
    own = loads_spec(MINIMAL + '[[lights]]\ntype = "point"\nposition_mm = [0, 0, 0]\n[lighting]\njitter = 0.1\n')
    assert own.lighting.rig is None and len(own.lights) == 1 and own.lights[0].type == "point"


@pytest.mark.parametrize("text, match", [
    ('[lighting]\nrig = "disco"\n', "lighting.rig: must be one of"),
    ('[lighting]\nrig = "side"\n[[lights]]\ntype = "point"\n',
     "lighting.rig: give either a lighting rig or \\[\\[lights\\]\\], not both"),
    ("[lighting]\nrig = 3\n", "lighting.rig: must be a string"),
    ("[lighting]\nglow = 1\n", "lighting.glow: unknown key"),
])
def test_lighting_errors(text, match):
    with pytest.raises(InputError, match=match):
        loads_spec(MINIMAL + text)


def test_background_kinds(tmp_path):
    solid = loads_spec(MINIMAL + '[background]\nkind = "solid"\ncolor = [0.2, 0.4, 0.6]\n')
    assert solid.background.composited
    np.testing.assert_array_equal(solid.background.backdrop(320, 240)[5, 5], [153, 102, 51])
    assert loads_spec(MINIMAL + '[background]\nkind = "solid"\n').background.backdrop(320, 240) is None
    grad = loads_spec(MINIMAL + '[background]\nkind = "gradient"\ncolors = [[0, 0, 0], [1, 1, 1]]\n'
                      "angle_deg = 90\nblur_px = 1\n").background
    img = grad.backdrop(320, 240)
    assert img.shape == (240, 320, 3) and img[120, 0, 0] < img[120, -1, 0]
    tex = loads_spec(MINIMAL + '[background]\nkind = "texture"\ntexture_seed = 9\n').background
    assert tex.texture_seed == 9 and tex.backdrop(320, 240).shape == (240, 320, 3)
    import cv2

    cv2.imwrite(str(tmp_path / "room.jpg"), np.full((30, 40, 3), 77, np.uint8))
    (tmp_path / "s.toml").write_text(MINIMAL + '[background]\nkind = "texture"\nimage = "room.jpg"\n')
    spec = load_spec(tmp_path / "s.toml")  # the path is relative to the spec
    assert spec.background.image == tmp_path / "room.jpg"
    assert np.abs(spec.background.backdrop(320, 240).astype(int) - 77).max() <= 2


@pytest.mark.parametrize("text, match", [
    ('kind = "plasma"\n', "background.kind: must be one of"),
    ('kind = "gradient"\n', "background.colors: required for a gradient"),
    ('kind = "gradient"\ncolors = [[0, 0, 0]]\n', "background.colors: must be two sRGB colours"),
    ('kind = "gradient"\ncolors = [[0, 0, 0], [2, 0, 0]]\n', r"background.colors\[1\]: must be an sRGB"),
    ('kind = "solid"\ncolor = [0.5, 0.5]\n', "background.color: must be an sRGB colour"),
    ('kind = "solid"\ncolors = [[0, 0, 0], [1, 1, 1]]\n', "background.colors: not a key of a 'solid'"),
    ('kind = "texture"\n', "background.texture_seed: a texture background needs exactly one"),
    ('kind = "texture"\ntexture_seed = 1\nimage = "x.png"\n', "needs exactly one"),
    ('kind = "texture"\ntexture_seed = -1\n', "background.texture_seed: must be >= 0"),
    ('kind = "texture"\nimage = "nowhere.png"\n', "background.image: file not found"),
    ('kind = "texture"\ntexture_seed = 1\nblur_px = -2\n', "background.blur_px: must be >= 0"),
    ('kind = "gradient"\ncolors = [[0, 0, 0], [1, 1, 1]]\nangle = 3\n', "background.angle: not a key"),
])
def test_background_errors(text, match):
    with pytest.raises(InputError, match=match):
        loads_spec(MINIMAL + "[background]\n" + text)


def test_background_image_must_be_an_image_file(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "s.toml").write_text(MINIMAL + '[background]\nkind = "texture"\nimage = "notes.txt"\n')
    with pytest.raises(InputError, match="background.image: notes.txt is not a PNG"):
        load_spec(tmp_path / "s.toml")


@pytest.mark.parametrize("res", [(320, 240), (640, 480), (1280, 720), (1920, 1080), (1080, 1080)])
def test_camera_resolutions_in_range(res):
    spec = loads_spec(MINIMAL + f"[camera]\nresolution = [{res[0]}, {res[1]}]\n")
    assert (spec.camera.width, spec.camera.height) == res
    K = spec.camera.K()
    assert K[0, 2] == (res[0] - 1) / 2 and K[1, 2] == (res[1] - 1) / 2


@pytest.mark.parametrize("res, match", [
    ((160, 120), "camera.resolution: must lie between 320x240 and 1920x1080, got 160x120"),
    ((3840, 2160), "must lie between 320x240 and 1920x1080, got 3840x2160"),
    ((1920, 1200), "got 1920x1200"),
    ((321, 240), "camera.resolution: width and height must be even"),
])
def test_camera_resolution_bounds(res, match):
    with pytest.raises(InputError, match=match):
        loads_spec(MINIMAL + f"[camera]\nresolution = [{res[0]}, {res[1]}]\n")


def test_focal_length_and_distance():
    spec = loads_spec(MINIMAL + "[camera]\nfocal_mm = 85\ndistance_mm = 900\n")
    assert spec.camera.f_px == pytest.approx(85 / 36 * 640)
    np.testing.assert_allclose(spec.head_translation_mm()[0], [0, 0, 900])
    with pytest.raises(InputError, match="camera.distance_mm: must be > 0"):
        loads_spec(MINIMAL + "[camera]\ndistance_mm = 0\n")


def test_video_settings():
    spec = loads_spec(MINIMAL + "[video]\nnoise_sigma = 2.5\nmotion_blur = 0.5\ncrf = 23\n")
    assert (spec.video.noise_sigma, spec.video.motion_blur, spec.video.crf) == (2.5, 0.5, 23)
    for text, match in [("crf = 52", "video.crf: must be <= 51"), ("crf = 1.5", "video.crf: must be an integer"),
                        ("noise_sigma = -1", "video.noise_sigma: must be >= 0"),
                        ("motion_blur = 1.5", "video.motion_blur: must be <= 1"),
                        ("shutter = 0.5", "video.shutter: unknown key")]:
        with pytest.raises(InputError, match=match):
            loads_spec(MINIMAL + f"[video]\n{text}\n")


def test_fractional_frames_interpolate_between_the_frames():
    spec = loads_spec("""
frames = 10
[[pose]]
frame = 0
yaw = -10
[[pose]]
frame = 9
yaw = 20
translation_mm = [30, 0, 0]
[[expressions]]
frame = 0
[[expressions]]
frame = 9
joy = 1
""")
    R, t, eul = spec.head_pose()
    R2, t2, eul2 = spec.head_pose([3.0, 4.0])
    np.testing.assert_array_equal(R2, R[3:5])
    np.testing.assert_array_equal(t2, t[3:5])
    np.testing.assert_array_equal(spec.activations([4.0]), spec.activations()[4:5])
    mid = spec.euler_deg([3.5])[0, 0]
    assert eul[3, 0] < mid < eul[4, 0]
