"""Tracking speed: end-to-end frames per second on one core, and time per stage.

Run: ``python benchmarks/bench_tracking.py [--render DIR --model MODEL.npz [--detectors
DET.npz] [--frames N]]`` (prints the rows as JSON); ``benchmarks/run_all.py`` reads the
same inputs from the environment (``FACEMANIFOLD_BENCH_RENDER``, ``..._MODEL``,
``..._DETECTORS``, ``..._FRAMES``).

Two kinds of rows:

- ``*_real_tv``: the real tracker (Algorithm 3, default
  ``TrackerConfig``) with the real Tensor Voting expression model on a rendered test video
  (``DIR/video.mp4``, ``camera.json``, ``face.ply``; e.g. ``facemanifold render
  scenes/test.toml`` + ``train`` + ``train-detectors``, see README). Frames are decoded
  inside the timed loop (end to end, as ``facemanifold track`` measures it); the first
  frame (initialisation from pixels) is timed apart. fps by wall clock and by CPU time
  (the CPU figure is the one to compare on a shared machine), ms of CPU per stage, the
  prior's CPU ms per ``infer`` call and the calls per frame, and the 2-D landmark error
  against ``groundtruth.json`` when the render has one. Without these inputs a row says
  so: producing a trained model takes renders of all eight expressions (minutes of
  Blender), too much for a benchmark to make itself.
- ``*_no_prior`` / ``*_linear_prior``: the synthetic textured face of
  ``facemanifold.testing.video`` at 640x480 with no prior and a linear stand-in
  prior (no inputs needed; detection, LK, pose and back-projection only).

One core: BLAS/OpenMP threads 1 and ``cv2.setNumThreads(1)`` before anything runs, and
the process pinned to one CPU where the OS allows it.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

TARGET_FPS = 30.0
ENV = "FACEMANIFOLD_BENCH_"


def _one_core() -> int | None:
    cv2.setNumThreads(1)
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError):
        return None


class _CpuStageClock:
    """While active, ``time.perf_counter`` (the tracker's stage clock) reads CPU time, so
    ``Tracker.timings`` are CPU seconds per stage; wall time comes from ``time.monotonic``."""

    def __enter__(self):
        self._saved = time.perf_counter
        time.perf_counter = time.process_time
        return self

    def __exit__(self, *exc):
        time.perf_counter = self._saved
        return False


def _stage_rows(trk, n: int, suffix: str) -> list[dict]:
    return [{"name": f"stage_{stage}_{suffix}", "value": 1000 * s / n, "unit": "ms/frame (CPU)",
             "target": None} for stage, s in sorted(trk.timings.items())]


def run_real(render: str | os.PathLike, model: str | os.PathLike,
             detectors: str | os.PathLike | None = None, frames: int | None = 150) -> list[dict]:
    """Rows for the real tracker + Tensor Voting model on a rendered video (see module doc)."""
    import trimesh

    from facemanifold.io.camera import read_camera
    from facemanifold.io.face_mesh import read_face_mesh
    from facemanifold.io.video import iter_video
    from facemanifold.tracking import load_prior
    from facemanifold.tracking.backproject import FaceSurface
    from facemanifold.tracking.detectors import LandmarkDetectors
    from facemanifold.tracking.tracker import Tracker

    render, model = Path(render), Path(model)
    detectors = Path(detectors) if detectors else model.parent / "detectors.npz"
    K = read_camera(render / "camera.json").K
    face = read_face_mesh(render / "face.ply")
    prior, S0_model = load_prior(model)
    S0 = face.neutral_shape
    surface = FaceSurface(trimesh.Trimesh(face.vertices, face.faces, process=False),
                          S0 if S0 is not None else S0_model)
    det = LandmarkDetectors.load(detectors)
    trk = Tracker(det, surface, K, prior)
    # count the tracker's prior calls (its prior may wrap the model, e.g. the grouped one)
    # and the model's Algorithm-2 runs; functools.wraps keeps the signatures
    counts = {"infer": 0, "project": 0}

    def counted(fn, key):
        @functools.wraps(fn)
        def wrapper(*a, **kw):
            counts[key] += 1
            return fn(*a, **kw)
        return wrapper

    trk.prior.infer = counted(trk.prior.infer, "infer")
    curve = getattr(prior, "curve_", None)
    if curve is not None:
        curve.project = counted(curve.project, "project")
    limit = None if frames is None else frames + 1
    video = iter(iter_video(render / "video.mp4", max_frames=limit))
    first = next(video)
    c0 = time.process_time()
    trk.step(first)
    init_cpu = time.process_time() - c0
    trk.timings.clear()
    counts.update(infer=0, project=0)
    res, decode = [], 0.0
    with _CpuStageClock():
        t0, c0 = time.monotonic(), time.process_time()
        while True:
            d0 = time.process_time()
            frame = next(video, None)
            decode += time.process_time() - d0
            if frame is None:
                break
            res.append(trk.step(frame))
        dt, dc = time.monotonic() - t0, time.process_time() - c0
    n = len(res)
    sfx = "real_tv"
    rows = [
        {"name": f"track_fps_{sfx}", "value": n / dt, "unit": "frames/s", "target": TARGET_FPS},
        {"name": f"track_fps_cpu_{sfx}", "value": n / dc, "unit": "frames/s (CPU)",
         "target": TARGET_FPS},
        *_stage_rows(trk, n, sfx),
        {"name": f"stage_decode_{sfx}", "value": 1000 * decode / n, "unit": "ms/frame (CPU)",
         "target": None},
        {"name": f"prior_calls_{sfx}", "value": counts["infer"] / n, "unit": "calls/frame",
         "target": None},
        {"name": f"prior_ms_per_call_{sfx}", "value": 1000 * trk.timings.get("prior", 0.0)
         / max(counts["infer"], 1), "unit": "ms/call (CPU, incl. the tracker's bookkeeping)",
         "target": None},
        {"name": f"manifold_projections_{sfx}", "value": counts["project"] / n,
         "unit": "Algorithm-2 runs (8 manifolds each)/frame", "target": None},
        {"name": f"initialise_{sfx}", "value": 1000 * init_cpu, "unit": "ms (CPU)",
         "target": None},
        {"name": f"lost_frames_{sfx}", "value": int(sum(not r.success for r in res)),
         "unit": "frames", "target": 0},
        {"name": f"frames_{sfx}", "value": n, "unit": "frames", "target": None,
         "note": f"{render / 'video.mp4'}; model {model}"},
    ]
    if (render / "groundtruth.json").is_file():
        from facemanifold.io.groundtruth import load_groundtruth

        gt = load_groundtruth(render).landmarks_2d
        err = [np.linalg.norm(r.landmarks_2d - gt[i + 1], axis=1).mean()
               for i, r in enumerate(res) if r.success and i + 1 < len(gt)]
        rows.append({"name": f"landmark_error_{sfx}", "value": float(np.mean(err)),
                     "unit": "px", "target": 1.5})
    return rows


def run_synthetic() -> list[dict]:
    from facemanifold.landmarks import EXPRESSIONS
    from facemanifold.manifold.prior import Inference, NoPrior
    from facemanifold.testing.video import make_sequence
    from facemanifold.tracking.backproject import FaceSurface
    from facemanifold.tracking.detectors import LandmarkDetectors
    from facemanifold.tracking.tracker import Tracker

    size, focal = (640, 480), 840.0
    train = make_sequence(30, size=size, focal=focal, seed=0, yaw_amp=25)
    test = make_sequence(60, size=size, focal=focal, seed=0, yaw_amp=20, phase=1.3)
    det = LandmarkDetectors().fit(train.frames, train.landmarks_2d, train.euler_deg,
                                  eyelids=False, pose_bias=False)
    surf = FaceSurface(train.face.mesh(), train.face.neutral_shape)

    class LinearPrior:
        expressions = EXPRESSIONS

        def __init__(self, face):
            B = np.array([(face.shape({e: 1.0}) - face.neutral_shape).ravel() for e in EXPRESSIONS])
            _, s, Vt = np.linalg.svd(B, full_matrices=False)
            self.V = Vt[s > 1e-6]

        def infer(self, X, *, noise_mm=None):
            z = np.zeros(8)
            return Inference(self.V.T @ (self.V @ X), z, z, z)

    rows = []
    for name, prior in (("no_prior", NoPrior()), ("linear_prior", LinearPrior(train.face))):
        trk = Tracker(det, surf, test.K, prior)
        c0 = time.process_time()
        trk.step(test.frames[0])  # initialisation is timed separately
        init_cpu = time.process_time() - c0
        trk.timings.clear()
        with _CpuStageClock():
            t0, c0 = time.monotonic(), time.process_time()
            res = [trk.step(f) for f in test.frames[1:]]
            dt, dc = time.monotonic() - t0, time.process_time() - c0
        n = len(res)
        err = np.mean([np.linalg.norm(r.landmarks_2d - test.landmarks_2d[i + 1], axis=1).mean()
                       for i, r in enumerate(res) if r.success])
        rows.append({"name": f"track_fps_{name}", "value": n / dt, "unit": "frames/s",
                     "target": TARGET_FPS})
        # CPU time is less sensitive than wall time to other jobs on a shared machine
        rows.append({"name": f"track_fps_cpu_{name}", "value": n / dc, "unit": "frames/s (CPU)",
                     "target": TARGET_FPS})
        rows += _stage_rows(trk, n, name)
        rows.append({"name": f"initialise_{name}", "value": 1000 * init_cpu, "unit": "ms (CPU)",
                     "target": None})
        rows.append({"name": f"landmark_error_{name}", "value": float(err), "unit": "px",
                     "target": 1.5})
        rows.append({"name": f"lost_frames_{name}", "value": int(sum(not r.success for r in res)),
                     "unit": "frames", "target": 0})
    return rows


def run(render: str | None = None, model: str | None = None, detectors: str | None = None,
        frames: int | None = None, synthetic: bool = True) -> list[dict]:
    """All rows; inputs of the real rows default to the ``FACEMANIFOLD_BENCH_*`` variables."""
    cpu = _one_core()
    render = render or os.environ.get(ENV + "RENDER")
    model = model or os.environ.get(ENV + "MODEL")
    detectors = detectors or os.environ.get(ENV + "DETECTORS")
    if frames is None:
        frames = int(os.environ.get(ENV + "FRAMES", "150"))
    rows = [{"name": "tracking_cpu", "value": cpu, "unit": "pinned CPU (None: not pinned)",
             "target": None}]
    if render and model:
        rows += run_real(render, model, detectors, frames if frames > 0 else None)
    else:
        rows.append({"name": "track_fps_real_tv", "value": None, "unit": "frames/s",
                     "target": TARGET_FPS,
                     "note": "skipped: no rendered video and model given (--render DIR --model "
                             f"MODEL.npz, or {ENV}RENDER / {ENV}MODEL); a trained model needs "
                             "renders of all eight expressions, too slow to make here. The "
                             "synthetic rows below have no Tensor Voting prior."})
    if synthetic:
        rows += run_synthetic()
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--render", help="render folder: video.mp4, camera.json, face.ply")
    ap.add_argument("--model", help="expression model .npz (facemanifold train)")
    ap.add_argument("--detectors", help="detectors .npz (default: next to the model)")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames after the first (0: all; default 150)")
    ap.add_argument("--no-synthetic", action="store_true", help="skip the synthetic rows")
    a = ap.parse_args()
    for r in run(a.render, a.model, a.detectors, a.frames, synthetic=not a.no_synthetic):
        print(json.dumps(r))
