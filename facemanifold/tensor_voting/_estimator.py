"""The Tensor Voting estimator: fit (ball pass, oriented pass) and queries at new points."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from facemanifold.errors import InputError, NotFittedError
from facemanifold.tensor_voting import _backend, _solvers
from facemanifold.tensor_voting._kernel import ball_pass, dimension_from_eigenvalues, gap

DEFAULT_SIGMA_NEIGHBOR = 16
DEFAULT_MAX_DIM = 8
_BRUTE_FORCE_MAX = 4000  # samples up to which queries find voters by brute force
_GEMM_SERIAL_MAX = 65536 * 4  # m n k below which OpenBLAS runs a dgemm on one thread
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

        tab = ball_pass(X, dist, idx, sigma, max_dim, radius=self.radius,
                        curvature_penalty=self.curvature_penalty)
        self._table = tab
        self.ball_dimensions_ = tab.dims
        self.ball_eigenvalues_ = tab.ball_eigenvalues

        self.X_ = X
        self.sigma_ = float(sigma)
        self.max_dim_ = max_dim
        self._tree = tree
        self._sq_norms = np.einsum("nd,nd->n", X, X) if n <= _BRUTE_FORCE_MAX else None
        self._max_voters = max_voters

        # Oriented pass: every sample receives the votes of its max_voters nearest
        # (itself included, a zero-distance vote equal to its own ball-pass tensor).
        q = max_dim + 1
        eigenvalues = np.empty((n, q))
        tangents = np.empty((n, n_dim, max_dim))
        n_voters = np.empty(n, dtype=int)
        dim1 = tab.dims == 1
        for i in range(n):
            in_range = np.isfinite(dist[i, :max_voters])
            vid = idx[i, :max_voters][in_range]
            result = (_solvers.receive_factored(tab, X[i], vid, q, max_dim)
                      if dim1[vid].all() else None)
            if result is None:
                result = _solvers.receive(tab, X[i], vid, q, max_dim)
            values, vectors = result
            eigenvalues[i] = values
            tangents[i] = vectors
            n_voters[i] = vid.size
        dims = dimension_from_eigenvalues(eigenvalues)
        self.eigenvalues_ = eigenvalues
        self.n_voters_ = n_voters
        self.dimensions_ = dims
        self.saliency_ = gap(eigenvalues, dims)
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
                result = _solvers.receive_fast(self._table, y, vid, self._tangent0[near], q,
                                               n_vec)
                if result is None:
                    result = _solvers.receive(self._table, y, vid, q, n_vec)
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
            result = (_solvers.receive_fast(self._table, y, vid, self._tangent0[near], q, n_vec)
                      if fast else None)
            if result is None:
                result = _solvers.receive(self._table, y, vid, q, n_vec)
            eigenvalues[i], vectors[i] = result
        n_voters = np.array(n_voters)
        if dim is None:
            dims = dimension_from_eigenvalues(eigenvalues)
            empty = n_voters == 0
            dims[empty] = self.dimensions_[np.array(nearest)[empty]]
            vectors = vectors[:, :, : int(dims.max())]
            saliency = gap(eigenvalues, dims)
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
    def _search(self, y: np.ndarray) -> tuple[np.ndarray, int]:
        """Indices of the ``max_voters`` nearest samples within ``radius * sigma`` (the
        voters) and the index of the nearest sample."""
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
        blas = _backend.blas() if self._sq_norms.size * y.size <= _GEMM_SERIAL_MAX else None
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


def _check_solver(solver) -> str:
    if solver not in _SOLVERS:
        raise InputError(f"solver must be one of {_SOLVERS}, got {solver!r}")
    return solver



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
