"""The ``facemanifold`` command line: one entry point, one module per subcommand.

Each subcommand module defines ``register(subparsers)``, which adds its parser and sets
``func`` (called with the parsed args; returns an exit code) to a parser-plus-one-call
function over the library. To add a subcommand, write ``cli/<name>.py`` and import it
below, in ``--help`` order.
"""

from __future__ import annotations

import argparse
import sys

from facemanifold import __version__
from facemanifold.cli import (
    addon,
    benchmark,
    dataset,
    demo,
    evaluate,
    figure4,
    render,
    synthesize,
    track,
    train,
    train_detectors,
)
from facemanifold.errors import FaceManifoldError

#: Subcommand modules, in the order ``--help`` lists them.
MODULES = (demo, figure4, render, dataset, addon, train, evaluate, benchmark, synthesize,
           track, train_detectors)
#: Their names.
COMMANDS: tuple[str, ...] = tuple(m.__name__.rsplit(".", 1)[1] for m in MODULES)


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
    for module in MODULES:
        module.register(sub)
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
