"""A render records its video's identity (render.json ``video``), a track of it matches,
and the benchmark runs the real peers on a real render."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facemanifold.cli import main
from facemanifold.evaluation.tracking import TrackMismatchError, evaluate_tracking
from facemanifold.io.ibug68 import Ibug68Track, write_ibug68_npz
from facemanifold.io.video import video_sha256

pytestmark = pytest.mark.blender
QUICK = Path(__file__).resolve().parents[2] / "scenes" / "quick.toml"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    home = tmp_path_factory.mktemp("home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(home / "cache"))
        mp.setenv("BLENDER_USER_RESOURCES", str(home / "user"))
        out = tmp_path_factory.mktemp("quick") / "r"
        assert main(["render", str(QUICK), "--out", str(out), "--no-progress"]) == 0
        gt_only = tmp_path_factory.mktemp("quick_gt") / "r"
        assert main(["render", str(QUICK), "--out", str(gt_only), "--gt-only",
                     "--no-progress"]) == 0
    return out, gt_only


def test_render_json_records_the_video(quick, tmp_path):
    out, gt_only = quick
    info = json.loads((out / "render.json").read_text())
    assert info["video"] == {"sha256": video_sha256(out / "video.mp4"), "frames": 10,
                             "image_size": [320, 240]}
    assert json.loads((gt_only / "render.json").read_text())["video"] is None
    # a track that records this video matches; another video's does not
    from facemanifold.io.groundtruth import load_groundtruth

    gt = load_groundtruth(out)
    lm = np.asarray(gt.landmarks68_2d)
    rec = Ibug68Track(np.arange(10), lm, np.ones(10, bool), image_size=(320, 240),
                      video_sha256=info["video"]["sha256"])
    write_ibug68_npz(tmp_path / "t.npz", rec)
    m = evaluate_tracking(tmp_path / "t.npz", out, tmp_path / "ev", plots=False)
    assert m["checks"]["video_sha256"] == "matched" and m["nme"]["68"]["mean"] < 1e-6
    write_ibug68_npz(tmp_path / "o.npz", Ibug68Track(np.arange(10), lm, np.ones(10, bool),
                                                     video_sha256="f" * 64))
    with pytest.raises(TrackMismatchError, match="video identity"):
        evaluate_tracking(tmp_path / "o.npz", out, tmp_path / "ev")
    # without its video, the render's identity is render.json's record
    (tmp_path / "copy").mkdir()
    for f in ("groundtruth.json", "render.json"):
        (tmp_path / "copy" / f).write_bytes((out / f).read_bytes())
    with pytest.raises(TrackMismatchError, match="video identity"):
        evaluate_tracking(tmp_path / "o.npz", tmp_path / "copy", tmp_path / "ev")


def test_benchmark_runs_the_real_peers_on_a_render(quick, tmp_path):
    out, _ = quick
    det = tmp_path / "det.npz"
    assert main(["train-detectors", str(out), "--out", str(det)]) == 0
    assert main(["benchmark", str(out), "--model", "none", "--detectors", str(det), "--out",
                 str(tmp_path / "b"), "--no-progress"]) == 0
    doc = json.loads((tmp_path / "b" / "benchmark.json").read_text())
    s = doc["sequences"]["r"]
    assert s["common"]["n"] == 29 and s["frames"] == 10
    for name in ("facemanifold", "dlib", "mediapipe"):
        r = s["trackers"][name]
        assert r["success_rate"] > 0.5, name  # each finds the face
        assert r["nme"]["common"]["mean"] < 0.2, name
    assert s["trackers"]["dlib"]["nme"]["68"] is not None
    assert doc["pinning"]["all_threads_on_cpu"]
