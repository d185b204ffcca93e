"""``evaluate tracking`` on any tracker's output: every input format scores against the
68-point ground truth on the subsets both sides have (named in metrics.json), with NME,
CED/AUC, failure rate and pose error; a track of another video is a one-line error."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facemanifold.cli import main
from facemanifold.errors import FileFormatError
from facemanifold.evaluation.tracking import TrackMismatchError, evaluate_tracking
from facemanifold.geometry import euler_to_rotation, intrinsics, rot_y, rotation_to_rodrigues
from facemanifold.io.facemesh import FaceMeshTrack, write_facemesh_csv, write_facemesh_npz
from facemanifold.io.groundtruth import Camera, GroundTruth, save_groundtruth
from facemanifold.io.ibug68 import (
    Ibug68Track,
    write_ibug68_csv,
    write_ibug68_npz,
    write_ibug68_pts_folder,
)
from facemanifold.io.openface import OpenFaceCSV, openface_euler_of_head, write_openface_csv
from facemanifold.io.track import Track, write_track_csv, write_track_json
from facemanifold.io.video import video_sha256, write_video
from facemanifold.landmarks import EXPRESSIONS, IBUG68_INDICES, LANDMARK_NAMES
from facemanifold.peers.mapping import FACEMESH_INDICES, IBUG68_SUBSET

F, W, H = 10, 640, 480


def _face68() -> np.ndarray:
    """A plausible 68-point face, head frame mm (x to the subject's left, y up, z out)."""
    P = np.zeros((68, 3))
    a = np.linspace(-np.pi * 0.95, -np.pi * 0.05, 17)
    P[0:17] = np.c_[-70 * np.cos(a), 10 + 80 * np.sin(a), -30 + 20 * np.sin(a) ** 2]
    P[0:17, 0] *= -1
    P[17:27] = np.c_[np.r_[np.linspace(-55, -12, 5), np.linspace(12, 55, 5)], np.full(10, 22),
                     np.full(10, 8)]
    P[27:31] = np.c_[np.zeros(4), np.linspace(12, -18, 4), np.linspace(14, 30, 4)]
    P[31:36] = np.c_[np.linspace(-14, 14, 5), np.full(5, -24), np.full(5, 18)]
    for k, cx in ((36, -45), (42, 15)):
        t = np.linspace(0, 2 * np.pi, 6, endpoint=False)
        P[k:k + 6] = np.c_[cx + 15 - 15 * np.cos(t), 3 * np.sin(t), np.full(6, 5)]
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    P[48:60] = np.c_[-25 * np.cos(t), -50 + 8 * np.sin(t), 10 - 4 * np.cos(t) ** 2]
    t = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    P[60:68] = np.c_[-18 * np.cos(t), -50 + 3 * np.sin(t), np.full(8, 9)]
    return P


@pytest.fixture(scope="module")
def render(tmp_path_factory):
    """A render folder with the 68-point record and a (black) video.mp4."""
    out = tmp_path_factory.mktemp("render")
    K = intrinsics(900.0, W, H)
    P = _face68()
    eul = np.c_[np.linspace(-20, 20, F), np.linspace(5, -5, F), np.zeros(F)]
    R = np.stack([euler_to_rotation(*e) for e in eul])
    t = np.tile([0.0, 0.0, 650.0], (F, 1))
    cam = np.einsum("fij,nj->fni", R, P) + t[:, None]
    uv = cam @ K.T
    uv = uv[..., :2] / uv[..., 2:]
    idx = list(IBUG68_INDICES)
    gt = GroundTruth(
        image_size=(W, H), fps=25.0, camera=Camera(K=K, R=np.eye(3), t=np.zeros(3)),
        landmark_names=list(LANDMARK_NAMES), ibug68=idx, expressions=list(EXPRESSIONS),
        neutral_shape=P[idx], frame_index=np.arange(F), landmarks_2d=uv[:, idx],
        landmarks_3d_camera=cam[:, idx], landmarks_3d_head=np.tile(P[idx], (F, 1, 1)),
        visible=np.ones((F, 42), bool), head_R=R, head_t=t, euler_deg=eul,
        activations=np.zeros((F, 8)), landmarks68_2d=uv, landmarks68_3d_camera=cam,
        landmarks68_3d_head=np.tile(P, (F, 1, 1)), visible68=np.ones((F, 68), bool))
    save_groundtruth(out / "groundtruth.json", gt)
    write_video(out / "video.mp4", [np.full((H, W, 3), 40 + 10 * f, np.uint8) for f in range(F)],
                25.0)
    return {"dir": out, "uv": uv, "R": R, "t": t, "cam": cam, "eul": eul,
            "iod": np.linalg.norm(uv[:, 36] - uv[:, 45], axis=1),
            "sha": video_sha256(out / "video.mp4")}


def _ours(folder, r, *, size=(W, H), sha=None, frames=F, offset=0.0):
    idx = list(IBUG68_INDICES)
    nan = np.full((frames, 8), np.nan)
    tr = Track(frame=np.arange(frames), timestamp=np.arange(frames) / 25,
               success=np.ones(frames, bool), confidence=np.ones(frames),
               t=r["t"][:frames], rvec=np.array([rotation_to_rodrigues(R) for R in r["R"][:frames]]),
               euler_deg=r["eul"][:frames], landmarks_2d=r["uv"][:frames, idx] + offset,
               landmarks_3d_camera=r["cam"][:frames, idx], expressions=tuple(EXPRESSIONS),
               posterior=nan, L=nan, Lraw=nan, activation=nan)
    folder.mkdir(parents=True, exist_ok=True)
    write_track_csv(folder / "track.csv", tr)
    write_track_json(folder / "track.json", {"image_size": list(size), "video_sha256": sha,
                                             "n_frames": frames})
    return folder


def test_every_format_scores_on_the_points_it_has(render, tmp_path):
    r = render
    # perfect trackers, one per format (OpenFace keeps one decimal, NME < 0.001)
    _ours(tmp_path / "ours", r)
    eul = np.array([openface_euler_of_head(R) for R in r["R"]])
    write_openface_csv(tmp_path / "of.csv", OpenFaceCSV(
        frame=np.arange(F), timestamp=np.arange(F) / 25, confidence=np.ones(F),
        success=np.ones(F, bool), landmarks_2d=r["uv"], pose_T=r["t"], pose_R=eul))
    rec68 = Ibug68Track(frame=np.arange(F), landmarks=r["uv"], success=np.ones(F, bool),
                        euler_deg=r["eul"])
    write_ibug68_csv(tmp_path / "p.csv", rec68)
    write_ibug68_npz(tmp_path / "p.npz", rec68)
    write_ibug68_pts_folder(tmp_path / "pts", rec68)
    pts = np.random.default_rng(1).uniform(100, 500, (F, 478, 2))
    pts[:, list(FACEMESH_INDICES)] = r["uv"][:, list(IBUG68_SUBSET)]
    write_facemesh_csv(tmp_path / "mp.csv", FaceMeshTrack(np.arange(F), pts, np.ones(F, bool)))
    cases = {"ours": ("facemanifold", "facemanifold42", {"42"}),
             "of.csv": ("openface", "ibug68", {"68", "42"}),
             "p.csv": ("ibug68", "ibug68", {"68", "42"}),
             "p.npz": ("ibug68", "ibug68", {"68", "42"}),
             "pts": ("ibug68", "ibug68", {"68", "42"}),
             "mp.csv": ("mediapipe478", "mediapipe35", set())}
    for name, (fmt, points, defined) in cases.items():
        m = evaluate_tracking(tmp_path / name, r["dir"], tmp_path / f"ev_{name}", plots=False)
        assert m["tracker"]["format"] == fmt and m["tracker"]["points"]["name"] == points, name
        assert {k for k, s in m["subsets"].items() if s["defined"]} == defined | {"common"}, name
        assert m["subsets"]["common"]["name"] == points
        for key in defined | {"common"}:
            assert m["nme"][key]["mean"] < 1e-3 and m["nme"][key]["failure_rate"] == 0.0, name
            assert m["nme"][key]["auc_at_0.08"] > 0.98
        for key in {"68", "42"} - defined:
            assert m["nme"][key] is None and "the tracker has" in m["subsets"][key]["reason"]
        assert m["pose_given"] == (name not in ("mp.csv", "pts")), name
        if m["pose_given"]:
            assert m["rotation_deg"]["mean"] < 0.1, name
        assert m["success_rate"] == 1.0
        saved = json.loads((tmp_path / f"ev_{name}" / "metrics.json").read_text())
        assert saved["subsets"]["common"]["description"].startswith("iBUG")
    # the 35 MediaPipe points are named, never 68
    m = json.loads((tmp_path / "ev_mp.csv" / "metrics.json").read_text())
    assert m["subsets"]["common"]["n"] == 35 and m["subsets"]["68"]["defined"] is False


def test_errors_failures_and_pose_are_measured(render, tmp_path):
    r = render
    lm = r["uv"].copy()
    lm[:, :, 0] += 3.0  # 3 px everywhere
    lm[7] += 0.1 * r["iod"][7]  # a bad frame: NME 0.1 > 0.08
    success = np.ones(F, bool)
    success[2] = False  # no face
    eul = r["eul"] + [2.0, 0.0, 0.0]  # 2 degrees of yaw
    write_ibug68_csv(tmp_path / "t.csv", Ibug68Track(frame=np.arange(F), landmarks=lm,
                                                     success=success, euler_deg=eul))
    m = evaluate_tracking(tmp_path / "t.csv", r["dir"], tmp_path / "ev")
    good = [f for f in range(F) if f not in (2, 7)]
    expect = np.mean(3.0 / r["iod"][good])
    nme = m["nme"]["68"]
    assert nme["median"] == pytest.approx(np.median(3.0 / r["iod"][good + [7]]), rel=0.3)
    assert nme["failure_rate"] == pytest.approx(2 / F) and nme["failures"] == 2
    assert m["lost_frames"] == 1 and m["success_rate"] == pytest.approx(0.9)
    assert m["nme"]["42"]["mean"] > expect * 0.99
    assert m["euler_abs_error_deg"]["yaw"]["mean"] == pytest.approx(2.0, abs=1e-4)
    assert m["rotation_deg"]["mean"] == pytest.approx(2.0, abs=1e-3)
    assert m["translation_mm"]["n"] == 0  # a plain track's head origin is unknown
    # AUC: 8 of 10 frames at NME ~0.0067, the rest never below
    assert m["nme"]["68"]["auc_at_0.08"] == pytest.approx(0.8 * (1 - expect / 0.08), abs=0.02)
    ced = (tmp_path / "ev" / "ced.csv").read_text().splitlines()
    assert ced[0] == "nme,share_68,share_42,share_common" and len(ced) == 82
    for f in ("ced.png", "errors_over_time.png", "pose_over_time.png"):
        assert (tmp_path / "ev" / f).is_file()
    assert not (tmp_path / "ev" / "expressions_over_time.png").exists()
    # a visible point left out on a frame with a face fails that frame
    lm2 = r["uv"].copy()
    lm2[4, 40] = np.nan
    write_ibug68_csv(tmp_path / "hole.csv", Ibug68Track(np.arange(F), lm2, np.ones(F, bool)))
    m = evaluate_tracking(tmp_path / "hole.csv", r["dir"], tmp_path / "ev2", plots=False)
    assert m["nme"]["68"]["failures"] == 1 and m["nme"]["common"]["n"] == F - 1


def test_a_track_of_another_video_is_an_error(render, tmp_path, capsys):
    r = render
    # the case: a 320x240 track against a 640x480 render
    _ours(tmp_path / "small", r, size=(320, 240))
    with pytest.raises(TrackMismatchError, match="image size: the track is 320x240, the render "
                                                 "640x480"):
        evaluate_tracking(tmp_path / "small", r["dir"], tmp_path / "ev")
    assert main(["evaluate", "tracking", str(tmp_path / "small"), str(r["dir"]),
                 "--out", str(tmp_path / "ev")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "image size" in err
    assert not (tmp_path / "ev" / "metrics.json").exists()
    # another video
    _ours(tmp_path / "other", r, sha="0" * 64)
    with pytest.raises(TrackMismatchError, match="video identity"):
        evaluate_tracking(tmp_path / "other", r["dir"], tmp_path / "ev")
    # the same video, a prefix: scored on its frames
    _ours(tmp_path / "prefix", r, sha=r["sha"], frames=6)
    m = evaluate_tracking(tmp_path / "prefix", r["dir"], tmp_path / "ev", plots=False)
    assert m["frames"] == 6 and m["checks"]["video_sha256"] == "matched"
    # a prefix of an unknown video: a frame-count error
    write_ibug68_csv(tmp_path / "short.csv",
                     Ibug68Track(np.arange(6), r["uv"][:6], np.ones(6, bool)))
    with pytest.raises(TrackMismatchError, match="frame count: the track has 6 frames, the "
                                                 "render 10"):
        evaluate_tracking(tmp_path / "short.csv", r["dir"], tmp_path / "ev")
    # frames beyond the render
    write_ibug68_csv(tmp_path / "long.csv",
                     Ibug68Track(np.arange(F) + 3, r["uv"], np.ones(F, bool)))
    with pytest.raises(TrackMismatchError, match="frame 12"):
        evaluate_tracking(tmp_path / "long.csv", r["dir"], tmp_path / "ev")
    # faces outside the render's frame (no size recorded): a track of a bigger video
    write_ibug68_npz(tmp_path / "big.npz", Ibug68Track(np.arange(F), r["uv"] * 3,
                                                       np.ones(F, bool)))
    with pytest.raises(TrackMismatchError, match="outside the render's 640x480"):
        evaluate_tracking(tmp_path / "big.npz", r["dir"], tmp_path / "ev")
    # a recorded size or video that disagrees, in a plain NPZ
    write_ibug68_npz(tmp_path / "sha.npz", Ibug68Track(np.arange(F), r["uv"], np.ones(F, bool),
                                                       video_sha256="1" * 64))
    with pytest.raises(TrackMismatchError, match="video identity"):
        evaluate_tracking(tmp_path / "sha.npz", r["dir"], tmp_path / "ev")
    write_facemesh_npz(tmp_path / "mp.npz", FaceMeshTrack(
        np.arange(F), np.full((F, 478, 2), 100.0), np.ones(F, bool), image_size=(1280, 720)))
    with pytest.raises(TrackMismatchError, match="1280x720"):
        evaluate_tracking(tmp_path / "mp.npz", r["dir"], tmp_path / "ev")


def test_pts_folder_frames_without_a_file_are_lost(render, tmp_path):
    r = render
    success = np.ones(F, bool)
    success[[3, 4]] = False
    write_ibug68_pts_folder(tmp_path / "pts", Ibug68Track(np.arange(F), r["uv"], success))
    m = evaluate_tracking(tmp_path / "pts", r["dir"], tmp_path / "ev", plots=False)
    assert m["frames"] == F and m["lost_frames"] == 2
    assert m["nme"]["68"]["failure_rate"] == pytest.approx(0.2)


def test_cli_format_option_and_summary(render, tmp_path, capsys):
    r = render
    lm = r["uv"].copy()
    write_openface_csv(tmp_path / "of.csv", OpenFaceCSV(
        frame=np.arange(F), timestamp=np.zeros(F), confidence=np.ones(F),
        success=np.ones(F, bool), landmarks_2d=lm))
    assert main(["evaluate", "tracking", str(tmp_path / "of.csv"), str(r["dir"]), "--out",
                 str(tmp_path / "ev"), "--format", "openface", "--no-plots"]) == 0
    short = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert short["tracker"] == "openface" and short["common"] == "ibug68"
    assert short["nme"]["68"] < 1e-3 and short["rotation_deg"] is None
    # told the wrong format: a clear error
    assert main(["evaluate", "tracking", str(tmp_path / "of.csv"), str(r["dir"]), "--out",
                 str(tmp_path / "ev"), "--format", "mediapipe478"]) == 1
    assert "468 or 478" in capsys.readouterr().err


def test_old_render_without_68_points_scores_the_42(render, tmp_path):
    """A render from before the 68-point record: 68 is undefined (named why), 42 scored."""
    from facemanifold.io.groundtruth import load_groundtruth

    r = render
    gt = load_groundtruth(r["dir"])
    old = tmp_path / "old"
    old.mkdir()
    gt.landmarks68_2d = gt.landmarks68_3d_camera = gt.landmarks68_3d_head = gt.visible68 = None
    save_groundtruth(old / "groundtruth.json", gt)
    write_ibug68_csv(tmp_path / "p.csv", Ibug68Track(np.arange(F), r["uv"], np.ones(F, bool)))
    m = evaluate_tracking(tmp_path / "p.csv", old, tmp_path / "ev", plots=False)
    assert m["nme"]["68"] is None and "ground truth records 42" in m["subsets"]["68"]["reason"]
    assert m["nme"]["42"]["mean"] < 1e-4 and m["subsets"]["common"]["name"] == "facemanifold42"
    with pytest.raises(FileFormatError):
        evaluate_tracking(tmp_path / "nope.csv", old, tmp_path / "ev")


def test_rotation_error_is_geodesic(render, tmp_path):
    r = render
    R = np.stack([Ri @ rot_y(5.0) for Ri in r["R"]])  # 5 degrees about the head's y
    eul = np.array([openface_euler_of_head(Ri) for Ri in R])
    write_openface_csv(tmp_path / "of.csv", OpenFaceCSV(
        frame=np.arange(F), timestamp=np.zeros(F), confidence=np.ones(F),
        success=np.ones(F, bool), landmarks_2d=r["uv"], pose_T=r["t"], pose_R=eul))
    m = evaluate_tracking(tmp_path / "of.csv", r["dir"], tmp_path / "ev", plots=False)
    assert m["rotation_deg"]["mean"] == pytest.approx(5.0, abs=0.1)
    assert m["euler_abs_error_deg"]["yaw"]["mean"] == pytest.approx(5.0, abs=0.1)
