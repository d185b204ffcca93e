"""Dataset throughput: items per minute with 1 and 2 local workers and on a 2-worker Dask
cluster reached through ``scheduler=`` (as ``--scheduler``), and the cost per frame by
quality and resolution.

Usage: ``.venv/bin/python benchmarks/bench_dataset.py`` (or via benchmarks/run_all.py).
Needs bpy. The same fixed spec (below: 320x240, preview, 4 frames with video, head motion,
an expression event, an occluder in half the items, a person of the face family each)
renders ``ITEMS`` items in each setting, each into a fresh folder. Items per minute count
from the first submission to the last result; the wall time with the cluster's start is
listed too. The machine's load
average is reported before and after each setting (a shared CPU inflates the times).
"""

from __future__ import annotations

import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from facemanifold.dataset import draw_item, loads_dataset_spec  # noqa: E402
from facemanifold.dataset.engine import render_dataset  # noqa: E402
from facemanifold.render import render_scene  # noqa: E402
from facemanifold.scenespec import dumps_spec  # noqa: E402

ITEMS = 6
SPEC = """
name = "bench"
seed = 1
frames = 4
quality = "preview"
[face]
identity_seed = {int = [0, 999999]}
[camera]
resolution = [320, 240]
[lighting]
jitter = {uniform = [0, 0.2]}
[pose]
trajectory = {choice = ["stops", "walk"]}
[expressions]
events = 1
onset_frames = 1
hold_frames = 1
offset_frames = 1
[occluder]
probability = 0.5
sweep_frames = 3
"""
#: (quality, width, height) for the cost per frame
FRAME_COSTS = (("preview", 320, 240), ("preview", 640, 480), ("preview", 1280, 720),
               ("eval", 320, 240), ("eval", 640, 480), ("eval", 1280, 720))
FRAMES_PER_COST = 4  # the first frame (scene sync) is left out of the median


def _load() -> str:
    return f"{os.getloadavg()[0]:.2f}"


def _throughput(spec: Path, tmp: Path) -> list[dict]:
    import distributed

    rows = []
    settings = [("1 local worker", {"workers": 1}), ("2 local workers", {"workers": 2}),
                ("2-worker Dask cluster (--scheduler)", None)]
    for i, (label, kw) in enumerate(settings):
        load0 = _load()
        t0 = time.perf_counter()
        if kw is None:
            with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                          host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                          memory_limit=0, silence_logs=logging.ERROR) as lc:
                res = render_dataset(spec, tmp / f"run{i}", count=ITEMS,
                                     scheduler=lc.scheduler_address, progress=False)
        else:
            res = render_dataset(spec, tmp / f"run{i}", count=ITEMS, progress=False, **kw)
        wall = time.perf_counter() - t0
        if res.failed:
            raise RuntimeError(f"{label}: {res.failed} items failed: {res.failures[0]}")
        rows += [
            {"name": f"{label}: items/min", "value": round(res.items_per_minute, 2),
             "unit": "items/min", "target": None},
            {"name": f"{label}: wall incl. cluster start ({ITEMS} items)",
             "value": round(wall, 1), "unit": "s", "target": None},
            {"name": f"{label}: load average before / after", "value": f"{load0} / {_load()}",
             "unit": "", "target": None},
        ]
    return rows


def _frame_costs(tmp: Path) -> list[dict]:
    item = draw_item(loads_dataset_spec(SPEC), 0)
    rows = []
    for quality, w, h in FRAME_COSTS:
        scene = {**item.scene, "frames": FRAMES_PER_COST, "quality": quality,
                 "camera": {**item.scene.get("camera", {}), "resolution": [w, h]}}
        spec = tmp / f"cost_{quality}_{w}.toml"
        spec.write_text(dumps_spec(scene), encoding="utf-8")
        load0 = _load()
        info = render_scene(spec, tmp / spec.stem, progress=False).info
        times = info["timings_s"]["render_frames"][1:]
        rows.append({"name": f"{quality} {w}x{h} s/frame (load {load0} -> {_load()})",
                     "value": round(statistics.median(times), 3), "unit": "s",
                     "target": None})
    return rows


def run() -> list[dict]:
    with tempfile.TemporaryDirectory(prefix="bench_dataset_") as tmp:
        tmp = Path(tmp)
        spec = tmp / "bench.toml"
        spec.write_text(SPEC, encoding="utf-8")
        rows = _throughput(spec, tmp)
        one = rows[0]["value"]
        rows.append({"name": "speed-up, 2 local workers over 1",
                     "value": round(rows[3]["value"] / one, 2), "unit": "x", "target": None})
        rows += _frame_costs(tmp)
    rows.append({"name": "CPUs", "value": os.cpu_count(), "unit": "", "target": None})
    return rows


if __name__ == "__main__":
    rows = run()
    width = max(len(r["name"]) for r in rows)
    print(f"{'figure':<{width}} {'value':>10} {'unit':<10} target")
    for r in rows:
        print(f"{r['name']:<{width}} {r['value']!s:>10} {r['unit']:<10} {r['target'] or ''}")
