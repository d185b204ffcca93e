"""Render identities of the built-in face family, each in a fixed set of poses and
expressions, and (optionally) score them with ``facemanifold evaluate faces`` and draw a
contact sheet (neutral and one expression per identity).

    .venv/bin/python scripts/identity_survey.py --out DIR [--seeds 100000:100050]
        [--quality eval] [--size 640 480] [--evaluate] [--sheet docs/identities.png]

Each identity ``s`` is rendered by ``facemanifold render`` into ``DIR/id_<s>`` from a scene
spec with ``[face] identity_seed = s`` and one key per frame (:data:`FRAMES`): frame 0 is
frontal and neutral, frame 1 frontal with an expression chosen by the seed, the rest other
poses and expressions (the within-identity pairs). A folder that already holds a
groundtruth.json and video.mp4 is kept (rerun to add identities). ``--evaluate`` runs
``facemanifold evaluate faces`` over all of them into ``DIR/faces``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from facemanifold.landmarks import EXPRESSIONS  # noqa: E402

FACE_EXPRESSIONS = ("joy", "surprise", "anger", "sadness", "disgust")
#: (yaw, pitch, roll) degrees and the expression of frames 2.. (frame 1: the seed's own)
FRAMES = (
    ((0.0, 0.0, 0.0), None),
    ((0.0, 0.0, 0.0), "seed"),
    ((-25.0, 0.0, 0.0), None),
    ((22.0, -6.0, 3.0), "joy"),
    ((10.0, 10.0, -4.0), "surprise"),
    ((-12.0, -8.0, 5.0), "anger"),
    ((5.0, 4.0, 0.0), "eyes_close"),
    ((-6.0, 0.0, -3.0), "sadness"),
)


def identity_spec(seed: int, size: tuple[int, int], quality: str) -> str:
    own = FACE_EXPRESSIONS[seed % len(FACE_EXPRESSIONS)]
    lines = [f'name = "identity_{seed}"', "fps = 25", f"frames = {len(FRAMES)}",
             f"seed = {seed % 100000}", f'quality = "{quality}"', "", "[face]",
             f"identity_seed = {seed}", "", "[camera]", f"resolution = [{size[0]}, {size[1]}]",
             "focal_mm = 50.0", "distance_mm = 650.0"]
    for f, ((yaw, pitch, roll), expr) in enumerate(FRAMES):
        lines += ["", "[[pose]]", f"frame = {f}", f"yaw = {yaw}", f"pitch = {pitch}",
                  f"roll = {roll}"]
        lines += ["", "[[expressions]]", f"frame = {f}"]
        name = own if expr == "seed" else expr
        if name is not None:
            assert name in EXPRESSIONS
            lines.append(f"{name} = 1.0")
    return "\n".join(lines) + "\n"


def parse_seeds(text: str) -> list[int]:
    if ":" in text:
        a, b = text.split(":")
        return list(range(int(a), int(b)))
    return [int(x) for x in text.split(",") if x]


def write_sheet(dirs: list[Path], path: Path) -> None:
    """Neutral (frame 0) and the seed's expression (frame 1) of each identity, side by side."""
    import cv2
    import numpy as np

    from facemanifold.io.groundtruth import load_groundtruth
    from facemanifold.io.video import read_video
    from facemanifold.viz.contact_sheet import write_contact_sheet

    images, points, visible, labels = [], [], [], []
    for d in dirs:
        frames, _ = read_video(d / "video.mp4", max_frames=2)
        gt = load_groundtruth(d)
        seed = int(d.name.split("_")[1])
        # one square crop round the neutral face's 68 points (and the head above them)
        pts = gt.landmarks68_2d[0]
        cx, cy = pts[:, 0].mean(), pts[:, 1].min() + 0.3 * np.ptp(pts[:, 1])
        half = 0.95 * np.ptp(pts[:, 0])
        h, w = frames[0].shape[:2]
        x0, y0 = int(max(cx - half, 0)), int(max(cy - 1.1 * half, 0))
        x1, y1 = int(min(cx + half, w)), int(min(cy + 0.9 * half, h))
        for f in (0, 1):
            images.append(np.ascontiguousarray(cv2.resize(frames[f][y0:y1, x0:x1], (200, 200),
                                                          interpolation=cv2.INTER_AREA)))
            points.append(np.full((0, 2), np.nan))
            visible.append(np.zeros(0, bool))
            labels.append(f"id {seed}" if f == 0 else FACE_EXPRESSIONS[seed % len(FACE_EXPRESSIONS)])
    write_contact_sheet(path, images, points, visible, labels, columns=8, tile_width=200)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seeds", default="100000:100050",
                    help="identity seeds: A:B (A..B-1) or a comma list (default 100000:100050)")
    ap.add_argument("--quality", default="eval")
    ap.add_argument("--size", type=int, nargs=2, default=(640, 480))
    ap.add_argument("--evaluate", action="store_true", help="run evaluate faces over them")
    ap.add_argument("--sheet", type=Path, help="write the contact sheet here (24 at most)")
    args = ap.parse_args(argv)
    fm = [sys.executable, "-m", "facemanifold"]
    args.out.mkdir(parents=True, exist_ok=True)
    dirs = []
    for i, seed in enumerate(parse_seeds(args.seeds)):
        d = args.out / f"id_{seed}"
        dirs.append(d)
        if (d / "groundtruth.json").is_file() and (d / "video.mp4").is_file():
            continue
        spec = args.out / f"id_{seed}.toml"
        spec.write_text(identity_spec(seed, tuple(args.size), args.quality), encoding="utf-8")
        print(f"[{i + 1}] rendering identity {seed}", flush=True)
        subprocess.run([*fm, "render", str(spec), "--out", str(d), "--no-progress"], check=True,
                       stdout=subprocess.DEVNULL)
    if args.sheet:
        write_sheet(dirs[:24], args.sheet)
        print(f"sheet: {args.sheet}")
    if args.evaluate:
        subprocess.run([*fm, "evaluate", "faces", *map(str, dirs), "--out",
                        str(args.out / "faces"), "--no-progress"], check=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
