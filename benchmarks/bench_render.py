"""Render speed: seconds per 640x480 frame (eval, preview), ground-truth-only frames/s, peak
memory, and the cost per frame by quality and resolution (320x240 .. 1920x1080).

Usage: ``.venv/bin/python benchmarks/bench_render.py [--table-only]`` (or via
benchmarks/run_all.py). Renders the first few frames of scenes/test.toml in the Blender
child process and reads the child's own timings from render.json (the first frame, which
syncs the scene, is left out of the per-frame figures; the median of the rest is reported).
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from facemanifold.render import render_scene  # noqa: E402
from facemanifold.scenespec import dumps_spec  # noqa: E402

TEST_SPEC = ROOT / "scenes" / "test.toml"
RESOLUTIONS = ((320, 240), (640, 480), (1280, 720), (1920, 1080))


def _per_frame(info: dict, key: str = "render_frames") -> float:
    times = info["timings_s"][key]
    return statistics.median(times[1:] if len(times) > 1 else times)


def _idle_estimate(info: dict) -> float:
    """CPU seconds per frame / render threads: the wall time on an otherwise idle machine
    (the shared 2-core machine is often loaded by other jobs, which inflates wall times)."""
    return _per_frame(info, "render_frames_cpu") / max(1, info.get("threads", 1))


def resolution_table(n_frames: int = 3) -> list[dict]:
    """Seconds per frame of scenes/test.toml's first ``n_frames`` frames for each quality and
    resolution (the camera's field of view kept: the face covers the same share of the frame),
    and the video encoding time per frame."""
    import tomllib

    doc = tomllib.loads(TEST_SPEC.read_text(encoding="utf-8"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_render_res_") as tmp:
        tmp = Path(tmp)
        for quality in ("preview", "eval"):
            for W, H in RESOLUTIONS:
                doc["camera"]["resolution"] = [W, H]
                spec = tmp / f"test_{W}x{H}.toml"
                spec.write_text(dumps_spec(doc), encoding="utf-8")
                info = render_scene(spec, tmp / f"{quality}_{W}x{H}", quality=quality,
                                    max_frames=n_frames, progress=False).info
                rows += [
                    {"name": f"{quality} s/frame {W}x{H} ({info['samples']} spp, idle est.)",
                     "value": round(_idle_estimate(info), 3), "unit": "s", "target": None},
                    {"name": f"{quality} s/frame {W}x{H} wall (as measured)",
                     "value": round(_per_frame(info), 3), "unit": "s", "target": None},
                    {"name": f"{quality} video encode {W}x{H} per frame",
                     "value": round(info["timings_s"]["video_encode"] / info["frames"], 4),
                     "unit": "s", "target": None},
                ]
    return rows


def run(n_eval: int = 5, n_preview: int = 8, table: bool = True) -> list[dict]:
    rows, peaks = [], []
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_render_") as tmp:
        tmp = Path(tmp)
        ev = render_scene(TEST_SPEC, tmp / "eval", quality="eval", max_frames=n_eval, progress=False).info
        pv = render_scene(TEST_SPEC, tmp / "preview", quality="preview", max_frames=n_preview,
                          progress=False).info
        gt = render_scene(TEST_SPEC, tmp / "gt", gt_only=True, progress=False).info
        for info in (ev, pv, gt):
            peaks.append(info["peak_rss_mb"])
    t_gt = gt["timings_s"]
    table_rows = resolution_table() if table else []
    load = os.getloadavg()[0]
    rows += [
        {"name": f"eval s/frame 640x480 ({ev['samples']} spp, idle est.)",
         "value": round(_idle_estimate(ev), 3), "unit": "s", "target": "<= 1.5"},
        {"name": "eval s/frame wall (as measured)", "value": round(_per_frame(ev), 3), "unit": "s",
         "target": None},
        {"name": f"preview s/frame 640x480 ({pv['samples']} spp, idle est.)",
         "value": round(_idle_estimate(pv), 3), "unit": "s", "target": "<= 0.25"},
        {"name": "preview s/frame wall (as measured)", "value": round(_per_frame(pv), 3), "unit": "s",
         "target": None},
        {"name": f"ground truth only ({gt['frames']} frames, CPU time)",
         "value": round(1.0 / t_gt["ground_truth_cpu_per_frame"], 1), "unit": "frames/s",
         "target": ">= 200"},
        {"name": "ground truth only, wall (as measured)",
         "value": round(1.0 / t_gt["ground_truth_per_frame"], 1), "unit": "frames/s", "target": None},
        {"name": "gt-only wall incl. Blender start + writing", "value": round(t_gt["total"], 2),
         "unit": "s", "target": None},
        {"name": "setup (bpy reset + face + scene)", "value": round(t_gt["setup"], 2), "unit": "s",
         "target": None},
        {"name": "video encode per frame (eval run)",
         "value": round(ev["timings_s"]["video_encode"] / ev["frames"], 4), "unit": "s", "target": None},
        {"name": "eval CPU s/frame (all threads)", "value": round(_per_frame(ev, "render_frames_cpu"), 3),
         "unit": "s", "target": None},
        {"name": "preview CPU s/frame (all threads)", "value": round(_per_frame(pv, "render_frames_cpu"), 3),
         "unit": "s", "target": None},
        {"name": "share of pixels path traced (border render)",
         "value": round(pv.get("rendered_pixel_share") or 1.0, 3), "unit": "", "target": None},
        {"name": "child peak memory (ru_maxrss)", "value": round(max(peaks)), "unit": "MB", "target": None},
        *table_rows,
        {"name": "machine load average (1 min) at the start", "value": round(load0, 2), "unit": "",
         "target": None},
        {"name": "machine load average (1 min) at the end", "value": round(load, 2), "unit": "",
         "target": None},
    ]
    return rows


if __name__ == "__main__":
    if "--table-only" in sys.argv[1:]:
        load0 = os.getloadavg()[0]
        rows = resolution_table()
        rows.append({"name": "machine load average (1 min) start -> end",
                     "value": f"{load0:.2f} -> {os.getloadavg()[0]:.2f}", "unit": "", "target": None})
    else:
        rows = run()
    width = max(len(r["name"]) for r in rows)
    print(f"{'figure':<{width}} {'value':>10} {'unit':<9} target")
    for r in rows:
        print(f"{r['name']:<{width}} {r['value']:>10} {r['unit']:<9} {r['target'] or ''}")
