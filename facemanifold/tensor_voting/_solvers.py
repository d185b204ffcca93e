"""Eigen-solvers of the received tensor: the smallest eigenpairs at one receiver.

``receive`` is the exact solver (the ``r x r`` projected problem through a Cholesky
factor of the vote rows' Gram matrix, else the dense ``D x D`` tensor);
``receive_factored`` the exact solver for receivers whose voters are all 1-D;
``receive_fast`` the ``dim = 1`` subspace iteration of the package docstring ("Fast
single-point solver"), which returns None when it does not converge (the caller then
solves exactly).
"""

from __future__ import annotations

import math

import numpy as np

from facemanifold.tensor_voting import _backend
from facemanifold.tensor_voting._kernel import Voters, kernel_dim1, votes, votes_dim1

_GRAM_JITTER = 1e-11  # keeps the Cholesky of a rank-deficient Gram matrix defined
_DENSE_MAX_DIM = 24  # fast solver: form and decompose the D x D tensor up to this D
_FAST_TOL = 3e-4  # fast solver: block residual / eigen-gap at convergence
_FAST_DIRECT_VOTERS = 8  # fast solver: up to this many 1-D voters, solve the 2m x 2m Gram
_FAST_MAX_ITER = 6  # fast solver: subspace steps (+ 1) before the exact fallback


def receive(tab: Voters, y, vid, q, n_vec):
    """Accumulate the oriented votes of samples ``vid`` at ``y`` (a zero tensor).

    Returns the ``q`` smallest eigenvalues (ascending) and the eigenvectors of
    the ``n_vec`` smallest, (D, n_vec). The exact solver.
    """
    U, blocks, a = votes(tab, y, vid)
    if U.shape[0] < U.shape[1]:
        result = low_rank_eigen(U, blocks, a, q, n_vec)
        if result is not None:
            return result
    return dense_eigen(U, blocks, a, q, n_vec)


def receive_factored(tab: Voters, y, vid, q, n_vec):
    """Exact :func:`receive` for 1-D voters from ``T = a I - F^T F`` (:func:`votes_dim1`).

    The nonzero eigenvalues of ``F^T F`` are those of the ``r x r`` Gram matrix
    ``F F^T``, eigenvectors ``F^T z / sqrt(mu)``; the other ``D - r`` eigenvalues
    of ``T`` are ``a``. None when ``r >= D`` or a wanted eigenvalue is ~0.
    """
    F, a = votes_dim1(tab, y, vid)
    r, n_dim = F.shape
    if r >= n_dim or q > r:
        return None
    lapack = _backend.lapack()
    if lapack is None:
        mu, z = np.linalg.eigh(F @ F.T)
        mu, z = mu[r - q :], z[:, r - q :]
    else:  # scipy: upper triangle of F F^T (dsyrk), top q eigenpairs (dsyevr)
        gram = _backend.blas().dsyrk(1.0, F.T, trans=1)
        mu, z, _, _, info = lapack.dsyevr(
            gram, compute_v=1, range="I", il=r - q + 1, iu=r, overwrite_a=1
        )
        if info != 0:
            return None
        mu, z = mu[:q], z[:, :q]
    mu = mu[::-1]  # descending: T's eigenvalues a - mu ascending
    if not mu[n_vec - 1] > 1e-9 * max(a, 1e-300):
        return None
    z = z[:, ::-1][:, :n_vec]
    vectors = F.T @ z if lapack is None else _backend.blas().dgemm(1.0, F.T, z)
    vectors /= np.sqrt(np.einsum("dk,dk->k", vectors, vectors))
    return a - np.maximum(mu, 0.0), vectors


def receive_fast(tab: Voters, y, vid, start, q, n_vec):
    """:func:`receive` for ``dim = 1`` (``q = 2``) by the fast solver.

    Subspace iteration on the two largest eigenpairs of ``W`` (``T = a I - W``)
    started from ``start`` (D,), the nearest sample's oriented-pass tangent, and the
    votes' shared normal; with at most ``_FAST_DIRECT_VOTERS`` 1-D voters the exact
    ``2m x 2m`` Gram solve (:func:`receive_factored`), for ``D <= _DENSE_MAX_DIM`` the
    ``D x D`` tensor. None when the iteration does not converge (the caller then solves
    exactly).
    """
    if tab.all_dim1 or tab.not_dim1.isdisjoint(vid.tolist()):
        if vid.size <= _FAST_DIRECT_VOTERS and y.size > _DENSE_MAX_DIM:
            return receive_factored(tab, y, vid, q, n_vec)  # few voters: exact, cheaper
        R, K, a, coef = kernel_dim1(tab, y, vid)
        blas = _backend.blas()
        second = coef @ R if blas is None else blas.dgemv(1.0, R.T, coef)
    else:
        R, blocks, a = votes(tab, y, vid)  # T = a I + R^T S R, S block-diagonal
        m, width, _ = blocks.shape
        K = np.zeros((m * width, m * width))  # -S
        np.negative(blocks, out=np.einsum("jajb->jab", K.reshape(m, width, m, width)))
        second = -blocks[:, 0, 0] @ R[::width]  # weighted unit offsets
    n_dim = R.shape[1]
    if n_dim <= _DENSE_MAX_DIM:
        KR = R if K is None else K @ R
        w, vecs = np.linalg.eigh(R.T @ KR)
        values = a - w[::-1][:q]
        if q > n_dim:
            values = np.concatenate([values, np.full(q - n_dim, values[-1])])
        return values, vecs[:, ::-1][:, :n_vec]
    result = top_two(R, K, start, second)
    if result is None:
        return None
    mu1, mu2, vector = result
    return (a - mu1, a - mu2), vector[:, None]


def low_rank_eigen(U, blocks, a, q, n_vec):
    """Smallest eigenpairs of ``a I + U^T S U`` through the ``r x r`` problem ``L^T S L``.

    ``U`` (r, D) holds the spanning vectors as rows, ``S`` is block-diagonal with
    the per-voter ``blocks`` (m, w, w), ``U U^T = L L^T``. None when the dense
    solve is needed (the Gram matrix is singular, or an eigenvector among the
    ``n_vec`` smallest lies outside span(U)).
    """
    r, n_dim = U.shape
    m, width, _ = blocks.shape
    lapack = _backend.lapack()
    gram = U @ U.T
    gram.flat[:: r + 1] += _GRAM_JITTER
    if lapack is None:  # numpy only: full decompositions
        try:
            chol = np.linalg.cholesky(gram)
        except np.linalg.LinAlgError:
            return None
    else:
        chol, info = lapack.dpotrf(gram, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            return None
    small = chol.T @ np.matmul(blocks, chol.reshape(m, width, r)).reshape(r, r)
    n_small = min(q, r)
    if n_vec > n_small:
        return None
    if lapack is None:
        mu, z = np.linalg.eigh(small)
        info = 0
    else:
        mu, z, _, _, info = lapack.dsyevr(
            small, compute_v=1, range="I", il=1, iu=n_small, overwrite_a=1
        )
    if info != 0 or mu[n_vec - 1] >= -1e-12 * max(abs(a), 1.0):
        return None
    mu = mu[:n_small]
    # The D - r eigenvalues outside span(U) are exactly a (mu = 0 here).
    if n_dim - r >= q:
        values = a + np.minimum(mu, 0.0)
    else:
        values = np.sort(np.concatenate([mu, np.zeros(n_dim - r)]))[:q] + a
    if lapack is None:
        coef = np.linalg.solve(chol.T, z[:, :n_vec])
    else:
        coef, info = lapack.dtrtrs(chol, z[:, :n_vec], lower=1, trans=1)
    vectors = U.T @ coef
    vectors /= np.sqrt(np.einsum("dk,dk->k", vectors, vectors))
    return values, vectors


def dense_eigen(U, blocks, a, q, n_vec):
    """Eigen-decomposition of ``a I + U^T S U`` formed densely (``U`` holds rows)."""
    m, width, _ = blocks.shape
    n_dim = U.shape[1]
    rows = U.reshape(m, width, n_dim)
    tensor = np.einsum("mid,mij,mje->de", rows, blocks, rows)
    tensor[np.diag_indices(n_dim)] += a
    values, vectors = np.linalg.eigh(tensor)
    if q > n_dim:
        values = np.concatenate([values, np.full(q - n_dim, values[-1])])
    return values[:q], vectors[:, :n_vec]


def _cholesky2(m00: float, m01: float, m11: float):
    """Cholesky factor [[r00, 0], [r01, r11]] of the 2 x 2 Gram [[m00, m01], [m01, m11]] as
    (r00, r01, r11), or None when it is not (numerically) positive definite."""
    if not m00 > 0.0:
        return None
    r00 = math.sqrt(m00)
    r01 = m01 / r00
    r11sq = m11 - r01 * r01
    if not r11sq > 1e-24 * m11:
        return None
    return r00, r01, math.sqrt(r11sq)


def top_two(R, K, first, second, tol=_FAST_TOL, max_iter=_FAST_MAX_ITER):
    """The two largest eigenpairs of ``W = R^T K R`` by subspace iteration (dim = 1).

    ``R`` (r, D) C-ordered rows, ``K`` (r, r) symmetric (None: ``W = R^T R``),
    ``first``/``second`` (D,) the start vectors. Every step applies ``W`` through
    ``R`` (``r x D x 2`` products, never a Gram or ``D x D`` matrix) to the block
    ``P_k = Q_0 W^k``, unnormalised (its two rows stay well apart for the few steps
    taken). From step 2 on, Rayleigh-Ritz on ``span(P_k)`` with ``P_{k+1}`` gives
    the Ritz pairs and the block residual ``|W Q - Q H|_F`` (``Q`` orthonormal rows
    of ``span(P_k)``) from one 4 x 4 Gram matrix, all 2 x 2 algebra on Python
    floats. Stops when the residual is at most ``tol`` times the eigen-gap
    ``mu_1 - mu_2``, which bounds the tangent's angle to the exact eigenvector by
    about ``tol`` radians and the gap's relative error by about ``tol**2``.
    Returns ``mu_1``, ``mu_2`` (floats, descending) and the leading Ritz vector
    (D,), or None when not converged after ``max_iter + 1`` steps.
    """
    blas = _backend.blas()
    n_dim = R.shape[1]
    buf = np.empty((4, n_dim))  # two blocks of two rows: P_k and P_{k+1}, alternating
    blocks = (buf[:2], buf[2:])
    buf[0] = first
    buf[1] = second
    if blas is not None:  # scipy's BLAS: far less call overhead than numpy's at these sizes
        gemm = blas.dgemm
        RT = R.T  # Fortran-ordered (D, r): no copies below
        KT = None if K is None else K.T  # = K, Fortran-ordered

        # Positional arguments (alpha, a, b, beta, c, trans_a, trans_b, overwrite_c):
        # keyword parsing costs about as much as a small product here.
        def apply(src, dst):  # dst = src W
            Z = gemm(1.0, RT, src.T, 0.0, None, 1)  # R src^T, (r, 2)
            if KT is not None:
                Z = gemm(1.0, KT, Z)
            gemm(1.0, RT, Z, 0.0, dst.T, 0, 0, 1)

        def gram():
            return gemm(1.0, buf.T, buf.T, 0.0, None, 1).ravel().tolist()
    else:

        def apply(src, dst):
            Z = src @ R.T
            if K is not None:
                Z = Z @ K
            np.matmul(Z, R, out=dst)

        def gram():
            return (buf @ buf.T).ravel().tolist()

    cur = 0
    for step in range(max_iter + 1):
        src = blocks[cur]
        dst = blocks[1 - cur]
        apply(src, dst)
        cur = 1 - cur
        if step < 2:  # the start is rarely within tol after one or two steps
            continue
        G = gram()  # 4 x 4, row-major
        si = 2 - 2 * cur  # first row of src = P_k
        di = 2 * cur  # first row of dst = P_{k+1} = P_k W
        m00, m01, m11 = G[5 * si], G[5 * si + 1], G[5 * si + 5]
        h00, h01 = G[4 * si + di], G[4 * si + di + 1]
        h10, h11 = G[4 * si + 4 + di], G[4 * si + 5 + di]
        g00, g01, g11 = G[5 * di], G[5 * di + 1], G[5 * di + 5]
        # Cholesky M = L L^T of the src Gram; Q = L^-1 src has orthonormal rows.
        chol = _cholesky2(m00, m01, m11)
        if chol is None:
            return None
        r00, r01, r11 = chol
        a = 1.0 / r00
        b = -r01 / (r00 * r11)
        c = 1.0 / r11
        # H = Q W Q^T = L^-1 (src dst^T) L^-T, |W Q|_F^2 = tr(L^-1 (dst dst^T) L^-T).
        h01 = 0.5 * (h01 + h10)
        t = b * h00 + c * h01
        q00 = a * a * h00
        q01 = a * t
        q11 = b * t + c * (b * h01 + c * h11)
        t = b * g00 + c * g01
        norm2 = a * a * g00 + b * t + c * (b * g01 + c * g11)
        # |W Q - Q H|_F^2 = |W Q|_F^2 - |H|_F^2 for orthonormal rows Q.
        res2 = norm2 - (q00 * q00 + q11 * q11 + 2.0 * q01 * q01)
        half = 0.5 * (q00 - q11)
        rad = math.hypot(half, q01)
        if res2 <= (tol * 2.0 * rad) ** 2:
            mid = 0.5 * (q00 + q11)
            c0, c1 = (half + rad, q01) if half >= 0 else (q01, rad - half)
            norm = math.hypot(c0, c1)
            c0 /= norm
            c1 /= norm
            vec = src[0] * (a * c0 + b * c1)  # [c0, c1] Q = [c0, c1] L^-1 src
            vec += src[1] * (c * c1)
            return mid + rad, max(mid - rad, 0.0), vec
        # Not converged: orthonormalise the new block (Cholesky of dst dst^T) and go on.
        chol = _cholesky2(g00, g01, g11)
        if chol is None:
            return None
        r00, r01, r11 = chol
        dst[0] *= 1.0 / r00
        dst[1] -= dst[0] * r01
        dst[1] *= 1.0 / r11
    return None
