"""Tracking speed: end-to-end frames per second on one core, and time per stage.

Run: ``python benchmarks/bench_tracking.py`` (prints the rows as JSON). The sequence is
the synthetic textured face of ``facemanifold.tracking.synthetic`` at 640x480 (the
paper's resolution) with no prior and with a linear stand-in prior; the manifold model's
own inference time is benchmarked by the manifold engineer and adds to ``prior``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import json  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

TARGET_FPS = 30.0


def run() -> list[dict]:
    cv2.setNumThreads(1)
    from facemanifold.landmarks import EXPRESSIONS
    from facemanifold.tracking.backproject import FaceSurface
    from facemanifold.tracking.detectors import LandmarkDetectors
    from facemanifold.tracking.synthetic import make_sequence
    from facemanifold.tracking.tracker import Inference, NoPrior, Tracker

    size, focal = (640, 480), 840.0
    train = make_sequence(30, size=size, focal=focal, seed=0, yaw_amp=25)
    test = make_sequence(60, size=size, focal=focal, seed=0, yaw_amp=20, phase=1.3)
    det = LandmarkDetectors().fit(train.frames, train.landmarks_2d, train.euler_deg[:, 0])
    surf = FaceSurface(train.face.mesh(), train.face.neutral_shape)

    class LinearPrior:
        expressions = EXPRESSIONS

        def __init__(self, face):
            B = np.array([(face.shape({e: 1.0}) - face.neutral_shape).ravel() for e in EXPRESSIONS])
            _, s, Vt = np.linalg.svd(B, full_matrices=False)
            self.V = Vt[s > 1e-6]

        def infer(self, X):
            z = np.zeros(8)
            return Inference(self.V.T @ (self.V @ X), z, z, z)

    rows = []
    for name, prior in (("no_prior", NoPrior()), ("linear_prior", LinearPrior(train.face))):
        trk = Tracker(det, surf, test.K, prior)
        trk.step(test.frames[0])  # initialisation is timed separately
        init_s = trk.timings.get("initialise", 0.0)
        trk.timings.clear()
        t0, c0 = time.perf_counter(), time.process_time()
        res = [trk.step(f) for f in test.frames[1:]]
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        n = len(res)
        err = np.mean([np.linalg.norm(r.landmarks_2d - test.landmarks_2d[i + 1], axis=1).mean()
                       for i, r in enumerate(res) if r.success])
        rows.append({"name": f"track_fps_{name}", "value": n / dt, "unit": "frames/s",
                     "target": TARGET_FPS})
        # CPU time is less sensitive than wall time to other jobs on a shared machine
        rows.append({"name": f"track_fps_cpu_{name}", "value": n / dc, "unit": "frames/s (CPU)",
                     "target": TARGET_FPS})
        for stage, s in sorted(trk.timings.items()):
            rows.append({"name": f"stage_{stage}_{name}", "value": 1000 * s / n,
                         "unit": "ms/frame", "target": None})
        rows.append({"name": f"initialise_{name}", "value": 1000 * init_s, "unit": "ms",
                     "target": None})
        rows.append({"name": f"landmark_error_{name}", "value": float(err), "unit": "px",
                     "target": 1.5})
        rows.append({"name": f"lost_frames_{name}", "value": int(sum(not r.success for r in res)),
                     "unit": "frames", "target": 0})
    return rows


if __name__ == "__main__":
    for r in run():
        print(json.dumps(r))
