"""``facemanifold evaluate <name>``: the evaluations of paper section 5.

Each name in ``facemanifold.evaluation.MODULES`` whose module exists contributes
one sub-subcommand through its ``register(sub)``; to add one (e.g. the tracker's
``tracking``), write ``facemanifold/evaluation/<name>.py`` with a ``register``
function. A listed module that is not there yet is skipped.
"""

from __future__ import annotations

import argparse
import importlib


def register(sub: argparse._SubParsersAction) -> None:
    from facemanifold.evaluation import MODULES

    p = sub.add_parser("evaluate", help="evaluations: " + ", ".join(MODULES),
                       description="Each evaluation writes CSV + JSON + PNG into --out.")
    inner = p.add_subparsers(dest="evaluation", metavar="EVALUATION")
    for name in MODULES:
        try:
            mod = importlib.import_module(f"facemanifold.evaluation.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"facemanifold.evaluation.{name}":
                continue  # not written yet
            raise
        mod.register(inner)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
