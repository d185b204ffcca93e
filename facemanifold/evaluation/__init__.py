"""Evaluations of the expression-manifold model (paper section 5), one module each.

Every module listed in ``MODULES`` that is importable defines ``register(sub)``
(adding its ``facemanifold evaluate <name>`` parser and setting ``func``) and a
library function that writes CSV + JSON + PNG into an output folder. A module
that is not there yet (``tracking``, owned by the tracker) is skipped.
"""

from __future__ import annotations

#: ``facemanifold evaluate`` sub-subcommands, in ``--help`` order.
MODULES: tuple[str, ...] = ("dimensionality", "denoise", "recognition", "tracking")
