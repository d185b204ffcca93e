"""``facemanifold evaluate tracking TRACK_DIR RENDER_DIR --out DIR``: the tracker against
the renderer's ground truth (paper section 5.2, Figures 8-10).

Metrics (``metrics.json``), on frames the tracker reports as successful unless noted:

- 2-D landmark error (px) on ground-truth-visible landmarks: mean, median, p95; NME =
  per-frame mean error / ground-truth outer-eye-corner distance (mean, median) and the
  CED curve (``ced.png``); AUC of the CED up to NME 0.08.
- 3-D landmark error (mm, camera frame), rotation error (geodesic degrees), translation
  error (mm); success rate and lost frames (over all frames).
- Expressions: accuracy of argmax posterior against the dominant ground-truth expression on
  frames whose largest activation is >= 0.5; Pearson r per expression of L (scaled) and of
  the posterior-weighted activation p * L, and of the tracker's activation estimate (``A_``
  columns, facemanifold.manifold.groups; p * L for older tracks) against the ground-truth
  activation; blink F1 per eye from the activation estimate, both thresholded at 0.5 (an
  eye is closed when its blink or ``eyes_close`` is).
- Plots: ``ced.png``, ``errors_over_time.png``, ``pose_over_time.png``,
  ``expressions_over_time.png`` (probability and L against ground truth, like Figures 9-10).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError
from facemanifold.evaluation._common import pyplot, save_figure, write_json
from facemanifold.geometry import rodrigues, rotation_angle_deg
from facemanifold.io.groundtruth import load_groundtruth
from facemanifold.io.track import read_track
from facemanifold.landmarks import OUTER_EYE_CORNERS
from facemanifold.targets import target

NME_MAX = 0.08
#: The targets recorded in ``metrics.json`` (values from ``facemanifold.targets``).
TARGETS = ("landmarks_2d_mean_px", "landmarks_2d_p95_px", "lost_frames", "rotation_mean_deg")


def _row_nanmean(a: np.ndarray) -> np.ndarray:
    """Mean over axis 1 of the finite entries; NaN for a row with none (no warning)."""
    fin = np.isfinite(a)
    cnt = fin.sum(1)
    tot = np.where(fin, a, 0.0).sum(1)
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def _pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    keep = np.isfinite(a) & np.isfinite(b)
    if keep.sum() < 3 or np.std(a[keep]) < 1e-9 or np.std(b[keep]) < 1e-9:
        return None
    return float(np.corrcoef(a[keep], b[keep])[0, 1])


def _f1(pred: np.ndarray, truth: np.ndarray) -> dict:
    tp = int(np.sum(pred & truth))
    fp = int(np.sum(pred & ~truth))
    fn = int(np.sum(~pred & truth))
    prec = tp / (tp + fp) if tp + fp else None
    rec = tp / (tp + fn) if tp + fn else None
    f1 = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else None
    return {"f1": f1, "precision": prec, "recall": rec, "tp": tp, "fp": fp, "fn": fn,
            "gt_closed_frames": int(truth.sum())}


def _stats(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"mean": None, "median": None, "p95": None, "max": None, "n": 0}
    return {"mean": float(x.mean()), "median": float(np.median(x)),
            "p95": float(np.percentile(x, 95)), "max": float(x.max()), "n": int(len(x))}


def evaluate_tracking(track_dir: str | os.PathLike, render_dir: str | os.PathLike,
                      out: str | os.PathLike, *, plots: bool = True) -> dict:
    """Compute the metrics and plots; returns the metrics dict (also ``out/metrics.json``)."""
    tr = read_track(track_dir)
    gt = load_groundtruth(render_dir)
    out = Path(out)
    n = min(tr.n_frames, gt.n_frames)
    if n == 0:
        raise FileFormatError("no frames in common between track and ground truth")
    idx = tr.frame[:n]
    if np.any(idx < 0) or np.any(idx >= gt.n_frames):
        raise FileFormatError("track frame indices exceed the ground truth")
    g = {k: v[idx] for k, v in (("l2", gt.landmarks_2d), ("l3", gt.landmarks_3d_camera),
                                ("vis", gt.visible), ("R", gt.head_R), ("t", gt.head_t),
                                ("eul", gt.euler_deg), ("act", gt.activations))}
    ok = tr.success[:n]
    u = tr.landmarks_2d[:n]
    X = tr.landmarks_3d_camera[:n]
    err2 = np.linalg.norm(u - g["l2"], axis=2)  # (n, 42)
    err2_vis = np.where(g["vis"] & ok[:, None], err2, np.nan)
    iod = np.linalg.norm(g["l2"][:, OUTER_EYE_CORNERS[0]] - g["l2"][:, OUTER_EYE_CORNERS[1]], axis=1)
    nme = _row_nanmean(err2_vis) / iod  # a lost or fully occluded frame: NaN
    nme[~ok] = np.nan
    err3 = np.where(ok[:, None], np.linalg.norm(X - g["l3"], axis=2), np.nan)
    rot = np.full(n, np.nan)
    tra = np.full(n, np.nan)
    for f in np.nonzero(ok)[0]:
        rot[f] = rotation_angle_deg(rodrigues(tr.rvec[f]), g["R"][f])
        tra[f] = float(np.linalg.norm(tr.t[f] - g["t"][f]))
    # CED
    xs = np.linspace(0, NME_MAX, 81)
    nme_all = np.where(ok, nme, np.inf)  # a lost frame counts as a failure
    ced = np.array([(nme_all <= x).mean() for x in xs])
    auc = float(np.trapz(ced, xs) / NME_MAX)
    # expressions
    exprs = list(gt.expressions)
    p = tr.per_expression(tr.posterior, exprs)[:n]
    Ls = tr.per_expression(tr.L, exprs)[:n]
    act = g["act"]
    have_prior = bool(np.any(np.isfinite(p[ok])))
    expr_metrics: dict = {"have_posteriors": have_prior}
    strong = ok & (act.max(1) >= 0.5)
    if have_prior and strong.any():
        hit = np.argmax(np.nan_to_num(p[strong], nan=-1), 1) == np.argmax(act[strong], 1)
        expr_metrics["accuracy"] = float(hit.mean())
        expr_metrics["accuracy_frames"] = int(strong.sum())
    else:
        expr_metrics["accuracy"] = None
        expr_metrics["accuracy_frames"] = int(strong.sum())
    pl = p * Ls
    # the tracker's activation estimate (A_ columns: within-group posterior x L); older
    # tracks without them: the posterior-weighted activation p x L
    have_act = tr.activation is not None and all(e in tr.expressions for e in exprs)
    A = tr.per_expression(tr.activation, exprs)[:n] if have_act else pl
    expr_metrics["activation_source"] = "A_ columns" if have_act else "p x L"
    expr_metrics["pearson_activation"] = {e: _pearson(np.where(ok, A[:, k], np.nan), act[:, k])
                                          for k, e in enumerate(exprs)}
    expr_metrics["pearson_L"] = {e: _pearson(np.where(ok, Ls[:, k], np.nan), act[:, k])
                                 for k, e in enumerate(exprs)}
    expr_metrics["pearson_pL"] = {e: _pearson(np.where(ok, pl[:, k], np.nan), act[:, k])
                                  for k, e in enumerate(exprs)}
    blink = {}
    for eye in ("left", "right"):
        names = [f"blink_{eye}", "eyes_close"]
        ks = [exprs.index(e) for e in names if e in exprs]
        if not ks:
            continue
        truth = act[:, ks].max(1) >= 0.5
        pred = np.nan_to_num(A[:, ks], nan=0.0).max(1) >= 0.5
        blink[eye] = _f1(pred[ok], truth[ok])
    expr_metrics["blink"] = blink
    metrics = {
        "track": str(track_dir), "render": str(render_dir), "frames": int(n),
        "success_rate": float(ok.mean()), "lost_frames": int((~ok).sum()),
        "landmarks_2d_px": _stats(err2_vis.ravel()),
        "nme_outer_eye": {**_stats(nme), "auc_at_0.08": auc},
        "landmarks_3d_mm": _stats(err3.ravel()),
        "rotation_deg": _stats(rot),
        "translation_mm": _stats(tra),
        "expressions": expr_metrics,
        "targets": {name: target(name).value for name in TARGETS},
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "metrics.json", metrics)
    if plots:
        _plots(out, xs, ced, err2_vis, rot, tra, tr, g, p, Ls, A, act, exprs, ok, n)
    return metrics


def _plots(out, xs, ced, err2_vis, rot, tra, tr, g, p, Ls, A, act, exprs, ok, n):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(xs, ced)
    ax.set_xlabel("NME (outer-eye-corner distance)")
    ax.set_ylabel("fraction of frames")
    ax.set_title("Cumulative error distribution")
    ax.grid(alpha=0.3)
    ax.set_ylim(0, 1.01)
    save_figure(fig, out / "ced.png", dpi=110)

    frames = np.arange(n)
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    seen = np.isfinite(err2_vis).any(1)
    worst = np.full(n, np.nan)
    worst[seen] = np.nanmax(err2_vis[seen], 1)
    axs[0].plot(frames, _row_nanmean(err2_vis), label="mean")
    axs[0].plot(frames, worst, alpha=0.6, label="max")
    axs[0].set_ylabel("2-D error (px)")
    axs[0].legend()
    axs[1].plot(frames, rot)
    axs[1].set_ylabel("rotation error (deg)")
    axs[2].plot(frames, tra)
    axs[2].set_ylabel("translation error (mm)")
    axs[2].set_xlabel("frame")
    for a in axs:
        a.grid(alpha=0.3)
        for f in np.nonzero(~ok)[0]:
            a.axvspan(f - 0.5, f + 0.5, color="red", alpha=0.15, lw=0)
    save_figure(fig, out / "errors_over_time.png", dpi=110)

    fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for k, name in enumerate(("yaw", "pitch", "roll")):
        axs[k].plot(frames, g["eul"][:, k], "k-", lw=1, label="ground truth")
        axs[k].plot(frames, np.where(ok, tr.euler_deg[:n, k], np.nan), "C1--", lw=1,
                    label="tracked")
        axs[k].set_ylabel(f"{name} (deg)")
        axs[k].grid(alpha=0.3)
    axs[0].legend()
    axs[2].set_xlabel("frame")
    save_figure(fig, out / "pose_over_time.png", dpi=110)

    fig, axs = plt.subplots(len(exprs), 1, figsize=(8, 1.4 * len(exprs) + 1), sharex=True)
    for k, e in enumerate(exprs):
        a = axs[k]
        a.plot(frames, act[:, k], "k-", lw=1, label="GT activation")
        a.plot(frames, np.where(ok, p[:, k], np.nan), "C0-", lw=1, label="Prob.")
        a.plot(frames, np.where(ok, Ls[:, k], np.nan), "C3--", lw=1, label="L")
        a.plot(frames, np.where(ok, A[:, k], np.nan), "C2-", lw=1.2, label="activation")
        a.set_ylim(-0.05, 1.1)
        a.set_ylabel(e, rotation=0, ha="right", fontsize=8)
        a.grid(alpha=0.3)
    axs[0].legend(ncol=3, fontsize=7, loc="upper right")
    axs[-1].set_xlabel("frame")
    save_figure(fig, out / "expressions_over_time.png", dpi=110)

