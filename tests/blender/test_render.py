"""``facemanifold render``: ground truth checked against geometry and against rendered pixels.

Blender tests (``@pytest.mark.blender``) each start a child process (~3 s each);
the whole file stays well under 90 s. The pure tests at the end need no Blender.
"""

from __future__ import annotations

import json
import os
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
from _render_fixtures import marker_centroids, marker_errors
from _schema_fixtures import assert_portable, validate
from _video_checks import assert_browser_video

from facemanifold.errors import InputError
from facemanifold.geometry import euler_to_rotation
from facemanifold.io.groundtruth import load_groundtruth
from facemanifold.io.video import read_video
from facemanifold.landmarks import EXPRESSIONS, IBUG68_INDICES, LANDMARK_NAMES, N_LANDMARKS
from facemanifold.render import RenderError, render_scene
from facemanifold.scenespec import load_spec
from scenes.blender import conventions as cv

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "scenes" / "quick.toml"
L = N_LANDMARKS


@pytest.fixture(scope="module")
def blender_home(tmp_path_factory):
    home = tmp_path_factory.mktemp("blender_home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(home / "cache"))
        mp.setenv("BLENDER_USER_RESOURCES", str(home / "user"))
        yield home


@pytest.fixture(scope="module")
def quick(blender_home, tmp_path_factory):
    out = tmp_path_factory.mktemp("quick") / "out"
    res = render_scene(QUICK, out, progress=False)
    return out, res


def _spec(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(textwrap.dedent(text))
    return p


# --------------------------------------------------------------------------- Blender


@pytest.mark.blender
def test_quick_render_writes_consistent_groundtruth(quick):
    out, res = quick
    spec = load_spec(QUICK)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["camera.json", "contact_sheet.png", "face.ply", "groundtruth.json", "render.json",
         "video.mp4"])
    gt = load_groundtruth(out)
    from facemanifold.io.camera import read_camera  # what `facemanifold track` reads

    cam = read_camera(out / "camera.json")
    K_file, size = cam.K, cam.image_size
    np.testing.assert_allclose(K_file, gt.camera.K, atol=1e-9)
    assert size == (320, 240)
    assert json.loads((out / "camera.json").read_text())["format"] == "facemanifold.camera"
    F = spec.frames
    assert gt.n_frames == F and gt.image_size == (320, 240) and gt.fps == spec.fps
    assert gt.landmark_names == list(LANDMARK_NAMES) and gt.expressions == list(EXPRESSIONS)
    assert gt.landmarks_2d.shape == (F, L, 2) and gt.landmarks_3d_head.shape == (F, L, 3)
    assert gt.visible.shape == (F, L) and gt.visible.dtype == bool
    # head pose and activations are the spec's, exactly
    R, t, eul = spec.head_pose()
    np.testing.assert_allclose(gt.head_R, R, atol=1e-6)
    np.testing.assert_allclose(gt.head_t, t, atol=1e-6)
    np.testing.assert_allclose(gt.euler_deg, eul, atol=1e-6)
    np.testing.assert_allclose(gt.activations, spec.activations(), atol=1e-6)
    # camera-frame landmarks = head pose applied to head-frame landmarks (exact up to the
    # file's 6-decimal rounding of R, which contributes <= 3 * 5e-7 * |X| ~ 1e-4 mm)
    Xc = np.einsum("fij,flj->fli", gt.head_R, gt.landmarks_3d_head) + gt.head_t[:, None]
    np.testing.assert_allclose(gt.landmarks_3d_camera, Xc, atol=3e-4)
    # pixels = K (R X + t) of the camera-frame landmarks, and the camera maps world to camera
    uvw = gt.landmarks_3d_camera @ gt.camera.K.T
    np.testing.assert_allclose(gt.landmarks_2d, uvw[..., :2] / uvw[..., 2:], atol=1e-5)
    np.testing.assert_allclose(gt.camera.K, spec.camera.K(), atol=1e-6)
    assert np.all((gt.landmarks_2d > 0) & (gt.landmarks_2d < [320, 240]))
    # the expression moves the landmarks in the head frame, neutral frames do not
    joy = gt.activation("joy")
    assert joy[0] == 0 and joy[-1] == 1
    np.testing.assert_allclose(gt.landmarks_3d_head[0], gt.neutral_shape, atol=1e-4)
    assert np.abs(gt.landmarks_3d_head[-1] - gt.neutral_shape).max() > 0.5
    assert gt.visible[0].sum() >= 38  # nearly frontal: (almost) everything visible
    # all 68 iBUG points: the 42 are their rows IBUG68_INDICES, exactly; the same exactness
    assert gt.has_ibug68 and gt.landmarks68_2d.shape == (F, 68, 2) and gt.visible68.shape == (F, 68)
    sub = list(IBUG68_INDICES)
    np.testing.assert_array_equal(gt.landmarks68_2d[:, sub], gt.landmarks_2d)
    np.testing.assert_array_equal(gt.landmarks68_3d_camera[:, sub], gt.landmarks_3d_camera)
    np.testing.assert_array_equal(gt.landmarks68_3d_head[:, sub], gt.landmarks_3d_head)
    np.testing.assert_array_equal(gt.visible68[:, sub], gt.visible)
    Xc68 = np.einsum("fij,flj->fli", gt.head_R, gt.landmarks68_3d_head) + gt.head_t[:, None]
    np.testing.assert_allclose(gt.landmarks68_3d_camera, Xc68, atol=3e-4)
    uvw = gt.landmarks68_3d_camera @ gt.camera.K.T
    np.testing.assert_allclose(gt.landmarks68_2d, uvw[..., :2] / uvw[..., 2:], atol=1e-5)
    assert gt.visible68[0].sum() >= 60
    # the jaw line (iBUG 0-16) spans the face below the eyes; the inner lips sit inside the outer
    jaw = gt.landmarks68_2d[0, :17]
    assert np.ptp(jaw[:, 0]) > 1.5 * np.ptp(gt.landmarks68_2d[0, 36:48, 0])
    assert jaw[8, 1] > gt.landmarks68_2d[0, 57, 1] > gt.landmarks68_2d[0, 66, 1]
    # face.ply: neutral mesh in head mm with the landmark vertices recorded
    import trimesh

    mesh = trimesh.load(out / "face.ply", process=False)
    idx = np.asarray(gt.extra["face_landmark_vertices"])
    assert idx.shape == (L,)
    np.testing.assert_allclose(np.asarray(mesh.vertices)[idx], gt.neutral_shape, atol=0.05)
    idx68 = np.asarray(gt.extra["face_ibug68_vertices"])
    assert idx68.shape == (68,) and np.array_equal(idx68[sub], idx)
    # fixed points at their vertices; the outline's (0-4, 12-16) marched onto the silhouette,
    # still skin vertices of the neutral mesh (frame 0 is neutral)
    V = np.asarray(mesh.vertices)
    fixed = [k for k in range(68) if not (k <= 4 or 12 <= k <= 16)]
    np.testing.assert_allclose(V[idx68[fixed]], gt.landmarks68_3d_head[0, fixed], atol=0.6)
    for k in set(range(68)) - set(fixed):
        assert np.linalg.norm(V - gt.landmarks68_3d_head[0, k], axis=1).min() < 0.6, k
    header = (out / "face.ply").read_bytes()[:4000].split(b"end_header")[0].decode("ascii")
    assert "landmark_vertex_indices " + " ".join(map(str, idx)) in header
    lab = np.asarray(mesh.metadata["_ply_raw"]["vertex"]["data"]["landmark"]).ravel()
    assert np.array_equal(np.nonzero(lab >= 0)[0][np.argsort(lab[lab >= 0])], idx)
    # video and render.json
    frames, info = read_video(out / "video.mp4")
    assert frames.shape == (F, 240, 320, 3) and info.n_frames == F
    assert_browser_video(out / "video.mp4", F, (320, 240))  # H.264, yuv420p, every frame
    assert frames.mean() > 5  # not black
    meta = json.loads((out / "render.json").read_text())
    assert meta["quality"] == "preview" and meta["seed"] == spec.seed and meta["bpy_version"].startswith("5.0")
    assert meta["timings_s"]["render_per_frame"] > 0 and meta["self_check_max_mm"] < 0.05
    # the published schema fits the written ground truth; render.json's paths travel
    validate("groundtruth", out / "groundtruth.json")
    assert meta["spec"]["source"] == os.path.relpath(QUICK, out)
    assert (out / meta["spec"]["source"]).resolve() == QUICK.resolve()
    assert_portable(out / "render.json", out)
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] >= 320


@pytest.mark.blender
def test_gt_only_is_identical_to_the_render_and_deterministic(quick, tmp_path):
    out, _ = quick
    render_scene(QUICK, tmp_path / "gt", gt_only=True, progress=False)
    assert (tmp_path / "gt" / "groundtruth.json").read_bytes() == (out / "groundtruth.json").read_bytes()
    assert not (tmp_path / "gt" / "video.mp4").exists()
    assert not any(p.name.startswith((".fm-staging-", ".render-")) for p in (tmp_path / "gt").iterdir())


@pytest.mark.blender
def test_rendered_markers_land_on_groundtruth_pixels(blender_home, tmp_path):
    """Emissive spheres at the 68 landmarks (face hidden): centroids within 0.25 px of
    landmarks68_2d (the 42's landmarks_2d are rows of it)."""
    spec = _spec(tmp_path, "markers", """
        frames = 2
        [camera]
        resolution = [320, 240]
        focal_mm = 100.0
        distance_mm = 650.0
        [[pose]]
        frame = 0
        yaw = -15
        pitch = 6
        roll = 4
        translation_mm = [5, -25, 0]
        [[pose]]
        frame = 1
        yaw = 20
        pitch = -5
        roll = -7
        translation_mm = [-5, -20, 20]
        """)
    out = tmp_path / "out"
    render_scene(spec, out, markers=True, frames_png=True, progress=False)
    gt = load_groundtruth(out)
    checked = 0
    for f in range(gt.n_frames):
        cents, _ = marker_centroids(out / "frames" / f"{f:05d}.png")
        assert len(cents) >= 40
        # markers ~3 px wide: blobs closer than 6 px merge
        err = marker_errors(gt.landmarks68_2d[f], cents, min_gap_px=6.0)
        assert len(err) >= 35
        assert err.max() < 0.25, f"frame {f}: marker centroid off by {err.max():.3f} px"
        checked += len(err)
    assert checked >= 70


@pytest.mark.blender
def test_visibility_self_occlusion_and_occluder(blender_home, tmp_path):
    spec = _spec(tmp_path, "vis", """
        frames = 4
        [camera]
        resolution = [320, 240]
        [[pose]]
        frame = 0
        [[pose]]
        frame = 1
        yaw = 70
        [[pose]]
        frame = 2
        yaw = -70
        [[pose]]
        frame = 3
        [occluder]
        shape = "box"
        size_mm = [200, 200, 20]
        [[occluder.keys]]
        frame = 2
        position_mm = [-600, 0, 500]
        [[occluder.keys]]
        frame = 3
        position_mm = [0, -20, 450]
        """)
    render_scene(spec, tmp_path / "out", gt_only=True, progress=False)
    gt = load_groundtruth(tmp_path / "out")
    r_out = LANDMARK_NAMES.index("eye_right_outer")
    l_out = LANDMARK_NAMES.index("eye_left_outer")
    assert gt.visible[0, r_out] and gt.visible[0, l_out]
    assert gt.visible[0].sum() >= 38
    # yaw +70 turns the face to the subject's left: the left eye's outer corner goes behind
    assert not gt.visible[1, l_out] and gt.visible[1, r_out]
    assert not gt.visible[2, r_out] and gt.visible[2, l_out]
    assert not gt.visible[3].any()  # the box hides the whole face
    assert gt.visible[1].sum() < 42 and gt.visible[2].sum() < 42


@pytest.mark.blender
@pytest.mark.parametrize("background", ["world", "image"])
def test_border_render_is_identical_to_full_frames(blender_home, tmp_path, background):
    """Path tracing only a rectangle around the geometry, composited onto the once-rendered
    world, gives the full render's pixels exactly (head motion, an occluder entering, partly
    off-screen and close to the camera), with the world as background and with a backdrop
    image composited behind the render's alpha (what every backdrop kind shares)."""
    import cv2

    backdrop = ""
    if background == "image":
        rng = np.random.default_rng(0)
        cv2.imwrite(str(tmp_path / "room.png"), rng.integers(0, 255, (90, 200, 3), np.uint8))
        backdrop = '[background]\nkind = "texture"\nimage = "room.png"\nblur_px = 1.5\n'
    spec = _spec(tmp_path, "border", """
        frames = 4
        seed = 3
        [camera]
        resolution = [320, 240]
        [[pose]]
        frame = 0
        [[pose]]
        frame = 3
        yaw = 30
        pitch = 10
        translation_mm = [40, 20, -100]
        [occluder]
        shape = "ellipsoid"
        size_mm = [60, 90, 60]
        [[occluder.keys]]
        frame = 0
        position_mm = [-400, 0, 600]
        [[occluder.keys]]
        frame = 2
        position_mm = [-60, 0, 450]
        [[occluder.keys]]
        frame = 3
        position_mm = [-95, 40, 150]
        """ + backdrop)
    runs = {}
    for name, full in (("border", False), ("full", True)):
        res = render_scene(spec, tmp_path / name, frames_png=True, full_frames=full, progress=False)
        runs[name] = res.info
    assert runs["full"]["rendered_pixel_share"] == 1.0 and not runs["full"]["border_render"]
    assert runs["border"]["border_render"] and runs["border"]["rendered_pixel_share"] < 0.9
    for f in range(4):
        a = cv2.imread(str(tmp_path / "border" / "frames" / f"{f:05d}.png"))
        b = cv2.imread(str(tmp_path / "full" / "frames" / f"{f:05d}.png"))
        assert a is not None and a.shape == (240, 320, 3)
        np.testing.assert_array_equal(a, b, err_msg=f"frame {f}")
    if background == "image":  # the backdrop shows where the face is not
        bg = load_spec(spec).background.backdrop(320, 240)
        np.testing.assert_array_equal(a[:40, :40], bg[:40, :40])
        assert runs["border"]["appearance"]["background"]["image"].endswith("room.png")


def _write_imported_face(folder: Path, quick_out: Path, texture: str | None = None,
                         garbage: bool = False) -> Path:
    """An imported face: the built-in neutral mesh from a render's face.ply, its 68 iBUG
    vertex indices from groundtruth.json."""
    import shutil

    shutil.copy(quick_out / "face.ply", folder / "face.ply")
    if garbage:
        (folder / "face.ply").write_bytes(b"ply\nthis is not a mesh\n")
    idx68 = json.loads((quick_out / "groundtruth.json").read_text())["face_ibug68_vertices"]
    (folder / "lm.json").write_text(json.dumps({"ibug68_vertex_indices": idx68}))
    tex = f'texture = "{texture}"\n' if texture else ""
    return _spec(folder, "imported",
                 f'frames = 3\n[face]\nasset = "imported"\nmesh = "face.ply"\nlandmarks = "lm.json"\n{tex}'
                 "[camera]\nresolution = [320, 240]\n[[pose]]\nframe = 1\nyaw = 10\n"
                 "[[expressions]]\nframe = 0\n[[expressions]]\nframe = 2\nsurprise = 1\n")


@pytest.mark.blender
def test_imported_face_ground_truth(quick, tmp_path):
    out, _ = quick
    spec = _write_imported_face(tmp_path, out)
    render_scene(spec, tmp_path / "out", gt_only=True, progress=False)
    gt = load_groundtruth(tmp_path / "out")
    ref = load_groundtruth(out)
    # the same mesh, re-rigged: the same neutral landmarks up to the re-fitted eye centres
    d = gt.neutral_shape - ref.neutral_shape
    assert np.abs(d - d.mean(axis=0)).max() < 0.05 and np.abs(d.mean(axis=0)).max() < 2.0
    np.testing.assert_allclose(gt.head_R[1], euler_to_rotation(10, 0, 0), atol=1e-6)
    assert np.abs(gt.landmarks_3d_head[2] - gt.neutral_shape).max() > 2.0  # surprise moves it


@pytest.mark.blender
def test_errors_are_clear_and_leave_no_partial_outputs(quick, tmp_path):
    quick_out, _ = quick
    # malformed spec: refused before Blender starts, nothing created
    bad = _spec(tmp_path, "bad", "frames = 4\n[camera]\nfocal_mm = -1\n")
    with pytest.raises(InputError, match="camera.focal_mm: must be > 0"):
        render_scene(bad, tmp_path / "o1", progress=False)
    assert not (tmp_path / "o1").exists()
    # a missing texture for an imported face
    spec = _write_imported_face(tmp_path, quick_out, "skin.png")
    with pytest.raises(InputError, match="face.texture: file not found"):
        render_scene(spec, tmp_path / "o2", progress=False)
    assert not (tmp_path / "o2").exists()
    # an unreadable mesh: found by the child; the out folder keeps only what was there
    (tmp_path / "o3").mkdir()
    (tmp_path / "o3" / "keep.txt").write_text("mine")
    spec = _write_imported_face(tmp_path, quick_out, garbage=True)
    with pytest.raises(InputError, match="face.mesh: cannot import .*face.ply"):
        render_scene(spec, tmp_path / "o3", progress=False)
    assert [p.name for p in (tmp_path / "o3").iterdir()] == ["keep.txt"]
    # the child dies hard (as Blender does without EGL) while it builds the face: RenderError
    # naming the signal. The child is the real job, started by a stand-in interpreter that
    # replaces the face builder with os.abort before running it.
    crashing = tmp_path / "crashing_python"
    crashing.write_text(f"#!{sys.executable}\n" + textwrap.dedent("""\
        import os, sys
        from scenes.blender import face_builder, render_job
        face_builder.build_face = lambda *args, **kwargs: os.abort()
        sys.exit(render_job.main(sys.argv[3:]))  # argv: -m scenes.blender.render_job ARGS
        """))
    crashing.chmod(0o755)
    with pytest.raises(RenderError, match="SIGABRT"):
        render_scene(QUICK, tmp_path / "o4", progress=False, python=str(crashing))
    assert not (tmp_path / "o4").exists()


# --------------------------------------------------------------------------- pure


def test_camera_conversions_round_trip():
    rng = np.random.default_rng(0)
    from facemanifold.geometry import rodrigues

    for _ in range(5):
        R, t = rodrigues(rng.normal(size=3)), rng.normal(size=3) * 100
        M = cv.camera_matrix_world(R, t)
        R2, t2 = cv.camera_extrinsics(M)
        np.testing.assert_allclose(R2, R, atol=1e-12)
        np.testing.assert_allclose(t2, t, atol=1e-9)
        X = rng.normal(size=(7, 3))
        np.testing.assert_allclose(cv.world_m_to_camera(cv.camera_to_world_m(X, R, t), R, t), X, atol=1e-9)
    # a Blender camera at the origin looking along +Y: OpenCV x = X, y = -Z, z = Y
    M = np.eye(4)
    M[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    R, t = cv.camera_extrinsics(M)
    np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0, -1, 0], atol=1e-12)
    K = cv.camera_intrinsics(50, 36, 24, "AUTO", 640, 480)
    np.testing.assert_allclose(K, [[50 / 36 * 640, 0, 319.5], [0, 50 / 36 * 640, 239.5], [0, 0, 1]])


def test_root_matrix_places_head_at_pose():
    rng = np.random.default_rng(1)
    R_cam = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    t_cam = np.zeros(3)
    R_h, t_h = euler_to_rotation(20, -10, 5), np.array([10.0, -5, 640])
    M = cv.root_matrix_world(R_h, t_h, R_cam, t_cam)
    X_head = rng.normal(size=(6, 3)) * 50
    local = cv.head_mm_to_root_local_m(X_head)
    np.testing.assert_allclose(cv.root_local_m_to_head_mm(local), X_head, atol=1e-12)
    world = local @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(cv.world_m_to_camera(world, R_cam, t_cam), X_head @ R_h.T + t_h, atol=1e-9)
    assert np.isclose(np.linalg.det(M[:3, :3]), 1.0)


def test_contact_sheet_marks_visible_and_occluded(tmp_path):
    from facemanifold.viz.colors import bgr
    from facemanifold.viz.contact_sheet import contact_sheet, pick_frames, write_contact_sheet

    img = np.zeros((120, 160, 3), np.uint8)
    pts = np.array([[40.0, 60.0], [120.0, 60.0]])
    sheet = contact_sheet([img, img], [pts, pts], [np.array([True, False])] * 2, columns=2, tile_width=160)
    assert sheet.shape == (120, 320, 3)
    assert tuple(sheet[60, 40]) == bgr("visible") and tuple(sheet[60, 120]) == bgr("hidden")
    write_contact_sheet(tmp_path / "s.png", [img], [pts])
    assert cv2.imread(str(tmp_path / "s.png")).shape == (240, 320, 3)
    # a legend strip below the tiles, the tiles untouched
    with_legend = contact_sheet([img, img], [pts, pts], [np.array([True, False])] * 2, columns=2,
                                tile_width=160, legend=["visible", "hidden"])
    assert with_legend.shape[0] > 120 and np.array_equal(with_legend[:120], sheet)
    strip = with_legend[120:]
    assert (np.all(strip == bgr("visible"), axis=2).any()
            and np.all(strip == bgr("hidden"), axis=2).any())
    assert pick_frames(5) == [0, 1, 2, 3, 4] and pick_frames(100, 4) == [0, 33, 66, 99]
    with pytest.raises(InputError):
        contact_sheet([img], [])


def test_occluded_by_triangles_depth_and_coverage():
    from scenes.blender.render_job import occluded_by_triangles

    # a 100 mm square (two triangles) at z = 500 in front of the camera
    V = np.array([[-50.0, -50, 500], [50, -50, 500], [50, 50, 500], [-50, 50, 500]])
    T = np.array([[0, 1, 2], [0, 2, 3]])
    P = np.array([
        [0.0, 0.0, 650],     # behind the square, on the axis: hidden
        [100.0, 0.0, 650],   # ray at x = 100 * 500/650 = 77 mm at the square: passes beside
        [60.0, 60.0, 650],   # ray at 46 mm on both axes: inside the square's corner: hidden
        [0.0, 0.0, 400],     # in front of the square: visible
        [10.0, 0.0, 500.3],  # on the square itself (within eps): visible
        [0.0, 10.0, 501.0],  # 1 mm behind it: hidden
    ])
    np.testing.assert_array_equal(occluded_by_triangles(P, V, T, eps_mm=0.5),
                                  [True, False, True, False, False, True])
    # the default tolerance (2 mm along the line of sight) lets the point 1 mm behind through
    assert not occluded_by_triangles(P, V, T)[5]
    # a triangle behind the camera never occludes; no triangles -> nothing hidden
    Vb = V * [1, 1, -1]
    assert not occluded_by_triangles(P, Vb, T).any()
    assert not occluded_by_triangles(P, V, np.zeros((0, 3), int)).any()
    # many triangles: same answer as a brute-force Moller-Trumbore ray/triangle test
    rng = np.random.default_rng(3)
    import trimesh

    m = trimesh.creation.icosphere(3)
    Vs = np.asarray(m.vertices) * [70, 90, 80] + [0, 0, 650]
    Ps = np.column_stack([rng.uniform(-60, 60, (40, 2)), rng.uniform(560, 740, 40)])
    brute = np.zeros(len(Ps), bool)
    for k, p in enumerate(Ps):
        d = p / np.linalg.norm(p)
        tri = Vs[np.asarray(m.faces)]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        h = np.cross(d, e2)
        a = np.einsum("ij,ij->i", e1, h)
        ok = np.abs(a) > 1e-12
        f = 1.0 / np.where(ok, a, 1)
        s = -tri[:, 0]
        u = f * np.einsum("ij,ij->i", s, h)
        qv = np.cross(s, e1)
        v = f * (qv @ d)
        t = f * np.einsum("ij,ij->i", e2, qv)
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t * d[2] < p[2] - 0.5)
        brute[k] = hit.any()
    assert 5 < brute.sum() < 40
    np.testing.assert_array_equal(occluded_by_triangles(Ps, Vs, np.asarray(m.faces), eps_mm=0.5), brute)
