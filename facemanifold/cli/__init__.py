"""The ``facemanifold`` command line: one entry point, one module per subcommand.

Each module named in ``COMMANDS`` defines ``register(subparsers)``, which adds its
parser and sets ``func`` (called with the parsed args; returns an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from facemanifold import __version__
from facemanifold.errors import FaceManifoldError

#: Subcommand modules under ``facemanifold.cli``, in the order ``--help`` lists them.
COMMANDS: tuple[str, ...] = ("demo", "figure4", "render", "addon", "train", "evaluate", "synthesize", "track", "train_detectors")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="facemanifold",
        description=(
            "3D face tracking and expression inference with manifold learning "
            "(Liao & Medioni, CVPR 2008)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"facemanifold {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"facemanifold.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except FaceManifoldError as exc:
        print(f"facemanifold {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
