"""The built-in rigged face and bring-your-own-face import (scenes/blender/face_*.py)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from facemanifold.landmarks import (
    BROW_LEFT,
    BROW_RIGHT,
    EXPRESSIONS,
    EYE_LEFT,
    EYE_RIGHT,
    IBUG68_INDICES,
    LANDMARK_NAMES,
    MOUTH,
    NOSE,
)

pytestmark = pytest.mark.blender

REGIONS = {"brows": set(BROW_LEFT + BROW_RIGHT), "eye_left": set(EYE_LEFT),
           "eye_right": set(EYE_RIGHT), "nose": set(NOSE), "mouth": set(MOUTH)}
#: regions each expression may move (> 1 mm), and the one it must move most
ALLOWED = {
    "surprise": ("brows", "eye_left", "eye_right", "mouth"),
    "anger": ("brows", "eye_left", "eye_right", "mouth", "nose"),
    "joy": ("mouth", "eye_left", "eye_right", "nose"),
    "disgust": ("brows", "nose", "mouth", "eye_left", "eye_right"),
    "sadness": ("brows", "mouth"),
    "eyes_close": ("eye_left", "eye_right"),
    "blink_left": ("eye_left",),
    "blink_right": ("eye_right",),
}
OWN = {"surprise": "mouth", "anger": "brows", "joy": "mouth", "disgust": "mouth", "sadness": "brows",
       "eyes_close": "eye_left", "blink_left": "eye_left", "blink_right": "eye_right"}
LID_PAIRS = {"right": ((37, 41), (38, 40)), "left": ((43, 47), (44, 46))}  # iBUG upper/lower pairs
K = {i: IBUG68_INDICES.index(i) for i in IBUG68_INDICES}
ZERO = dict.fromkeys(EXPRESSIONS, 0.0)


@pytest.fixture(scope="module")
def bpy_env(tmp_path_factory):
    d = tmp_path_factory.mktemp("blender")
    old = {k: os.environ.get(k) for k in ("XDG_CACHE_HOME", "BLENDER_USER_RESOURCES")}
    os.environ["XDG_CACHE_HOME"] = str(d / "cache")
    os.environ["BLENDER_USER_RESOURCES"] = str(d / "user")
    import bpy

    yield bpy
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _rig_alive(bpy, rig) -> bool:
    """True while every object of ``rig`` still exists and is in the current scene."""
    if rig is None:
        return False
    try:
        names = [ob.name for ob in (rig.root, *rig.objects)]
    except ReferenceError:  # removed (a scene reset, read_homefile, objects.remove)
        return False
    scene_objects = bpy.context.scene.objects
    return all(n in scene_objects and scene_objects[n] == ob
               for n, ob in zip(names, (rig.root, *rig.objects)))


class FaceCache:
    """The built-in face, built once per module and rebuilt (in a fresh empty scene) whenever
    something -- an earlier test, another test module in the same process -- reset the scene
    or removed its objects, so no test ever touches a dead ``StructRNA``."""

    def __init__(self, bpy):
        self.bpy = bpy
        self.rig = None
        self.builds = 0

    def get(self):
        if not _rig_alive(self.bpy, self.rig):
            from scenes.blender.face_builder import build_face

            self.bpy.ops.wm.read_factory_settings(use_empty=True)
            self.rig = build_face()
            self.builds += 1
        return self.rig


@pytest.fixture(scope="module")
def face_cache(bpy_env):
    cache = FaceCache(bpy_env)
    yield cache
    bpy_env.ops.wm.read_factory_settings(use_empty=True)


@pytest.fixture
def face(face_cache):
    """A live built-in face for each test (the module's build while it is intact)."""
    rig = face_cache.get()
    rig.set_activations(ZERO)
    return rig


def _lm(rig, **acts):
    rig.set_activations(ZERO)
    rig.set_activations(acts)
    return rig.landmarks_head_mm()


def _path(rig, control, n=11):
    return np.array([_lm(rig, **{control: a}) for a in np.linspace(0.0, 1.0, n)])


def chord_deviation(path: np.ndarray) -> float:
    """Max distance of a path (n, 3) from the chord between its ends, over the chord length."""
    chord = path[-1] - path[0]
    L = np.linalg.norm(chord)
    u = chord / L
    rel = path - path[0]
    return float(np.linalg.norm(rel - np.outer(rel @ u, u), axis=1).max() / L)


# --------------------------------------------------------------------------- the neutral face


def test_dimensions_landmarks_and_sides(face):
    verts, tris = face.neutral_mesh_head_mm()
    assert verts.ndim == 2 and verts.shape[1] == 3 and 1500 < len(verts) < 8000
    assert tris.shape[1] == 3 and tris.min() >= 0 and tris.max() < len(verts)
    lm68 = verts[face.lm68_vertex_indices]
    chin_to_crown = verts[:, 1].max() - lm68[8, 1]
    assert 180.0 <= chin_to_crown <= 240.0, chin_to_crown
    assert 130.0 <= np.ptp(verts[:, 0]) <= 185.0  # head width, ears included
    assert 170.0 <= np.ptp(verts[verts[:, 1] > -60, 2]) <= 230.0  # glabella/nose to back of head
    idx = face.landmark_vertex_indices
    assert idx.shape == (42,) and len(set(idx.tolist())) == 42
    lm = _lm(face)
    assert np.allclose(lm, verts[idx], atol=1e-3)  # at rest the rig does not move anything
    assert face.root.parent is None and face.skin in face.objects and len(face.objects) >= 3
    for k, name in enumerate(LANDMARK_NAMES):
        if "left" in name:
            assert lm[k, 0] > 5.0, name
        elif "right" in name:
            assert lm[k, 0] < -5.0, name
        else:
            assert abs(lm[k, 0]) < 1e-3, name
    # vertical order and the nose in front
    y = {g: lm[list(REGIONS[g]), 1].mean() for g in REGIONS}
    assert y["brows"] > y["eye_left"] > y["nose"] > y["mouth"]
    assert np.argmax(lm[:, 2]) == LANDMARK_NAMES.index("nose_tip")
    # the head frame origin is between the eyes: eye contours centred on x = +-32, y ~ 0
    for grp, sgn in (("eye_left", 1), ("eye_right", -1)):
        c = lm[list(REGIONS[grp])].mean(axis=0)
        assert abs(c[0] - sgn * 32.0) < 2.5 and abs(c[1]) < 3.0 and 0 < c[2] < 13


def test_neutral_is_symmetric(face):
    lm = _lm(face)
    mirror = {}
    for k, name in enumerate(LANDMARK_NAMES):
        other = name.replace("left", "#").replace("right", "left").replace("#", "right")
        mirror[k] = LANDMARK_NAMES.index(other)
    m = np.array([mirror[k] for k in range(42)])
    assert np.abs(lm[m] * [-1, 1, 1] - lm).max() < 1e-3
    import trimesh

    verts, tris = face.neutral_mesh_head_mm()
    mesh = trimesh.Trimesh(verts, tris, process=False)
    front = verts[(verts[:, 2] > 0) & (verts[:, 1] > -120)]
    _, dist, _ = trimesh.proximity.closest_point(mesh, front * [-1, 1, 1])
    assert np.percentile(dist, 99) < 0.5 and dist.max() < 1.5


def test_build_is_deterministic(face):
    from scenes.blender.face_builder import build_neutral_mesh

    a, b = build_neutral_mesh(), build_neutral_mesh()
    assert np.array_equal(a["verts"], b["verts"]) and np.array_equal(a["faces"], b["faces"])
    v, f = face.neutral_mesh_head_mm()
    assert np.allclose(v, a["verts"], atol=1e-4) and len(f) == len(a["faces"])


YAW_SPEC = """
frames = 7
[camera]
resolution = [320, 240]
[[pose]]
frame = 0
[[pose]]
frame = 1
yaw = 20
[[pose]]
frame = 2
yaw = -20
[[pose]]
frame = 3
yaw = 30
[[pose]]
frame = 4
yaw = -30
[[pose]]
frame = 5
yaw = 40
[[pose]]
frame = 6
yaw = -40
"""


def test_all_landmarks_visible_frontally_and_at_moderate_yaw(bpy_env, tmp_path):
    """The pipeline's own visibility (``facemanifold render --gt-only``): nothing lies more than
    2 mm in front of any landmark at neutral, frontally and at +-20 / +-30 degrees of yaw. The
    inner eye corners (iBUG 39, 42) used to sit 3-5 mm under the lid / nose-side skin."""
    from facemanifold.io.groundtruth import load_groundtruth
    from facemanifold.render import render_scene

    spec = tmp_path / "yaw.toml"
    spec.write_text(YAW_SPEC)
    render_scene(spec, tmp_path / "out", gt_only=True, progress=False)
    gt = load_groundtruth(tmp_path / "out")
    assert np.allclose(gt.euler_deg[:5, 0], [0, 20, -20, 30, -30]) and not gt.activations.any()
    for f in range(5):
        hidden = [LANDMARK_NAMES[k] for k in np.nonzero(~gt.visible[f])[0]]
        assert not hidden, (f"yaw {gt.euler_deg[f, 0]:.0f}", hidden)
    # at large yaw the nose hides the far eye's inner corner, the near one stays in sight
    # (+yaw turns the face to the subject's left: the left eye is the far one)
    li, ri = LANDMARK_NAMES.index("eye_left_inner"), LANDMARK_NAMES.index("eye_right_inner")
    assert not gt.visible[5, li] and gt.visible[5, ri]
    assert not gt.visible[6, ri] and gt.visible[6, li]


def test_face_fixture_survives_a_scene_reset(face_cache, bpy_env):
    """Tests (or other test modules in the same process) that reset the scene or remove
    objects must not leave the shared face dead: the cache rebuilds it."""
    bpy = bpy_env
    rig = face_cache.get()
    lm = _lm(rig)
    builds = face_cache.builds
    bpy.ops.wm.read_homefile(use_empty=True)
    assert not _rig_alive(bpy, rig)
    rig2 = face_cache.get()
    assert rig2 is not rig and face_cache.builds == builds + 1
    assert np.allclose(_lm(rig2), lm, atol=1e-4)
    bpy.data.objects.remove(rig2.root)  # one object gone is enough
    rig3 = face_cache.get()
    assert rig3 is not rig2 and face_cache.builds == builds + 2
    assert np.linalg.norm(_lm(rig3, joy=1.0) - lm, axis=1).max() > 3.0
    assert face_cache.get() is rig3  # an intact build is reused


def test_seed_varies_only_the_skin_texture(face, bpy_env):
    bpy = bpy_env
    from scenes.blender import face_materials as fmat
    from scenes.blender.face_builder import build_face

    assert fmat.texture_offset_mm(None) is None
    assert fmat.texture_offset_mm(3) == fmat.texture_offset_mm(3) != fmat.texture_offset_mm(4)
    # the default build reads the noise straight from rest_mm: today's texture
    nodes = face.skin.data.materials[0].node_tree.nodes
    assert "seed_offset" not in nodes
    seeded = build_face(name="seeded", seed=3)
    try:
        nt = seeded.skin.data.materials[0].node_tree
        off = nt.nodes["seed_offset"]
        assert tuple(off.inputs[1].default_value) == pytest.approx(fmat.texture_offset_mm(3))
        noise_in = [lk.from_node for lk in nt.links if lk.to_node.type in ("TEX_NOISE", "TEX_VORONOI")
                    and lk.to_socket.name == "Vector"]
        assert noise_in and all(n.type != "ATTRIBUTE" for n in noise_in)  # all shifted
        assert len(nt.nodes) == len(nodes) + 1
        v0, f0 = face.neutral_mesh_head_mm()
        v1, f1 = seeded.neutral_mesh_head_mm()
        assert np.array_equal(f0, f1) and np.allclose(v0, v1, atol=1e-6)
        assert np.array_equal(seeded.landmark_vertex_indices, face.landmark_vertex_indices)
        for k in ("mask_lip", "mask_brow", "mask_hair"):
            a = np.empty(len(v0), np.float32)
            b = np.empty(len(v0), np.float32)
            face.skin.data.attributes[k].data.foreach_get("value", a)
            seeded.skin.data.attributes[k].data.foreach_get("value", b)
            assert np.array_equal(a, b), k
    finally:
        _remove_rig(bpy, seeded)
    assert _rig_alive(bpy, face)


# --------------------------------------------------------------------------- expressions


@pytest.mark.parametrize("expr", EXPRESSIONS)
def test_expression_moves_its_region_on_a_curved_path(face, expr):
    path = _path(face, expr)
    disp = np.linalg.norm(path[-1] - path[0], axis=1)
    allowed = set().union(*(REGIONS[g] for g in ALLOWED[expr]))
    strays = [LANDMARK_NAMES[k] for k in np.nonzero(disp > 1.0)[0] if k not in allowed]
    assert not strays, f"{expr} moves {strays}"
    own = list(REGIONS[OWN[expr]])
    assert disp[own].max() > 3.0, disp[own].max()
    k = int(np.argmax(disp))
    assert k in allowed
    dev = chord_deviation(path[:, k])
    assert dev >= 0.10, f"{expr}: {LANDMARK_NAMES[k]} path deviates {dev:.3f} of its chord"
    # it comes back
    assert np.abs(_lm(face) - path[0]).max() < 1e-4


@pytest.mark.parametrize("control,eyes", [("eyes_close", ("left", "right")), ("blink_left", ("left",)),
                                          ("blink_right", ("right",))])
def test_lids_meet_and_slide_over_the_eyeball(face, control, eyes):
    lm0 = _lm(face)
    lm = _lm(face, **{control: 1.0})
    for side in ("left", "right"):
        for a, b in LID_PAIRS[side]:
            gap = np.linalg.norm(lm[K[a]] - lm[K[b]])
            gap0 = np.linalg.norm(lm0[K[a]] - lm0[K[b]])
            if side in eyes:
                assert gap < 1.0 and gap0 > 6.0, (side, a, b, gap, gap0)
            else:
                assert abs(gap - gap0) < 0.05
    # every skin vertex near an eyeball stays outside it, all along the closure
    r_eye = face.eye_radius_mm
    for a in np.linspace(0.0, 1.0, 6):
        face.set_activations(ZERO)
        face.set_activations({control: a})
        V = face.skin_vertices_head_mm()
        for sx in (32.0, -32.0):
            d = np.linalg.norm(V - [sx, 0.0, 0.0], axis=1)
            assert d[d < 20.0].min() > r_eye + 0.3


def test_mixed_controls_compose(face):
    n = _lm(face)
    joy = _lm(face, joy=0.8) - n
    blink = _lm(face, blink_left=1.0) - n
    both = _lm(face, joy=0.8, blink_left=1.0) - n
    mouth, upper_left = list(REGIONS["mouth"]), [K[43], K[44]]
    assert np.abs(both[mouth] - joy[mouth]).max() < 0.3
    assert np.abs(both[upper_left] - blink[upper_left]).max() < 0.5
    assert np.linalg.norm(both[mouth], axis=1).max() > 3 and np.linalg.norm(both[upper_left], axis=1).min() > 3
    # other controls keep their value when one is set
    face.set_activations({"joy": 0.3})
    face.set_activations({"anger": 0.2})
    assert face.root["joy"] == pytest.approx(0.3) and face.root["anger"] == pytest.approx(0.2)
    face.set_activations(ZERO)


def test_keyframed_controls_animate_through_drivers(face, bpy_env):
    bpy = bpy_env
    scene = bpy.context.scene
    assert not any(len(getattr(bpy.app.handlers, h)) for h in ("frame_change_pre", "frame_change_post",
                                                                  "depsgraph_update_pre"))
    ad = face.root.animation_data
    assert ad is not None and len(ad.drivers) > 20
    for k in EXPRESSIONS:  # the controls are float props in [0, 1]
        ui = face.root.id_properties_ui(k).as_dict()
        assert ui["min"] == 0.0 and ui["max"] == 1.0
    apex = _lm(face, joy=1.0, blink_right=1.0)
    neutral = _lm(face)
    face.insert_keyframes(1, {"joy": 0.0, "blink_right": 0.0})
    face.insert_keyframes(21, {"joy": 1.0, "blink_right": 1.0})
    try:
        scene.frame_set(21)
        assert np.abs(face.landmarks_head_mm() - apex).max() < 1e-3
        scene.frame_set(11)
        mid = face.landmarks_head_mm()
        c = LANDMARK_NAMES.index("mouth_left_corner")
        assert 0.5 < np.linalg.norm(mid[c] - neutral[c]) < np.linalg.norm(apex[c] - neutral[c]) - 0.5
        scene.frame_set(1)
        assert np.abs(face.landmarks_head_mm() - neutral).max() < 1e-3
    finally:
        face.root.animation_data.action = None
        face.set_activations(ZERO)
        scene.frame_set(1)


def test_bad_controls_raise(face):
    with pytest.raises(ValueError, match="smile"):
        face.set_activations({"smile": 0.5})
    with pytest.raises(ValueError, match="joy"):
        face.set_activations({"joy": 1.5})
    with pytest.raises(ValueError, match="anger"):
        face.set_activations({"anger": -0.1})
    with pytest.raises(ValueError, match="sadness"):
        face.insert_keyframes(3, {"sadness": float("nan")})
    with pytest.raises(ValueError, match="blink_up"):
        face.insert_keyframes(3, {"blink_up": 1.0})


# --------------------------------------------------------------------------- bring your own face


def _export_obj(face, path, with_uv=False):
    verts, tris = face.neutral_mesh_head_mm()
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts / 1000.0]  # metres
    if with_uv:
        uv = (verts[:, :2] - verts[:, :2].min(0)) / np.ptp(verts[:, :2], axis=0)
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in tris]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tris]
    path.write_text("\n".join(lines) + "\n")
    return verts[face.lm68_vertex_indices] / 1000.0


def _remove_rig(bpy, rig):
    """Delete an imported rig's objects (the built-in face stays for the other tests)."""
    for ob in [*rig.objects, rig.root]:
        bpy.data.objects.remove(ob)


@pytest.fixture(scope="module")
def exported(face_cache, tmp_path_factory):
    face = face_cache.get()
    d = tmp_path_factory.mktemp("byof")
    lm68_m = _export_obj(face, d / "head.obj")
    _export_obj(face, d / "head_uv.obj", with_uv=True)
    return d, lm68_m, face.lm68_vertex_indices.copy()


def test_import_gets_a_working_rig(bpy_env, exported):
    bpy = bpy_env
    d, lm68_m, _ = exported
    from scenes.blender.face_import import import_face

    # the file is offset (its origin is not between the eyes): the rig finds the eye centres
    obj = d / "head_offset.obj"
    offset = np.array([0.004, 0.030, -0.010])
    txt = (d / "head.obj").read_text().splitlines()
    out = []
    for line in txt:
        if line.startswith("v "):
            p = np.array(line.split()[1:], float) + offset
            line = "v " + " ".join(f"{c:.6f}" for c in p)
        out.append(line)
    obj.write_text("\n".join(out) + "\n")
    rig = import_face(obj, landmarks68=lm68_m + offset, scale_to_mm=1000.0)
    try:
        assert np.allclose(rig.origin_offset_mm, offset * 1000.0, atol=1.5)
        lm0 = _lm(rig)
        assert np.abs(lm0[:, 0][K[45]] + lm0[:, 0][K[36]]) < 1.0  # origin between the eyes
        for expr in ("joy", "surprise", "blink_left", "anger"):
            path = _path(rig, expr)
            disp = np.linalg.norm(path[-1] - path[0], axis=1)
            k = int(np.argmax(disp))
            allowed = set().union(*(REGIONS[g] for g in ALLOWED[expr]))
            assert disp.max() > 3.0 and k in allowed, expr
            assert not [i for i in np.nonzero(disp > 1.0)[0] if i not in allowed], expr
            assert chord_deviation(path[:, k]) >= 0.10, expr
        lm = _lm(rig, blink_left=1.0)
        for a, b in LID_PAIRS["left"]:
            assert np.linalg.norm(lm[K[a]] - lm[K[b]]) < 1.0
        for a, b in LID_PAIRS["right"]:
            assert np.linalg.norm(lm[K[a]] - lm[K[b]]) > 6.0
    finally:
        _remove_rig(bpy, rig)


def test_import_with_texture_and_vertex_indices(bpy_env, exported, tmp_path):
    bpy = bpy_env
    d, _, idx68 = exported
    import cv2

    tex = tmp_path / "skin.png"
    cv2.imwrite(str(tex), np.full((64, 64, 3), (120, 150, 200), np.uint8))
    from scenes.blender.face_import import import_face

    rig = import_face(d / "head_uv.obj", texture_path=tex, landmarks68=idx68, scale_to_mm=1000.0,
                      add_eyes=False)
    try:
        assert np.array_equal(rig.landmark_vertex_indices, idx68[list(IBUG68_INDICES)])
        nodes = rig.skin.data.materials[0].node_tree.nodes
        assert any(n.type == "TEX_IMAGE" and n.image is not None for n in nodes)
        n0 = _lm(rig)
        moved = _lm(rig, sadness=1.0) - n0
        assert np.linalg.norm(moved[list(REGIONS["brows"])], axis=1).max() > 3.0
    finally:
        _remove_rig(bpy, rig)


def test_import_ply_with_vertex_indices(bpy_env, face, exported, tmp_path):
    bpy = bpy_env
    _, _, idx68 = exported
    from scenes.blender.face_import import import_face

    v, f = face.neutral_mesh_head_mm()
    ply = tmp_path / "head.ply"
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    ply.write_text(head + "".join(f"{a:.5f} {b:.5f} {c:.5f}\n" for a, b, c in v)
                   + "".join(f"3 {a} {b} {c}\n" for a, b, c in f))
    rig = import_face(ply, landmarks68=idx68, scale_to_mm=1.0)
    try:
        v2, f2 = rig.neutral_mesh_head_mm()
        assert len(v2) == len(v) and len(f2) == len(f)
        # same shape up to the head-frame origin (fitted eye centres vs the built-in ones)
        d = (v2 - v)[idx68]
        assert np.abs(d - d.mean(axis=0)).max() < 1e-3 and np.linalg.norm(d.mean(axis=0)) < 2.0
        n0 = _lm(rig)
        lm = _lm(rig, eyes_close=1.0)
        for side in ("left", "right"):
            for a, b in LID_PAIRS[side]:
                assert np.linalg.norm(lm[K[a]] - lm[K[b]]) < 1.0
        assert np.linalg.norm(_lm(rig, joy=1.0) - n0, axis=1)[list(REGIONS["mouth"])].max() > 5.0
    finally:
        _remove_rig(bpy, rig)


def test_import_bad_inputs(bpy_env, exported, tmp_path):
    d, lm68_m, _ = exported
    from scenes.blender.face_import import import_face

    with pytest.raises(FileNotFoundError, match="nope.obj"):
        import_face(tmp_path / "nope.obj", landmarks68=lm68_m)
    with pytest.raises(FileNotFoundError, match="missing.png"):
        import_face(d / "head.obj", texture_path=tmp_path / "missing.png", landmarks68=lm68_m)
    with pytest.raises(ValueError, match="landmarks68.*67"):
        import_face(d / "head.obj", landmarks68=lm68_m[:67])
    with pytest.raises(ValueError, match="landmarks68"):
        import_face(d / "head.obj", landmarks68=None)
    bad = tmp_path / "head.stl"
    bad.write_text("solid x\nendsolid x\n")
    with pytest.raises(ValueError, match="head.stl"):
        import_face(bad, landmarks68=lm68_m)
    with pytest.raises(ValueError, match="scale_to_mm"):
        import_face(d / "head.obj", landmarks68=lm68_m, scale_to_mm=0.0)


# --------------------------------------------------------------------------- it renders as a face


def test_tiny_render_has_dark_pupils_red_lips_dark_brows(face, bpy_env, tmp_path):
    bpy = bpy_env
    import cv2
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from scenes.blender.face_rig import local_m_from_head_mm

    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 4
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = 320, 240
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    world = bpy.data.worlds.new("test_world")
    if world.node_tree is None:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 1.0
    scene.world = world
    cam = bpy.data.objects.new("test_cam", bpy.data.cameras.new("test_cam"))
    cam.data.lens = 50.0
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = (0.0, -0.30, -0.03)  # in front of the face (it looks down -Y)
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    light = bpy.data.objects.new("test_light", bpy.data.lights.new("test_light", "AREA"))
    light.data.energy = 10.0
    light.data.size = 0.3
    light.location = (0.25, -0.5, 0.25)  # off-axis: no corneal highlight on the pupil
    light.rotation_euler = (np.radians(60), 0.0, np.radians(27))
    scene.collection.objects.link(light)
    try:
        face.set_activations(ZERO)
        scene.render.filepath = str(tmp_path / "face.png")
        bpy.ops.render.render(write_still=True)
        im = cv2.imread(str(tmp_path / "face.png"))[:, :, ::-1].astype(float) / 255.0  # RGB
        def px(p_mm):
            w = local_m_from_head_mm(np.asarray(p_mm, float)[None])[0]
            c = world_to_camera_view(scene, cam, Vector(w.tolist()))
            v, u = int(round((1 - c.y) * 240 - 0.5)), int(round(c.x * 320 - 0.5))
            return np.median(im[v - 1:v + 2, u - 1:u + 2].reshape(-1, 3), axis=0)

        lm = face.landmarks_head_mm()
        L = {n: lm[k] for k, n in enumerate(LANDMARK_NAMES)}
        pupil = px([32.0, 0.0, 12.2])
        skin = px(0.5 * (L["eye_left_lower_outer"] + L["mouth_left_corner"]))  # cheek
        lip = px(0.5 * (L["lip_lower_mid"] + 0.5 * (L["mouth_left_corner"] + L["lip_lower_mid"])))
        brow = px(L["brow_left_mid"] + [0.0, 0.5, 0.0])
        forehead = px(L["brow_left_mid"] + [0.0, 18.0, 0.0])
        lum = lambda c: float(c @ [0.3, 0.6, 0.1])
        assert lum(pupil) < 0.5 * lum(skin), (pupil, skin)
        assert lip[0] / lip[1] > 1.15 * skin[0] / skin[1], (lip, skin)
        assert lum(brow) < 0.75 * lum(forehead), (brow, forehead)
    finally:
        for ob in (cam, light):
            bpy.data.objects.remove(ob)


class _TinyScene:
    """A camera in front of the face and an area light, Cycles at 160x120 (removed on exit)."""

    def __init__(self, bpy, samples=4):
        self.bpy, self.samples = bpy, samples

    def __enter__(self):
        bpy = self.bpy
        scene = bpy.context.scene
        scene.render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.samples = self.samples
        scene.cycles.use_denoising = False
        scene.cycles.seed = 0
        scene.render.resolution_x, scene.render.resolution_y = 160, 120
        scene.render.resolution_percentage = 100
        self.cam = bpy.data.objects.new("tiny_cam", bpy.data.cameras.new("tiny_cam"))
        self.cam.data.lens = 50.0
        scene.collection.objects.link(self.cam)
        scene.camera = self.cam
        self.cam.location = (0.0, -0.36, 0.0)  # whole face: hair, brows, lips in view
        self.cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
        self.light = bpy.data.objects.new("tiny_light", bpy.data.lights.new("tiny_light", "AREA"))
        self.light.data.energy = 10.0
        self.light.data.size = 0.3
        self.light.location = (0.25, -0.5, 0.25)
        self.light.rotation_euler = (np.radians(60), 0.0, np.radians(27))
        scene.collection.objects.link(self.light)
        return self

    def render(self, path):
        import cv2

        self.bpy.context.scene.render.filepath = str(path)
        self.bpy.ops.render.render(write_still=True)
        return cv2.imread(str(path)).astype(float)

    def __exit__(self, *exc):
        for ob in (self.cam, self.light):
            self.bpy.data.objects.remove(ob)


def test_skin_fast_paths_render_bit_identical(face, bpy_env, tmp_path):
    """The plain-skin and hair-only BSDFs (Mix Shader zones) give exactly the full graph's image."""
    bpy = bpy_env
    nt = face.skin.data.materials[0].node_tree
    out = next(n for n in nt.nodes if n.type == "OUTPUT_MATERIAL")
    zone_mix = nt.nodes["skin_zone"]
    full = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED"
                and n.name not in ("skin_plain", "skin_hair"))
    face.set_activations(ZERO)
    with _TinyScene(bpy) as ts:
        fast = ts.render(tmp_path / "fast.png")
        nt.links.new(full.outputs["BSDF"], out.inputs["Surface"])
        try:
            reference = ts.render(tmp_path / "full.png")
        finally:
            nt.links.new(zone_mix.outputs["Shader"], out.inputs["Surface"])
    assert reference.mean() > 5
    np.testing.assert_array_equal(fast, reference)


def test_set_skin_bump_modes(face, bpy_env, tmp_path):
    bpy = bpy_env
    from scenes.blender.face_materials import set_skin_bump

    mat = face.skin.data.materials[0]

    def normals(m):
        return {n.name: (n.inputs["Normal"].links[0].from_node.type if n.inputs["Normal"].is_linked else None)
                for n in m.node_tree.nodes if n.type == "BSDF_PRINCIPLED"}

    assert len(normals(mat)) == 3 and set(normals(mat).values()) == {"BUMP"}  # as built
    with pytest.raises(ValueError):
        set_skin_bump(mat, "smooth")
    assert set_skin_bump(mat, "finite") == 0 and set(normals(mat).values()) == {"BUMP"}
    none, analytic = mat.copy(), mat.copy()
    try:
        assert set_skin_bump(none, "none") == 3 and set(normals(none).values()) == {None}
        assert set_skin_bump(analytic, "analytic") == 3
        assert set(normals(analytic).values()) == {"VECT_MATH"}
        face.set_activations(ZERO)
        with _TinyScene(bpy, samples=8) as ts:
            images = {}
            for name, m in (("finite", mat), ("analytic", analytic), ("none", none)):
                face.skin.data.materials[0] = m
                images[name] = ts.render(tmp_path / f"{name}.png")
    finally:
        face.skin.data.materials[0] = mat
        bpy.data.materials.remove(none)
        bpy.data.materials.remove(analytic)
    import cv2

    fg = np.abs(images["finite"] - images["finite"][0, 0]).max(axis=2) > 3  # the head

    def blurred_diff(a, b):
        return float(np.abs(cv2.GaussianBlur(a - b, (0, 0), 2.0))[fg].mean())

    # the analytic bump is the finite-difference one up to noise; no bump is further off
    d_analytic, d_none = blurred_diff(images["analytic"], images["finite"]), blurred_diff(
        images["none"], images["finite"])
    assert 0 < d_analytic < 1.0, d_analytic
    assert d_none > d_analytic, (d_none, d_analytic)
