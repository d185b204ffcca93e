"""Landmark detectors find their patch on held-out synthetic images; save/load round trip."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError, NotFittedError
from facemanifold.tracking.detectors import LandmarkDetectors, similarity_fit
from facemanifold.tracking.synthetic import make_sequence


@pytest.fixture(scope="module")
def data():
    train = make_sequence(16, seed=3, yaw_amp=10, expressions=("surprise",))
    test = make_sequence(5, seed=3, yaw_amp=8, phase=2.0, expressions=("joy",))
    return train, test


@pytest.fixture(scope="module")
def linear(data):
    train, _ = data
    return LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d)


def test_detects_patch_on_unseen_frames(data, linear):
    _, test = data
    rng = np.random.default_rng(0)
    errs, errs0 = [], []
    for f in range(len(test.frames)):
        gt = test.landmarks_2d[f]
        pred = gt + rng.normal(0, 2.0, gt.shape)
        det = linear.detect(test.frames[f], pred)
        errs.append(np.linalg.norm(det.points - gt, axis=1))
        errs0.append(np.linalg.norm(pred - gt, axis=1))
        assert det.confidence.shape == (42,) and np.all((det.confidence >= 0) & (det.confidence <= 1))
    errs, errs0 = np.concatenate(errs), np.concatenate(errs0)
    assert np.median(errs) < 0.6 < np.median(errs0)
    assert np.mean(errs) < 1.0


def test_save_load_round_trip(data, linear, tmp_path):
    _, test = data
    path = tmp_path / "det.npz"
    linear.save(path)
    again = LandmarkDetectors.load(path)
    a = linear.detect(test.frames[0], test.landmarks_2d[0] + 1.0)
    b = again.detect(test.frames[0], test.landmarks_2d[0] + 1.0)
    np.testing.assert_allclose(a.points, b.points, atol=1e-6)
    with np.load(path, allow_pickle=False) as z:  # never needs pickles
        assert "weights" in z.files


def test_boost_variant_trains_and_round_trips(data, tmp_path):
    train, test = data
    det = LandmarkDetectors(method="boost", n_views=1, weak_count=10).fit(
        train.frames[:6], train.landmarks_2d[:6])
    gt = test.landmarks_2d[0]
    r = det.detect(test.frames[0], gt + 1.5)
    assert np.median(np.linalg.norm(r.points - gt, axis=1)) < 2.0
    det.save(tmp_path / "b.npz")
    r2 = LandmarkDetectors.load(tmp_path / "b.npz").detect(test.frames[0], gt + 1.5)
    np.testing.assert_allclose(r.points, r2.points, atol=1e-6)


def test_similarity_fit_exact():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(10, 2))
    a, s = np.deg2rad(30), 1.7
    A = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    M = similarity_fit(src, src @ A.T + [3, -2])
    np.testing.assert_allclose(M, np.column_stack([A, [3, -2]]), atol=1e-9)


def test_errors(tmp_path, data):
    with pytest.raises(NotFittedError):
        LandmarkDetectors().detect(np.zeros((10, 10), np.uint8), np.zeros((42, 2)))
    with pytest.raises(InputError):
        LandmarkDetectors(method="svm").fit(data[0].frames[:2], data[0].landmarks_2d[:2])
    with pytest.raises(InputError):
        LandmarkDetectors().fit(data[0].frames[:2], data[0].landmarks_2d[:3])
    bad = tmp_path / "x.npz"
    np.savez(bad, a=np.zeros(3))
    with pytest.raises(FileFormatError):
        LandmarkDetectors.load(bad)
    with pytest.raises(FileFormatError):
        LandmarkDetectors.load(tmp_path / "missing.npz")


def test_lid_regressor_places_closing_lids_and_round_trips(tmp_path):
    from facemanifold.tracking.detectors import fit_lids, lid_indices, predict_lids

    train = make_sequence(16, seed=5, yaw_amp=6, expressions=("eyes_close",))
    test = make_sequence(5, seed=5, yaw_amp=5, phase=1.0, expressions=("eyes_close",))
    det = LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d)
    fit_lids(det, train.frames, train.landmarks_2d, n_jitter=3)
    ks = lid_indices()
    neutral = make_sequence(5, seed=5, yaw_amp=5, phase=1.0, expressions=())
    errs, errs0 = [], []
    for f in range(len(test.frames)):
        gt = test.landmarks_2d[f]
        est = gt.copy()
        est[ks] = neutral.landmarks_2d[f][ks]  # the lids stuck open, as the detectors do
        out = predict_lids(det, test.frames[f], est, est)
        errs.append(np.linalg.norm(out[ks] - gt[ks], axis=1))
        errs0.append(np.linalg.norm(est[ks] - gt[ks], axis=1))
    errs, errs0 = np.concatenate(errs), np.concatenate(errs0)
    assert errs0.mean() > 1.0 and errs.mean() < 0.6 * errs0.mean()
    det.save(tmp_path / "lid.npz")
    again = LandmarkDetectors.load(tmp_path / "lid.npz")
    np.testing.assert_allclose(again.lid_weights_, det.lid_weights_)
    # a file without the regressor (older detectors) still loads; lids then pass through
    det.lid_weights_ = None
    det.save(tmp_path / "old.npz")
    old = LandmarkDetectors.load(tmp_path / "old.npz")
    assert old.lid_weights_ is None
    est = test.landmarks_2d[0] + 0.5
    np.testing.assert_array_equal(predict_lids(old, test.frames[0], est, est), est)


def test_lid_regressor_takes_its_eye_frame_from_the_given_corners():
    """Corner detections pulled off by a closing lid skew the eye patch and misread the lid;
    ``corners`` (the tracker's estimate) spans the patch instead."""
    from facemanifold.tracking.detectors import _lid_indices, fit_lids, lid_indices, predict_lids

    train = make_sequence(16, seed=5, yaw_amp=6, expressions=("eyes_close",))
    test = make_sequence(5, seed=5, yaw_amp=5, phase=1.0, expressions=("eyes_close",))
    det = LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d)
    fit_lids(det, train.frames, train.landmarks_2d, n_jitter=3)
    ks, corners = lid_indices(), _lid_indices()[:, :2].ravel()
    err_bad, err_fixed = [], []
    for f in range(len(test.frames)):
        gt = test.landmarks_2d[f]
        bad = gt.copy()
        bad[corners] += [0.0, -2.5]  # both eyes' corners detected 2.5 px too high
        out_bad = predict_lids(det, test.frames[f], gt, bad)
        out_fixed = predict_lids(det, test.frames[f], gt, bad, corners=gt)
        np.testing.assert_array_equal(out_fixed[corners], bad[corners])  # corners pass through
        err_bad.append(np.linalg.norm(out_bad[ks] - gt[ks], axis=1))
        err_fixed.append(np.linalg.norm(out_fixed[ks] - gt[ks], axis=1))
    err_bad, err_fixed = np.concatenate(err_bad), np.concatenate(err_fixed)
    assert err_fixed.mean() < 0.6 < err_bad.mean()


def test_pose_bias_recovers_an_injected_offset_and_round_trips(data, linear, tmp_path):
    """Labels shifted by a known pose-dependent offset: fit_pose_bias must learn it, detect
    must subtract it given the pose (and leave detections alone without one)."""
    import copy

    from facemanifold.tracking.detectors import fit_pose_bias

    train, test = data
    det = copy.deepcopy(linear)
    shift = lambda eul: np.array([0.0, 0.08]) * eul[1] + np.array([0.05, 0.0]) * eul[0]  # noqa: E731
    labels = np.array([train.landmarks_2d[f] - shift(train.euler_deg[f])
                       for f in range(len(train.frames))])
    fit_pose_bias(det, train.frames, labels, train.euler_deg, n_jitter=2, start_px=0.5)
    assert det.pose_bias_.shape == (42, 2, 6) and det.landmark_sigma_.shape == (42,)
    errs, errs0 = [], []
    for f in range(len(test.frames)):
        yaw, pitch = test.euler_deg[f, :2]
        target = test.landmarks_2d[f] - shift(test.euler_deg[f])
        r = det.detect(test.frames[f], test.landmarks_2d[f], yaw_deg=yaw, pitch_deg=pitch)
        r0 = det.detect(test.frames[f], test.landmarks_2d[f], yaw_deg=yaw)  # no correction
        errs.append(np.linalg.norm(r.points - target, axis=1))
        errs0.append(np.linalg.norm(r0.points - target, axis=1))
    errs, errs0 = np.concatenate(errs), np.concatenate(errs0)
    assert errs0.mean() > 0.4  # the injected offset is visible uncorrected ...
    assert errs.mean() < 0.6 * errs0.mean()  # ... and mostly removed
    det.save(tmp_path / "bias.npz")
    again = LandmarkDetectors.load(tmp_path / "bias.npz")
    np.testing.assert_allclose(again.pose_bias_, det.pose_bias_)
    np.testing.assert_allclose(again.landmark_sigma_, det.landmark_sigma_)
    # a refit forgets the correction (it belongs to the old templates)
    det.fit(train.frames[:4], train.landmarks_2d[:4])
    assert det.pose_bias_ is None and det.landmark_sigma_ is None


def test_corrupt_pose_bias_is_a_file_format_error(linear, tmp_path):
    path = tmp_path / "det.npz"
    linear.save(path)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["pose_bias"] = np.zeros((42, 2, 5))
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(FileFormatError, match="pose bias"):
        LandmarkDetectors.load(bad)
    arrays["pose_bias"] = np.zeros((42, 2, 6))
    arrays["landmark_sigma"] = -np.ones(42)
    np.savez(bad, **arrays)
    with pytest.raises(FileFormatError, match="landmark_sigma"):
        LandmarkDetectors.load(bad)
