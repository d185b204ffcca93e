"""Landmark detectors find their patch on held-out synthetic images; fit learns all of
their state; the detectors file (version 2, and version 1 read) round trips."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError, NotFittedError
from facemanifold.testing.video import make_sequence
from facemanifold.tracking.detectors import LandmarkDetectors, similarity_fit


@pytest.fixture(scope="module")
def data():
    train = make_sequence(16, seed=3, yaw_amp=10, expressions=("surprise",))
    test = make_sequence(5, seed=3, yaw_amp=8, phase=2.0, expressions=("joy",))
    return train, test


@pytest.fixture(scope="module")
def linear(data):
    train, _ = data
    return LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d, eyelids=False,
                                            pose_bias=False)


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
        train.frames[:6], train.landmarks_2d[:6], eyelids=False, pose_bias=False)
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
        LandmarkDetectors(method="svm").fit(data[0].frames[:2], data[0].landmarks_2d[:2],
                                            pose_bias=False)
    with pytest.raises(InputError):
        LandmarkDetectors().fit(data[0].frames[:2], data[0].landmarks_2d[:3], pose_bias=False)
    with pytest.raises(InputError, match="euler_deg"):  # the pose bias needs the pose
        LandmarkDetectors().fit(data[0].frames[:2], data[0].landmarks_2d[:2])
    with pytest.raises(InputError, match="euler_deg"):  # (F, 3), not the yaw alone
        LandmarkDetectors().fit(data[0].frames[:2], data[0].landmarks_2d[:2],
                                data[0].euler_deg[:2, 0])
    bad = tmp_path / "x.npz"
    np.savez(bad, a=np.zeros(3))
    with pytest.raises(FileFormatError):
        LandmarkDetectors.load(bad)
    with pytest.raises(FileFormatError):
        LandmarkDetectors.load(tmp_path / "missing.npz")


def test_lid_regressor_places_closing_lids_and_round_trips(tmp_path):
    from facemanifold.tracking.detectors import lid_indices, predict_lids

    train = make_sequence(16, seed=5, yaw_amp=6, expressions=("eyes_close",))
    test = make_sequence(5, seed=5, yaw_amp=5, phase=1.0, expressions=("eyes_close",))
    det = LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d, eyelids=False,
                                           pose_bias=False)
    det._fit_eyelids(train.frames, train.landmarks_2d, n_jitter=3)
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
    from facemanifold.tracking.detectors import _lid_indices, lid_indices, predict_lids

    train = make_sequence(16, seed=5, yaw_amp=6, expressions=("eyes_close",))
    test = make_sequence(5, seed=5, yaw_amp=5, phase=1.0, expressions=("eyes_close",))
    det = LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d, eyelids=False,
                                           pose_bias=False)
    det._fit_eyelids(train.frames, train.landmarks_2d, n_jitter=3)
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
    """Labels shifted by a known pose-dependent offset: the pose-bias step of fit must learn
    it, detect must subtract it given the pose (and leave detections alone without one)."""
    import copy

    train, test = data
    det = copy.deepcopy(linear)
    shift = lambda eul: np.array([0.0, 0.08]) * eul[1] + np.array([0.05, 0.0]) * eul[0]  # noqa: E731
    labels = np.array([train.landmarks_2d[f] - shift(train.euler_deg[f])
                       for f in range(len(train.frames))])
    det._fit_pose_bias(train.frames, labels, train.euler_deg, n_jitter=2, start_px=0.5)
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
    det.fit(train.frames[:4], train.landmarks_2d[:4], eyelids=False, pose_bias=False)
    assert det.pose_bias_ is None and det.landmark_sigma_ is None and det.lid_weights_ is None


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


def _state(det) -> dict:
    """Every learnt array of a detector set (None where not learnt)."""
    return {k: getattr(det, k) for k in (
        "ref_shape_", "canvas_size_", "weights_", "bias_", "gain_", "trained_", "psr_threshold_",
        "reliability_", "lid_weights_", "pose_bias_", "landmark_sigma_",
        "neutral_shape_")}


def _assert_same_state(a: dict, b: dict) -> None:
    for k in a:
        if a[k] is None or b[k] is None:
            assert a[k] is None and b[k] is None, k
        else:
            assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k


def _visible(train) -> np.ndarray:
    vis = np.ones(train.landmarks_2d.shape[:2], bool)
    vis[::3, 5] = False  # an occluded landmark now and then
    return vis


@pytest.fixture(scope="module")
def full(data):
    """Detectors with everything fit learns: patch experts, lid regressor, pose bias."""
    train, _ = data
    S0 = train.face.neutral_shape
    return LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d, train.euler_deg,
                                            _visible(train), neutral_shape=S0)


def test_fit_learns_all_state_as_its_steps_do(data, full):
    """fit = patch experts, then the lid regressor, then the pose bias at the tracker's default
    search settings, to the bit; every attribute the tracker reads is set."""
    from facemanifold.tracking.detectors import (
        DEFAULT_PRIOR_SIGMA,
        LID_FEATURES,
        LID_POSE_TERMS,
        default_search_radius,
    )
    from facemanifold.tracking.tracker import TrackerConfig

    train, _ = data
    step = LandmarkDetectors(n_views=1).fit(train.frames, train.landmarks_2d, train.euler_deg,
                                            _visible(train), eyelids=False, pose_bias=False)
    step._fit_eyelids(train.frames, train.landmarks_2d, euler_deg=train.euler_deg)
    cfg = TrackerConfig()
    assert cfg.detector_search_radius(6) == default_search_radius(6) == 9
    assert cfg.prior_sigma == DEFAULT_PRIOR_SIGMA
    step._fit_pose_bias(train.frames, train.landmarks_2d, train.euler_deg, _visible(train),
                        search_radius=cfg.detector_search_radius(step.train_radius),
                        prior_sigma=cfg.prior_sigma)
    step.neutral_shape_ = train.face.neutral_shape
    _assert_same_state(_state(full), _state(step))
    assert full.lid_weights_.shape == (2, LID_FEATURES * len(LID_POSE_TERMS) + 1, 2)
    assert full.pose_bias_.shape == (42, 2, 6) and full.landmark_sigma_.shape == (42,)
    assert np.isfinite(full.psr_threshold_) and full.reliability_.shape == (42,)
    # without the pose, the lid regressor is not pose-modulated and nothing else is learnt
    plain = LandmarkDetectors(n_views=1).fit(train.frames[:6], train.landmarks_2d[:6],
                                             pose_bias=False)
    assert plain.lid_weights_.shape == (2, LID_FEATURES + 1, 2)
    assert plain.pose_bias_ is None and plain.landmark_sigma_ is None
    assert plain.neutral_shape_ is None


def test_file_v2_names_every_parameter_and_round_trips(data, full, tmp_path):
    import json

    _, test = data
    path = tmp_path / "det.npz"
    full.save(path)
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta_json"].tobytes().decode("utf-8"))
        assert "params" not in z.files and "fparams" not in z.files  # nothing positional
    assert meta["format"] == "facemanifold.detectors" and meta["version"] == 2
    assert meta["params"] == {"method": "linear", "patch_size": 15, "train_radius": 6,
                              "sigma": 1.0, "ridge": 0.05, "n_views": 1, "view_yaw": 15.0,
                              "weak_count": 40, "ref_rms": 40.0, "blur": 1.0, "seed": 0}
    again = LandmarkDetectors.load(path)
    _assert_same_state(_state(full), _state(again))
    a = full.detect(test.frames[0], test.landmarks_2d[0] + 1.0, yaw_deg=3.0, pitch_deg=2.0)
    b = again.detect(test.frames[0], test.landmarks_2d[0] + 1.0, yaw_deg=3.0, pitch_deg=2.0)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.psr, b.psr)


def _write_v1(det: LandmarkDetectors, path) -> None:
    """A detectors file as version 1 wrote it (positional params, scalar format/version)."""
    arrays = dict(
        format=np.array("facemanifold.detectors"), version=np.array(1),
        method=np.array(det.method),
        params=np.array([det.patch_size, det.train_radius, det.n_views, det.weak_count, det.seed]),
        fparams=np.array([det.sigma, det.ridge, det.view_yaw,
                          np.nan if det.ref_rms is None else det.ref_rms, det.blur]),
        ref_shape=det.ref_shape_, canvas_size=np.array(det.canvas_size_), weights=det.weights_,
        bias=det.bias_, gain=det.gain_, trained=det.trained_,
        psr_threshold=np.array(det.psr_threshold_), reliability=det.reliability_,
        neutral_shape=det.neutral_shape_, lid_weights=det.lid_weights_,
        pose_bias=det.pose_bias_, landmark_sigma=det.landmark_sigma_)
    np.savez_compressed(path, **arrays)


def test_file_v1_still_reads(data, full, tmp_path):
    _, test = data
    _write_v1(full, tmp_path / "v1.npz")
    old = LandmarkDetectors.load(tmp_path / "v1.npz")
    _assert_same_state(_state(full), _state(old))
    assert old.method == "linear" and old.n_views == 1 and old.ref_rms == 40.0
    a = full.detect(test.frames[1], test.landmarks_2d[1] - 1.0, yaw_deg=-2.0, pitch_deg=1.0)
    b = old.detect(test.frames[1], test.landmarks_2d[1] - 1.0, yaw_deg=-2.0, pitch_deg=1.0)
    assert np.array_equal(a.points, b.points)
    # re-saved, it is a version-2 file with the same state
    old.save(tmp_path / "v2.npz")
    _assert_same_state(_state(old), _state(LandmarkDetectors.load(tmp_path / "v2.npz")))
    # a version-1 file without the optional parts (the oldest files) loads with them off
    with np.load(tmp_path / "v1.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files
                  if k not in ("psr_threshold", "reliability", "neutral_shape", "lid_weights",
                               "pose_bias", "landmark_sigma")}
    np.savez(tmp_path / "oldest.npz", **arrays)
    oldest = LandmarkDetectors.load(tmp_path / "oldest.npz")
    assert oldest.psr_threshold_ == 3.5 and np.array_equal(oldest.reliability_, np.ones(42))
    assert oldest.lid_weights_ is None and oldest.pose_bias_ is None
    assert oldest.landmark_sigma_ is None and oldest.neutral_shape_ is None


def _rewrite(src, dst, change) -> None:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    np.savez(dst, **arrays)


def _set_meta(**fields):
    import json

    def change(arrays):
        meta = json.loads(arrays["meta_json"].tobytes().decode("utf-8"))
        for k, v in fields.items():
            if v is None:
                meta.pop(k)
            elif k == "params":
                meta["params"] = {**meta["params"], **v}
            else:
                meta[k] = v
        arrays["meta_json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    return change


@pytest.mark.parametrize(("change", "message"), [
    (lambda a: a.pop("meta_json"), "not a facemanifold detectors file"),
    (lambda a: a.update(meta_json=np.frombuffer(b"{nope", np.uint8)), "not valid JSON"),
    (lambda a: a.update(meta_json=np.zeros(3)), "uint8"),
    (_set_meta(format="something.else"), "not a facemanifold detectors file"),
    (_set_meta(version=3), "version 3"),
    (_set_meta(params={"patch_size": 4}), "bad detector parameters"),
    (_set_meta(params={"colour": "red"}), "params"),
    (_set_meta(psr_threshold="high"), "psr_threshold"),
    (lambda a: a.pop("weights"), "'weights' is missing"),
    (lambda a: a.update(weights=np.zeros((1, 42, 13, 13), np.float32)), "'weights' has shape"),
    (lambda a: a.update(ref_shape=np.full((42, 2), np.nan)), "NaN"),
    (lambda a: a.update(canvas_size=np.array([0, 10])), "canvas_size"),
    (lambda a: a.update(trained=np.ones((1, 42))), "'trained' has dtype"),
    (lambda a: a.update(lid_weights=np.zeros((2, 7, 2))), "lid regressor"),
    (lambda a: a.update(pose_bias=np.zeros((42, 2, 5))), "pose bias"),
    (lambda a: a.update(landmark_sigma=-np.ones(42)), "landmark_sigma"),
    (lambda a: a.update(neutral_shape=np.zeros((41, 3))), "'neutral_shape' has shape"),
], ids=["no-meta", "bad-json", "meta-dtype", "format", "version", "bad-param", "unknown-param",
        "psr", "missing-array", "array-shape", "nan", "canvas", "dtype", "lids", "pose-bias",
        "sigma", "neutral-shape"])
def test_corrupt_files_are_file_format_errors(full, tmp_path, change, message):
    full.save(tmp_path / "good.npz")
    _rewrite(tmp_path / "good.npz", tmp_path / "bad.npz", change)
    with pytest.raises(FileFormatError, match=message):
        LandmarkDetectors.load(tmp_path / "bad.npz")


def test_unreadable_and_bad_v1_files(full, tmp_path):
    full.save(tmp_path / "good.npz")
    data = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FileFormatError, match="not a readable NPZ"):
        LandmarkDetectors.load(tmp_path / "cut.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(FileFormatError, match="not a readable NPZ"):
        LandmarkDetectors.load(tmp_path / "text.npz")
    _write_v1(full, tmp_path / "v1.npz")
    _rewrite(tmp_path / "v1.npz", tmp_path / "v1_version.npz",
             lambda a: a.update(version=np.array(7)))
    with pytest.raises(FileFormatError, match="version 7"):
        LandmarkDetectors.load(tmp_path / "v1_version.npz")
    _rewrite(tmp_path / "v1.npz", tmp_path / "v1_params.npz",
             lambda a: a.update(params=np.array([15, 6])))
    with pytest.raises(FileFormatError, match="version-1 parameters"):
        LandmarkDetectors.load(tmp_path / "v1_params.npz")
    with np.load(tmp_path / "v1.npz", allow_pickle=False) as z:  # a pickled array is refused
        arrays = {k: z[k] for k in z.files}
    arrays["bias"] = np.array([object()], dtype=object)
    np.savez(tmp_path / "pickle.npz", **arrays)
    with pytest.raises(FileFormatError):
        LandmarkDetectors.load(tmp_path / "pickle.npz")
