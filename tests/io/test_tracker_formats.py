"""Other trackers' output files: OpenFace CSVs (as OpenFace writes them, header and all),
plain 68-point CSV / NPZ / .pts folders, MediaPipe FaceMesh CSV / NPZ; round trips through
the writers, format sniffing, subset naming and one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError
from facemanifold.geometry import R_FRONTAL, euler_to_rotation, rot_x, rot_y, rot_z
from facemanifold.io.facemesh import (
    FaceMeshTrack,
    read_facemesh,
    write_facemesh_csv,
    write_facemesh_npz,
)
from facemanifold.io.ibug68 import (
    Ibug68Track,
    read_ibug68,
    write_ibug68_csv,
    write_ibug68_npz,
    write_ibug68_pts_folder,
)
from facemanifold.io.landmark_track import (
    LandmarkTrack,
    describe_points,
    point_set_name,
    read_landmark_track,
    sniff_format,
)
from facemanifold.io.openface import (
    OpenFaceCSV,
    head_rotation,
    openface_euler,
    openface_euler_of_head,
    openface_rotation,
    read_openface_csv,
    write_openface_csv,
)
from facemanifold.landmarks import IBUG68_INDICES
from facemanifold.peers.mapping import FACEMESH_INDICES, IBUG68_SUBSET

RNG = np.random.default_rng(0)


def _lm(F=6):
    return RNG.uniform(100, 500, (F, 68, 2))


# ------------------------------------------------------------------ OpenFace
#: the columns of OpenFace 2.2's FeatureExtraction, in RecorderCSV order, besides the
#: landmarks and pose (56 eye landmarks, 34 shape modes, 17 AU intensities, 18 presences)
_AU_R = ("AU01", "AU02", "AU04", "AU05", "AU06", "AU07", "AU09", "AU10", "AU12", "AU14",
         "AU15", "AU17", "AU20", "AU23", "AU25", "AU26", "AU45")
_AU_C = tuple(sorted((*_AU_R, "AU28")))


def openface_as_written(path, lm, euler_rad, T, success, conf):
    """An OpenFace 2.2 FeatureExtraction CSV, written the way its RecorderCSV writes one:
    ", " separators, frames from 1, face_id, gaze and eye landmarks, pose, 2-D and 3-D
    landmarks, shape parameters, action units, fixed-point precisions."""
    F = len(lm)
    head = ["frame", "face_id", "timestamp", "confidence", "success",
            "gaze_0_x", "gaze_0_y", "gaze_0_z", "gaze_1_x", "gaze_1_y", "gaze_1_z",
            "gaze_angle_x", "gaze_angle_y"]
    head += [f"eye_lmk_{a}_{i}" for a in ("x", "y", "X", "Y", "Z") for i in range(56)]
    head += ["pose_Tx", "pose_Ty", "pose_Tz", "pose_Rx", "pose_Ry", "pose_Rz"]
    head += [f"{a}_{i}" for a in "xy" for i in range(68)]
    head += [f"{a}_{i}" for a in "XYZ" for i in range(68)]
    head += ["p_scale", "p_rx", "p_ry", "p_rz", "p_tx", "p_ty", *(f"p_{i}" for i in range(34))]
    head += [f"{a}_r" for a in _AU_R] + [f"{a}_c" for a in _AU_C]
    lines = [", ".join(head)]
    for f in range(F):
        row = [f"{f + 1}", "0", f"{f / 30:.3f}", f"{conf[f]:.2f}", f"{int(success[f])}"]
        row += [f"{v:.6f}" for v in RNG.normal(0, 0.3, 6)] + [f"{v:.3f}" for v in (0.1, -0.2)]
        row += [f"{v:.1f}" for v in RNG.uniform(0, 600, 56 * 5)]
        row += [f"{v:.1f}" for v in T[f]] + [f"{v:.3f}" for v in euler_rad[f]]
        row += [f"{v:.1f}" for a in range(2) for v in lm[f, :, a]]
        row += [f"{v:.1f}" for v in RNG.uniform(-80, 600, 3 * 68)]
        row += [f"{v:.3f}" for v in RNG.normal(0, 1, 40)]
        row += [f"{v:.2f}" for v in RNG.uniform(0, 5, len(_AU_R))]
        row += [f"{v:.1f}" for v in RNG.integers(0, 2, len(_AU_C))]
        lines.append(", ".join(row))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_openface_rotation_is_its_xyz_convention():
    e = np.array([0.3, -0.5, 0.7])
    R = openface_rotation(e)
    np.testing.assert_allclose(R, rot_x(np.rad2deg(e[0])) @ rot_y(np.rad2deg(e[1]))
                               @ rot_z(np.rad2deg(e[2])), atol=1e-12)
    np.testing.assert_allclose(openface_euler(R), e, atol=1e-12)
    # zero rotation: OpenFace's face looks at the camera, which is our frontal pose
    np.testing.assert_allclose(head_rotation(np.zeros(3)), R_FRONTAL)
    # our head rotation -> OpenFace's angles -> back
    Rh = euler_to_rotation(25, -10, 5)
    np.testing.assert_allclose(head_rotation(openface_euler_of_head(Rh)), Rh, atol=1e-12)


def test_openface_csv_as_openface_writes_it(tmp_path):
    F = 5
    lm = _lm(F)
    heads = [euler_to_rotation(20 - 8 * f, 5, -3) for f in range(F)]
    eul = np.array([openface_euler_of_head(R) for R in heads])
    T = RNG.uniform(-50, 600, (F, 3))
    success = np.array([1, 1, 0, 1, 1])
    path = openface_as_written(tmp_path / "video.csv", lm, eul, T, success,
                               np.array([0.98, 0.97, 0.1, 0.9, 0.95]))
    assert sniff_format(path) == "openface"
    rec = read_openface_csv(path)
    np.testing.assert_array_equal(rec.frame, np.arange(F))  # frames from 1 in the file
    np.testing.assert_array_equal(rec.success, success > 0)
    np.testing.assert_allclose(rec.landmarks_2d, lm, atol=0.051)  # one decimal in the file
    np.testing.assert_allclose(rec.confidence[:2], [0.98, 0.97])
    assert rec.landmarks_3d.shape == (F, 68, 3) and np.all(rec.face_id == 0)
    assert "AU45_r" in rec.extra and "gaze_angle_y" in rec.extra and "p_33" in rec.extra
    lt = read_landmark_track(path)
    assert lt.tracker == "openface" and lt.points == tuple(range(68)) and lt.subset == "ibug68"
    assert lt.translation is None  # OpenFace's face-model origin is not ours
    assert np.isnan(lt.landmarks_2d[2]).all() and np.isnan(lt.rotation[2]).all()
    for f in (0, 1, 3, 4):  # three decimals of radians: within 0.06 degrees
        cos = (np.trace(lt.rotation[f].T @ heads[f]) - 1) / 2
        assert np.rad2deg(np.arccos(np.clip(cos, -1, 1))) < 0.1


def test_openface_writer_round_trip(tmp_path):
    F = 4
    rec = OpenFaceCSV(frame=np.arange(F), timestamp=np.arange(F) / 25, confidence=np.full(F, 0.9),
                      success=np.array([True, False, True, True]), landmarks_2d=_lm(F),
                      pose_T=RNG.normal(0, 10, (F, 3)), pose_R=RNG.normal(0, 0.2, (F, 3)),
                      landmarks_3d=RNG.normal(0, 50, (F, 68, 3)))
    write_openface_csv(tmp_path / "of.csv", rec)
    text = (tmp_path / "of.csv").read_text()
    assert text.startswith("frame, face_id, timestamp, confidence, success, pose_Tx")
    assert text.splitlines()[1].startswith("1, 0, 0.000, 0.90, 1, ")
    got = read_openface_csv(tmp_path / "of.csv")
    np.testing.assert_array_equal(got.frame, rec.frame)
    np.testing.assert_allclose(got.landmarks_2d, rec.landmarks_2d, atol=0.051)
    np.testing.assert_allclose(got.pose_R, rec.pose_R, atol=5e-4)


def test_openface_errors(tmp_path):
    rec = OpenFaceCSV(frame=np.arange(3), timestamp=np.zeros(3), confidence=np.ones(3),
                      success=np.ones(3, bool), landmarks_2d=_lm(3))
    write_openface_csv(tmp_path / "a.csv", rec)
    text = (tmp_path / "a.csv").read_text().splitlines()
    # frame 0: not OpenFace's numbering
    (tmp_path / "zero.csv").write_text("\n".join([text[0], "0" + text[1][1:], *text[2:]]))
    with pytest.raises(FileFormatError, match="from 1"):
        read_openface_csv(tmp_path / "zero.csv")
    # two faces
    two = [text[0], text[1], text[2].replace(", 0, ", ", 1, ", 1)]
    (tmp_path / "two.csv").write_text("\n".join(two))
    with pytest.raises(FileFormatError, match="several faces"):
        read_openface_csv(tmp_path / "two.csv")
    # no 2-D landmarks (OpenFace run without -2Dfp)
    (tmp_path / "nolm.csv").write_text("frame, face_id, timestamp, confidence, success\n"
                                       "1, 0, 0.0, 0.9, 1\n")
    with pytest.raises(FileFormatError, match="x_0"):
        read_openface_csv(tmp_path / "nolm.csv")


# ------------------------------------------------------------------ plain 68 points
def test_ibug68_csv_round_trip(tmp_path):
    F = 5
    lm = _lm(F)
    lm[3] = np.nan
    rec = Ibug68Track(frame=np.arange(F) + 2, landmarks=lm,
                      success=np.array([1, 1, 1, 0, 1], bool),
                      visible=RNG.uniform(size=(F, 68)) > 0.2,
                      euler_deg=RNG.normal(0, 10, (F, 3)))
    write_ibug68_csv(tmp_path / "t.csv", rec)
    header = (tmp_path / "t.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["frame", "success", "x_0"] and header[-3:] == ["yaw", "pitch", "roll"]
    assert sniff_format(tmp_path / "t.csv") == "ibug68"
    got = read_ibug68(tmp_path / "t.csv")
    np.testing.assert_array_equal(got.frame, rec.frame)
    np.testing.assert_array_equal(got.success, rec.success)
    np.testing.assert_array_equal(got.visible, rec.visible)
    np.testing.assert_allclose(got.landmarks, lm, rtol=1e-5, equal_nan=True)
    lt = got.to_landmark_track()
    assert lt.has_pose and np.isnan(lt.rotation[3]).all()
    np.testing.assert_allclose(lt.rotation[0], euler_to_rotation(*rec.euler_deg[0]), atol=1e-5)
    # the minimal form: frame and the points only; a row of empty cells has no face
    lines = ["frame," + ",".join(f"{a}_{i}" for a in "xy" for i in range(68))]
    lines += ["0," + ",".join(f"{v:.2f}" for v in np.r_[lm[0, :, 0], lm[0, :, 1]]),
              "1," + "," * 135]
    (tmp_path / "min.csv").write_text("\n".join(lines) + "\n")
    m = read_ibug68(tmp_path / "min.csv")
    assert m.success.tolist() == [True, False] and m.euler_deg is None and m.visible is None


def test_ibug68_npz_and_pts_round_trips(tmp_path):
    F = 4
    lm = _lm(F)
    rec = Ibug68Track(frame=np.arange(F), landmarks=lm, success=np.array([1, 0, 1, 1], bool),
                      image_size=(640, 480), video_sha256="ab" * 32)
    write_ibug68_npz(tmp_path / "t.npz", rec)
    assert sniff_format(tmp_path / "t.npz") == "ibug68"
    got = read_ibug68(tmp_path / "t.npz")
    np.testing.assert_allclose(got.landmarks, lm)
    assert got.image_size == (640, 480) and got.video_sha256 == "ab" * 32
    assert got.success.tolist() == [True, False, True, True]
    with np.load(tmp_path / "t.npz", allow_pickle=False) as z:  # no pickles inside
        assert z["video_sha256"].dtype.kind == "U"
    # a bare (F, 68, 2) array under any name
    np.savez(tmp_path / "bare.npz", preds=lm)
    assert read_landmark_track(tmp_path / "bare.npz").n_frames == F
    # .pts: one file per frame with a face, frame numbers from the names
    files = write_ibug68_pts_folder(tmp_path / "pts", rec)
    assert [p.name for p in files] == ["00000.pts", "00002.pts", "00003.pts"]
    (tmp_path / "pts" / "00003.pts").rename(tmp_path / "pts" / "frame_3.pts")
    assert sniff_format(tmp_path / "pts") == "ibug68"
    p = read_ibug68(tmp_path / "pts")
    np.testing.assert_array_equal(p.frame, [0, 2, 3])
    np.testing.assert_allclose(p.landmarks, lm[[0, 2, 3]], atol=1e-5)
    assert read_landmark_track(tmp_path / "pts").meta["layout"] == "pts"


def test_ibug68_errors(tmp_path):
    rec = Ibug68Track(frame=np.arange(3), landmarks=_lm(3), success=np.ones(3, bool))
    write_ibug68_csv(tmp_path / "t.csv", rec)
    lines = (tmp_path / "t.csv").read_text().splitlines()
    (tmp_path / "back.csv").write_text("\n".join([lines[0], lines[2], lines[1]]))
    with pytest.raises(FileFormatError, match="increase"):
        read_ibug68(tmp_path / "back.csv")
    (tmp_path / "pts").mkdir()
    write_ibug68_pts_folder(tmp_path / "pts", rec)
    (tmp_path / "pts" / "frame_1b.pts").write_text((tmp_path / "pts" / "00001.pts").read_text())
    with pytest.raises(FileFormatError, match="two .pts files for frame 1"):
        read_ibug68(tmp_path / "pts")
    np.savez(tmp_path / "wrong.npz", landmarks=np.zeros((3, 42, 2)))
    with pytest.raises(FileFormatError, match=r"\(F, 68, 2\)"):
        read_ibug68(tmp_path / "wrong.npz")


# ------------------------------------------------------------------ MediaPipe FaceMesh
@pytest.mark.parametrize("n,d", [(478, 2), (468, 3)])
def test_facemesh_round_trips_and_the_35_points(tmp_path, n, d):
    F = 3
    pts = RNG.uniform(50, 600, (F, n, d))
    pts[1] = np.nan
    rec = FaceMeshTrack(frame=np.arange(F), points=pts, success=np.array([1, 0, 1], bool),
                        image_size=(640, 480), video_sha256="cd" * 32)
    write_facemesh_csv(tmp_path / "mp.csv", rec)
    write_facemesh_npz(tmp_path / "mp.npz", rec)
    for f in ("mp.csv", "mp.npz"):
        assert sniff_format(tmp_path / f) == "mediapipe478"
        got = read_facemesh(tmp_path / f)
        np.testing.assert_allclose(got.points, pts, rtol=1e-5, equal_nan=True)
        lt = read_landmark_track(tmp_path / f)
        assert lt.points == tuple(IBUG68_SUBSET) and len(lt.points) == 35
        assert lt.subset == "mediapipe35" and not lt.has_pose
        # the mapped points are FaceMesh's vertices of the table, nothing else
        np.testing.assert_allclose(lt.landmarks_2d[0], pts[0, list(FACEMESH_INDICES), :2],
                                   rtol=1e-5)
    assert read_facemesh(tmp_path / "mp.npz").video_sha256 == "cd" * 32


def test_facemesh_refuses_normalised_points_and_other_counts(tmp_path):
    rec = FaceMeshTrack(frame=np.arange(2), points=RNG.uniform(0, 1, (2, 478, 2)),
                        success=np.ones(2, bool))
    write_facemesh_npz(tmp_path / "norm.npz", rec)
    with pytest.raises(FileFormatError, match="normalised"):
        read_facemesh(tmp_path / "norm.npz")
    with pytest.raises(InputError, match="468 | 478"):
        FaceMeshTrack(frame=np.arange(2), points=np.zeros((2, 100, 2)), success=np.ones(2, bool))


# ------------------------------------------------------------------ sniffing and naming
def test_sniff_errors_and_point_set_names(tmp_path):
    (tmp_path / "odd.csv").write_text("frame,x_0,x_1,y_0,y_1\n0,1,2,3,4\n")
    with pytest.raises(FileFormatError, match="--format"):
        sniff_format(tmp_path / "odd.csv")
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(FileFormatError, match="suffix"):
        sniff_format(tmp_path / "a.txt")
    with pytest.raises(FileFormatError, match="not found"):
        sniff_format(tmp_path / "nope.csv")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileFormatError, match="track.csv nor .pts"):
        sniff_format(tmp_path / "empty")
    with pytest.raises(InputError, match="unknown track format"):
        read_landmark_track(tmp_path / "odd.csv", "xyz")
    assert point_set_name(range(68)) == "ibug68"
    assert point_set_name(IBUG68_INDICES) == "facemanifold42"
    assert point_set_name(IBUG68_SUBSET) == "mediapipe35"
    common = sorted(set(IBUG68_INDICES) & set(IBUG68_SUBSET))
    assert point_set_name(common) == "ibug29"
    assert describe_points(common) == "iBUG 30, 32-59 (nose 5, eyes, outer lips)"
    assert describe_points(IBUG68_INDICES) == "iBUG 17-26, 28-59 (brows, nose 8, eyes, outer lips)"


def test_landmark_track_validates_its_arrays():
    with pytest.raises(InputError, match="ascending"):
        LandmarkTrack("x", "memory", (3, 2), "ibug2", np.arange(2), np.ones(2, bool),
                      np.zeros((2, 2, 2)))
    with pytest.raises(InputError, match="landmarks_2d"):
        LandmarkTrack("x", "memory", (2, 3), "ibug2", np.arange(2), np.ones(2, bool),
                      np.zeros((2, 3, 2)))
    with pytest.raises(InputError, match="increasing"):
        LandmarkTrack("x", "memory", (2, 3), "ibug2", np.array([1, 1]), np.ones(2, bool),
                      np.zeros((2, 2, 2)))
