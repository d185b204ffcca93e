"""groundtruth.json: write -> read with and without the 68 iBUG points, files from before
the 68 were recorded, and clear errors for malformed 68-point records."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError
from facemanifold.geometry import euler_to_rotation, project
from facemanifold.io.groundtruth import Camera, GroundTruth, load_groundtruth, save_groundtruth
from facemanifold.landmarks import EXPRESSIONS, IBUG68_INDICES, LANDMARK_NAMES

F = 3
K = np.array([[800.0, 0, 319.5], [0, 800.0, 239.5], [0, 0, 1]])


def _gt(with68: bool = True) -> GroundTruth:
    rng = np.random.default_rng(0)
    head68 = rng.normal(size=(F, 68, 3)) * 40
    R = np.stack([euler_to_rotation(5.0 * f, -3.0, 2.0) for f in range(F)])
    t = np.array([[0.0, 0.0, 650.0 + 10 * f] for f in range(F)])
    cam68 = np.einsum("fij,flj->fli", R, head68) + t[:, None]
    vis68 = rng.uniform(size=(F, 68)) > 0.2
    sub = list(IBUG68_INDICES)
    extra68 = {}
    if with68:
        extra68 = dict(landmarks68_2d=np.stack([project(c, K) for c in cam68]),
                       landmarks68_3d_camera=cam68, landmarks68_3d_head=head68, visible68=vis68)
    return GroundTruth(
        image_size=(640, 480), fps=25.0, camera=Camera(K=K, R=np.eye(3), t=np.zeros(3)),
        landmark_names=list(LANDMARK_NAMES), ibug68=sub, expressions=list(EXPRESSIONS),
        neutral_shape=head68[0, sub], frame_index=np.arange(F),
        landmarks_2d=np.stack([project(c, K) for c in cam68[:, sub]]),
        landmarks_3d_camera=cam68[:, sub], landmarks_3d_head=head68[:, sub],
        visible=vis68[:, sub], head_R=R, head_t=t, euler_deg=np.zeros((F, 3)),
        activations=np.zeros((F, 8)), **extra68)


def test_round_trip_with_the_68_points(tmp_path):
    gt = _gt()
    save_groundtruth(tmp_path / "groundtruth.json", gt)
    back = load_groundtruth(tmp_path)
    assert back.has_ibug68
    for name in ("landmarks68_2d", "landmarks68_3d_camera", "landmarks68_3d_head"):
        np.testing.assert_allclose(getattr(back, name), getattr(gt, name), atol=5e-7)
    np.testing.assert_array_equal(back.visible68, gt.visible68)
    assert back.visible68.dtype == bool and back.landmarks68_2d.shape == (F, 68, 2)
    # the 42 are rows ibug68 of the 68
    np.testing.assert_array_equal(back.landmarks68_2d[:, back.ibug68], back.landmarks_2d)
    np.testing.assert_array_equal(back.visible68[:, back.ibug68], back.visible)
    doc = json.loads((tmp_path / "groundtruth.json").read_text())
    rec = doc["frames"][0]["ibug68"]
    assert sorted(rec) == ["landmarks_2d", "landmarks_3d_camera", "landmarks_3d_head", "visible"]
    assert "ibug68" not in back.extra  # a per-frame record, not an unknown top-level key


def test_the_42_point_keys_do_not_change_with_the_68(tmp_path):
    save_groundtruth(tmp_path / "a.json", _gt(with68=True))
    save_groundtruth(tmp_path / "b.json", _gt(with68=False))
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    for fa in a["frames"]:
        del fa["ibug68"]
    assert a == b


def test_files_without_the_68_still_read(tmp_path):
    save_groundtruth(tmp_path / "groundtruth.json", _gt(with68=False))
    gt = load_groundtruth(tmp_path)
    assert not gt.has_ibug68
    assert gt.landmarks68_2d is None and gt.visible68 is None and gt.landmarks68_3d_head is None
    assert gt.landmarks_2d.shape == (F, 42, 2)


def _edit(tmp_path, fn) -> None:
    save_groundtruth(tmp_path / "groundtruth.json", _gt())
    doc = json.loads((tmp_path / "groundtruth.json").read_text())
    fn(doc)
    (tmp_path / "groundtruth.json").write_text(json.dumps(doc))


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["frames"][1].pop("ibug68"), "frame 1 has no ibug68"),
    (lambda d: d["frames"][0]["ibug68"].pop("visible"), r"frames\[0\].ibug68 has no visible"),
    (lambda d: d["frames"][2].__setitem__("ibug68", [1, 2]), r"frames\[2\].ibug68 must be an object"),
    (lambda d: [f["ibug68"]["landmarks_2d"].pop() for f in d["frames"]],
     r"ibug68.landmarks_2d has shape \(3, 67, 2\), expected \(3, 68, 2\)"),
    (lambda d: d["frames"][1]["ibug68"]["landmarks_3d_head"][4].__setitem__(0, "x"),
     "ibug68.landmarks_3d_head is not numeric"),
    (lambda d: d["frames"][1]["ibug68"]["landmarks_3d_camera"][4].__setitem__(0, None),
     "ibug68.landmarks_3d_camera"),
])
def test_malformed_68_point_records_are_clear_errors(tmp_path, edit, match):
    _edit(tmp_path, edit)
    with pytest.raises(FileFormatError, match=match):
        load_groundtruth(tmp_path)


def test_writer_refuses_partial_68_point_fields(tmp_path):
    gt = _gt()
    gt.visible68 = None
    with pytest.raises(InputError, match="all four 68-point fields or none"):
        save_groundtruth(tmp_path / "g.json", gt)
    gt = _gt()
    gt.landmarks68_2d = gt.landmarks68_2d[:, :42]
    with pytest.raises(InputError, match="shape"):
        save_groundtruth(tmp_path / "g.json", gt)
    assert not (tmp_path / "g.json").exists()
