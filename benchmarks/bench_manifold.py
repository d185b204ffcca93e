"""Expression-manifold figures: training time, per-frame inference latency, Algorithm 1 latency.

Realistic sizes: eight synthetic curved manifolds (facemanifold.testing.shapes),
40 frames each (41 samples with the neutral) in R^126, like one rendered training
sequence per expression (``scenes/train/*.toml``: 40 frames). Set
``FACEMANIFOLD_BENCH_RENDERS`` to a folder of render folders to train on those instead.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from facemanifold.landmarks import EXPRESSIONS  # noqa: E402
from facemanifold.manifold.model import ExpressionModel  # noqa: E402
from facemanifold.testing.shapes import deformation, neutral_face, training_set  # noqa: E402


def _samples():
    root = os.environ.get("FACEMANIFOLD_BENCH_RENDERS")
    if root:
        from facemanifold.manifold.data import load_sequences, training_samples

        seqs = load_sequences(sorted(p for p in Path(root).iterdir() if p.is_dir()))
        samples, _ = training_samples(seqs)
        return samples, seqs[0].S0, f"renders in {root}"
    data = training_set(40)
    return {e: data[e][0] for e in EXPRESSIONS}, neutral_face(), "synthetic, 40 frames/expression"


def _latency(fn, n: int) -> float:
    """Median wall-clock seconds per call."""
    fn()  # warm up
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _cpu_per_call(fn, n: int) -> float:
    """CPU seconds of this process per call (robust to other processes on shared cores)."""
    fn()
    c0 = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - c0) / n


def run() -> list[dict]:
    samples, S0, what = _samples()
    t0, c0 = time.perf_counter(), time.process_time()
    model = ExpressionModel().fit(samples, S0=S0)
    train_s, train_cpu = time.perf_counter() - t0, time.process_time() - c0
    g = np.random.default_rng(0)
    X = deformation("joy", 0.6) + g.normal(0.0, 0.7, 126)
    infer_s = _latency(lambda: model.infer(X, noise_mm=0.7), 200)
    infer_cpu = _cpu_per_call(lambda: model.infer(X, noise_mm=0.7), 200)
    proj_s = _latency(lambda: model.curve_.project(X[None]), 200)
    trav_s = _latency(lambda: [model.project_on(e, X, method="traverse") for e in EXPRESSIONS], 3)
    batch = np.repeat(X[None], 1600, axis=0) + g.normal(0.0, 0.7, (1600, 126))
    batch_s = _latency(lambda: model.infer_batch(batch, noise_mm=0.7), 3) / len(batch)
    L = 0.37 * model.L_max["surprise"]
    alg1_s = _latency(lambda: model.synthesize("surprise", L), 500)
    alg1_tv_s = _latency(lambda: model.synthesize("surprise", L, method="traverse"), 5)
    n = sum(len(v) + 1 for v in samples.values())
    return [
        {"name": f"train 8 manifolds ({n} samples, {what})", "value": train_s, "unit": "s",
         "target": "<= 10 s"},
        {"name": "train 8 manifolds, CPU time of this process", "value": train_cpu, "unit": "s",
         "target": "<= 10 s"},
        {"name": "infer one frame: Alg. 2 x 8 + eq. 8-9 + eq. 11", "value": 1e3 * infer_s,
         "unit": "ms", "target": "<= 5 ms"},
        {"name": "infer one frame, CPU time", "value": 1e3 * infer_cpu, "unit": "ms",
         "target": "<= 5 ms"},
        {"name": "Alg. 2 x 8 on one frame (table, projection only)", "value": 1e3 * proj_s,
         "unit": "ms", "target": "<= 5 ms"},
        {"name": "infer, batch of 1600 frames, per frame", "value": 1e3 * batch_s, "unit": "ms",
         "target": None},
        {"name": "Alg. 2 x 8 on one frame (live Tensor Voting)", "value": 1e3 * trav_s,
         "unit": "ms", "target": None},
        {"name": "Alg. 1, one L (table)", "value": 1e6 * alg1_s, "unit": "us", "target": None},
        {"name": "Alg. 1, one L (live Tensor Voting)", "value": 1e3 * alg1_tv_s, "unit": "ms",
         "target": None},
    ]


if __name__ == "__main__":
    for row in run():
        print(f"{row['name']:<58} {row['value']:10.3f} {row['unit']:<3} {row['target'] or ''}")
