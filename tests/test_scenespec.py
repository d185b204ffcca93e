"""Scene specs: loading, validation errors that name the field, keyframe interpolation,
and the content of the shipped specs (pure Python, no Blender)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from facemanifold.errors import InputError
from facemanifold.geometry import euler_to_rotation, rotation_to_euler
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.scenespec import interpolate_keys, load_spec, loads_spec, smoothstep

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
SHIPPED = sorted(SCENES.glob("*.toml")) + sorted((SCENES / "train").glob("*.toml"))

MINIMAL = """
frames = 10
[[pose]]
frame = 0
yaw = 5
[[pose]]
frame = 9
yaw = -5
"""


def test_all_eight_training_specs_are_shipped():
    assert sorted(p.stem for p in (SCENES / "train").glob("*.toml")) == sorted(EXPRESSIONS)
    assert {"quick.toml", "test.toml"} <= {p.name for p in SCENES.glob("*.toml")}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(SCENES).as_posix())
def test_shipped_spec_loads_and_is_sane(path):
    spec = load_spec(path)
    F = spec.frames
    R, t, eul = spec.head_pose()
    assert R.shape == (F, 3, 3) and t.shape == (F, 3) and eul.shape == (F, 3)
    assert np.all(t[:, 2] > 300)  # in front of the camera
    A = spec.activations()
    assert A.shape == (F, 8) and A.min() >= 0 and A.max() <= 1
    # the face is well inside the image: the head origin projects inside it
    uv = (t[:, :2] / t[:, 2:3]) * spec.camera.f_px + np.array([spec.camera.width, spec.camera.height]) / 2
    assert np.all((uv > 0) & (uv < [spec.camera.width, spec.camera.height]))


def test_tuning_and_test_sequences_differ_and_carry_graded_activations():
    """dev.toml (tuning) is neither test sequence; test_alt and dev play every face
    expression at partial levels (0.2-0.95) on more than a few frames, and slow ramps."""
    specs = {n: load_spec(SCENES / f"{n}.toml") for n in ("dev", "test", "test_alt")}
    A = {n: s.activations() for n, s in specs.items()}
    assert not np.array_equal(A["dev"][:330], A["test"]) and not np.array_equal(
        A["dev"][:330], A["test_alt"][:330])
    assert not np.allclose(specs["dev"].euler_deg()[:330], specs["test"].euler_deg())
    for n in ("dev", "test_alt"):
        for k, e in enumerate(EXPRESSIONS[:6]):  # the face expressions and eyes_close
            partial = (A[n][:, k] >= 0.2) & (A[n][:, k] < 0.95)
            assert partial.sum() >= 15, (n, e)
    # test_alt's graded part ramps slower than test.toml's events
    slope = lambda a: np.abs(np.diff(a, axis=0)).max(axis=0)[:5]  # the face expressions
    assert slope(A["test_alt"][330:]).max() < 0.13 < 0.18 < slope(A["test"]).min()
    # the first 330 frames of test_alt are the events they always were
    assert specs["test_alt"].frames > 330


@pytest.mark.parametrize("expr", EXPRESSIONS)
def test_training_spec_is_frontal_neutral_apex_neutral(expr):
    spec = load_spec(SCENES / "train" / f"{expr}.toml")
    assert 35 <= spec.frames <= 50 and (spec.camera.width, spec.camera.height) == (640, 480)
    np.testing.assert_allclose(spec.euler_deg(), 0.0)
    A = spec.activations()
    k = EXPRESSIONS.index(expr)
    assert A[0, k] == 0 and A[-1, k] == 0 and A[:, k].max() == 1.0
    others = np.delete(A, k, axis=1)
    assert np.all(others == 0)
    peak = int(np.argmax(A[:, k]))
    assert np.all(np.diff(A[: peak + 1, k]) >= 0) and np.all(np.diff(A[peak:, k]) <= 1e-12)


def test_test_spec_covers_pose_ranges_expressions_blinks_and_mixes():
    spec = load_spec(SCENES / "test.toml")
    assert spec.frames >= 300 and (spec.camera.width, spec.camera.height) == (640, 480)
    eul = spec.euler_deg()
    yaw, pitch, roll = eul.T
    assert np.abs(yaw).max() <= 30 and np.abs(pitch).max() <= 15 and np.abs(roll).max() <= 10
    assert yaw.max() > 20 and yaw.min() < -20 and np.ptp(pitch) > 15 and np.ptp(roll) > 10
    assert np.ptp(spec.head_translation_mm(), axis=0).min() > 10  # some translation on each axis
    A = spec.activations()
    for k, e in enumerate(EXPRESSIONS):
        assert A[:, k].max() == pytest.approx(1.0), e
    # neutral between expressions: somewhere every activation is 0 after each apex
    assert np.sum(np.all(A == 0, axis=1)) > 30
    bl, br = EXPRESSIONS.index("blink_left"), EXPRESSIONS.index("blink_right")
    for k in (bl, br):  # at least one blink of each eye on its own
        alone = (A[:, k] > 0.9) & (np.delete(A, k, axis=1).max(axis=1) == 0)
        assert alone.any(), EXPRESSIONS[k]
    joy = EXPRESSIONS.index("joy")
    assert np.any((A[:, joy] > 0.9) & (A[:, bl] > 0.9))  # the mixed stretch
    # pose ranges hold between keys too (smoothstep never overshoots)
    fine = interpolate_keys([k.frame for k in spec.pose],
                            [[k.yaw, k.pitch, k.roll] for k in spec.pose],
                            np.linspace(0, spec.frames - 1, 5000))
    assert np.abs(fine).max(axis=0).tolist() <= [30, 15, 10]


def test_euler_round_trip_through_spec_pose():
    spec = load_spec(SCENES / "test.toml")
    R, _, eul = spec.head_pose()
    for f in range(0, spec.frames, 37):
        np.testing.assert_allclose(rotation_to_euler(R[f]), eul[f], atol=1e-9)
        np.testing.assert_allclose(R[f], euler_to_rotation(*eul[f]))


def test_interpolation_hits_keys_exactly_and_is_smooth():
    kf = [0, 10, 25, 40]
    kv = np.array([[0.0, 1.0], [10.0, -2.0], [-5.0, 3.0], [2.0, 2.0]])
    np.testing.assert_array_equal(interpolate_keys(kf, kv, kf), kv)
    f = np.linspace(-5, 45, 5001)
    y = interpolate_keys(kf, kv, f)
    # holds outside the keys
    np.testing.assert_array_equal(y[f <= 0], np.broadcast_to(kv[0], y[f <= 0].shape))
    np.testing.assert_array_equal(y[f >= 40], np.broadcast_to(kv[-1], y[f >= 40].shape))
    # C1: the numerical derivative has no jumps (zero velocity at every key)
    d = np.diff(y, axis=0) / np.diff(f)[:, None]
    assert np.abs(np.diff(d, axis=0)).max() < 0.01
    for k in kf:
        i = np.argmin(np.abs(f - k))
        assert np.abs(d[i]).max() < 0.02
    # stays within each segment's key range
    for a, b in zip(kf[:-1], kf[1:]):
        seg = y[(f >= a) & (f <= b)]
        lo = np.minimum(kv[kf.index(a)], kv[kf.index(b)])
        hi = np.maximum(kv[kf.index(a)], kv[kf.index(b)])
        assert np.all(seg >= lo - 1e-12) and np.all(seg <= hi + 1e-12)
    assert smoothstep(0.5) == 0.5 and smoothstep(-1) == 0 and smoothstep(2) == 1


def test_single_key_and_no_keys_hold():
    spec = loads_spec("frames = 4\n[[pose]]\nframe = 2\nyaw = 7\n[[expressions]]\nframe = 1\njoy = 0.5\n")
    np.testing.assert_allclose(spec.euler_deg()[:, 0], 7.0)
    np.testing.assert_allclose(spec.activations()[:, EXPRESSIONS.index("joy")], 0.5)
    bare = loads_spec("frames = 3\n")
    np.testing.assert_allclose(bare.head_pose()[0], np.stack([euler_to_rotation(0, 0, 0)] * 3))
    assert bare.occluder_positions_mm() is None and len(bare.lights) == 2


def test_defaults_and_camera_intrinsics():
    spec = loads_spec(MINIMAL)
    assert (spec.camera.width, spec.camera.height) == (640, 480) and spec.quality == "preview"
    K = spec.camera.K()
    assert K[0, 0] == pytest.approx(50 / 36 * 640) and K[0, 2] == 319.5 and K[1, 2] == 239.5
    px = loads_spec(MINIMAL + "[camera]\nfocal_px = 800\nresolution = [320, 240]\n")
    assert px.camera.K()[0, 0] == 800 and px.camera.lens_mm == pytest.approx(800 * 36 / 320)
    assert spec.with_quality("eval").quality == "eval" and spec.samples is None
    assert loads_spec("samples = 16\n" + MINIMAL).samples == 16
    with pytest.raises(InputError, match="samples: must be >= 1"):
        loads_spec("samples = 0\n" + MINIMAL)
    with pytest.raises(InputError, match="quality: must be one of"):
        spec.with_quality("draft")


def test_seed_determines_light_jitter():
    a = loads_spec("seed = 3\n" + MINIMAL + "[lighting]\njitter = 0.2\n")
    b = loads_spec("seed = 3\n" + MINIMAL + "[lighting]\njitter = 0.2\n")
    c = loads_spec("seed = 4\n" + MINIMAL + "[lighting]\njitter = 0.2\n")
    assert a.light_jitter() == b.light_jitter() != c.light_jitter()
    assert all(abs(j["power_scale"] - 1) <= 0.2 for j in a.light_jitter())


def test_occluder_interpolates_between_positions():
    spec = loads_spec(MINIMAL + """
[occluder]
shape = "box"
size_mm = [80, 100, 30]
[[occluder.keys]]
frame = 2
position_mm = [-100, 0, 500]
[[occluder.keys]]
frame = 8
position_mm = [100, 0, 500]
""")
    P = spec.occluder_positions_mm()
    assert P.shape == (10, 3) and P[0, 0] == -100 and P[5, 0] == pytest.approx(0, abs=40)
    assert P[9, 0] == 100 and spec.occluder.shape == "box"


BAD = [
    ("frames = 0\n", "frames"),
    ("fps = 25\n", "frames: required"),
    ("frames = 5\n[camera]\nfocal_mm = -3\n", "camera.focal_mm: must be > 0"),
    ("frames = 5\n[camera]\nfocal_mm = 50\nfocal_px = 900\n", "camera.focal_px"),
    ("frames = 5\n[camera]\nresolution = [640]\n", "camera.resolution"),
    ("frames = 5\n[camera]\nresolution = [640.5, 480]\n", "camera.resolution"),
    ("frames = 5\n[camera]\nlens = 50\n", "camera.lens: unknown key"),
    ("frames = 5\ncolour = 1\n", "colour: unknown key"),
    ("frames = 5\nquality = \"ultra\"\n", "quality: must be one of"),
    ("frames = 5\n[[pose]]\nframe = 0\nyaw = \"left\"\n", "pose[0].yaw: must be a finite number"),
    ("frames = 5\n[[pose]]\nframe = 0\nyaw = 120\n", "pose[0].yaw: must be <= 90"),
    ("frames = 5\n[[pose]]\nframe = 0\nheading = 3\n", "pose[0].heading: unknown key"),
    ("frames = 5\n[[pose]]\nyaw = 3\n", "pose[0].frame: required"),
    ("frames = 5\n[[pose]]\nframe = 3\n[[pose]]\nframe = 2\n", "pose[1].frame: key frames must be strictly increasing"),
    ("frames = 5\n[[pose]]\nframe = 9\n", "pose[0].frame: 9 is past the last frame"),
    ("frames = 5\n[[pose]]\nframe = 0\ntranslation_mm = [0, 0]\n", "pose[0].translation_mm"),
    ("frames = 5\n[[expressions]]\nframe = 0\nsmile = 1\n", "expressions[0].smile: unknown expression id"),
    ("frames = 5\n[[expressions]]\nframe = 0\njoy = 1.5\n", "expressions[0].joy: must be <= 1"),
    ("frames = 5\n[face]\nasset = \"clay\"\n", "face.asset: must be one of"),
    ("frames = 5\n[face]\nasset = \"imported\"\n", "face.mesh: required"),
    ("frames = 5\n[[lights]]\ntype = \"laser\"\n", "lights[0].type"),
    ("frames = 5\n[[lights]]\npower_w = -1\n", "lights[0].power_w: must be >= 0"),
    ("frames = 5\n[occluder]\nshape = \"box\"\n", "occluder.keys: at least one"),
    ("frames = 5\n[occluder]\n[[occluder.keys]]\nframe = 0\n", "occluder.keys[0].position_mm: required"),
    ("frames = 5\n[lighting]\njitter = 2\n", "lighting.jitter: must be <= 0.5"),
    ("frames = 5\ncamera = 3\n", "camera: must be a table"),
    ("frames = 5\n[camera]\ndistance_mm = 10\n", "camera.distance_mm"),
]


@pytest.mark.parametrize("text,message", BAD, ids=[m for _, m in BAD])
def test_bad_spec_names_the_field(text, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        loads_spec(text)


def test_load_spec_file_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("frames = [1,\n")
    with pytest.raises(InputError, match="bad.toml: malformed TOML"):
        load_spec(bad)
    bad.write_text("frames = 3\n[camera]\nfocal_mm = 0\n")
    with pytest.raises(InputError, match=r"bad.toml: camera.focal_mm: must be > 0"):
        load_spec(bad)


def test_imported_face_paths_resolve_and_bad_inputs_are_named(tmp_path):
    import json

    (tmp_path / "face.ply").write_text("ply\n")
    (tmp_path / "lm.json").write_text(json.dumps({"ibug68_vertex_indices": list(range(68))}))
    spec_file = tmp_path / "imp.toml"
    head = 'frames = 2\n[face]\nasset = "imported"\nmesh = "face.ply"\nlandmarks = "lm.json"\n'
    spec_file.write_text(head + "scale_to_mm = 1000.0\n")
    spec = load_spec(spec_file)
    assert spec.face.mesh == tmp_path / "face.ply" and spec.face.texture is None
    assert spec.face.ibug68 == tuple(range(68)) and spec.face.scale_to_mm == 1000.0
    spec_file.write_text(head + 'texture = "skin.png"\n')
    with pytest.raises(InputError, match=r"face.texture: file not found: .*skin.png"):
        load_spec(spec_file)
    spec_file.write_text(head.replace("face.ply", "face.stl"))
    with pytest.raises(InputError, match=r"face.mesh: file not found"):
        load_spec(spec_file)
    (tmp_path / "face.stl").write_text("solid\n")
    with pytest.raises(InputError, match=r"face.mesh: face.stl must be an .obj or .ply"):
        load_spec(spec_file)
    for doc, msg in [({}, "exactly one of"), ({"ibug68_vertex_indices": [1, 2]}, "68 non-negative"),
                     ({"ibug68_points": [[0, 0]] * 68}, "68 finite"), ("[", "not readable JSON")]:
        (tmp_path / "lm.json").write_text(doc if isinstance(doc, str) else json.dumps(doc))
        spec_file.write_text(head)
        with pytest.raises(InputError, match=f"face.landmarks: .*{msg}"):
            load_spec(spec_file)
    (tmp_path / "lm.json").write_text(json.dumps({"ibug68_points": [[1.0, 2.0, 3.0]] * 68}))
    assert load_spec(spec_file).face.ibug68[0] == (1.0, 2.0, 3.0)
