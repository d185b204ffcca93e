"""One 1-D expression manifold learned with Tensor Voting (paper sections 2 and 3.1).

Training
--------
``ExpressionManifold().fit(X)`` takes the deformations X = S - S0 of one
expression's training frames (n, 126), prepends the zero deformation (neutral,
L = 0), and

1. runs Tensor Voting on the distinct samples (rendered sequences repeat shapes:
   held apex and neutral frames, symmetric onset/offset; a repeated shape adds no
   geometry but would multiply its votes): ``dimensions_`` (Table 1, one entry
   per training sample, repeats share their representative's), ``sigma_``
   (default :func:`scale_rule`);
2. recovers the manifold coordinate ``L_`` (Training Tasks 1 and 2, eq. 4-5):
   the samples are linked by a minimum spanning tree grown from the neutral
   sample (each sample is reached from its nearest already-reached sample, the
   paper's "recursively move outward"); along every tree edge the geodesic
   distance is measured by walking the Tensor Voting tangent,
   ``D = H H^T (X_j - X^k)``, ``X <- X + alpha D``, ``d += |alpha D|``, with the
   step halved whenever the saliency at the new point drops below
   ``saliency_drop`` times the saliency at the current one (left the manifold).
   The walks of all edges run as one batch (one vote query per step). ``L`` is
   signed along the tangent orientation (propagated from the neutral sample,
   where it points into the data), so L >= 0 for an expression that starts at
   neutral and noise near neutral may give small negative values;
3. samples f_TV by Algorithm 1 (L -> X) on a uniform grid of ``n_curve`` values
   of L over the training range: ``curve_L_``, ``curve_X_`` and the unit TV
   tangents ``curve_H_`` there. Between nodes f_TV is the cubic Hermite
   interpolant of the nodes and their tangents (dX/dL = H since L is arc
   length). This table is the numpy-only hot path (Blender add-on, tracker).

Inference
---------
- ``map_L(L, method="table")``: Algorithm 1 (Inference Task 1). ``"table"``
  interpolates the Algorithm-1 table; ``"traverse"`` runs Algorithm 1 live:
  start at the training sample nearest in L, ``X += alpha H (L - L^k)``,
  ``L^k += alpha (L - L^k)``, re-voting H at every step.
- ``project(X, method="table")``: Algorithm 2 (Inference Task 2, eq. 7) and
  the recovered L. ``"traverse"`` is the paper's loop with a fresh vote at
  every X^k, started at the nearest training sample, stopping when the step is
  below ``tol`` or ``|X - X^k|`` stops decreasing. ``"table"`` runs the same
  iteration ``L^{k+1} = L^k + alpha H^T (X - X^k)`` with X^k kept on the learned
  curve (X^k = f_TV(L^k)) and H^k the voted tangent interpolated from the table,
  started at the nearest table node. It is a Gauss-Newton search for eq. 7 and is
  what the model uses per frame (a few microseconds per manifold, numpy only).

References
----------
Liao & Medioni, CVPR 2008, eq. 4-7, Algorithms 1 and 2. Mordohai & Medioni,
JMLR 11 (2010) for Tensor Voting.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from facemanifold.errors import InputError, NotFittedError


def default_engine(**kwargs):
    """The project's Tensor Voting estimator (imported lazily: it is a sibling module)."""
    try:
        from facemanifold.tensor_voting import TensorVoting
    except ImportError as exc:  # pragma: no cover - only while the engine is missing
        raise NotFittedError(
            "facemanifold.tensor_voting is not available; pass engine=... to ExpressionManifold"
        ) from exc
    return TensorVoting(**kwargs)


#: Samples closer than this (mm, Euclidean in R^126) are one shape: rendered frames
#: of a held pose differ only by float rounding (~1e-4 mm), far below this.
DUPLICATE_TOL_MM = 1e-2


def _distinct(X: np.ndarray, tol: float = DUPLICATE_TOL_MM) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the distinct rows of X (first occurrences, in order) and, for every
    row, the position of its distinct representative in that list. Rows within
    ``tol`` of an earlier representative are duplicates of it."""
    reps: list[int] = []
    owner = np.empty(len(X), dtype=int)
    for i, x in enumerate(X):
        if reps:
            d = np.linalg.norm(X[reps] - x, axis=1)
            j = int(np.argmin(d))
            if d[j] <= tol:
                owner[i] = j
                continue
        owner[i] = len(reps)
        reps.append(i)
    return np.asarray(reps, dtype=int), owner


def scale_rule(X: np.ndarray, k: int = 2) -> float:
    """Default Tensor Voting scale of a 1-D manifold: the median over the (distinct)
    samples of the distance to their ``k``-th nearest other sample (k = 2: a curve
    sample's two neighbours along the curve)."""
    X = np.asarray(X, dtype=float)
    if len(X) < 2:
        raise InputError("scale rule: need at least two distinct samples")
    sq = np.einsum("nd,nd->n", X, X)
    d = np.sqrt(np.maximum(sq[:, None] + sq[None] - 2 * X @ X.T, 0.0))
    d.sort(axis=1)
    sigma = float(np.median(d[:, min(k, len(X) - 1)]))
    if not sigma > 0:
        raise InputError("scale rule: the samples coincide; pass sigma explicitly")
    return sigma


def _check_X(X: np.ndarray, dim: int | None, name: str = "X") -> np.ndarray:
    arr = np.asarray(X, dtype=float)
    if arr.ndim != 2 or (dim is not None and arr.shape[1] != dim):
        want = f"(n, {dim})" if dim is not None else "(n, D)"
        raise InputError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains NaN or inf")
    return arr


def _unit(V: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(V, axis=-1, keepdims=True)
    return V / np.where(n > 0, n, 1.0)


@dataclass
class Curve:
    """The Algorithm-1 table of one or several manifolds (uniform grid in L per manifold).

    Attributes: ``L`` (C, K), ``X`` (C, K, D), ``H`` (C, K, D) unit tangents (dX/dL).
    """

    L: np.ndarray
    X: np.ndarray
    H: np.ndarray
    chunk = 32  # frames per block in ``project``

    def __post_init__(self) -> None:
        self.L = np.asarray(self.L, dtype=float)
        self.X = np.asarray(self.X, dtype=float)
        self.H = np.asarray(self.H, dtype=float)
        if self.L.ndim == 1:
            self.L, self.X, self.H = self.L[None], self.X[None], self.H[None]
        C, K, D = self.X.shape
        step = self.L[:, 1] - self.L[:, 0]
        self.step = np.where(step > 0, step, 1.0)  # (C,)
        self._Xf = self.X.reshape(C * K, D)
        self._Hf = self.H.reshape(C * K, D)
        self._base = np.arange(C) * K
        self._sq = np.einsum("ckd,ckd->ck", self.X, self.X)
        # cubic Hermite segment k as a polynomial in t in [0, 1]: A0 + A1 t + A2 t^2 + A3 t^3
        M = self.H * self.step[:, None, None]  # h * dX/dL
        P0, P1, M0, M1 = self.X[:, :-1], self.X[:, 1:], M[:, :-1], M[:, 1:]
        dP = P1 - P0
        coef = np.zeros((C, K, 4, D))
        coef[:, :-1] = np.stack([P0, M0, 3 * dP - 2 * M0 - M1, -2 * dP + M0 + M1], axis=2)
        coef[:, -1, 0] = self.X[:, -1]
        self._coef = coef.reshape(C * K, 4, D)
        # The Gauss-Newton search of ``project`` needs, per segment, only the scalars
        # e(t) = |X - f(t)|^2 (and e', e'') and |f'(t)|^2; with f = sum_i t^i A_i these are
        # polynomials in t whose X-free part comes from the Gram matrix A_i . A_j:
        # rows 0-2: the Gram part of e, e', e''; row 3: |h f'|^2 (coefficients of t^0..t^6)
        G = np.einsum("nid,njd->nij", self._coef, self._coef)
        q = np.zeros((C * K, 7))
        q1 = np.zeros((C * K, 7))  # |dF/dt|^2 = sum_ij i j G_ij t^(i+j-2)
        for i in range(4):
            for j in range(4):
                q[:, i + j] += G[:, i, j]
                if i and j:
                    q1[:, i + j - 2] += i * j * G[:, i, j]
        S = np.zeros((C * K, 4, 7))
        S[:, 0] = q
        S[:, 1, :6] = q[:, 1:] * np.arange(1, 7)
        S[:, 2, :5] = q[:, 2:] * (np.arange(2, 7) * np.arange(1, 6))
        S[:, 3] = q1
        self._poly = S
        # the X part, -2 sum_i (A_i . X) t^i and its derivatives: b (4,) @ _dpoly (4, 28)
        Dp = np.zeros((4, 4, 7))
        for i in range(4):
            Dp[i, 0, i] = -2.0
            if i >= 1:
                Dp[i, 1, i - 1] = -2.0 * i
            if i >= 2:
                Dp[i, 2, i - 2] = -2.0 * i * (i - 1)
        self._dpoly = Dp.reshape(4, 28)
        self._pow = np.arange(7)
        self._L0, self._L1 = self.L[None, :, 0], self.L[None, :, -1]
        self._step1 = self.step[None]
        self._umax, self._kmax = K - 1.0, K - 2
        h = self.step
        self._vscale = np.stack([np.ones(C), -0.5 / h, 0.5 / h**2, 1.0 / h**2], axis=-1)[None]

    @property
    def n_manifolds(self) -> int:
        return self.L.shape[0]

    def _locate(self, L: np.ndarray):
        K = self.L.shape[1]
        u = np.clip((L - self.L[None, :, 0]) / self.step[None], 0.0, K - 1.0)
        k = np.minimum(u.astype(int), K - 2)
        return self._base[None] + k, (u - k)[..., None]

    def _hermite(self, L: np.ndarray, order: int = 0):
        """Position and (order >= 1) first and second derivatives in L, (m, C, D) each."""
        idx, t = self._locate(L)
        A = self._coef[idx]  # (m, C, 4, D)
        A0, A1, A2, A3 = A[..., 0, :], A[..., 1, :], A[..., 2, :], A[..., 3, :]
        X = A0 + t * (A1 + t * (A2 + t * A3))
        if order == 0:
            return X
        h = self.step[None, :, None]
        d1 = (A1 + t * (2 * A2 + 3 * t * A3)) / h
        d2 = (2 * A2 + 6 * t * A3) / (h * h)
        return X, d1, d2

    def evaluate(self, L: np.ndarray, *, derivative: bool = False):
        """f_TV(L) by cubic Hermite interpolation. ``L`` (m, C) -> X (m, C, D)
        (and the voted unit tangent, interpolated, (m, C, D) with ``derivative``)."""
        L = np.asarray(L, dtype=float)
        X = self._hermite(L)
        if not derivative:
            return X
        idx, t = self._locate(L)
        return X, _unit((1 - t) * self._Hf[idx] + t * self._Hf[idx + 1])

    def nearest_node(self, X: np.ndarray) -> np.ndarray:
        """L of the table node nearest to each X (m, D) on each manifold, (m, C)."""
        C, K = self.L.shape
        d2 = self._sq[None] - 2.0 * (self._Xf @ X.T).T.reshape(len(X), C, K)
        k0 = np.argmin(d2, axis=2)
        return self.L[np.arange(C)[None], k0]

    def _segment(self, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, k) for L (m, C): u the position in node steps, k the segment (u - k = t)."""
        # division, as ``_locate``: a node's L lands in the same segment (f'' jumps there)
        u = np.minimum(np.maximum((L - self._L0) / self._step1, 0.0), self._umax)
        return u, np.minimum(u.astype(int), self._kmax)

    def _coefficients(self, X: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(m, C, 4, 7): coefficients in t of e - |X|^2, de/dt, d2e/dt2 and |dF/dt|^2 on
        segments k (m, C), with e = |X - f|^2 (``_poly`` plus the part linear in X)."""
        idx = self._base + k
        b = (self._coef[idx] @ X[:, None, :, None])[..., 0]  # (m, C, 4): A_i . X
        return self._poly[idx] + (b @ self._dpoly).reshape(*k.shape, 4, 7)

    def _values(self, co: np.ndarray, t: np.ndarray, xx: np.ndarray) -> np.ndarray:
        """(m, C, 4): e, de/dt, d2e/dt2 and |dF/dt|^2 at t (m, C); ``xx`` (m, 1) = |X|^2."""
        v = (co @ (t[..., None] ** self._pow)[..., None])[..., 0]
        v[..., 0] += xx
        return v

    def project(self, X: np.ndarray, *, tol: float = 1e-4, max_iter: int = 20
                ) -> tuple[np.ndarray, np.ndarray]:
        """Algorithm 2 on the table for every (frame, manifold) pair at once.

        ``X`` (m, D) -> (L (m, C), X_hat (m, C, D)). Started at the nearest node.
        The tangent step ``dL = f'(L)^T (X - f(L))`` (the ``H H^T (X - X^k)`` of
        Algorithm 2 with X^k kept on the curve) is divided by the local curvature term
        ``|f'|^2 - f''^T (X - f)`` when that is safely positive (a Newton step; a few
        iterations instead of tens); a step that would increase ``|X - X^k|`` is halved.
        Stops when every step is below ``tol`` times the node spacing. The iteration runs
        on the scalars |X - f|^2 and its derivatives as polynomials in the segment's t
        (precomputed Gram part), X_hat = f(L) is formed once at the end.
        """
        X = np.asarray(X, dtype=float)
        if len(X) > self.chunk:  # small blocks stay in cache: ~3x faster per frame
            parts = [self.project(X[i:i + self.chunk], tol=tol, max_iter=max_iter)
                     for i in range(0, len(X), self.chunk)]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        lo, hi = self._L0, self._L1
        L = self.nearest_node(X)
        xx = np.einsum("md,md->m", X, X)[:, None]
        # in L: g = f'.(X - f) = -e'/(2h), |f'|^2 = |dF/dt|^2/h^2, |f'|^2 - f''.(X - f) = e''/(2h^2)
        u, k = self._segment(L)
        co = self._coefficients(X, k)  # of the segments last evaluated (k)
        v = self._values(co, u - k, xx)
        a = np.ones(L.shape)
        thr = tol * self.step[None]
        for _ in range(max_iter):
            w = v * self._vscale  # (e, g, hess, n2)
            g, hess, n2 = w[..., 1], w[..., 2], w[..., 3]
            # the Newton step where the curvature term is safely positive, else Gauss-Newton
            step = a * (g / np.where(hess > 0.2 * n2, hess, n2))
            L_try = np.minimum(np.maximum(L + step, lo), hi)
            if (np.abs(L_try - L) < thr).all():
                break
            u, k_t = self._segment(L_try)
            if not np.array_equal(k_t, k):  # a step within its segment reuses the polynomial
                co, k = self._coefficients(X, k_t), k_t
            v_t = self._values(co, u - k, xx)
            ok = v_t[..., 0] <= v[..., 0] * (1.0 + 1e-12) + 1e-300
            L = np.where(ok, L_try, L)
            v = np.where(ok[..., None], v_t, v)
            a = np.where(ok, 1.0, a * 0.5)
        return L, self._hermite(L)


class ExpressionManifold:
    """A 1-D deformation manifold of one expression (paper eq. 2, sections 3.1-3.2).

    Parameters (keyword-only; ``__init__`` stores them and does nothing else)
    ----------
    sigma : float or None
        Tensor Voting scale (mm). None: :func:`scale_rule` on the distinct samples
        with ``sigma_k`` (the median distance to the ``sigma_k``-th nearest distinct
        sample).
    sigma_k : int
        Neighbour rank of the default scale rule (2: the two curve neighbours).
    engine : callable or None
        ``engine(sigma=..., **tv_kwargs)`` returning a fitted-able Tensor Voting
        estimator with ``fit``, ``dimensions_``, ``sigma_`` and ``query``. Default:
        :class:`facemanifold.tensor_voting.TensorVoting`.
    n_curve : int
        Nodes of the Algorithm-1 table.
    alpha : float
        Step length alpha^k of Algorithm 1 (the geodesic walks of eq. 5 and the live
        Algorithm 2 start with the full tangential step, alpha = 1); every traversal
        halves its step when the saliency drops (``saliency_drop``).
    saliency_drop : float
        A step is halved when the saliency at the new point falls below this
        fraction of the saliency at the current point (paper section 3.1).
    tol : float
        Convergence threshold of the traversals, relative to ``sigma_``.
    finish : float
        Algorithm 1 takes the whole remaining step ``L - L^k`` (alpha^k = 1) once it is
        shorter than ``finish * sigma_`` (the tangent is accurate that close).
    max_iter : int
        Iteration cap of each traversal.
    tv_kwargs : dict or None
        Extra keyword arguments for the engine.

    Attributes (after ``fit``)
    ----------
    samples_ : (n, D) float        the zero deformation, then the rows of X
    dimensions_ : (n,) int         intrinsic dimension voted at each sample
    sigma_ : float                 the Tensor Voting scale used
    tangents_ : (n, D) float       oriented unit tangents at the samples
    L_ : (n,) float                manifold coordinate (geodesic arc length from neutral)
    L_max_ : float                 the training maximum (L_scaled = L / L_max_)
    parent_ : (n,) int             spanning-tree parent of each sample (-1 for neutral)
    curve_ : Curve                 the Algorithm-1 table
    """

    def __init__(self, *, sigma: float | None = None, sigma_k: int = 2,
                 engine: Callable | None = None,
                 n_curve: int = 101, alpha: float = 0.5, saliency_drop: float = 0.5,
                 tol: float = 1e-3, finish: float = 0.1, max_iter: int = 60,
                 tv_kwargs: dict | None = None) -> None:
        self.sigma = sigma
        self.sigma_k = sigma_k
        self.engine = engine
        self.n_curve = n_curve
        self.alpha = alpha
        self.saliency_drop = saliency_drop
        self.tol = tol
        self.finish = finish
        self.max_iter = max_iter
        self.tv_kwargs = tv_kwargs

    # ------------------------------------------------------------------ helpers
    def _make_engine(self, sigma):
        factory = self.engine or default_engine
        return factory(sigma=sigma, **(self.tv_kwargs or {}))

    def _check_fitted(self) -> None:
        if not hasattr(self, "curve_"):
            raise NotFittedError("ExpressionManifold is not fitted; call fit(X) first")

    @property
    def tv_(self):
        """The fitted Tensor Voting estimator (refitted from ``samples_`` after a load)."""
        if getattr(self, "_tv", None) is None:
            self._check_fitted()
            distinct, _ = _distinct(self.samples_)
            self._tv = self._make_engine(self.sigma_).fit(self.samples_[distinct])
        return self._tv

    def _vote(self, Y: np.ndarray, ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Unit 1-D tangents (m, D) and saliency (m,) at Y, signs aligned with ``ref``."""
        q = self.tv_.query(np.asarray(Y, dtype=float), dim=1)
        H = _unit(np.asarray(q.tangents, dtype=float)[:, :, 0])
        if ref is not None:
            s = np.sign(np.einsum("md,md->m", H, ref))
            H = H * np.where(s == 0, 1.0, s)[:, None]
        return H, np.asarray(q.saliency, dtype=float)

    def _max_step(self) -> float:
        return 0.5 * self.sigma_

    # ------------------------------------------------------------------ training
    def fit(self, X: np.ndarray) -> ExpressionManifold:
        """Learn the manifold from deformations ``X`` (n, D) of one expression."""
        X = _check_X(X, None)
        if len(X) < 3:
            raise InputError(f"X: need at least 3 samples to learn a manifold, got {len(X)}")
        # the neutral sample (L = 0) always comes first; samples_[1:] are the rows of X
        X = np.vstack([np.zeros((1, X.shape[1])), X])
        self.samples_ = X
        distinct, inverse = _distinct(X)
        sigma = self.sigma if self.sigma is not None else scale_rule(X[distinct], self.sigma_k)
        self._tv = self._make_engine(sigma).fit(X[distinct])
        self.dimensions_ = np.asarray(self._tv.dimensions_, dtype=int)[inverse]
        self.sigma_ = float(self._tv.sigma_)
        self._fit_coordinates()
        self._fit_curve()
        return self

    def _spanning_tree(self) -> tuple[np.ndarray, np.ndarray]:
        """Prim's minimum spanning tree from the neutral sample: (order, parent)."""
        X = self.samples_
        n = len(X)
        sq = np.einsum("nd,nd->n", X, X)
        D2 = np.maximum(sq[:, None] + sq[None] - 2 * X @ X.T, 0.0)
        parent = np.full(n, -1)
        best = D2[0].copy()
        best_from = np.zeros(n, dtype=int)
        done = np.zeros(n, dtype=bool)
        done[0] = True
        order = [0]
        for _ in range(n - 1):
            cand = np.where(done, np.inf, best)
            j = int(np.argmin(cand))
            done[j] = True
            parent[j] = best_from[j]
            order.append(j)
            closer = D2[j] < best
            best = np.where(closer, D2[j], best)
            best_from = np.where(closer, j, best_from)
        return np.array(order), parent

    def _fit_coordinates(self) -> None:
        """Training Tasks 1-2: geodesic walks along the tree edges, L = signed arc length."""
        X = self.samples_
        n = len(X)
        order, parent = self._spanning_tree()
        H, _ = self._vote(X)
        # orientation: at neutral, towards the data; then propagated along the tree
        away = X.mean(axis=0) - X[0]
        if H[0] @ away < 0:
            H[0] = -H[0]
        for j in order[1:]:
            if H[j] @ H[parent[j]] < 0:
                H[j] = -H[j]
        self.tangents_ = H
        self.parent_ = parent
        edges = order[1:]
        inc, _ = self.walk(X[parent[edges]], X[edges], H[parent[edges]])
        L = np.zeros(n)
        for e, j in enumerate(edges):
            L[j] = L[parent[j]] + inc[e]
        self.L_ = L
        self.L_max_ = float(max(L.max(), 1e-12))

    def walk(self, start: np.ndarray, target: np.ndarray, h0: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """Training Task 1 (eq. 4-5) for a batch of (start, target) pairs.

        Returns the signed tangential displacement (m,) (its absolute value is the
        geodesic length walked, d_Geo) and the end points (m, D). ``h0`` orients the
        tangent at each start.
        """
        Xk = np.array(start, dtype=float)
        T = np.asarray(target, dtype=float)
        m = len(Xk)
        Hk, Sk = self._vote(Xk, ref=h0)
        signed = np.zeros(m)
        a = np.full(m, 1.0)
        active = np.ones(m, dtype=bool)
        eps = self.tol * self.sigma_
        cap = self._max_step()
        for _ in range(self.max_iter):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            proj = np.einsum("md,md->m", Hk[idx], T[idx] - Xk[idx])  # H^T (X_j - X^k)
            done = (np.abs(proj) < eps) | (np.linalg.norm(T[idx] - Xk[idx], axis=1) < eps)
            active[idx[done]] = False
            idx, proj = idx[~done], proj[~done]
            if idx.size == 0:
                break
            step = np.clip(a[idx] * proj, -cap, cap)
            cand = Xk[idx] + step[:, None] * Hk[idx]
            Hc, Sc = self._vote(cand, ref=Hk[idx])
            accept = (Sc >= self.saliency_drop * Sk[idx]) | (a[idx] < 1e-3)
            acc = idx[accept]
            Xk[acc] = cand[accept]
            Hk[acc], Sk[acc] = Hc[accept], Sc[accept]
            signed[acc] += step[accept]
            a[idx[~accept]] *= 0.5
            a[acc] = np.minimum(1.0, a[acc] * 2.0)
        return signed, Xk

    def _fit_curve(self) -> None:
        """Sample Algorithm 1 on a uniform grid of L over the training range."""
        grid = np.linspace(self.L_.min(), self.L_.max(), self.n_curve)
        X, H = self._algorithm1(grid)
        self.curve_ = Curve(grid, X, H)

    def _algorithm1(self, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Algorithm 1, live Tensor Voting, batched: L (m,) -> X (m, D), tangents (m, D)."""
        L = np.asarray(L, dtype=float)
        i0 = np.argmin(np.abs(L[:, None] - self.L_[None]), axis=1)
        Xk = self.samples_[i0].copy()
        Lk = self.L_[i0].copy()
        Hk, Sk = self._vote(Xk, ref=self.tangents_[i0])
        eps = self.tol * self.sigma_
        a = np.full(len(L), self.alpha)
        cap = self._max_step()
        for _ in range(self.max_iter):
            idx = np.flatnonzero(np.abs(L - Lk) >= eps)
            if idx.size == 0:
                break
            rest = L[idx] - Lk[idx]
            # alpha^k: the full remaining step once it is short (< finish * sigma), where the
            # tangent is locally exact; alpha otherwise
            ak = np.where(np.abs(rest) < self.finish * self.sigma_, np.minimum(1.0, 2 * a[idx]), a[idx])
            dL = np.clip(ak * rest, -cap, cap)
            cand = Xk[idx] + dL[:, None] * Hk[idx]
            Hc, Sc = self._vote(cand, ref=Hk[idx])
            accept = (Sc >= self.saliency_drop * Sk[idx]) | (a[idx] < 1e-3)
            acc = idx[accept]
            Xk[acc], Lk[acc] = cand[accept], Lk[acc] + dL[accept]
            Hk[acc], Sk[acc] = Hc[accept], Sc[accept]
            a[idx[~accept]] *= 0.5
            a[acc] = np.minimum(self.alpha, a[acc] * 2.0)
        return Xk, Hk

    # ------------------------------------------------------------------ inference
    def scale(self, L: np.ndarray) -> np.ndarray:
        """L -> L / L_max_ (the paper's [0, 1] display scale)."""
        self._check_fitted()
        return np.asarray(L, dtype=float) / self.L_max_

    def map_L(self, L: np.ndarray | float, *, method: str = "table") -> np.ndarray:
        """Algorithm 1: manifold coordinate(s) -> deformation(s). (m,) -> (m, D); scalar -> (D,)."""
        self._check_fitted()
        L_arr = np.atleast_1d(np.asarray(L, dtype=float))
        if L_arr.ndim != 1 or not np.all(np.isfinite(L_arr)):
            raise InputError(f"L: expected finite scalar or (m,) values, got shape {np.shape(L)}")
        if method == "table":
            X = self.curve_.evaluate(L_arr[:, None])[:, 0]
        elif method == "traverse":
            X, _ = self._algorithm1(L_arr)
        else:
            raise InputError(f"method: expected 'table' or 'traverse', got {method!r}")
        return X[0] if np.ndim(L) == 0 else X

    def project(self, X: np.ndarray, *, method: str = "table") -> tuple[np.ndarray, np.ndarray]:
        """Algorithm 2: (m, D) or (D,) -> (X_hat like X, L (m,) or scalar)."""
        self._check_fitted()
        single = np.ndim(X) == 1
        Xa = _check_X(np.atleast_2d(X), self.samples_.shape[1])
        if method == "table":
            L, Xh = self.curve_.project(Xa)
            L, Xh = L[:, 0], Xh[:, 0]
        elif method == "traverse":
            Xh, L = self._algorithm2(Xa)
        else:
            raise InputError(f"method: expected 'table' or 'traverse', got {method!r}")
        return (Xh[0], float(L[0])) if single else (Xh, L)

    def _algorithm2(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Algorithm 2 with a fresh vote at every X^k (the paper's loop), batched."""
        d2 = ((X[:, None] - self.samples_[None]) ** 2).sum(-1)
        i0 = np.argmin(d2, axis=1)
        Xk = self.samples_[i0].copy()
        Lk = self.L_[i0].copy()
        Hk, Sk = self._vote(Xk, ref=self.tangents_[i0])
        err = np.linalg.norm(X - Xk, axis=1)
        a = np.full(len(X), 1.0)
        active = np.ones(len(X), dtype=bool)
        eps = self.tol * self.sigma_
        cap = self._max_step()
        for _ in range(self.max_iter):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            step = np.clip(a[idx] * np.einsum("md,md->m", Hk[idx], X[idx] - Xk[idx]), -cap, cap)
            cand = Xk[idx] + step[:, None] * Hk[idx]
            Hc, Sc = self._vote(cand, ref=Hk[idx])
            e_c = np.linalg.norm(X[idx] - cand, axis=1)
            accept = (e_c < err[idx]) & ((Sc >= self.saliency_drop * Sk[idx]) | (a[idx] < 1e-3))
            acc = idx[accept]
            Xk[acc], Lk[acc], err[acc] = cand[accept], Lk[acc] + step[accept], e_c[accept]
            Hk[acc], Sk[acc] = Hc[accept], Sc[accept]
            a[idx[~accept]] *= 0.5
            stop = (np.abs(step) < eps) | (err[idx] < eps) | (a[idx] < 1e-4)
            active[idx[stop]] = False
        return Xk, Lk
