"""``facemanifold evaluate tracking TRACK_DIR RENDER_DIR --out DIR``: the tracker against
the renderer's ground truth (paper section 5.2, Figures 8-10).

Metrics (``metrics.json``), on frames the tracker reports as successful unless noted:

- 2-D landmark error (px) on ground-truth-visible landmarks: mean, median, p95; NME =
  per-frame mean error / ground-truth outer-eye-corner distance (mean, median) and the
  CED curve (``ced.png``); AUC of the CED up to NME 0.08.
- 3-D landmark error (mm, camera frame), rotation error (geodesic degrees), translation
  error (mm); success rate and lost frames (over all frames).
- Expressions (:func:`expression_metrics`): the clear-expression accuracy (argmax posterior
  against the dominant ground-truth expression on frames whose largest activation is
  >= 0.5) and the accuracy over all frames with a ``neutral`` class (nine classes, lost
  frames wrong) with its confusion matrix (``confusion.csv``, ``confusion.png``); Pearson r
  per expression of L (scaled), of the posterior-weighted activation p * L and of the
  tracker's activation estimate (``A_`` columns, facemanifold.manifold.groups; p * L for
  older tracks) against the ground-truth activation, over all frames and on the frames
  where that expression is on (the graded figure), and the mean absolute activation error;
  blink F1 per eye from the activation estimate, both thresholded at 0.5 (an eye is closed
  when its blink or ``eyes_close`` is).
- Plots: ``ced.png``, ``errors_over_time.png``, ``pose_over_time.png``,
  ``expressions_over_time.png`` (probability and L against ground truth, like Figures 9-10).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError
from facemanifold.evaluation._common import pyplot, save_figure, write_csv, write_json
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


# ------------------------------------------------------------------ expressions
#: an expression is on when its activation reaches this (below it on every expression:
#: the ``neutral`` class); also the floor of the graded activation figures
ACTIVE_MIN = 0.2
#: the clear-expression accuracy counts frames whose largest true activation reaches this
CLEAR_MIN = 0.5
NEUTRAL = "neutral"
#: the graded Pearson r needs this many frames and this spread of the true activation
GRADED_MIN_FRAMES = 5
GRADED_MIN_STD = 0.05


def expression_classes(act: np.ndarray, exprs: list[str], *,
                       active_min: float = ACTIVE_MIN) -> np.ndarray:
    """Class per frame, (F,) int: 0 = neutral, k + 1 = ``exprs[k]``, from activations
    (F, E) (NaN counts as 0). A frame is its strongest face expression when one reaches
    ``active_min``, else its strongest eye action (``facemanifold.manifold.groups.EYE_GROUP``)
    when one does, else neutral: a face expression with a blink is the face expression.
    The same rule reads the ground truth and a tracker's activation estimate."""
    from facemanifold.manifold.groups import EYE_GROUP

    a = np.nan_to_num(np.asarray(act, float), nan=0.0)
    eye = np.array([e in EYE_GROUP for e in exprs])
    out = np.zeros(len(a), int)
    for group in (eye, ~eye):  # the face group last: it wins where both are on
        if not group.any():
            continue
        sub = np.where(group[None], a, -np.inf)
        best = np.argmax(sub, axis=1)
        on = sub[np.arange(len(a)), best] >= active_min
        out[on] = best[on] + 1
    return out


def expression_metrics(p: np.ndarray, Ls: np.ndarray, A: np.ndarray, act: np.ndarray,
                       ok: np.ndarray, exprs: list[str]) -> dict:
    """The expression block of ``metrics.json`` from per-frame arrays (F, E): posterior
    ``p``, scaled coordinate ``Ls``, activation estimate ``A``, true activation ``act``;
    ``ok`` (F,) the tracked frames.

    - ``accuracy`` (clear-expression accuracy): argmax ``p`` against the strongest true
      expression on tracked frames whose largest true activation is >= ``CLEAR_MIN``;
    - ``accuracy_all_frames``: over every frame, the class of ``A`` (:func:`expression_classes`:
      neutral when no estimate reaches ``ACTIVE_MIN``) against the class of the truth; a
      lost frame counts as wrong. ``confusion``: 9 x 9 counts on tracked frames (rows
      truth, columns prediction, labels ``neutral`` then ``exprs``), ``lost`` per true class;
    - Pearson r of ``A``, ``Ls`` and ``p * Ls`` against the truth over tracked frames
      (``pearson_activation``, ``pearson_L``, ``pearson_pL``) and ``pearson_activation_graded``:
      r of ``A`` on the tracked frames where that expression's truth is >= ``ACTIVE_MIN``
      (None below ``GRADED_MIN_FRAMES`` frames or a spread under ``GRADED_MIN_STD``): on
      these frames an on/off detector has little to correlate with;
    - ``activation_mae``: mean |A - truth| over tracked frames, ``activation_mae_graded`` on
      the frames where the truth is >= ``ACTIVE_MIN``, and their means over expressions;
    - ``blink``: F1 per eye from ``A`` (an eye is closed when its blink or ``eyes_close``
      is >= 0.5, in the truth and in the estimate).
    """
    n, E = act.shape
    have_prior = bool(np.any(np.isfinite(p[ok])))
    have_act = bool(np.any(np.isfinite(A[ok])))
    m: dict = {"have_posteriors": have_prior, "class_rule": (
        f"strongest face expression with activation >= {ACTIVE_MIN}, else strongest eye "
        f"action >= {ACTIVE_MIN}, else neutral; prediction: the same rule on the activation "
        "estimate; lost frames count as wrong")}
    clear = ok & (act.max(1) >= CLEAR_MIN)
    m["accuracy_frames"] = int(clear.sum())
    m["accuracy"] = None
    if have_prior and clear.any():
        hit = np.argmax(np.nan_to_num(p[clear], nan=-1), 1) == np.argmax(act[clear], 1)
        m["accuracy"] = float(hit.mean())
    labels = [NEUTRAL, *exprs]
    m["accuracy_all_frames"] = None
    m["accuracy_all_frames_n"] = int(n)
    m["confusion"] = None
    if have_act:
        truth, pred = expression_classes(act, exprs), expression_classes(A, exprs)
        conf = np.zeros((E + 1, E + 1), int)
        np.add.at(conf, (truth[ok], pred[ok]), 1)
        lost = np.bincount(truth[~ok], minlength=E + 1)
        m["accuracy_all_frames"] = float(np.sum(ok & (truth == pred)) / n)
        m["confusion"] = {"labels": labels, "matrix": conf.tolist(), "lost": lost.tolist()}
    m["class_frames"] = dict(zip(labels, np.bincount(expression_classes(act, exprs),
                                                     minlength=E + 1).tolist()))
    pl = p * Ls
    m["pearson_activation"] = {e: _pearson(np.where(ok, A[:, k], np.nan), act[:, k])
                               for k, e in enumerate(exprs)}
    m["pearson_L"] = {e: _pearson(np.where(ok, Ls[:, k], np.nan), act[:, k])
                      for k, e in enumerate(exprs)}
    m["pearson_pL"] = {e: _pearson(np.where(ok, pl[:, k], np.nan), act[:, k])
                       for k, e in enumerate(exprs)}
    graded, mae, mae_graded, n_graded = {}, {}, {}, {}
    for k, e in enumerate(exprs):
        on = ok & (act[:, k] >= ACTIVE_MIN) & np.isfinite(A[:, k])
        n_graded[e] = int(on.sum())
        spread = float(np.std(act[on, k])) if on.any() else 0.0
        graded[e] = (_pearson(A[on, k], act[on, k])
                     if on.sum() >= GRADED_MIN_FRAMES and spread >= GRADED_MIN_STD else None)
        fin = ok & np.isfinite(A[:, k])
        mae[e] = float(np.mean(np.abs(A[fin, k] - act[fin, k]))) if fin.any() else None
        mae_graded[e] = float(np.mean(np.abs(A[on, k] - act[on, k]))) if on.any() else None
    m["pearson_activation_graded"] = graded
    m["graded_frames"] = n_graded
    m["activation_mae"] = mae
    m["activation_mae_graded"] = mae_graded
    m["activation_mae_mean"] = _mean_of(mae)
    m["activation_mae_graded_mean"] = _mean_of(mae_graded)
    blink = {}
    for eye in ("left", "right") if have_act else ():  # no estimate: no F1 (not 0)
        ks = [exprs.index(e) for e in (f"blink_{eye}", "eyes_close") if e in exprs]
        if not ks:
            continue
        truth_closed = act[:, ks].max(1) >= 0.5
        pred_closed = np.nan_to_num(A[:, ks], nan=0.0).max(1) >= 0.5
        blink[eye] = _f1(pred_closed[ok], truth_closed[ok])
    m["blink"] = blink
    return m


def _mean_of(d: dict) -> float | None:
    v = [x for x in d.values() if x is not None]
    return float(np.mean(v)) if v else None


def write_confusion_csv(path: Path, confusion: dict) -> None:
    """The confusion matrix as CSV: a ``truth`` column, one column per predicted class,
    then ``lost``."""
    rows = [{"truth": lab, **dict(zip(confusion["labels"], row)), "lost": lost}
            for lab, row, lost in zip(confusion["labels"], confusion["matrix"],
                                      confusion["lost"])]
    write_csv(path, rows, ["truth", *confusion["labels"], "lost"])


def plot_confusion(confusion: dict, path: Path) -> None:
    """The 9-class confusion matrix (rows truth, columns prediction), counts in the cells."""
    plt = pyplot()
    M = np.asarray(confusion["matrix"])
    labels = confusion["labels"]
    fig, ax = plt.subplots(figsize=(6, 5.2))
    ax.imshow(M / np.maximum(M.sum(1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if M[i, j]:
                ax.text(j, i, str(M[i, j]), ha="center", va="center", fontsize=7,
                        color="white" if M[i, j] > 0.6 * max(M[i].sum(), 1) else "black")
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.set_xlabel("tracked (activation estimate)")
    ax.set_ylabel("ground truth")
    ax.set_title("Expression per frame, all tracked frames")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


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
    # the tracker's activation estimate (A_ columns: within-group posterior x L); older
    # tracks without them: the posterior-weighted activation p x L
    have_act = tr.activation is not None and all(e in tr.expressions for e in exprs)
    A = tr.per_expression(tr.activation, exprs)[:n] if have_act else p * Ls
    expr_metrics = expression_metrics(p, Ls, A, act, ok, exprs)
    expr_metrics["activation_source"] = "A_ columns" if have_act else "p x L"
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
    if expr_metrics["confusion"] is not None:
        write_confusion_csv(out / "confusion.csv", expr_metrics["confusion"])
    if plots:
        _plots(out, xs, ced, err2_vis, rot, tra, tr, g, p, Ls, A, act, exprs, ok, n)
        if expr_metrics["confusion"] is not None:
            plot_confusion(expr_metrics["confusion"], out / "confusion.png")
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

