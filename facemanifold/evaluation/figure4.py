"""The paper's Figure 4: Tensor Voting on a noisy 2-D curve with uniform outliers.

Left panel: the samples (red) and the estimated tangent directions ``e_2`` at the
samples and on a grid. Right panel: the saliency map ``lambda_1 - lambda_2`` over
the grid (blue: salient, white: not), paper section 3.
"""

from __future__ import annotations

import os

import numpy as np

from facemanifold.evaluation._common import pyplot, save_figure
from facemanifold.tensor_voting import TensorVoting

GRID = 60


def figure4_samples(seed: int = 0, n_curve: int = 300, n_outliers: int = 80, noise: float = 0.004):
    """Noisy samples of ``y = 0.3 + 0.4 sin(pi s)`` plus uniform outliers in [0, 1]^2.

    Returns
    -------
    X : (n_curve + n_outliers, 2) float
        Inliers first.
    true_tangents : (n_curve, 2) float
        Unit tangents of the clean curve at the inliers.
    """
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.0, 1.0, n_curve)
    curve = np.stack([0.1 + 0.8 * s, 0.3 + 0.4 * np.sin(np.pi * s)], axis=1)
    tangent = np.stack([0.8 * np.ones_like(s), 0.4 * np.pi * np.cos(np.pi * s)], axis=1)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    inliers = curve + noise * rng.normal(size=curve.shape)
    outliers = rng.uniform(0.0, 1.0, (n_outliers, 2))
    return np.vstack([inliers, outliers]), tangent


def _roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    diff = positive[:, None] - negative[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def run_figure4_demo(png_path: str | os.PathLike, seed: int = 0) -> str:
    """Fit Tensor Voting on the Figure 4 data, write the two-panel PNG atomically.

    Parameters
    ----------
    png_path : path
        PNG to write.
    seed : int
        Seed of the samples.

    Returns
    -------
    str
        One line: median tangent error on the inliers and saliency ROC AUC
        (inliers against outliers).
    """
    from matplotlib.colors import PowerNorm

    plt = pyplot()

    X, true_tangent = figure4_samples(seed)
    n_in = true_tangent.shape[0]
    tv = TensorVoting().fit(X)
    tangents = tv.tangents_at_samples(1)[:, :, 0]
    cosine = np.abs((tangents[:n_in] * true_tangent).sum(axis=1))
    median_error = float(np.degrees(np.median(np.arccos(np.clip(cosine, 0.0, 1.0)))))
    auc = _roc_auc(tv.saliency_[:n_in], tv.saliency_[n_in:])

    axis = np.linspace(0.0, 1.0, GRID)
    gx, gy = np.meshgrid(axis, axis)
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    on_grid = tv.query(grid, dim=1)
    saliency = on_grid.saliency.reshape(GRID, GRID)
    grid_tangents = on_grid.tangents[:, :, 0]
    coarse = (np.arange(GRID) % 2 == 0)[:, None] & (np.arange(GRID) % 2 == 0)[None, :]
    salient = (on_grid.saliency > 0.1 * on_grid.saliency.max()) & coarse.ravel()

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 6), constrained_layout=True)
    arrow = 0.03
    left.quiver(
        grid[salient, 0],
        grid[salient, 1],
        grid_tangents[salient, 0],
        grid_tangents[salient, 1],
        color="0.6",
        angles="xy",
        scale_units="xy",
        scale=1 / arrow,
        pivot="middle",
        width=0.002,
    )
    left.quiver(
        X[:, 0],
        X[:, 1],
        tangents[:, 0],
        tangents[:, 1],
        color="black",
        angles="xy",
        scale_units="xy",
        scale=1 / arrow,
        pivot="middle",
        width=0.003,
    )
    left.scatter(X[:, 0], X[:, 1], s=5, c="red", zorder=1)
    left.set_title(f"(a) Tangent directions: e_2 (median error on inliers {median_error:.1f} deg)")
    image = right.imshow(
        saliency,
        origin="lower",
        extent=(0, 1, 0, 1),
        cmap="Blues",
        interpolation="bilinear",
        norm=PowerNorm(gamma=0.5, vmin=0.0),  # shows how saliency falls off the curve
    )
    right.scatter(X[:, 0], X[:, 1], s=2, c="red")
    right.set_title(f"(b) Saliency values: lambda_1 - lambda_2 (ROC AUC {auc:.3f})")
    fig.colorbar(image, ax=right, shrink=0.8)
    for ax in (left, right):
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
    save_figure(fig, png_path, dpi=100)
    return (
        f"Figure 4: {n_in} curve samples + {len(X) - n_in} outliers, sigma={tv.sigma_:.4f}: "
        f"median tangent error {median_error:.2f} deg, saliency ROC AUC {auc:.3f} -> {png_path}"
    )
