"""N-D Tensor Voting: local dimension, tangent and normal spaces of sampled manifolds.

The inference engine of paper section 3 (Liao & Medioni, CVPR 2008), following the
N-D formulation of Mordohai & Medioni (JMLR 2010). Samples are encoded as ball
tensors, a *ball pass* gives every sample a tensor, eq. 3 splits it into components
(normal spaces of growing dimension weighted by eigen-gaps), and an *oriented pass*
lets every sample vote with those components. Points that are not samples receive
the oriented votes with a zero tensor (``TensorVoting.query``), which is what the
manifold traversal of Algorithms 1 and 2 calls at every step.

Conventions
-----------
Tensors are ``D x D`` (``D`` the ambient dimension), eigenvalues sorted
``lambda_1 >= ... >= lambda_D``, ``lambda_{D+1} := 0``. A structure of intrinsic
(tangent) dimension ``d`` has normal dimension ``D - d`` and eigen-gap
``lambda_{D-d} - lambda_{D-d+1}`` (eq. 3). The estimated dimension is the ``d`` in
``1 .. max_dim`` with the largest gap; the tangent basis is the eigenvectors of the
``d`` smallest eigenvalues. Tangent signs are arbitrary (a tangent ``h`` and ``-h``
are the same answer); callers that walk along a tangent align signs themselves.

Votes
-----
For a voter at ``x`` and a receiver at ``y``: ``v = y - x``, ``l = |v|``.

* Ball pass (unoriented voters): ``B(v) = exp(-l^2/sigma^2) (I - v v^T / l^2)``, so
  the ball-pass tensor is ``W I - sum_j w_j vhat_j vhat_j^T``, ``W = sum_j w_j``
  (self votes and coincident points are left out: they carry no orientation).
* Oriented pass: a voter's tensor is decomposed by eq. 3 into components
  ``g_t P_t``, ``P_t = I - H_t H_t^T`` the projector on the normal space of a
  ``t``-dimensional tangent space ``H_t`` (its ``t`` smallest eigenvectors),
  ``g_0 = lambda_D`` (the ball component) and ``g_t = lambda_{D-t} - lambda_{D-t+1}``.
  A voter casts its components ``t = 0 .. d_voter`` (its own ball-pass dimension
  estimate); the omitted higher-dimensional components, whose weights sum to
  ``lambda_1 - lambda_{D - d_voter}``, are by that estimate the less salient ones, and
  casting them would multiply the rank of every vote. Component ``t`` votes with
  ``v_n = P_t v``, ``sin(theta) = |v_n| / l``:

  - ``v_n = 0`` (receiver in the voter's tangent space): ``exp(-l^2/sigma^2) P_t``;
  - otherwise ``exp(-l^2/sigma^2) (P_t - nhat nhat^T) + DF c c^T`` with
    ``nhat = v_n/|v_n|``, ``that = (v - v_n)/|v - v_n|`` and the normal of the
    osculating circle ``c = cos(2 theta) nhat - sin(2 theta) that``.

* Decay. Flat part: ``exp(-l^2/sigma^2)`` (the ball decay, so the vote is continuous
  at ``theta = 0``). Curved part: ``DF = exp(-(s^2 + c kappa^2)/sigma^2)`` with arc
  length ``s = l theta / sin(theta)``, curvature ``kappa = 2 sin(theta)/l`` and
  ``c = curvature_penalty * sigma^4`` (which makes the decay scale-free:
  ``DF = exp(-s^2/sigma^2 - curvature_penalty (sigma kappa)^2)``); ``DF = 0`` for
  ``theta > 45`` degrees.
* Voter strength. Ball-pass tensors are divided by the median over samples of their
  largest eigenvalue, so a typical sample votes with unit strength and isolated
  samples (few, distant neighbours) vote weakly. Saliencies are therefore in units of
  "typical voters" and comparable between queries of one fitted model.

Scale
-----
``sigma`` is the one free parameter. Default rule: the median over samples of the
distance to the ``k``-th nearest other sample (``k = 8``). Voters are limited to the
``max_voters`` nearest samples within ``radius * sigma`` (``radius = 3``: farther
votes weigh less than ``exp(-9) ~ 1e-4``).

Fast high-dimensional path
--------------------------
Every vote is ``scalar * I`` plus a low-rank term living in the span of the offset
``v`` and the voter's tangent vectors, so the tensor accumulated at a receiver is
``T = a I + U S U^T`` with ``U`` of ``r = m (d_voter + 1)`` columns for ``m`` voters
(``S`` is block-diagonal and negative semi-definite: every eigenvalue of ``T`` is at
most ``a``). With the Gram matrix ``U^T U = L L^T`` (Cholesky), the nonzero
eigenvalues of ``U S U^T`` are those of the small ``r x r`` matrix ``L^T S L``; the
remaining ``D - r`` eigenvalues of ``T`` equal ``a``. When ``r >= D`` (low ambient
dimension) the ``D x D`` tensor is formed and decomposed directly. Per-voter
quantities (tangent rows, component weights) are precomputed in ``fit``; queries
find their voters by brute force (one matrix-vector product) up to a few thousand
samples and with a KD-tree beyond. The matrices are small: pin BLAS to one thread
(``OPENBLAS_NUM_THREADS=1``, set before numpy is imported; the library never sets
it) for the lowest latency on shared CPUs. ``fit`` and the exact solver's Gram
products are several times slower on a loaded machine without it; the fast
single-point query avoids BLAS calls large enough to be threaded, so it is not.

Fast single-point solver
------------------------
The traversal (Algorithms 1 and 2) asks for ``dim = 1`` at one point at a time:
only the two smallest eigenpairs of ``T`` matter (tangent and saliency). With
1-D voters the vote of voter ``j`` is ``(w0 + w1) I - W_j``, ``W_j`` positive
semi-definite of rank 2 in ``span(v_j, e_j)``: ``T = a I - R^T K R`` with ``R``
(2m, D) the gathered rows ``[v_j; e_j]`` and ``K`` block-diagonal (2 x 2 blocks
from the per-voter vote algebra, computed on length-``m`` arrays). ``solver="fast"``
(the default) finds the two largest eigenpairs of ``W = R^T K R`` by subspace
iteration applied through ``R`` (never forming a Gram or ``D x D`` matrix),
started from the nearest sample's oriented-pass tangent and the weighted sum of
the voters' unit normals. On a sampled manifold the spectrum of ``W`` is
``mu_1 ~ a``, ``mu_2 ~ a/2``, then a noise cluster ``~ a/40``, so each step divides
the subspace error by ~30 (median on a noisy curve in R^126: 5e-2, 1e-3, 4e-5
after 0, 1, 2 steps). Rayleigh-Ritz from step 2 on; it stops when the block
residual is below ``3e-4`` times the eigen-gap ``mu_1 - mu_2`` (the saliency):
the tangent is then within ~3e-4 rad (0.02 degrees) of the exact eigenvector and
the saliency within ~1e-7 (relative), and falls back to the exact solve if not
converged after ``_FAST_MAX_ITER`` steps. With few voters (``m <= 8``, sparse
manifolds: ``mu_3 / mu_2 ~ 0.5``, slow iteration) the ``2m x 2m`` Gram matrix of the
vote factors is decomposed instead (exact). ``solver="exact"`` keeps the LAPACK path.
The per-call cost is dominated by call overhead (a few microseconds per numpy
call): the products go through scipy's BLAS (``scipy.linalg.blas.dgemm``), whose
call overhead at these sizes is a third of numpy's ``matmul``, with a numpy
fallback; without scipy the query path is numpy-only (stock Blender; scipy is
imported lazily for ``fit``, the KD-tree, BLAS and the exact solver's LAPACK calls).

References
----------
Liao, W.-K. and Medioni, G., "3D Face Tracking and Expression Inference from a 2D
Sequence Using Manifold Learning", CVPR 2008, section 3 and eq. 3.
Mordohai, P. and Medioni, G., "Dimensionality Estimation, Manifold Learning and
Function Approximation using Tensor Voting", JMLR 11, 2010.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from facemanifold.errors import InputError, NotFittedError

# scipy is imported lazily (fit, KD-tree search, BLAS, the exact solver's LAPACK calls):
# without it the query path with the fast solver and brute-force search is numpy-only
# (stock Blender).

__all__ = ["TensorVoting", "TensorVotingQuery", "tensor_voting"]

DEFAULT_SIGMA_NEIGHBOR = 16
DEFAULT_MAX_DIM = 8
_TANGENT_TOL = 1e-6  # |v_n| / l below this: the receiver lies in the voter's tangent space
# (|v_n| comes from l^2 - |v_t|^2, whose rounding floor is ~sqrt(eps) ~ 1e-8; the vote is
# continuous at v_n -> 0, so treating sin(theta) < 1e-6 as 0 changes it by O(1e-6))
_GRAM_JITTER = 1e-11  # keeps the Cholesky of a rank-deficient Gram matrix defined
_BALL_CHUNK = 256
_BRUTE_FORCE_MAX = 4000  # samples up to which queries find voters by brute force
_GEMM_SERIAL_MAX = 65536 * 4  # m n k below which OpenBLAS runs a dgemm on one thread
_DENSE_MAX_DIM = 24  # fast solver: form and decompose the D x D tensor up to this D
_FAST_TOL = 3e-4  # fast solver: block residual / eigen-gap at convergence
_FAST_DIRECT_VOTERS = 8  # fast solver: up to this many 1-D voters, solve the 2m x 2m Gram
_FAST_MAX_ITER = 6  # fast solver: subspace steps (+ 1) before the exact fallback
_SIN_45 = math.sqrt(0.5)  # curved votes for theta <= 45 degrees
_SOLVERS = ("fast", "exact")


@dataclass(frozen=True)
class TensorVotingQuery:
    """Tensor Voting result at ``m`` receiver points.

    Attributes
    ----------
    tangents : (m, D, d) float
        Orthonormal tangent basis: eigenvectors of the ``d`` smallest eigenvalues,
        column ``i`` for ``lambda_{D-i}``. ``d`` is the requested ``dim``, or the
        largest estimated dimension when ``dim`` was None; columns beyond a point's
        own ``dimensions[i]`` are the next-smallest eigenvectors. Signs arbitrary.
    dimensions : (m,) int
        Estimated intrinsic dimension (largest eigen-gap among ``1 .. max_dim``).
    saliency : (m,) float
        Unnormalised eigen-gap ``lambda_{D-d} - lambda_{D-d+1}`` for the reported
        ``d`` (``dim`` when given, else ``dimensions``), eq. 3. It grows with the
        number and alignment of the votes, drops off the manifold and is 0 where no
        sample lies within ``radius * sigma``.
    eigenvalues : (m, q) float
        The ``q`` smallest eigenvalues, ascending: ``eigenvalues[:, i] = lambda_{D-i}``.
    n_voters : (m,) int
        Samples that voted (0: nothing in range; then ``tangents`` are those of the
        nearest sample, ``saliency`` is 0, ``dimensions`` is that sample's).
    """

    tangents: np.ndarray
    dimensions: np.ndarray
    saliency: np.ndarray
    eigenvalues: np.ndarray
    n_voters: np.ndarray

    def normal_bases(self) -> np.ndarray:
        """Orthonormal normal bases, (m, D, D - d): the complement of ``tangents``."""
        m, n_dim, d = self.tangents.shape
        out = np.empty((m, n_dim, n_dim - d))
        for i in range(m):
            q, _ = np.linalg.qr(self.tangents[i], mode="complete")
            out[i] = q[:, d:]
        return out


class TensorVoting:
    """N-D Tensor Voting estimator (paper section 3).

    Parameters
    ----------
    sigma : float or None
        Scale of the votes. None: median distance to the ``k``-th nearest sample.
    k : int
        Neighbour rank used by the default ``sigma`` rule.
    max_voters : int
        Most samples voting at one receiver (the nearest ones).
    radius : float
        Voters lie within ``radius * sigma`` of the receiver.
    max_dim : int or None
        Largest intrinsic dimension considered; None: ``min(D - 1, 8)``.
    curvature_penalty : float
        Dimensionless curvature weight of the curved-vote decay (module docstring).
    solver : {"fast", "exact"}
        Default eigen-solver of ``query`` (see there); ``fit`` always solves exactly.

    Attributes
    ----------
    X_ : (n, D) float
        Training samples.
    sigma_ : float
        Scale used.
    max_dim_ : int
        Largest dimension considered.
    dimensions_ : (n,) int
        Intrinsic dimension per sample after the oriented pass.
    saliency_ : (n,) float
        Eigen-gap for ``dimensions_`` at each sample after the oriented pass.
    eigenvalues_ : (n, max_dim + 1) float
        Smallest eigenvalues after the oriented pass, ascending.
    ball_dimensions_ : (n,) int
        Dimension per sample after the ball pass (the voters' dimensions).
    ball_eigenvalues_ : (n, max_dim + 1) float
        Smallest ball-pass eigenvalues, ascending, divided by the voter scale.
    n_voters_ : (n,) int
        Voters at each sample in the oriented pass (the sample itself included).

    Examples
    --------
    >>> tv = TensorVoting().fit(X)                  # doctest: +SKIP
    >>> q = tv.query(x, dim=1)                      # doctest: +SKIP
    >>> step = q.tangents[0] @ (q.tangents[0].T @ (target - x))  # doctest: +SKIP
    """

    def __init__(
        self,
        sigma: float | None = None,
        *,
        k: int = DEFAULT_SIGMA_NEIGHBOR,
        max_voters: int = 32,
        radius: float = 3.0,
        max_dim: int | None = None,
        curvature_penalty: float = 1.0,
        solver: str = "fast",
    ) -> None:
        self.sigma = sigma
        self.k = k
        self.max_voters = max_voters
        self.radius = radius
        self.max_dim = max_dim
        self.curvature_penalty = curvature_penalty
        self.solver = solver

    # ------------------------------------------------------------------ fit
    def fit(self, X: np.ndarray) -> TensorVoting:
        """Ball pass, decomposition and oriented pass on the samples.

        Parameters
        ----------
        X : (n, D) float
            Samples, ``n >= 3``, ``D >= 2``, all finite.

        Returns
        -------
        self
        """
        X = _as_points(X, "X")
        n, n_dim = X.shape
        if n < 3:
            raise InputError(f"X needs at least 3 samples for Tensor Voting, got {n}")
        if n_dim < 2:
            raise InputError(f"X needs an ambient dimension D >= 2, got D = {n_dim}")
        self._check_params(n_dim)
        max_dim = min(n_dim - 1, DEFAULT_MAX_DIM) if self.max_dim is None else int(self.max_dim)

        from scipy.spatial import cKDTree

        tree = cKDTree(X)
        sigma = self._resolve_sigma(X, tree)
        max_voters = min(int(self.max_voters), n)
        dist, idx = tree.query(
            X, k=min(max_voters + 1, n), distance_upper_bound=self.radius * sigma
        )
        dist = np.atleast_2d(dist)
        idx = np.atleast_2d(idx)

        self._ball_pass(X, dist, idx, sigma, max_dim)

        self.X_ = X
        self.sigma_ = float(sigma)
        self.max_dim_ = max_dim
        self._tree = tree
        self._sq_norms = np.einsum("nd,nd->n", X, X) if n <= _BRUTE_FORCE_MAX else None
        self._max_voters = max_voters
        self._inv_sigma2 = 1.0 / sigma**2
        self._neg_inv_sigma2 = -self._inv_sigma2

        # Oriented pass: every sample receives the votes of its max_voters nearest
        # (itself included, a zero-distance vote equal to its own ball-pass tensor).
        q = max_dim + 1
        eigenvalues = np.empty((n, q))
        tangents = np.empty((n, n_dim, max_dim))
        n_voters = np.empty(n, dtype=int)
        self._xe = np.stack([X, self._tan1], axis=1)  # fast solver: [x_j, e_j] rows
        dim1 = self._voter_dims == 1
        for i in range(n):
            in_range = np.isfinite(dist[i, :max_voters])
            vid = idx[i, :max_voters][in_range]
            result = self._receive_factored(X[i], vid, q, max_dim) if dim1[vid].all() else None
            values, vectors = self._receive(X[i], vid, q, max_dim) if result is None else result
            eigenvalues[i] = values
            tangents[i] = vectors
            n_voters[i] = vid.size
        dims = _dimension_from_eigenvalues(eigenvalues)
        self.eigenvalues_ = eigenvalues
        self.n_voters_ = n_voters
        self.dimensions_ = dims
        self.saliency_ = _gap(eigenvalues, dims)
        self._sample_tangents = tangents
        self._tangent0 = np.ascontiguousarray(tangents[:, :, 0])  # fast solver's start
        return self

    def tangents_at_samples(self, dim: int | None = None) -> np.ndarray:
        """Tangent bases at the training samples from the oriented pass.

        Parameters
        ----------
        dim : int or None
            Tangent dimension; None: ``max(dimensions_)``.

        Returns
        -------
        (n, D, d) float
            Orthonormal columns (signs arbitrary); equal to ``query(X_, dim).tangents``.
        """
        self._check_fitted()
        d = int(self.dimensions_.max()) if dim is None else self._check_dim(dim)
        return self._sample_tangents[:, :, :d].copy()

    # ---------------------------------------------------------------- query
    def query(
        self, Y: np.ndarray, dim: int | None = None, *, solver: str | None = None
    ) -> TensorVotingQuery:
        """Votes received at new points (zero-tensor receivers).

        Parameters
        ----------
        Y : (m, D) or (D,) float
            Receiver points; a single point is returned as ``m = 1``.
        dim : int or None
            Tangent dimension to report (``1 .. max_dim_``). None: estimate it per
            point and return ``max(dimensions)`` tangent columns.
        solver : {"fast", "exact"} or None
            Eigen-solver; None: the ``solver`` given at construction. "exact"
            decomposes the ``r x r`` projected tensor (LAPACK). "fast" (used for
            ``dim=1``, the manifold traversal's call; other ``dim`` solve exactly)
            runs a two-vector subspace iteration on the two smallest eigenpairs,
            applied through the vote factors and warm-started from the nearest
            sample's tangent, and falls back to "exact" if it has not converged in
            a few steps. It agrees with "exact" to about 3e-4 rad in the tangent
            and 1e-7 in relative saliency (module docstring).

        Returns
        -------
        TensorVotingQuery
            ``saliency = lambda_{D-d} - lambda_{D-d+1}`` (unnormalised, eq. 3).

        Notes
        -----
        Saliency is absolute, in units of the strength of a typical training sample
        as a voter (ball-pass tensors are divided by their median ``lambda_1``): at
        a well-sampled manifold point it is roughly the number of effective voters
        times their own saliency; it falls as the point leaves the manifold (votes
        lose weight with distance and curvature, and their normals stop agreeing)
        and is 0 with no sample within ``radius * sigma``. Compare it with
        ``saliency_`` (the training samples' values) to set a step-size threshold.
        Tangent signs are arbitrary. Points are processed one at a time; with
        ``dim`` given only ``dim + 1`` eigenvalues are computed (the fast path).
        """
        self._check_fitted()
        Y = np.asarray(Y, dtype=float)
        if Y.ndim == 1:
            Y = Y[None, :]
        if Y.ndim != 2 or Y.shape[1] != self.X_.shape[1]:
            raise InputError(
                f"Y must have shape (m, {self.X_.shape[1]}) or ({self.X_.shape[1]},), got {np.shape(Y)}"
            )
        if not math.isfinite(Y.sum()) and not np.isfinite(Y).all():  # a finite sum: all finite
            raise InputError("Y contains NaN or inf")
        solver = _check_solver(self.solver if solver is None else solver)
        n_vec = self.max_dim_ if dim is None else self._check_dim(dim)
        q = self.max_dim_ + 1 if dim is None else n_vec + 1
        fast = solver == "fast" and n_vec == 1 and dim is not None
        m, n_dim = Y.shape
        if fast and m == 1:  # the traversal's call: as below, with less overhead
            y = Y[0]
            vid, near = self._search(y)
            if vid.size:
                result = self._receive_fast(y, vid, near, q, n_vec)
                if result is None:
                    result = self._receive(y, vid, q, n_vec)
                (low, high), vector = result
                return TensorVotingQuery(
                    tangents=vector.reshape(1, n_dim, 1),
                    dimensions=np.array([1]),
                    saliency=np.array([high - low]),
                    eigenvalues=np.array([[low, high]]),
                    n_voters=np.array([vid.size]),
                )
        eigenvalues = np.empty((m, q))
        vectors = np.empty((m, n_dim, n_vec))
        n_voters = [0] * m
        nearest = [0] * m
        for i, y in enumerate(Y):
            vid, near = self._search(y)
            nearest[i] = near
            n_voters[i] = size = vid.size
            if size == 0:
                eigenvalues[i] = 0.0
                vectors[i] = self._sample_tangents[near, :, :n_vec]
                continue
            result = self._receive_fast(y, vid, near, q, n_vec) if fast else None
            if result is None:
                result = self._receive(y, vid, q, n_vec)
            eigenvalues[i], vectors[i] = result
        n_voters = np.array(n_voters)
        if dim is None:
            dims = _dimension_from_eigenvalues(eigenvalues)
            empty = n_voters == 0
            dims[empty] = self.dimensions_[np.array(nearest)[empty]]
            vectors = vectors[:, :, : int(dims.max())]
            saliency = _gap(eigenvalues, dims)
        else:
            dims = np.full(m, n_vec)
            saliency = eigenvalues[:, n_vec] - eigenvalues[:, n_vec - 1]
        return TensorVotingQuery(
            tangents=vectors,
            dimensions=dims,
            saliency=saliency,
            eigenvalues=eigenvalues,
            n_voters=n_voters,
        )

    # ------------------------------------------------------------- internals
    def _voters(self, y: np.ndarray) -> np.ndarray:
        """Indices of the ``max_voters`` nearest samples within ``radius * sigma``."""
        return self._search(y)[0]

    def _search(self, y: np.ndarray) -> tuple[np.ndarray, int]:
        """Voter indices (``_voters``) and the index of the nearest sample."""
        k = self._max_voters
        upper = self.radius * self.sigma_
        if self._sq_norms is None:
            dist, idx = self._tree.query(y, k=k, distance_upper_bound=upper)
            dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
            nearest = int(idx[0]) if dist[0] <= upper else int(self._tree.query(y)[1])
            return idx[dist <= upper], nearest
        # Brute force beats a KD-tree in high dimension for a few thousand samples.
        # Not numpy's BLAS: a multi-threaded gemv here (n D above OpenBLAS's threading
        # threshold) costs milliseconds of thread wake-ups on busy cores. scipy's dgemm
        # with one column stays single-threaded up to n D = _GEMM_SERIAL_MAX.
        blas = _blas() if self._sq_norms.size * y.size <= _GEMM_SERIAL_MAX else None
        if blas is None:
            d2 = self._sq_norms - 2.0 * np.einsum("nd,d->n", self.X_, y)
        else:
            d2 = blas.dgemm(-2.0, self.X_.T, y[:, None], 0.0, None, 1).ravel()  # trans_a
            d2 += self._sq_norms
        upper2 = upper * upper - float(y @ y)
        if k < d2.size:
            near = np.argpartition(d2, k - 1)[:k]
            d2 = d2.take(near)
            return near[d2 <= upper2], int(near[d2.argmin()])
        return np.flatnonzero(d2 <= upper2), int(d2.argmin())

    def _check_params(self, n_dim: int) -> None:
        if self.sigma is not None:
            if not np.isfinite(self.sigma) or self.sigma <= 0:
                raise InputError(f"sigma must be positive and finite, got {self.sigma!r}")
        if int(self.k) < 1:
            raise InputError(f"k must be >= 1, got {self.k!r}")
        if int(self.max_voters) < 2:
            raise InputError(f"max_voters must be >= 2, got {self.max_voters!r}")
        if not np.isfinite(self.radius) or self.radius <= 0:
            raise InputError(f"radius must be positive, got {self.radius!r}")
        if self.max_dim is not None and not 1 <= int(self.max_dim) <= n_dim - 1:
            raise InputError(f"max_dim must be in 1 .. D-1 = {n_dim - 1}, got {self.max_dim!r}")
        if not np.isfinite(self.curvature_penalty) or self.curvature_penalty < 0:
            raise InputError(f"curvature_penalty must be >= 0, got {self.curvature_penalty!r}")
        _check_solver(self.solver)

    def _check_fitted(self) -> None:
        if not hasattr(self, "X_"):
            raise NotFittedError("this TensorVoting is not fitted yet: call fit(X) first")

    def _check_dim(self, dim: int) -> int:
        if isinstance(dim, bool) or not float(dim).is_integer() or not 1 <= dim <= self.max_dim_:
            raise InputError(
                f"dim must be an integer in 1 .. max_dim_ = {self.max_dim_}, got {dim!r}"
            )
        return int(dim)

    def _resolve_sigma(self, X: np.ndarray, tree) -> float:
        if self.sigma is not None:
            return float(self.sigma)
        k = min(int(self.k), X.shape[0] - 1)
        dist, _ = tree.query(X, k=k + 1)
        sigma = float(np.median(dist[:, k]))
        if sigma <= 0:
            raise InputError(
                f"default sigma is 0: over half the samples coincide with their {k}-th neighbour; "
                "remove duplicates or pass sigma"
            )
        return sigma

    def _ball_pass(self, X, dist, idx, sigma, max_dim) -> None:
        """Ball-pass tensors ``W I - sum_j w_j vhat_j vhat_j^T`` and their eq. 3 components."""
        n, n_dim = X.shape
        n_cols = idx.shape[1]
        mu = np.zeros((n, max_dim + 1))  # largest eigenvalues of sum_j w_j vhat_j vhat_j^T
        top = np.zeros((n, n_dim, max_dim))
        total = np.zeros(n)
        mu_last = np.zeros(n)  # its D-th eigenvalue (0 unless the offsets span R^D)
        for start in range(0, n, _BALL_CHUNK):
            sl = slice(start, min(start + _BALL_CHUNK, n))
            rows = np.arange(sl.start, sl.stop)
            nbr = idx[sl]
            valid = np.isfinite(dist[sl]) & (nbr != rows[:, None]) & (dist[sl] > 0)
            safe = np.where(valid, nbr, 0)
            offsets = X[safe] - X[sl, None, :]
            length = np.where(valid, dist[sl], 1.0)
            weight = np.where(valid, np.exp(-(length**2) / sigma**2), 0.0)
            total[sl] = weight.sum(axis=1)
            rows_b = offsets * (np.sqrt(weight) / length)[:, :, None]  # sqrt(w) vhat
            if n_cols < n_dim:
                gram = rows_b @ rows_b.transpose(0, 2, 1)
                vals, vecs = np.linalg.eigh(gram)
                vals = np.clip(vals[:, ::-1], 0.0, None)
                vecs = vecs[:, :, ::-1]
                keep = min(max_dim + 1, n_cols)
                mu[sl, :keep] = vals[:, :keep]
                kt = min(max_dim, n_cols)
                scale = np.where(
                    vals[:, :kt] > 0, 1.0 / np.sqrt(np.maximum(vals[:, :kt], 1e-300)), 0.0
                )
                top[sl, :, :kt] = (
                    np.matmul(rows_b.transpose(0, 2, 1), vecs[:, :, :kt]) * scale[:, None, :]
                )
            else:
                cov = rows_b.transpose(0, 2, 1) @ rows_b
                vals, vecs = np.linalg.eigh(cov)
                vals = np.clip(vals[:, ::-1], 0.0, None)
                mu[sl] = vals[:, : max_dim + 1]
                top[sl] = vecs[:, :, ::-1][:, :, :max_dim]
                mu_last[sl] = vals[:, n_dim - 1]
        lambda_1 = total - mu_last
        scale = float(np.median(lambda_1))
        if scale <= 0:
            raise InputError(
                f"sigma = {sigma:g} is too small: most samples have no neighbour within "
                f"radius * sigma = {self.radius * sigma:g}"
            )
        # Smallest eigenvalues of the ball tensors, ascending: lambda_{D-i} = W - mu_{i+1}.
        ball_eigenvalues = (total[:, None] - mu) / scale
        ball_dims = _dimension_from_eigenvalues(ball_eigenvalues)
        ball_dims[total == 0] = 1  # an isolated sample votes with nothing anyway
        # Component weights g_0 = lambda_D, g_t = lambda_{D-t} - lambda_{D-t+1}, t <= d_voter.
        weights = np.empty((n, max_dim + 1))
        weights[:, 0] = ball_eigenvalues[:, 0]
        weights[:, 1:] = np.diff(ball_eigenvalues, axis=1)
        weights[np.arange(max_dim + 1)[None, :] > ball_dims[:, None]] = 0.0
        self.ball_dimensions_ = ball_dims
        self.ball_eigenvalues_ = ball_eigenvalues
        self._ball_scale = scale
        self._voter_weights = np.maximum(weights, 0.0)
        self._voter_basis = top
        self._voter_dims = ball_dims
        rows = np.zeros((n, int(ball_dims.max()) + 1, n_dim))
        rows[:, 1:] = top[:, :, : rows.shape[1] - 1].transpose(0, 2, 1)
        self._voter_rows = rows
        # Fast-solver views: 1-D tangent rows and the two component weights.
        self._tan1 = np.ascontiguousarray(top[:, :, 0])
        self._gT = np.ascontiguousarray(self._voter_weights[:, :2].T)
        self._all_dim1 = bool((ball_dims == 1).all())
        self._not_dim1 = frozenset(np.flatnonzero(ball_dims != 1).tolist())
        self._kappa_coef = 4.0 * sigma**2 * self.curvature_penalty

    def _receive(self, y, vid, q, n_vec):
        """Accumulate the oriented votes of samples ``vid`` at ``y`` (a zero tensor).

        Returns the ``q`` smallest eigenvalues (ascending) and the eigenvectors of
        the ``n_vec`` smallest, (D, n_vec). The exact solver.
        """
        U, blocks, a = self._votes(y, vid)
        if U.shape[0] < U.shape[1]:
            result = _low_rank_eigen(U, blocks, a, q, n_vec)
            if result is not None:
                return result
        return _dense_eigen(U, blocks, a, q, n_vec)

    def _votes(self, y, vid):
        """The received tensor as ``a I + U^T S U``: rows ``U`` (r, D), blocks (m, w, w), ``a``.

        ``U`` holds per voter the rows ``[vhat, e_1 .. e_tmax]``; ``S`` is
        block-diagonal with the (negative semi-definite) ``blocks``.
        """
        width = self._voter_dims[vid].max() + 1
        rows = self._voter_rows[vid, :width]  # (m, width, D): [vhat, e_1 .. e_tmax]
        g = self._voter_weights[vid, :width]  # (m, width): component weights g_t
        offsets = y - self.X_[vid]
        l2 = np.einsum("md,md->m", offsets, offsets)
        proj = np.matmul(rows[:, 1:], offsets[:, :, None])[:, :, 0]  # tangent coordinates
        m = vid.size
        vt2 = np.zeros((m, width))
        np.cumsum(proj * proj, axis=1, out=vt2[:, 1:])  # |v_t|^2 for component t
        vn2 = l2[:, None] - vt2
        np.maximum(vn2, 0.0, out=vn2)
        length = np.sqrt(l2)
        safe_length = np.where(length > 0, length, 1.0)
        sin_t = np.sqrt(vn2) / safe_length[:, None]
        np.minimum(sin_t, 1.0, out=sin_t)
        oriented = sin_t > _TANGENT_TOL  # else: receiver in the voter's tangent space
        w_flat = g * np.exp(-l2 * self._inv_sigma2)[:, None]
        a = w_flat.sum()

        # Coefficients of nhat and that in the basis [vhat, e_1 .. e_tmax].
        lower, strict = _component_masks(width)
        inv_vn = np.divide(
            1.0, sin_t * safe_length[:, None], where=oriented, out=np.zeros_like(sin_t)
        )
        head = np.empty((m, width))
        head[:, 0] = length
        np.negative(proj, out=head[:, 1:])
        nhat = head[:, None, :] * lower * inv_vn[:, :, None]
        theta = np.arcsin(sin_t)
        vt = np.sqrt(vt2)
        curved = oriented & (theta <= np.pi / 4) & (vt > 0)
        vote_rows = [nhat * np.sqrt(w_flat)[:, :, None]]
        if curved.any():
            inv_vt = np.divide(1.0, vt, where=curved, out=np.zeros_like(vt))
            tail = np.zeros((m, width))
            tail[:, 1:] = proj
            that = tail[:, None, :] * strict * inv_vt[:, :, None]
            cos2 = 1.0 - 2.0 * sin_t * sin_t
            sin2 = 2.0 * sin_t * np.sqrt(1.0 - sin_t * sin_t)
            circle = cos2[:, :, None] * nhat - sin2[:, :, None] * that
            arc_over_sigma2 = (
                np.divide(theta, sin_t, where=curved, out=np.ones_like(sin_t)) ** 2
                * (l2 * self._inv_sigma2)[:, None]
            )
            kappa_sigma2 = (
                (4.0 * self.sigma_**2) * sin_t * sin_t / (safe_length * safe_length)[:, None]
            )
            w_curve = np.where(
                curved, g * np.exp(-arc_over_sigma2 - self.curvature_penalty * kappa_sigma2), 0.0
            )
            curve_rows = circle * np.sqrt(w_curve)[:, :, None]
            blocks = np.matmul(curve_rows.transpose(0, 2, 1), curve_rows)
        else:
            blocks = np.zeros((m, width, width))
        blocks -= np.matmul(vote_rows[0].transpose(0, 2, 1), vote_rows[0])
        # Tangent row k is removed by every component t >= k: reverse cumulative sum.
        diag = np.cumsum(w_flat[:, :0:-1], axis=1)[:, ::-1]
        blocks[:, _DIAG[width][0], _DIAG[width][1]] -= diag

        rows[:, 0] = offsets / safe_length[:, None]
        return rows.reshape(m * width, rows.shape[2]), blocks, a

    def _blocks_dim1(self, y, vid):
        """Per-voter 2 x 2 vote blocks for voters that are all 1-D (eq. 3, ``t = 0, 1``).

        The vote of voter ``j`` is ``a_j I - [nhat_j, e_j] B_j [nhat_j, e_j]^T``,
        ``nhat_j`` the unit normal part of the offset ``v_j = y - x_j`` (taken as 0
        where the receiver lies on the voter's tangent line), ``e_j`` its tangent and
        ``B_j = w0 vhat vhat^T + w1 I - DF c c^T`` positive semi-definite. Returns
        ``buf`` (m, 2, D) holding ``[v_j, e_j]``, ``a = sum_j a_j``, ``p_j = e_j . v_j``,
        ``inv_vn = 1 / |v_n|`` (0 on the tangent line; ``nhat = (v - p e) inv_vn``),
        ``bd`` (2, m) = ``[B00, B11]`` and ``b01`` (m,).
        """
        m = vid.size
        buf = self._xe.take(vid, axis=0)  # (m, 2, D): [x_j, e_j] -> [v_j, e_j]
        V = buf[:, 0]
        np.subtract(y, V, out=V)
        lp = np.matmul(buf, V[:, :, None])  # (m, 2, 1): [l^2, p]
        l2 = lp[:, 0, 0]
        p = lp[:, 1, 0]
        inv_l = np.sqrt(l2)
        np.maximum(inv_l, 1e-150, out=inv_l)  # l = 0: p = cp = s = 0, v = 0 rows
        np.divide(1.0, inv_l, out=inv_l)
        cp = p * inv_l  # signed cos(theta)
        su = np.empty((2, m))  # [sin^2, cos^2](theta) of the 1-D component
        u = su[1]
        s2 = su[0]
        np.multiply(cp, cp, out=u)
        np.subtract(1.0, u, out=s2)
        np.maximum(s2, 0.0, out=s2)
        s = np.sqrt(s2)
        oriented = s > _TANGENT_TOL
        inv_vn = np.divide(inv_l, s, where=oriented, out=np.zeros(m))
        # Exponents [-l^2/sigma^2, -l^2/sigma^2 (ratio^2 - 1) - c' s^2/l^2] of the flat
        # decay and of DF / flat decay, ratio = theta / sin(theta) (module docstring).
        ex = np.empty((2, m))
        t = np.multiply(l2, self._neg_inv_sigma2, out=ex[0])
        ratio = np.arcsin(s)
        ratio /= np.maximum(s, _TANGENT_TOL)
        ratio *= ratio
        ratio -= 1.0
        ratio *= t
        kappa = s * inv_l
        kappa *= kappa
        kappa *= self._kappa_coef
        np.subtract(ratio, kappa, out=ex[1])
        np.exp(ex, out=ex)
        w = self._gT.take(vid, axis=1)
        w *= ex[0]  # (2, m): [w0, w1], the flat decay of components 0, 1
        a = float(np.add.reduce(w, None))
        w0 = w[0]
        w1 = w[1]
        df = ex[1]
        df *= w1
        df *= s <= _SIN_45  # (s <= _TANGENT_TOL: nhat is dropped, and DF S^2 < 4e-12 DF)
        # B = w1 I + w0 [s^2, s cp; s cp, cp^2] - DF [C^2, -C S; -C S, S^2], C = cos(2 theta),
        # S = sin(2 theta) sign(p) = 2 s cp (c = C nhat - S e in the [nhat, e] basis).
        C = u - s2  # = 2 u - 1; -1 at l = 0, which drops w0 from B11
        S = s * cp
        S *= 2.0
        cs = np.empty((2, m))
        np.multiply(C, C, out=cs[0])
        np.multiply(S, S, out=cs[1])
        cs *= df
        bd = su * w0
        bd += w1
        bd -= cs  # [B00, B11]
        b01 = df * C
        b01 += 0.5 * w0
        b01 *= S
        return buf, a, p, inv_vn, bd, b01

    def _votes_dim1(self, y, vid):
        """``_votes`` for voters that are all 1-D, factored as ``T = a I - F^T F``.

        ``F`` (2m, D) stacks ``([nhat_j, e_j] L_j)^T`` with ``B_j = L_j L_j^T``
        (Cholesky; blocks from `_blocks_dim1`), its rows mixed from the gathered
        ``[v_j, e_j]`` in one batched product. Same votes as ``_votes``.
        Returns ``F`` and ``a``.
        """
        buf, a, p, inv_vn, bd, b01 = self._blocks_dim1(y, vid)
        m = vid.size
        b00, b11 = bd
        # F_j = L_j^T [nhat; e] = [[l00 inv_vn, l10 - l00 inv_vn p], [0, l11]] [v; e]
        l00 = np.maximum(b00, 0.0)
        np.sqrt(l00, out=l00)
        l10 = np.divide(b01, l00, where=l00 > 0, out=np.zeros(m))
        b11 -= l10 * l10
        np.maximum(b11, 0.0, out=b11)
        mix = np.empty((m, 2, 2))
        np.multiply(l00, inv_vn, out=mix[:, 0, 0])
        np.multiply(mix[:, 0, 0], p, out=mix[:, 0, 1])
        np.subtract(l10, mix[:, 0, 1], out=mix[:, 0, 1])
        mix[:, 1, 0] = 0.0
        np.sqrt(b11, out=mix[:, 1, 1])
        F = np.matmul(mix, buf)
        return F.reshape(2 * m, y.size), a

    def _kernel_dim1(self, y, vid):
        """The tensor ``T = a I - W`` of 1-D voters as ``W = R^T K R`` (fast solver).

        ``R`` (2m, D) holds the rows ``[v_j, e_j]`` and ``K`` (2m, 2m) is
        block-diagonal with the 2 x 2 blocks ``A_j B_j A_j^T`` in that
        (non-orthonormal) basis, ``[nhat, e] = [v, e] A_j``. Returns ``R``, ``K``,
        ``a`` and the coefficients (2m,) on ``R`` of ``sum_j B00_j nhat_j`` (the
        votes' shared normal, a start vector).
        """
        buf, a, p, inv_vn, bd, b01 = self._blocks_dim1(y, vid)
        m = vid.size
        Kbig = np.zeros((2 * m, 2 * m))
        K = np.einsum("jajb->jab", Kbig.reshape(m, 2, m, 2))  # writable view: the blocks
        start = np.empty((m, 2))
        # K = [[i^2 B00, i (B01 - p i B00)], [., B11 - 2 p i B01 + p^2 i^2 B00]], i = inv_vn
        c = np.multiply(bd[0], inv_vn, out=start[:, 0])  # i B00
        k00 = np.multiply(c, inv_vn, out=K[:, 0, 0])
        e = b01 * inv_vn  # i B01
        k01 = np.subtract(e, p * k00, out=K[:, 0, 1])
        K[:, 1, 0] = k01
        e += k01  # i (2 B01 - p i B00)
        e *= p
        np.subtract(bd[1], e, out=K[:, 1, 1])
        np.multiply(p, c, out=start[:, 1])
        np.negative(start[:, 1], out=start[:, 1])  # start: [i B00, -p i B00] on [v_j, e_j]
        return buf.reshape(2 * m, y.size), Kbig, a, start.reshape(2 * m)

    def _receive_factored(self, y, vid, q, n_vec):
        """Exact ``_receive`` for 1-D voters from ``T = a I - F^T F`` (`_votes_dim1`).

        The nonzero eigenvalues of ``F^T F`` are those of the ``r x r`` Gram matrix
        ``F F^T``, eigenvectors ``F^T z / sqrt(mu)``; the other ``D - r`` eigenvalues
        of ``T`` are ``a``. None when ``r >= D`` or a wanted eigenvalue is ~0.
        """
        F, a = self._votes_dim1(y, vid)
        r, n_dim = F.shape
        if r >= n_dim or q > r:
            return None
        lapack = _lapack()
        if lapack is None:
            mu, z = np.linalg.eigh(F @ F.T)
            mu, z = mu[r - q :], z[:, r - q :]
        else:  # scipy: upper triangle of F F^T (dsyrk), top q eigenpairs (dsyevr)
            gram = _blas().dsyrk(1.0, F.T, trans=1)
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
        vectors = F.T @ z if lapack is None else _blas().dgemm(1.0, F.T, z)
        vectors /= np.sqrt(np.einsum("dk,dk->k", vectors, vectors))
        return a - np.maximum(mu, 0.0), vectors

    def _receive_fast(self, y, vid, nearest, q, n_vec):
        """``_receive`` for ``dim = 1`` (``q = 2``) by the fast solver.

        Subspace iteration on the two largest eigenpairs of ``W`` (``T = a I - W``)
        started from the nearest sample's tangent and the votes' shared normal; with
        at most ``_FAST_DIRECT_VOTERS`` 1-D voters the exact ``2m x 2m`` Gram solve
        (`_receive_factored`), for ``D <= _DENSE_MAX_DIM`` the ``D x D`` tensor. None
        when the iteration does not converge (the caller then solves exactly).
        """
        if self._all_dim1 or self._not_dim1.isdisjoint(vid.tolist()):
            if vid.size <= _FAST_DIRECT_VOTERS and y.size > _DENSE_MAX_DIM:
                return self._receive_factored(y, vid, q, n_vec)  # few voters: exact, cheaper
            R, K, a, coef = self._kernel_dim1(y, vid)
            blas = _blas()
            second = coef @ R if blas is None else blas.dgemv(1.0, R.T, coef)
        else:
            R, blocks, a = self._votes(y, vid)  # T = a I + R^T S R, S block-diagonal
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
        result = _top_two(R, K, self._tangent0[nearest], second)
        if result is None:
            return None
        mu1, mu2, vector = result
        return (a - mu1, a - mu2), vector[:, None]


def _low_rank_eigen(U, blocks, a, q, n_vec):
    """Smallest eigenpairs of ``a I + U^T S U`` through the ``r x r`` problem ``L^T S L``.

    ``U`` (r, D) holds the spanning vectors as rows, ``S`` is block-diagonal with
    the per-voter ``blocks`` (m, w, w), ``U U^T = L L^T``. None when the dense
    solve is needed (the Gram matrix is singular, or an eigenvector among the
    ``n_vec`` smallest lies outside span(U)).
    """
    r, n_dim = U.shape
    m, width, _ = blocks.shape
    lapack = _lapack()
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


@functools.lru_cache(maxsize=1)
def _lapack():
    """scipy.linalg.lapack, or None without scipy (then numpy's full solvers are used)."""
    try:
        from scipy.linalg import lapack
    except ImportError:
        return None
    return lapack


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


def _top_two(R, K, first, second, tol=_FAST_TOL, max_iter=_FAST_MAX_ITER):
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
    blas = _blas()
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


@functools.lru_cache(maxsize=1)
def _blas():
    """scipy.linalg.blas, or None without scipy (then numpy's matmul is used)."""
    try:
        from scipy.linalg import blas
    except ImportError:
        return None
    return blas


def _dense_eigen(U, blocks, a, q, n_vec):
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


@functools.lru_cache(maxsize=64)
def _component_masks(width: int) -> tuple[np.ndarray, np.ndarray]:
    """``[t, k]``: basis row ``k`` (0 = vhat, k >= 1 = e_k) enters component ``t``."""
    lower = np.tri(width)
    strict = lower.copy()
    strict[:, 0] = 0.0
    return lower, strict


class _DiagIndex(dict):
    def __missing__(self, width):
        self[width] = (np.arange(1, width), np.arange(1, width))
        return self[width]


_DIAG = _DiagIndex()


def _check_solver(solver) -> str:
    if solver not in _SOLVERS:
        raise InputError(f"solver must be one of {_SOLVERS}, got {solver!r}")
    return solver


def _dimension_from_eigenvalues(eigenvalues: np.ndarray) -> np.ndarray:
    """Largest eigen-gap: ``eigenvalues[:, i] = lambda_{D-i}``; gap_t at index t - 1."""
    gaps = np.diff(eigenvalues, axis=1)
    return np.argmax(gaps, axis=1) + 1


def _gap(eigenvalues: np.ndarray, dims: np.ndarray) -> np.ndarray:
    rows = np.arange(eigenvalues.shape[0])
    return eigenvalues[rows, dims] - eigenvalues[rows, dims - 1]


def _as_points(X, name: str) -> np.ndarray:
    try:
        X = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a numeric (n, D) array: {exc}") from None
    if X.ndim != 2:
        raise InputError(f"{name} must have shape (n, D), got shape {X.shape}")
    if not np.isfinite(X).all():
        raise InputError(f"{name} contains NaN or inf")
    return X


def tensor_voting(
    X: np.ndarray,
    sigma: float | None = None,
    *,
    dim: int | None = None,
    **params,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-shot Tensor Voting on samples (functional twin of `TensorVoting`).

    Parameters
    ----------
    X : (n, D) float
        Samples.
    sigma : float or None
        Scale (default rule in the module docstring).
    dim : int or None
        Tangent dimension to return; None: ``max`` of the estimated dimensions.
    **params
        Other keyword parameters of `TensorVoting`.

    Returns
    -------
    dimensions : (n,) int
        Estimated intrinsic dimension per sample.
    tangents : (n, D, d) float
        Tangent bases at the samples (oriented pass).
    saliency : (n,) float
        Eigen-gap for the estimated dimension at each sample.
    """
    tv = TensorVoting(sigma, **params).fit(X)
    return tv.dimensions_, tv.tangents_at_samples(dim), tv.saliency_
