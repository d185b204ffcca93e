"""Speed of the Tensor Voting engine in R^126 (42 landmarks x 3).

Run ``python benchmarks/bench_tensor_voting.py``; a suite runner calls ``run()``.
Samples lie on a noisy smooth 1-D curve, like an expression manifold. BLAS is
pinned to one thread before numpy loads (``OPENBLAS_NUM_THREADS=1``; the library
itself never sets it): the matrices here are small, and threads competing for
shared cores only add latency. Queries are timed with both eigen-solvers
(``solver="fast"``, the default, and ``"exact"``) and their answers compared.
Figures on a shared machine depend on its load: the 1-minute load average is
printed beside each one, and CPU (thread) time is less sensitive than wall time.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from facemanifold import TensorVoting  # noqa: E402

AMBIENT = 126
FIT_TARGETS_S = {100: None, 500: 1.0, 2000: None}
QUERY_TARGET_MS = 0.25


def expression_like_curve(n: int, rng: np.random.Generator, noise: float = 0.002) -> np.ndarray:
    """n samples of a smooth curve in R^126 with Gaussian noise (per coordinate)."""
    t = np.sort(rng.uniform(0.0, 1.0, n))
    freqs = np.arange(1, 4) * np.pi
    amp_sin = rng.normal(size=(3, AMBIENT)) / np.sqrt(AMBIENT)
    amp_cos = rng.normal(size=(3, AMBIENT)) / np.sqrt(AMBIENT)
    phase = t[:, None] * freqs[None, :]
    points = np.sin(phase) @ amp_sin + np.cos(phase) @ amp_cos
    return points + noise * rng.normal(size=points.shape)


def time_fit(n: int, repeats: int = 3) -> tuple[float, float, TensorVoting]:
    """Best wall-clock and CPU seconds of ``fit`` over ``repeats`` runs."""
    X = expression_like_curve(n, np.random.default_rng(n))
    best_wall = best_cpu = np.inf
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        tv = TensorVoting().fit(X)
        best_cpu = min(best_cpu, time.process_time() - cpu)
        best_wall = min(best_wall, time.perf_counter() - wall)
    return best_wall, best_cpu, tv


def query_points(tv: TensorVoting, calls: int) -> np.ndarray:
    """Receivers near the samples (0.2 sigma away): steps of a manifold traversal."""
    rng = np.random.default_rng(1)
    X = tv.X_
    return X[rng.integers(0, len(X), calls)] + 0.2 * tv.sigma_ * rng.normal(
        size=(calls, X.shape[1])
    ) / np.sqrt(X.shape[1])


def time_query(
    tv: TensorVoting, calls: int = 2000, max_voters: int | None = None, solver: str = "fast"
) -> tuple[float, float, float]:
    """Median single-point ``query(x, dim=1)`` wall and CPU (thread) time in ms, mean voters."""
    if max_voters is not None:
        tv._max_voters = max_voters  # same fitted model, fewer voters per receiver
    points = query_points(tv, calls)
    for y in points[:50]:  # warm-up
        tv.query(y, dim=1, solver=solver)
    wall = np.empty(calls)
    cpu = np.empty(calls)
    voters = np.empty(calls)
    for i, y in enumerate(points):
        start, start_cpu = time.perf_counter(), time.thread_time()
        result = tv.query(y, dim=1, solver=solver)
        cpu[i] = time.thread_time() - start_cpu
        wall[i] = time.perf_counter() - start
        voters[i] = result.n_voters[0]
    return float(np.median(wall) * 1e3), float(np.median(cpu) * 1e3), float(voters.mean())


def solver_agreement(tv: TensorVoting, calls: int = 500) -> tuple[float, float]:
    """Largest tangent angle (degrees) and relative saliency gap, fast vs exact solver."""
    points = query_points(tv, calls)
    fast = tv.query(points, dim=1, solver="fast")
    exact = tv.query(points, dim=1, solver="exact")
    cos = np.abs(np.einsum("md,md->m", fast.tangents[:, :, 0], exact.tangents[:, :, 0]))
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))).max()
    voted = exact.saliency > 0
    rel = (np.abs(fast.saliency - exact.saliency)[voted] / exact.saliency[voted]).max()
    return float(angle), float(rel)


def run() -> list[dict]:
    """Benchmark rows: ``{name, value, unit, target}`` (target None: no target)."""
    rows = []
    fitted = {}
    for n, target in FIT_TARGETS_S.items():
        load = os.getloadavg()[0]
        wall, cpu, tv = time_fit(n, repeats=1 if n >= 2000 else 3)
        fitted[n] = tv
        rows.append(
            {
                "name": f"fit n={n} D={AMBIENT}",
                "value": wall,
                "unit": "s",
                "target": target,
                "load": load,
            }
        )
        rows.append(
            {
                "name": f"fit n={n} D={AMBIENT} (CPU time)",
                "value": cpu,
                "unit": "s",
                "target": target,
                "load": os.getloadavg()[0],
            }
        )
    tv = fitted[500]
    default_voters = tv._max_voters
    for voters in (default_voters, 16):
        for solver in ("fast", "exact"):
            load = os.getloadavg()[0]
            wall, cpu, used = time_query(tv, max_voters=voters, solver=solver)
            name = f"query 1 point dim=1 {solver}, max_voters={voters} ({used:.1f} used), n=500"
            rows.append(
                {"name": name, "value": wall, "unit": "ms", "target": QUERY_TARGET_MS, "load": load}
            )
            rows.append(
                {
                    "name": name + " (CPU time)",
                    "value": cpu,
                    "unit": "ms",
                    "target": QUERY_TARGET_MS,
                    "load": os.getloadavg()[0],
                }
            )
    tv._max_voters = default_voters
    angle, rel = solver_agreement(tv)
    rows.append(
        {"name": "fast vs exact: max tangent angle", "value": angle, "unit": "deg", "target": 0.5}
    )
    rows.append(
        {
            "name": "fast vs exact: max relative saliency error",
            "value": rel,
            "unit": "1",
            "target": 0.01,
        }
    )
    return rows


def main() -> None:
    print(
        f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, python {platform.python_version()}, numpy {np.__version__}, "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}"
    )
    load_before = os.getloadavg()
    rows = run()
    print(
        "load average (1 min) before/after: "
        f"{load_before[0]:.2f} / {os.getloadavg()[0]:.2f} (other jobs share these CPUs)"
    )
    width = max(len(r["name"]) for r in rows)
    print(f"{'figure':<{width}}  {'value':>10}  unit  target  ok   load(1 min)")
    for r in rows:
        target = "-" if r["target"] is None else f"{r['target']:g}"
        ok = "-" if r["target"] is None else ("yes" if r["value"] <= r["target"] else "NO")
        load = f"{r['load']:.2f}" if "load" in r else "-"
        print(
            f"{r['name']:<{width}}  {r['value']:>10.4g}  {r['unit']:<4}  {target:>6}  {ok:<4} {load}"
        )


if __name__ == "__main__":
    main()
