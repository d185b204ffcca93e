"""The vote algebra of Tensor Voting: the ball pass and the oriented votes at a receiver.

Formulas (ball and oriented votes, decay, voter strength) are in the package docstring,
:mod:`facemanifold.tensor_voting`. :func:`ball_pass` turns the samples into a table of
voters (:class:`Voters`: per voter its eq. 3 component weights and tangent rows); the
``votes*`` functions accumulate the oriented votes of some voters at one receiver in
the factored forms the solvers (:mod:`._solvers`) decompose.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from facemanifold.errors import InputError

_TANGENT_TOL = 1e-6  # |v_n| / l below this: the receiver lies in the voter's tangent space
# (|v_n| comes from l^2 - |v_t|^2, whose rounding floor is ~sqrt(eps) ~ 1e-8; the vote is
# continuous at v_n -> 0, so treating sin(theta) < 1e-6 as 0 changes it by O(1e-6))
_BALL_CHUNK = 256
_SIN_45 = math.sqrt(0.5)  # curved votes for theta <= 45 degrees


class Voters:
    """The samples as voters after the ball pass (n samples in R^D, max_dim = q - 1).

    ``X`` (n, D) the samples; ``sigma`` the scale; ``ball_eigenvalues`` (n, q) the
    smallest ball-pass eigenvalues, ascending, divided by the voter scale ``ball_scale``
    (the median largest ball-pass eigenvalue); ``dims`` (n,) the ball-pass dimensions;
    ``weights`` (n, q) the eq. 3 component weights g_t (0 beyond a voter's dimension);
    ``basis`` (n, D, max_dim) the tangent bases (eigenvectors of the smallest
    eigenvalues); ``rows`` (n, max(dims) + 1, D): row 0 free (the offset goes there),
    rows 1.. the tangent vectors. The rest are views and constants of the fast path:
    ``tan1`` (n, D) first tangents, ``gT`` (2, n) the weights of components 0 and 1,
    ``xe`` (n, 2, D) rows [x_j, e_j], ``all_dim1`` / ``not_dim1`` (which voters are
    not 1-D), ``inv_sigma2`` = 1/sigma^2, ``kappa_coef`` = 4 sigma^2 curvature_penalty.
    """

    def __init__(self, X, sigma, curvature_penalty, ball_eigenvalues, ball_scale, dims,
                 weights, basis):
        n, n_dim = X.shape
        self.X = X
        self.sigma = float(sigma)
        self.curvature_penalty = curvature_penalty
        self.inv_sigma2 = 1.0 / sigma**2
        self.neg_inv_sigma2 = -self.inv_sigma2
        self.kappa_coef = 4.0 * sigma**2 * curvature_penalty
        self.ball_eigenvalues = ball_eigenvalues
        self.ball_scale = ball_scale
        self.dims = dims
        self.weights = weights
        self.basis = basis
        rows = np.zeros((n, int(dims.max()) + 1, n_dim))
        rows[:, 1:] = basis[:, :, : rows.shape[1] - 1].transpose(0, 2, 1)
        self.rows = rows
        # Fast-solver views: 1-D tangent rows and the two component weights.
        self.tan1 = np.ascontiguousarray(basis[:, :, 0])
        self.gT = np.ascontiguousarray(weights[:, :2].T)
        self.all_dim1 = bool((dims == 1).all())
        self.not_dim1 = frozenset(np.flatnonzero(dims != 1).tolist())
        self.xe = np.stack([X, self.tan1], axis=1)  # fast solver: [x_j, e_j] rows


def ball_pass(X, dist, idx, sigma, max_dim, *, radius, curvature_penalty) -> Voters:
    """Ball-pass tensors ``W I - sum_j w_j vhat_j vhat_j^T`` and their eq. 3 components.

    ``dist``, ``idx`` (n, k): each sample's nearest samples within ``radius * sigma``
    (inf / n beyond, the sample itself included), as a KD-tree query returns them.
    """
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
            f"radius * sigma = {radius * sigma:g}"
        )
    # Smallest eigenvalues of the ball tensors, ascending: lambda_{D-i} = W - mu_{i+1}.
    ball_eigenvalues = (total[:, None] - mu) / scale
    ball_dims = dimension_from_eigenvalues(ball_eigenvalues)
    ball_dims[total == 0] = 1  # an isolated sample votes with nothing anyway
    # Component weights g_0 = lambda_D, g_t = lambda_{D-t} - lambda_{D-t+1}, t <= d_voter.
    weights = np.empty((n, max_dim + 1))
    weights[:, 0] = ball_eigenvalues[:, 0]
    weights[:, 1:] = np.diff(ball_eigenvalues, axis=1)
    weights[np.arange(max_dim + 1)[None, :] > ball_dims[:, None]] = 0.0
    return Voters(X, sigma, curvature_penalty, ball_eigenvalues, scale, ball_dims,
                  np.maximum(weights, 0.0), top)


def votes(tab: Voters, y, vid):
    """The received tensor as ``a I + U^T S U``: rows ``U`` (r, D), blocks (m, w, w), ``a``.

    ``U`` holds per voter the rows ``[vhat, e_1 .. e_tmax]``; ``S`` is
    block-diagonal with the (negative semi-definite) ``blocks``.
    """
    width = tab.dims[vid].max() + 1
    rows = tab.rows[vid, :width]  # (m, width, D): [vhat, e_1 .. e_tmax]
    g = tab.weights[vid, :width]  # (m, width): component weights g_t
    offsets = y - tab.X[vid]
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
    w_flat = g * np.exp(-l2 * tab.inv_sigma2)[:, None]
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
            * (l2 * tab.inv_sigma2)[:, None]
        )
        kappa_sigma2 = (
            (4.0 * tab.sigma**2) * sin_t * sin_t / (safe_length * safe_length)[:, None]
        )
        w_curve = np.where(
            curved, g * np.exp(-arc_over_sigma2 - tab.curvature_penalty * kappa_sigma2), 0.0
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


def blocks_dim1(tab: Voters, y, vid):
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
    buf = tab.xe.take(vid, axis=0)  # (m, 2, D): [x_j, e_j] -> [v_j, e_j]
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
    t = np.multiply(l2, tab.neg_inv_sigma2, out=ex[0])
    ratio = np.arcsin(s)
    ratio /= np.maximum(s, _TANGENT_TOL)
    ratio *= ratio
    ratio -= 1.0
    ratio *= t
    kappa = s * inv_l
    kappa *= kappa
    kappa *= tab.kappa_coef
    np.subtract(ratio, kappa, out=ex[1])
    np.exp(ex, out=ex)
    w = tab.gT.take(vid, axis=1)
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


def votes_dim1(tab: Voters, y, vid):
    """:func:`votes` for voters that are all 1-D, factored as ``T = a I - F^T F``.

    ``F`` (2m, D) stacks ``([nhat_j, e_j] L_j)^T`` with ``B_j = L_j L_j^T``
    (Cholesky; blocks from :func:`blocks_dim1`), its rows mixed from the gathered
    ``[v_j, e_j]`` in one batched product. Same votes as :func:`votes`.
    Returns ``F`` and ``a``.
    """
    buf, a, p, inv_vn, bd, b01 = blocks_dim1(tab, y, vid)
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


def kernel_dim1(tab: Voters, y, vid):
    """The tensor ``T = a I - W`` of 1-D voters as ``W = R^T K R`` (fast solver).

    ``R`` (2m, D) holds the rows ``[v_j, e_j]`` and ``K`` (2m, 2m) is
    block-diagonal with the 2 x 2 blocks ``A_j B_j A_j^T`` in that
    (non-orthonormal) basis, ``[nhat, e] = [v, e] A_j``. Returns ``R``, ``K``,
    ``a`` and the coefficients (2m,) on ``R`` of ``sum_j B00_j nhat_j`` (the
    votes' shared normal, a start vector).
    """
    buf, a, p, inv_vn, bd, b01 = blocks_dim1(tab, y, vid)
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


def dimension_from_eigenvalues(eigenvalues: np.ndarray) -> np.ndarray:
    """Largest eigen-gap: ``eigenvalues[:, i] = lambda_{D-i}``; gap_t at index t - 1."""
    gaps = np.diff(eigenvalues, axis=1)
    return np.argmax(gaps, axis=1) + 1


def gap(eigenvalues: np.ndarray, dims: np.ndarray) -> np.ndarray:
    rows = np.arange(eigenvalues.shape[0])
    return eigenvalues[rows, dims] - eigenvalues[rows, dims - 1]
