"""Wall time of the quick demo (``facemanifold demo --quick``), per stage, from scratch.

Run: ``python benchmarks/bench_demo.py`` (prints the rows as JSON). Needs bpy. The
machine's load average is reported beside the times (a shared CPU inflates them).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

TARGET_QUICK_S = 180.0


def run() -> list[dict]:
    from facemanifold.demo import run_demo

    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_demo_") as tmp:
        t0 = time.perf_counter()
        m = run_demo(Path(tmp) / "demo", quick=True, force=True)
        wall = time.perf_counter() - t0
    rows = [{"name": "quick demo, total wall", "value": round(wall, 1), "unit": "s",
             "target": f"<= {TARGET_QUICK_S:.0f}"}]
    for stage, sec in m["timings"].items():
        if stage != "total":
            rows.append({"name": f"quick demo stage {stage}", "value": round(sec, 2), "unit": "s",
                         "target": None})
    rows.append({"name": "tracking speed (quick test clip)", "value": m["tracking"]["fps"],
                 "unit": "frames/s", "target": None})
    rows.append({"name": "load average (1 min) at start / end",
                 "value": f"{load0:.2f} / {os.getloadavg()[0]:.2f}", "unit": "", "target": None})
    return rows


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(run(), indent=1))
