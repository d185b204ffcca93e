"""``facemanifold demo``: the main job. It grows as pipeline stages land."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the end-to-end demo (the README's main job)",
        description="Run every stage that exists on its defaults and write the results to --out.",
    )
    p.add_argument("--out", type=Path, default=Path("facemanifold_demo"), help="output folder (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="smaller, faster run")
    p.add_argument("--force", action="store_true", help="redo stages whose outputs exist")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from facemanifold.demos.figure4 import run_figure4_demo

    out = Path(args.out)
    png = out / "figure4.png"
    if png.exists() and not args.force:
        print(f"[demo] figure 4: reusing {png}")
    else:
        summary = run_figure4_demo(png, seed=0)
        print(f"[demo] figure 4: {summary}")
    print(f"[demo] outputs in {out}")
    return 0
