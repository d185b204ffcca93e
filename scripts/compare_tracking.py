"""Prior comparison: the tracker with the Tensor Voting prior, the validated SPCA prior,
the per-expression PCA prior and no prior, on a rendered test video, on its occluder
version and with added image noise.

    .venv/bin/python scripts/compare_tracking.py RENDER_DIR --model MODEL.npz --out DIR \
        [--occluder OCCLUDER_RENDER_DIR] [--noise 8] [--priors tv,spca,pca_per_expression,none]

Each condition is tracked with ``facemanifold track`` (pixels only) and scored with
``facemanifold evaluate tracking`` against its render's ground truth. The noisy video is
the clean one plus Gaussian noise of ``--noise`` grey levels (seeded), re-encoded as
MPEG-4 next to a copy of the render's camera, face mesh and ground truth. Writes
``DIR/comparison.csv`` and ``DIR/comparison.json`` and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from facemanifold.evaluation.tracking import evaluate_tracking  # noqa: E402
from facemanifold.io.atomic import write_json, write_text  # noqa: E402
from facemanifold.tracking import track_video  # noqa: E402

COLUMNS = ("condition", "prior", "lost_frames", "mean_px", "p95_px", "mean_3d_mm",
           "rotation_deg", "translation_mm", "accuracy", "accuracy_all_frames",
           "min_pearson_activation", "min_pearson_graded", "activation_mae_graded",
           "blink_f1_left", "blink_f1_right", "fps")


def noisy_copy(render: Path, out: Path, sigma: float, seed: int = 0) -> Path:
    """``render`` with Gaussian noise (sigma grey levels) on every frame, as a render folder."""
    from facemanifold.io.video import iter_video, probe_video, write_video

    out.mkdir(parents=True, exist_ok=True)
    for name in ("camera.json", "face.ply", "groundtruth.json"):
        shutil.copy2(render / name, out / name)
    rng = np.random.default_rng(seed)
    _, fps = probe_video(render / "video.mp4")

    def noisy():
        for frame in iter_video(render / "video.mp4"):
            noise = rng.normal(0, sigma, frame.shape).astype(np.float32)
            yield np.clip(np.rint(frame.astype(np.float32) + noise), 0, 255).astype(np.uint8)

    write_video(out / "video.mp4", noisy(), fps)
    return out


def row_of(condition: str, prior: str, summary: dict, m: dict) -> dict:
    ex = m["expressions"]
    pear = [v for v in (ex.get("pearson_activation") or {}).values() if v is not None]
    graded = [v for v in (ex.get("pearson_activation_graded") or {}).values() if v is not None]
    blink = ex.get("blink") or {}
    return {
        "condition": condition, "prior": prior, "lost_frames": m["lost_frames"],
        "mean_px": m["landmarks_2d_px"]["mean"], "p95_px": m["landmarks_2d_px"]["p95"],
        "mean_3d_mm": m["landmarks_3d_mm"]["mean"],
        "rotation_deg": m["rotation_deg"]["mean"], "translation_mm": m["translation_mm"]["mean"],
        "accuracy": ex.get("accuracy"), "accuracy_all_frames": ex.get("accuracy_all_frames"),
        "min_pearson_activation": min(pear) if pear else None,
        "min_pearson_graded": min(graded) if graded else None,
        "activation_mae_graded": ex.get("activation_mae_graded_mean"),
        "blink_f1_left": (blink.get("left") or {}).get("f1"),
        "blink_f1_right": (blink.get("right") or {}).get("f1"),
        "fps": summary.get("tracking_fps"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("render", type=Path, help="render folder of the test video")
    ap.add_argument("--model", required=True, type=Path, help="expression model .npz")
    ap.add_argument("--detectors", type=Path, default=None,
                    help="detectors .npz (default: next to the model)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--occluder", type=Path, default=None, help="render folder with the occluder")
    ap.add_argument("--noise", type=float, default=8.0,
                    help="image noise sigma, grey levels (0: skip; default %(default)s)")
    ap.add_argument("--priors", default="tv,spca,pca_per_expression,none")
    ap.add_argument("--max-frames", type=int, default=None)
    args = ap.parse_args(argv)
    detectors = args.detectors or args.model.parent / "detectors.npz"
    conditions = [("clean", args.render)]
    if args.occluder is not None:
        conditions.append(("occluder", args.occluder))
    if args.noise > 0:
        conditions.append((f"noise_{args.noise:g}",
                           noisy_copy(args.render, args.out / f"noise_{args.noise:g}_render",
                                      args.noise)))
    rows = []
    for cond, render in conditions:
        for prior in args.priors.split(","):
            t0 = time.perf_counter()
            track_dir = args.out / cond / prior
            summary = track_video(render / "video.mp4", track_dir / "track", detectors=detectors,
                                  model=args.model, max_frames=args.max_frames, overlay=False,
                                  prior=prior)
            m = evaluate_tracking(track_dir / "track", render, track_dir / "eval")
            rows.append(row_of(cond, prior, summary, m))
            print(f"[compare] {cond}/{prior}: {time.perf_counter() - t0:.0f} s", flush=True)
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    wr.writeheader()
    wr.writerows(rows)
    write_text(args.out / "comparison.csv", buf.getvalue())
    write_json(args.out / "comparison.json", {"render": str(args.render), "rows": rows})

    def fmt(v):
        return "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))

    print(" | ".join(COLUMNS))
    for r in rows:
        print(" | ".join(fmt(r[c]) for c in COLUMNS))
    print(json.dumps({"out": str(args.out / "comparison.csv")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
