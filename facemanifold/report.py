"""The demo's report: ``report.html`` (self-contained: images inline as base64) and the
tracked-frames contact sheet.

``write_report(out_dir, metrics)`` reads the PNGs the stages wrote under ``out_dir`` and
the ``metrics`` dict of :mod:`facemanifold.demo` (the same content as ``metrics.json``).
"""

from __future__ import annotations

import base64
import html
import os
from pathlib import Path

import numpy as np

from facemanifold.io.atomic import atomic_temp_path, write_text

AXIS_MM = 45.0
AXES_BGR = ((60, 60, 255), (60, 220, 60), (255, 120, 40))  # x red, y green, z blue


# ------------------------------------------------------------------ contact sheet
def tracked_contact_sheet(render_dir: str | os.PathLike, track_dir: str | os.PathLike,
                          path: str | os.PathLike, *, n: int = 12, columns: int = 4) -> dict:
    """A grid of tracked test frames: tracked landmarks (green), ground truth (white
    crosses), the tracked head-pose axes (x red, y green, z blue) and the frame's error."""
    import cv2

    from facemanifold.evaluation.tracking import load_track
    from facemanifold.geometry import rodrigues
    from facemanifold.io.groundtruth import load_groundtruth
    from facemanifold.io.video import iter_video
    from facemanifold.landmarks import N_LANDMARKS
    from facemanifold.tracking.run import load_camera
    from facemanifold.viz.contact_sheet import contact_sheet, pick_frames

    render_dir, track_dir = Path(render_dir), Path(track_dir)
    tr = load_track(track_dir)
    gt = load_groundtruth(render_dir)
    K, _ = load_camera(render_dir / "camera.json")
    n_frames = min(len(tr["frame"]), gt.n_frames)
    picks = set(pick_frames(n_frames, n))
    images, lms, labels, errs = [], [], [], []
    for f, img in enumerate(iter_video(render_dir / "video.mp4", max_frames=n_frames)):
        if f not in picks:
            continue
        img = img.copy()
        h = img.shape[0]
        sc = max(1, int(round(h / 240)))
        for u, v in gt.landmarks_2d[f]:
            c = (int(round(u)), int(round(v)))
            cv2.drawMarker(img, c, (255, 255, 255), cv2.MARKER_CROSS, 4 * sc, 1)
        ok = tr["success"][f] > 0.5
        uv = np.column_stack([[tr[f"x_{i}"][f] for i in range(N_LANDMARKS)],
                              [tr[f"y_{i}"][f] for i in range(N_LANDMARKS)]])
        if ok:
            R = rodrigues([tr["pose_Rx"][f], tr["pose_Ry"][f], tr["pose_Rz"][f]])
            X = np.array([[tr[f"{a}_{i}"][f] for a in "XYZ"] for i in range(N_LANDMARKS)])
            o = X.mean(0)
            pts = np.vstack([o, o + AXIS_MM * R.T[0], o + AXIS_MM * R.T[1], o + AXIS_MM * R.T[2]])
            if np.all(pts[:, 2] > 1.0):
                p = (pts @ K.T)[:, :2] / pts[:, 2:3]
                a = tuple(int(round(c)) for c in p[0])
                for k in range(3):
                    b = tuple(int(round(c)) for c in p[k + 1])
                    cv2.arrowedLine(img, a, b, AXES_BGR[k], sc, cv2.LINE_AA, tipLength=0.2)
            e = float(np.mean(np.linalg.norm(uv - gt.landmarks_2d[f], axis=1)))
            errs.append(e)
            labels.append(f"frame {f}: {e:.2f} px")
        else:
            uv = np.full((N_LANDMARKS, 2), -100.0)
            labels.append(f"frame {f}: LOST")
        images.append(img)
        lms.append(uv)
    sheet = contact_sheet(images, lms, None, labels, columns=columns,
                          tile_width=min(320, images[0].shape[1]))
    with atomic_temp_path(path) as tmp:
        if not cv2.imwrite(str(tmp), sheet):
            raise OSError(f"cannot write {path}")
    return {"frames": sorted(picks), "mean_px_on_sheet": float(np.mean(errs)) if errs else None}


# ------------------------------------------------------------------ HTML
CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.7em;margin-bottom:.2em}h2{border-bottom:2px solid #ddd;padding-bottom:.2em;
margin-top:2em}table{border-collapse:collapse;margin:.8em 0;font-size:.92em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left}th{background:#f3f3f3}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.pass{color:#0a7a2f;font-weight:bold}.miss{color:#b3261e;font-weight:bold}.na{color:#888}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.9em;color:#444;margin-top:.3em}.lead{font-size:1.05em}
.small{font-size:.85em;color:#555}code{background:#f5f5f5;padding:0 .2em}
.summary{display:flex;gap:1em;flex-wrap:wrap}.card{border:1px solid #ddd;border-radius:6px;
padding:.6em 1em;min-width:10em}.card b{font-size:1.4em;display:block}
"""


def _img(path: Path) -> str | None:
    path = Path(path)
    if not path.is_file():
        return None
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f"data:image/png;base64,{data}"


def _figure(path: Path, caption: str) -> str:
    src = _img(path)
    if src is None:
        return f'<p class="na">({html.escape(Path(path).name)} was not produced)</p>'
    return (f'<figure><img src="{src}" alt="{html.escape(Path(path).name)}">'
            f"<figcaption>{caption}</figcaption></figure>")


def _mark(passed) -> str:
    if passed is None:
        return '<span class="na">&ndash;</span>'
    return '<span class="pass">&#10004; pass</span>' if passed else '<span class="miss">&#10008; miss</span>'


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return '<span class="na">n/a</span>'
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return html.escape(str(v))


def _table(header: list[str], rows: list[list[str]], num_cols: set[int] = frozenset()) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f'<td class="num">{c}</td>' if i in num_cols else f"<td>{c}</td>"
                                   for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _checks(targets: list[dict], group: str) -> str:
    rows = [[html.escape(t["name"]), _fmt(t["value"]), html.escape(str(t["target"])),
             _mark(t["passed"])] for t in targets if t["group"] == group]
    if not rows:
        return ""
    return _table(["check", "measured", "target", ""], rows, {1})


def write_report(out_dir: str | os.PathLike, m: dict) -> Path:
    out = Path(out_dir)
    tr = m.get("tracking", {})
    targets = m.get("targets", [])
    n_pass = sum(1 for t in targets if t["passed"])
    n_check = sum(1 for t in targets if t["passed"] is not None)
    quick = m.get("mode") == "quick"
    cfg = m.get("config", {})
    res = cfg.get("resolution") or [640, 480]
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>facemanifold demo report</title><style>{CSS}</style></head><body>"]
    parts.append("<h1>facemanifold: 3-D face tracking and expression inference</h1>")
    parts.append(
        "<p class='lead'>This report was written by <code>facemanifold demo"
        f"{' --quick' if quick else ''}</code>. It reproduces, on a synthetic face rendered with "
        "Blender (so every frame has exact ground truth), the method of Liao &amp; Medioni, "
        "<i>3D Face Tracking and Expression Inference from a 2D Sequence Using Manifold "
        "Learning</i> (CVPR 2008): each facial expression (joy, surprise, a blink, ...) is "
        "learned as a one-dimensional curve (a <i>manifold</i>) in the space of 3-D face "
        "shapes, and these curves are then used to clean up noisy shapes and to recognise "
        "which expression the face shows, and how strongly, while a tracker follows the head "
        "in a video.</p>")
    if quick:
        parts.append(
            f"<p class='small'><b>Quick mode:</b> smaller video ({res[0]}x{res[1]}), fewer frames "
            "and a lighter evaluation protocol than the full run; the eight training sequences "
            "are played one after another in one render. Numbers are indicative only; run "
            "<code>facemanifold demo</code> without <code>--quick</code> for the full protocol."
            "</p>")
    parts.append("<div class='summary'>")
    cards = [("checks passed", f"{n_pass} / {n_check}"),
             ("landmark error", f"{_fmt(tr.get('mean_px'))} px"),
             ("head rotation error", f"{_fmt(tr.get('rot_err_deg'))}&deg;"),
             ("expression accuracy", _fmt(None if tr.get('expr_accuracy') is None
                                          else round(100 * tr['expr_accuracy'], 1)) + " %"),
             ("tracking speed", f"{_fmt(tr.get('fps'))} frames/s"),
             ("total time", f"{_fmt(m.get('timings', {}).get('total'))} s")]
    for title, val in cards:
        parts.append(f"<div class='card'>{html.escape(title)}<b>{val}</b></div>")
    parts.append("</div>")

    parts.append("<h2>What was done</h2><ol>")
    steps = [
        "<b>Rendered</b> the eight training sequences (a frontal face going from neutral to "
        "one expression and back), a test sequence (the head turns up to &plusmn;30&deg; while "
        "the face shows the eight expressions in turn, blinks and two mixed expressions)"
        + ("" if quick else ", held-out versions of the training sequences (re-timed, for the "
           "denoising test)") + " and a head-turning sequence to train the landmark detectors.",
        "<b>Learned</b> one expression manifold per expression from the training sequences' "
        "42 ground-truth 3-D landmarks, with Tensor Voting (Table 1, Figure 4).",
        "<b>Denoised</b> held-out face shapes with added noise by projecting them onto the "
        "manifolds, against PCA baselines (Figure 7).",
        "<b>Trained</b> per-landmark detectors on the training videos and <b>tracked</b> the "
        "test video from its pixels only (Algorithm 3): head pose, 3-D landmarks and, every "
        "frame, the probability and strength of each expression (Figures 8-10).",
        "<b>Scored</b> the track against the renderer's ground truth and <b>synthesised</b> a "
        "blink from the learned model (Algorithm 1, Figure 11).",
    ]
    parts += [f"<li>{s}</li>" for s in steps] + ["</ol>"]

    parts.append("<h2>All checks</h2>")
    parts.append("<p class='small'>Each target comes from the paper or the project's "
                 "specification; &ndash; means the number is reported without a target.</p>")
    rows = [[html.escape(t["group"]), html.escape(t["name"]), _fmt(t["value"]),
             html.escape(str(t["target"])), _mark(t["passed"])] for t in targets]
    parts.append(_table(["part", "check", "measured", "target", ""], rows, {2}))

    # Figure 4
    parts.append("<h2>Tensor Voting on a curve (Figure 4)</h2>")
    parts.append("<p>The tool that finds the expression curves, shown in 2-D: from noisy points "
                 "on a curve mixed with random outliers, Tensor Voting estimates the curve's "
                 "direction at every point (left) and how strongly each place looks like part "
                 "of a curve (right). Target: the arrows follow the curve and the curve stands "
                 "out from the outliers.</p>")
    parts.append(_figure(out / "figure4.png", html.escape(str(m.get("figure4") or ""))))

    # Table 1
    parts.append("<h2>Are the expressions one-dimensional? (Table 1)</h2>")
    parts.append("<p>For each expression, the share of its training shapes that Tensor Voting "
                 "classifies as lying on a 1-D curve. The paper found 85-95 %; the target here "
                 "is at least 90 % for every expression.</p>")
    parts.append(_checks(targets, "Table 1"))
    parts.append(_figure(out / "eval" / "dimensionality" / "dimensionality.png",
                         "Blue: this model; orange: the paper's Table 1; dashed: the 90 % target."))
    if (out / "eval" / "dimensionality" / "dimensionality_sigma.png").is_file():
        parts.append(_figure(out / "eval" / "dimensionality" / "dimensionality_sigma.png",
                             "The same share when Tensor Voting's scale is changed: a flat curve "
                             "means the result does not hinge on one setting."))

    # Figure 7
    parts.append("<h2>Removing noise from face shapes (Figure 7)</h2>")
    parts.append("<p>True face shapes from sequences not used for training were disturbed with "
                 "random noise of growing size (x axis, pixels), then cleaned by projecting them "
                 "onto the learned manifolds (Tensor Voting, thick black line) or onto PCA "
                 "models (NPCA/SPCA at 90/85/75 % energy). Lower error and more points within "
                 "2 px is better. Target: the manifolds are best on all three measures from the "
                 "second noise level on, and at the highest level at least 25 % below the best "
                 "PCA.</p>")
    parts.append(_checks(targets, "Figure 7"))
    parts.append(_figure(out / "eval" / "denoise" / "denoise.png",
                         "Left to right: mean error per point, largest error among the 42 "
                         "points, share of points within 2 px."))
    den = m.get("denoise", [])
    if den:
        levels = sorted({r["noise"] for r in den})
        show = [lv for lv in levels if lv in (levels[0], levels[len(levels) // 2], levels[-1])]
        rows = [[html.escape(r["method"]), _fmt(r["noise"]), _fmt(r["mean_px"]), _fmt(r["max_px"]),
                 _fmt(r["within_2px"])] for r in den if r["noise"] in show]
        parts.append(_table(["method", "noise (px)", "mean px", "max px", "% within 2 px"], rows,
                            {1, 2, 3, 4}))

    # Recognition
    parts.append("<h2>Recognising the expression from a face shape</h2>")
    parts.append("<p>Before tracking: given the true 3-D shape of a held-out frame, does the "
                 "model name the right expression (the most probable of the eight, on frames "
                 "where one expression is at least half on)? Target: at least 95 %. This "
                 "separates the model's own accuracy from the tracker's below.</p>")
    parts.append(_checks(targets, "Recognition"))
    parts.append(_figure(out / "eval" / "recognition" / "recognition.png",
                         "Left: estimated strength L against the true activation (a rising "
                         "line is good). Right: which expression was named (columns) for each "
                         "true one (rows); a full diagonal is perfect."))

    # Tracking
    parts.append("<h2>Tracking the test video (Figures 8-10)</h2>")
    overlay = out / "track" / "overlay.mp4"
    link = ("<a href='track/overlay.mp4'>track/overlay.mp4</a>" if overlay.is_file()
            else "<span class='na'>overlay.mp4 not produced</span>")
    parts.append(f"<p>The tracker saw only the video's pixels, the camera calibration and the "
                 f"neutral face mesh; the ground truth was used for scoring only. The tracked "
                 f"video with landmarks, head direction and expression bars: {link} (next to "
                 f"this report). Targets (paper resolution 640 px wide): mean landmark error "
                 f"&le; 1.5 px, 95 % of errors &le; 4 px, no lost frame, head rotation error "
                 f"&le; 1.5&deg;.</p>")
    parts.append(_checks(targets, "Tracking"))
    trows = [["2-D landmark error, mean / 95th percentile (px)",
              f"{_fmt(tr.get('mean_px'))} / {_fmt(tr.get('p95_px'))}"],
             ["normalised error (per outer-eye-corner distance)", _fmt(tr.get("nme"))],
             ["3-D landmark error, mean (mm)", _fmt(tr.get("landmarks_3d_mm"))],
             ["head rotation / translation error, mean", f"{_fmt(tr.get('rot_err_deg'))}&deg; / "
                                                          f"{_fmt(tr.get('trans_err_mm'))} mm"],
             ["frames tracked / lost", f"{_fmt(tr.get('frames'))} / {_fmt(tr.get('lost_frames'))}"],
             ["expression accuracy (argmax of the probability)", _fmt(tr.get("expr_accuracy"))],
             ["blink detection F1, left / right eye",
              f"{_fmt(tr.get('blink_f1', {}).get('left'))} / {_fmt(tr.get('blink_f1', {}).get('right'))}"],
             ["tracking speed (frames/s)", _fmt(tr.get("fps"))]]
    parts.append(_table(["measure", "value"], trows, {1}))
    parts.append(_figure(out / "tracked_contact_sheet.png",
                         "Tracked frames: green dots are the tracker's landmarks, white crosses "
                         "the true ones; the arrows are the tracked head axes (red x, green y, "
                         "blue z: the face's forward direction). Each tile gives its mean error."))
    ev = out / "eval" / "tracking"
    parts.append(_figure(ev / "expressions_over_time.png",
                         "Like the paper's Figures 9-10: for each expression, the true activation "
                         "(black), the tracker's probability that the face shows it (blue), its "
                         "coordinate L on that expression's manifold (red dashed) and the "
                         "activation estimate (green: one face expression and one eye action at "
                         "a time, each weighted by its probability). Good: green follows black."))
    lp = tr.get("L_pearson") or {}
    ap = tr.get("activation_pearson") or {}
    if lp or ap:
        parts.append("<p>How well the estimated strength follows the true one (Pearson r, 1 = "
                     "perfect): the activation estimate, and the raw manifold coordinate L (high "
                     "on a blink manifold whenever both eyes close, so lower for the blinks):</p>")
        names = list(ap or lp)
        parts.append(_table(["expression", "r (activation)", "r (L)"],
                            [[html.escape(e), _fmt(ap.get(e)), _fmt(lp.get(e))] for e in names],
                            {1, 2}))
    parts.append(_figure(ev / "pose_over_time.png",
                         "Head yaw, pitch and roll: truth (black) and tracked (orange dashed)."))
    parts.append(_figure(ev / "errors_over_time.png",
                         "Errors frame by frame; red bands mark lost frames."))
    parts.append(_figure(ev / "ced.png",
                         "Share of frames (y) whose normalised error is below x: higher and "
                         "further left is better."))

    # Synthesis
    parts.append("<h2>Making a blink from the model (Figure 11)</h2>")
    syn = m.get("synthesis") or {}
    parts.append("<p>Algorithm 1 walks along the learned left-blink manifold from neutral to the "
                 "closed eye and rebuilds the face shape at each step (red; grey is the neutral "
                 f"face). Largest landmark motion {_fmt(syn.get('max_displacement_px'))} px; "
                 f"rebuilding the training shapes from their position on the curve is off by at "
                 f"most {_fmt(syn.get('training_roundtrip_max_px'))} px.</p>")
    parts.append(_figure(out / "synthesis" / "blink_left" / "strip.png", "Left blink, neutral to apex."))

    # render contact sheet
    parts.append("<h2>Rendered input</h2>")
    parts.append(_figure(out / "renders" / "test" / "contact_sheet.png",
                         "The test video as rendered, with its true landmarks (green: visible, "
                         "red: hidden)."))

    # machine and timings
    parts.append("<h2>Machine and timings</h2>")
    mach = m.get("machine", {})
    mrows = [[html.escape(k), html.escape(str(v))] for k, v in mach.items()]
    la = m.get("load_average", {})
    mrows.append(["load average (1, 5, 15 min) at start / end",
                  f"{la.get('start')} / {la.get('end')}"])
    parts.append(_table(["", ""], mrows))
    parts.append("<p class='small'>Times are wall-clock seconds on this machine; a stage marked "
                 "<i>reused</i> was finished by an earlier run and its time is that run's. A busy "
                 "machine (load average above the number of CPUs) inflates them.</p>")
    reused = m.get("reused", {})
    loads = la.get("stages_1min") or {}
    rows = [[html.escape(k), _fmt(v), _fmt(loads.get(k)), "reused" if reused.get(k) else ""]
            for k, v in m.get("timings", {}).items()]
    parts.append(_table(["stage", "seconds", "load average at its end", ""], rows, {1, 2}))
    parts.append(f"<p class='small'>This invocation took {_fmt(m.get('this_run_wall_s'))} s "
                 "(stages reused from earlier runs cost nearly nothing).</p>")
    parts.append(f"<p class='small'>Outputs: <code>metrics.json</code> (all numbers above), "
                 f"<code>model/</code>, <code>eval/</code>, <code>track/</code>, "
                 f"<code>renders/</code>. Created {html.escape(str(m.get('created')))}.</p>")
    parts.append("</body></html>\n")
    path = out / "report.html"
    write_text(path, "\n".join(parts))
    return path
