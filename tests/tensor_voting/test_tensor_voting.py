"""Tensor Voting engine (paper section 3): oracles, planted manifolds, error cases."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from facemanifold import InputError, NotFittedError, TensorVoting, TensorVotingQuery
from facemanifold.tensor_voting import _backend, _estimator, _kernel, _solvers, tensor_voting


# ----------------------------------------------------------------- helpers
def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unsigned angle between row vectors (tangent signs are arbitrary)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.abs((a * b).sum(-1)), 0.0, 1.0)))


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties count one half."""
    diff = positive[:, None] - negative[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def random_rotation(rng, n_dim: int, k: int) -> np.ndarray:
    """(n_dim, k) orthonormal columns."""
    q, _ = np.linalg.qr(rng.normal(size=(n_dim, k)))
    return q


def curve_in_high_dim(rng, n: int, n_dim: int, noise: float):
    """A smooth closed-form curve t -> sum_f sin/cos(f t) A_f in R^n_dim, with tangents."""
    t = np.sort(rng.uniform(0.0, 1.0, n))
    freqs = np.arange(1, 4) * np.pi
    amp_sin = rng.normal(size=(3, n_dim)) / np.sqrt(n_dim)
    amp_cos = rng.normal(size=(3, n_dim)) / np.sqrt(n_dim)
    phase = t[:, None] * freqs[None, :]
    points = np.sin(phase) @ amp_sin + np.cos(phase) @ amp_cos
    tangents = (np.cos(phase) * freqs) @ amp_sin - (np.sin(phase) * freqs) @ amp_cos
    return points + noise * rng.normal(size=points.shape), tangents


def figure4_data(rng, n_curve: int = 300, n_outliers: int = 80, noise: float = 0.004):
    """The paper's Figure 4 setting: noisy 2-D curve plus uniform outliers in [0, 1]^2."""
    s = rng.uniform(0.0, 1.0, n_curve)
    curve = np.stack([0.1 + 0.8 * s, 0.3 + 0.4 * np.sin(np.pi * s)], axis=1)
    tangent = np.stack([0.8 * np.ones_like(s), 0.4 * np.pi * np.cos(np.pi * s)], axis=1)
    inliers = curve + noise * rng.normal(size=curve.shape)
    outliers = rng.uniform(0.0, 1.0, (n_outliers, 2))
    return np.vstack([inliers, outliers]), tangent


def oracle_oriented_tensor(tv: TensorVoting, y: np.ndarray, voters: np.ndarray) -> np.ndarray:
    """Dense D x D accumulation of the oriented votes, written from the formulas."""
    X, sigma, n_dim = tv.X_, tv.sigma_, tv.X_.shape[1]
    tensor = np.zeros((n_dim, n_dim))
    for j in voters:
        v = y - X[j]
        length = np.linalg.norm(v)
        decay = np.exp(-(length**2) / sigma**2)
        for t in range(tv._table.dims[j] + 1):
            g = tv._table.weights[j, t]
            basis = tv._table.basis[j, :, :t]
            proj = np.eye(n_dim) - basis @ basis.T
            v_n = proj @ v
            if length == 0 or np.linalg.norm(v_n) <= 1e-9 * length:
                tensor += g * decay * proj
                continue
            nhat = v_n / np.linalg.norm(v_n)
            tensor += g * decay * (proj - np.outer(nhat, nhat))
            v_t = v - v_n
            sin_theta = np.linalg.norm(v_n) / length
            theta = np.arcsin(min(sin_theta, 1.0))
            if t >= 1 and theta <= np.pi / 4 and np.linalg.norm(v_t) > 0:
                that = v_t / np.linalg.norm(v_t)
                circle = np.cos(2 * theta) * nhat - np.sin(2 * theta) * that
                arc = length * theta / sin_theta
                kappa = 2 * sin_theta / length
                c = tv.curvature_penalty * sigma**4
                df = np.exp(-(arc**2 + c * kappa**2) / sigma**2)
                tensor += g * df * np.outer(circle, circle)
    return tensor


def assert_same_subspace(a: np.ndarray, b: np.ndarray, atol: float = 1e-6) -> None:
    np.testing.assert_allclose(a @ a.T, b @ b.T, atol=atol)


# ------------------------------------------------------------------ oracles
@pytest.mark.parametrize(
    ("n", "n_dim", "max_dim"),
    [(30, 4, 3), (9, 15, 14)],  # offsets span R^D / offsets span fewer dims than D
    ids=["full-rank", "low-rank"],
)
def test_ball_pass_equals_weighted_unit_offset_oracle(n, n_dim, max_dim):
    rng = np.random.default_rng(1)
    X = rng.normal(size=(n, n_dim))
    tv = TensorVoting(sigma=1.5, max_voters=n, radius=1e6, max_dim=max_dim).fit(X)
    lam = tv.ball_eigenvalues_ * tv._table.ball_scale  # ascending, lambda_D first
    top = lam[:, -1]  # lambda_1: the eigenvalue of every direction not stored
    for i in range(n):
        others = np.delete(np.arange(n), i)
        v = X[others] - X[i]
        length = np.linalg.norm(v, axis=1)
        w = np.exp(-(length**2) / tv.sigma_**2)
        vhat = v / length[:, None]
        expected = w.sum() * np.eye(n_dim) - (vhat * w[:, None]).T @ vhat
        basis = tv._table.basis[i]
        rebuilt = top[i] * np.eye(n_dim) + (basis * (lam[i, :max_dim] - top[i])) @ basis.T
        np.testing.assert_allclose(rebuilt, expected, atol=1e-10 * w.sum())
        np.testing.assert_allclose(lam[i], np.linalg.eigvalsh(expected)[: max_dim + 1], atol=1e-10)


@pytest.mark.parametrize(
    ("n", "n_dim", "max_dim", "seed"),
    [(5, 14, 2, 0), (6, 60, 5, 3), (12, 3, 2, 2)],
    ids=["low-rank-1d-voters", "low-rank-mixed-voters", "dense-path"],
)
def test_fast_accumulation_matches_dense_oracle(n, n_dim, max_dim, seed, monkeypatch):
    if n_dim > 3:  # the low-rank cases must not fall back to the dense D x D solve

        def no_dense(*args):
            raise AssertionError("dense fallback used")

        monkeypatch.setattr(_solvers, "dense_eigen", no_dense)
    rng = np.random.default_rng(seed)
    if seed == 0:
        X, _ = curve_in_high_dim(rng, n, n_dim, noise=0.02)
    else:  # anisotropic cloud: voters of different ball-pass dimensions
        X = rng.normal(size=(n, n_dim)) * np.r_[np.full(3, 3.0), np.full(n_dim - 3, 0.3)]
    tv = TensorVoting(sigma=None, k=3, max_voters=n, radius=1e6, max_dim=max_dim).fit(X)
    if seed == 3:
        assert len(set(tv._table.dims.tolist())) > 1, "want voters of several dimensions"
    receivers = np.vstack([X[:2], X[:3].mean(axis=0), X[0] + 0.3 * rng.normal(size=n_dim)])
    result = tv.query(receivers)
    q = result.eigenvalues.shape[1]
    assert q == max_dim + 1
    for i, y in enumerate(receivers):
        tensor = oracle_oriented_tensor(tv, y, np.arange(n))
        values, vectors = np.linalg.eigh(tensor)
        scale = max(abs(values).max(), 1.0)
        np.testing.assert_allclose(result.eigenvalues[i], values[:q], atol=1e-8 * scale)
        d = result.dimensions[i]
        gaps = np.diff(values[: q + 1])
        if gaps[d - 1] > 1e-6 * scale:  # subspace defined: its eigenvalue gap is not 0
            assert_same_subspace(result.tangents[i, :, :d], vectors[:, :d], atol=1e-6)


@pytest.mark.parametrize("search", ["brute-force", "kd-tree"])
def test_query_at_samples_reproduces_oriented_pass(search, monkeypatch):
    if search == "kd-tree":
        monkeypatch.setattr(_estimator, "_BRUTE_FORCE_MAX", 0)
    rng = np.random.default_rng(3)
    X, _ = curve_in_high_dim(rng, 80, 20, noise=0.01)
    tv = TensorVoting().fit(X)
    assert (tv._sq_norms is None) == (search == "kd-tree")
    result = tv.query(X[:10], dim=1)
    np.testing.assert_allclose(result.eigenvalues, tv.eigenvalues_[:10, :2], rtol=1e-9, atol=1e-12)
    assert_same_subspace(result.tangents[3], tv.tangents_at_samples(1)[3])
    assert np.array_equal(result.n_voters, tv.n_voters_[:10])


# -------------------------------------------------------- planted manifolds
def test_figure4_noisy_curve_with_outliers():
    rng = np.random.default_rng(0)
    X, true_tangent = figure4_data(rng)
    n_in = true_tangent.shape[0]
    tv = TensorVoting().fit(X)
    error = angle_deg(tv.tangents_at_samples(1)[:n_in, :, 0], true_tangent)
    assert np.median(error) <= 5.0, np.median(error)
    saliency = tv.query(X, dim=1).saliency
    assert roc_auc(saliency[:n_in], saliency[n_in:]) >= 0.95


def test_curve_in_r126_dimension_tangent_and_off_manifold_saliency():
    rng = np.random.default_rng(4)
    X, true_tangent = curve_in_high_dim(rng, 400, 126, noise=0.002)
    tv = TensorVoting().fit(X)
    assert (tv.dimensions_ == 1).mean() >= 0.95, np.bincount(tv.dimensions_)
    error = angle_deg(tv.tangents_at_samples(1)[:, :, 0], true_tangent)
    assert np.median(error) <= 5.0, np.median(error)

    on = X[50:350:10]
    on_manifold = tv.query(on, dim=1).saliency
    normals = rng.normal(size=on.shape)
    normals -= (
        (normals * true_tangent[50:350:10]).sum(1, keepdims=True)
        * true_tangent[50:350:10]
        / (true_tangent[50:350:10] ** 2).sum(1, keepdims=True)
    )
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    off_manifold = tv.query(on + tv.sigma_ * normals, dim=1).saliency
    assert (off_manifold < on_manifold).all()
    far = tv.query(on + 2.0 * tv.sigma_ * normals, dim=1).saliency
    assert (far < off_manifold).all()


def sphere(rng, n, ambient, k=2):
    """Unit k-sphere in R^(k+1), rotated into R^ambient."""
    p = rng.normal(size=(n, k + 1))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p @ random_rotation(rng, ambient, k + 1).T


def swiss_roll(rng, n, ambient):
    t = 1.5 * np.pi * (1 + 2 * rng.uniform(size=n))
    h = 10 * rng.uniform(size=n)
    p = np.stack([t * np.cos(t), h, t * np.sin(t)], axis=1)
    return p @ random_rotation(rng, ambient, 3).T


def torus3(rng, n, ambient):
    """A 3-D manifold: S^1 x S^1 x [0, 1] in R^5, rotated into R^ambient."""
    a, b = rng.uniform(0, 2 * np.pi, (2, n))
    h = rng.uniform(0, 1.5, n)
    p = np.stack([np.cos(a), np.sin(a), np.cos(b), np.sin(b), h], axis=1)
    return p @ random_rotation(rng, ambient, 5).T


@pytest.mark.parametrize(
    ("make", "n", "ambient", "dim"),
    [(sphere, 600, 10, 2), (swiss_roll, 800, 50, 2), (torus3, 1200, 12, 3)],
    ids=["sphere-R10", "swiss-roll-R50", "3d-R12"],
)
def test_dimension_of_planted_manifolds(make, n, ambient, dim):
    X = make(np.random.default_rng(5), n, ambient)
    tv = TensorVoting().fit(X)
    share = (tv.dimensions_ == dim).mean()
    assert share >= 0.9, (share, np.bincount(tv.dimensions_))


# ------------------------------------------------------------ fast solver
def assert_fast_matches_exact(tv, Y, dim=1, max_angle_deg=0.5, max_rel_saliency=0.01):
    fast = tv.query(Y, dim=dim, solver="fast")
    exact = tv.query(Y, dim=dim, solver="exact")
    assert np.array_equal(fast.n_voters, exact.n_voters)
    # The tangent is defined where the eigen-gap is (far points with voters of
    # vanishing weight have T ~ 0 up to rounding: any direction is an answer).
    # Saliency is in units of a typical voter's strength.
    defined = exact.saliency > 1e-10
    assert defined.mean() > 0.5
    for i in np.flatnonzero(defined):  # principal angles between the tangent spaces
        cosines = np.linalg.svd(fast.tangents[i].T @ exact.tangents[i], compute_uv=False)
        angle = np.degrees(np.arccos(np.clip(cosines.min(), 0.0, 1.0)))
        assert angle < max_angle_deg, (i, angle)
    rel = np.abs(fast.saliency - exact.saliency)[defined] / exact.saliency[defined]
    assert rel.max() < max_rel_saliency, rel.max()
    np.testing.assert_allclose(fast.saliency[~defined], exact.saliency[~defined], atol=1e-10)
    return fast, exact


def count_fast_fallbacks(monkeypatch):
    """Patch the fast solver to count queries it hands to the exact solver."""
    calls = {"fast": 0, "fallback": 0}
    original = _solvers.receive_fast

    def counted(*args):
        result = original(*args)
        calls["fast"] += 1
        calls["fallback"] += result is None
        return result

    monkeypatch.setattr(_solvers, "receive_fast", counted)
    return calls


def test_fast_solver_matches_exact_on_r126_curve(monkeypatch):
    rng = np.random.default_rng(4)
    X, true_tangent = curve_in_high_dim(rng, 400, 126, noise=0.002)
    tv = TensorVoting().fit(X)
    assert tv.solver == "fast"
    normals = rng.normal(size=(100, 126))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    rows = rng.integers(0, len(X), 100)
    Y = np.vstack(
        [
            X[:40],  # at samples (the warm start is the answer)
            X[rows] + 0.2 * tv.sigma_ * normals,  # near the curve: traversal steps
            X[rows[:30]] + tv.sigma_ * normals[:30],  # off the manifold
            X[rows[:10]] + 2.5 * tv.sigma_ * normals[:10],  # few, far voters
            X[:3] + 1e3,  # no voters
        ]
    )
    calls = count_fast_fallbacks(monkeypatch)
    fast, exact = assert_fast_matches_exact(tv, Y, max_angle_deg=0.05, max_rel_saliency=1e-5)
    assert calls["fallback"] <= 0.02 * calls["fast"], calls
    # single points (the traversal's call) take the same path
    for y in Y[[0, 50, 150]]:
        one = tv.query(y, dim=1)
        assert one.tangents.shape == (1, 126, 1)
        np.testing.assert_allclose(one.tangents[0].T @ one.tangents[0], [[1.0]], atol=1e-12)
        np.testing.assert_allclose(
            one.saliency, one.eigenvalues[:, 1] - one.eigenvalues[:, 0], rtol=0, atol=0
        )
    # dim > 1 (no eigen-gap on a curve) falls back to exact: same answers
    assert_fast_matches_exact(tv, Y[40:60], dim=2)


def test_fast_solver_matches_exact_on_figure4():
    rng = np.random.default_rng(0)
    X, _ = figure4_data(rng)
    tv = TensorVoting().fit(X)
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 15), np.linspace(0, 1, 15)), -1).reshape(-1, 2)
    # D = 2: the fast solver decomposes the 2 x 2 tensor; differences are rounding
    # (the exact path's Gram jitter is ~1e-9 of the eigenvalues here).
    fast, exact = assert_fast_matches_exact(
        tv, np.vstack([X, grid]), max_angle_deg=1e-3, max_rel_saliency=1e-5
    )
    np.testing.assert_allclose(fast.eigenvalues, exact.eigenvalues, rtol=1e-6, atol=1e-8)


def test_fast_solver_with_voters_of_several_dimensions():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(60, 40)) * np.r_[np.full(3, 3.0), np.full(37, 0.3)]
    tv = TensorVoting(k=3, max_voters=20, radius=1e6, max_dim=5).fit(X)
    assert len(set(tv._table.dims.tolist())) > 1
    Y = np.vstack([X[:10], X[:10] + 0.3 * rng.normal(size=(10, 40))])
    for dim in (1, 2):
        assert_fast_matches_exact(tv, Y, dim=dim)


def test_fast_solver_at_samples_reproduces_oriented_pass():
    rng = np.random.default_rng(3)
    X, _ = curve_in_high_dim(rng, 80, 40, noise=0.01)
    tv = TensorVoting().fit(X)
    result = tv.query(X[:10], dim=1, solver="fast")
    np.testing.assert_allclose(result.eigenvalues, tv.eigenvalues_[:10, :2], rtol=1e-6, atol=1e-12)
    assert_same_subspace(result.tangents[3], tv.tangents_at_samples(1)[3], atol=1e-5)


def test_query_without_scipy_lapack(monkeypatch):
    rng = np.random.default_rng(3)
    X, _ = curve_in_high_dim(rng, 80, 40, noise=0.01)
    tv = TensorVoting().fit(X)
    Y = X[:12] + 0.05 * rng.normal(size=(12, 40))
    with_lapack = tv.query(Y, dim=2, solver="exact")
    monkeypatch.setattr(_backend, "lapack", lambda: None)
    numpy_only = tv.query(Y, dim=2, solver="exact")
    np.testing.assert_allclose(
        numpy_only.eigenvalues, with_lapack.eigenvalues, rtol=1e-9, atol=1e-12
    )
    for a, b in zip(numpy_only.tangents, with_lapack.tangents):
        assert_same_subspace(a, b, atol=1e-8)


def test_fast_query_without_scipy_blas(monkeypatch):
    """numpy-only fast path (search by einsum, products by matmul): same answers."""
    rng = np.random.default_rng(5)
    X, _ = curve_in_high_dim(rng, 200, 126, noise=0.002)
    tv = TensorVoting().fit(X)
    normals = rng.normal(size=(20, 126))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    Y = np.vstack([X[:5], X[20:40] + 0.2 * tv.sigma_ * normals])
    with_blas = [tv.query(y, dim=1) for y in Y]
    monkeypatch.setattr(_backend, "blas", lambda: None)
    monkeypatch.setattr(_backend, "lapack", lambda: None)
    for y, a in zip(Y, with_blas):
        b = tv.query(y, dim=1)
        assert np.array_equal(a.n_voters, b.n_voters)
        np.testing.assert_allclose(b.eigenvalues, a.eigenvalues, rtol=1e-9)
        assert_same_subspace(a.tangents[0], b.tangents[0], atol=1e-8)


def test_subspace_iteration_past_the_first_check():
    """A tolerance the first Rayleigh-Ritz check misses: re-orthonormalised steps converge."""
    rng = np.random.default_rng(8)
    X, _ = curve_in_high_dim(rng, 200, 126, noise=0.002)
    tv = TensorVoting().fit(X)
    y = X[50] + 0.2 * tv.sigma_ * rng.normal(size=126) / np.sqrt(126)
    vid, near = tv._search(y)
    R, K, a, coef = _kernel.kernel_dim1(tv._table, y, vid)
    W = R.T @ K @ R
    mu, vec = np.linalg.eigh(W)
    first = tv._sample_tangents[near, :, 0]
    second = coef @ R
    assert _solvers.top_two(R, K, first, second, tol=1e-12, max_iter=2) is None
    mu1, mu2, u = _solvers.top_two(R, K, first, second, tol=1e-7, max_iter=20)
    np.testing.assert_allclose([mu1, mu2], mu[::-1][:2], rtol=1e-10)
    np.testing.assert_allclose(abs(u @ vec[:, -1]), 1.0, atol=1e-12)
    np.testing.assert_allclose(u @ u, 1.0, atol=1e-12)


def test_module_imports_without_scipy():
    import subprocess

    code = (
        "import sys; sys.modules['scipy'] = None\n"
        "from facemanifold.tensor_voting import _backend\n"
        "assert _backend.lapack() is None and _backend.blas() is None\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_solver_argument_is_checked():
    with pytest.raises(InputError, match="solver"):
        TensorVoting(solver="lanczos").fit(np.random.default_rng(0).normal(size=(20, 4)))
    tv = TensorVoting(max_dim=2, solver="exact").fit(np.random.default_rng(0).normal(size=(20, 4)))
    with pytest.raises(InputError, match="solver"):
        tv.query(np.zeros(4), dim=1, solver="fastest")


# --------------------------------------------------------------- interface
def test_query_shapes_and_dim_none():
    rng = np.random.default_rng(6)
    X, _ = curve_in_high_dim(rng, 60, 12, noise=0.005)
    tv = TensorVoting(max_dim=3).fit(X)
    single = tv.query(X[0], dim=2)
    assert isinstance(single, TensorVotingQuery)
    assert single.tangents.shape == (1, 12, 2) and single.saliency.shape == (1,)
    tangent = single.tangents[0]
    np.testing.assert_allclose(tangent.T @ tangent, np.eye(2), atol=1e-10)
    normals = single.normal_bases()
    assert normals.shape == (1, 12, 10)
    np.testing.assert_allclose(normals[0].T @ tangent, 0.0, atol=1e-10)

    many = tv.query(X[:7])
    d = many.dimensions.max()
    assert many.tangents.shape == (7, 12, d) and many.eigenvalues.shape == (7, 4)
    np.testing.assert_allclose(
        many.saliency,
        many.eigenvalues[np.arange(7), many.dimensions]
        - many.eigenvalues[np.arange(7), many.dimensions - 1],
    )
    far = tv.query(X[0] + 1e3)
    assert far.n_voters[0] == 0 and far.saliency[0] == 0.0


def test_smallest_input_runs():
    tv = TensorVoting().fit([[0.0, 0.0], [1.0, 0.1], [2.0, 0.0]])
    assert tv.dimensions_.tolist() == [1, 1, 1]
    assert tv.query([1.0, 0.0], dim=1).tangents.shape == (1, 2, 1)


def test_functional_twin_and_attributes():
    rng = np.random.default_rng(7)
    X, _ = curve_in_high_dim(rng, 50, 8, noise=0.005)
    dims, tangents, saliency = tensor_voting(X, sigma=0.5, dim=1)
    tv = TensorVoting(0.5).fit(X)
    assert tv.sigma_ == 0.5 and tv.X_.shape == (50, 8)
    np.testing.assert_array_equal(dims, tv.dimensions_)
    np.testing.assert_allclose(saliency, tv.saliency_)
    assert tangents.shape == (50, 8, 1)
    assert TensorVoting(k=4).__dict__ == {
        "sigma": None,
        "k": 4,
        "max_voters": 32,
        "radius": 3.0,
        "max_dim": None,
        "curvature_penalty": 1.0,
        "solver": "fast",
    }


@pytest.mark.parametrize(
    ("X", "params", "match"),
    [
        (np.full((5, 3), np.nan), {}, "NaN or inf"),
        (np.array([[0.0, np.inf], [1, 2], [3, 4]]), {}, "NaN or inf"),
        (np.zeros(5), {}, r"shape \(n, D\)"),
        (np.zeros((2, 3)), {}, "at least 3 samples"),
        (np.arange(6.0).reshape(6, 1), {}, "D >= 2"),
        (np.random.default_rng(0).normal(size=(10, 3)), {"sigma": 0.0}, "sigma must be positive"),
        (np.random.default_rng(0).normal(size=(10, 3)), {"sigma": -1.0}, "sigma must be positive"),
        (np.random.default_rng(0).normal(size=(10, 3)), {"max_dim": 3}, "max_dim"),
        (np.zeros((10, 3)), {}, "default sigma is 0"),
        (np.random.default_rng(0).normal(size=(10, 3)), {"sigma": 1e-9}, "too small"),
    ],
)
def test_bad_fit_input_raises(X, params, match):
    with pytest.raises(InputError, match=match):
        TensorVoting(**params).fit(X)


def test_bad_query_input_raises():
    with pytest.raises(NotFittedError, match="not fitted"):
        TensorVoting().query(np.zeros(3))
    with pytest.raises(NotFittedError):
        TensorVoting().tangents_at_samples()
    tv = TensorVoting(max_dim=2).fit(np.random.default_rng(0).normal(size=(20, 4)))
    with pytest.raises(InputError, match=r"shape \(m, 4\)"):
        tv.query(np.zeros(3))
    with pytest.raises(InputError, match="NaN"):
        tv.query(np.array([0.0, np.nan, 0.0, 0.0]))
    for dim in (0, 3, 1.5):
        with pytest.raises(InputError, match="dim must be an integer in 1 .. max_dim_ = 2"):
            tv.query(np.zeros(4), dim=dim)
