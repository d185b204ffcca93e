"""scipy's BLAS and LAPACK wrappers, imported lazily.

Without scipy both are None and the query path (fast solver, brute-force voter search)
runs on numpy alone (stock Blender); ``fit``, the KD-tree search and the exact solver's
LAPACK calls use scipy when it is there. Callers look these up as ``_backend.blas()``
at call time, so one switch (tests patch it) turns scipy off everywhere.
"""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def blas():
    """scipy.linalg.blas, or None without scipy (then numpy's matmul is used)."""
    try:
        from scipy.linalg import blas
    except ImportError:
        return None
    return blas


@functools.lru_cache(maxsize=1)
def lapack():
    """scipy.linalg.lapack, or None without scipy (then numpy's full solvers are used)."""
    try:
        from scipy.linalg import lapack
    except ImportError:
        return None
    return lapack
