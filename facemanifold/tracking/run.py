"""File-level tracking: ``facemanifold track`` and ``facemanifold train-detectors``.

Inputs a user has: the video, the camera intrinsics (``camera.json`` next to the video
or ``--K``), the neutral face mesh (``face.ply``), the expression model and the trained
landmark detectors. Ground truth is never read here.

Outputs (all atomic; nothing is written before every input has been validated):
``track.csv`` (one OpenFace-style row per frame), ``track.json`` (metadata) and
``overlay.mp4`` (landmarks, head-pose axis, expression bars, like the paper's Figure 8).
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import re
import time
from pathlib import Path

import cv2
import numpy as np

from facemanifold import __version__
from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.atomic import atomic_temp_path, write_json, write_text
from facemanifold.landmarks import EXPRESSIONS, N_LANDMARKS
from facemanifold.manifold.prior import NoPrior, SubspacePrior
from facemanifold.tracking.backproject import FaceSurface, load_face_mesh
from facemanifold.tracking.detectors import LandmarkDetectors
from facemanifold.tracking.optical_flow import to_gray
from facemanifold.tracking.tracker import FrameResult, Tracker, TrackerConfig

CAMERA_FORMAT = "facemanifold.camera"


# ---------------------------------------------------------------- inputs
def parse_K(text: str) -> np.ndarray:
    """``"fx,fy,cx,cy"`` -> K (3, 3)."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--K must be fx,fy,cx,cy (4 numbers), got {text!r}") from None
    return check_K(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))


def check_K(K: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"camera K must be a finite 3x3 matrix, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] or K[2, 0]:
        raise InputError(f"camera K is not a pinhole intrinsics matrix: {K.tolist()}")
    if size is not None:
        w, h = size
        if not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
            raise InputError(f"camera principal point ({K[0, 2]}, {K[1, 2]}) lies outside the "
                             f"{w}x{h} video")
    return K


def load_camera(path: str | os.PathLike) -> tuple[np.ndarray, tuple[int, int] | None]:
    """``camera.json``: ``{"K": 3x3, "image_size": [w, h]}`` (other keys ignored)."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"camera file not found: {path}")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        K = check_K(np.asarray(doc["K"], dtype=float))
        size = tuple(int(v) for v in doc["image_size"]) if "image_size" in doc else None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a camera file with a 3x3 'K' ({exc})") from None
    return K, size


def write_camera(path: str | os.PathLike, K: np.ndarray, image_size: tuple[int, int]) -> None:
    write_json(path, {"format": CAMERA_FORMAT, "version": 1, "K": np.asarray(K).tolist(),
                      "image_size": [int(image_size[0]), int(image_size[1])]})


def ply_landmarks(path: str | os.PathLike, mesh) -> np.ndarray | None:
    """S0 from the renderer's ``face.ply`` header comment (``landmark_vertex_indices``)."""
    with open(path, "rb") as fh:
        head = fh.read(4096).split(b"end_header")[0].decode("ascii", "replace")
    m = re.search(r"landmark_vertex_indices ([0-9 ]+)", head)
    if not m:
        return None
    idx = np.array([int(v) for v in m.group(1).split()])
    if len(idx) != N_LANDMARKS or idx.max() >= len(mesh.vertices):
        raise InputError(f"{path}: {len(idx)} landmark vertices listed, expected {N_LANDMARKS}")
    return np.asarray(mesh.vertices, float)[idx]


def open_video(path: str | os.PathLike):
    """Validate a video; returns (first frame, fps). Raises FileFormatError."""
    from facemanifold.io.video import iter_video

    path = Path(path)
    cap = cv2.VideoCapture(str(path)) if path.is_file() else None
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0) if cap is not None else 0.0
    if cap is not None:
        cap.release()
    first = next(iter_video(path, max_frames=1))  # raises FileFormatError on bad/empty video
    return first, (fps if fps > 0 else 25.0)


PRIORS = ("tv", "spca", "none")


def load_prior(model: str | os.PathLike | None, kind: str = "tv"):
    """``None``/``'none'`` (or ``kind='none'``) -> NoPrior; else ``ExpressionModel.load(path)``
    (``kind='tv'``) or shrinkage PCA fitted to that model's training samples
    (``kind='spca'``). Returns (prior, model neutral shape or None)."""
    if kind not in PRIORS:
        raise InputError(f"unknown prior {kind!r}; expected one of {PRIORS}")
    if model is None or str(model).lower() == "none":
        if kind == "spca":
            raise InputError("the SPCA prior is fitted to a model's training samples: pass --model")
        return NoPrior(), None
    path = Path(model)
    if not path.is_file():
        raise FileFormatError(f"model not found: {path}")
    from facemanifold.manifold.model import ExpressionModel

    m = ExpressionModel.load(path)
    S0 = np.asarray(m.neutral_shape, float)
    if S0.shape != (N_LANDMARKS, 3):
        raise InputError(f"model {path}: neutral shape {S0.shape}, expected ({N_LANDMARKS}, 3)")
    if kind == "none":
        return NoPrior(), S0
    if kind == "spca":
        return SubspacePrior(m.training_samples(), expressions=m.expressions), S0
    return m, S0


# ---------------------------------------------------------------- outputs
def csv_columns(expressions) -> list[str]:
    cols = ["frame", "timestamp", "success", "confidence", "pose_Tx", "pose_Ty", "pose_Tz",
            "pose_Rx", "pose_Ry", "pose_Rz", "yaw", "pitch", "roll"]
    n = N_LANDMARKS
    cols += [f"x_{i}" for i in range(n)] + [f"y_{i}" for i in range(n)]
    cols += [f"X_{i}" for i in range(n)] + [f"Y_{i}" for i in range(n)] + [f"Z_{i}" for i in range(n)]
    cols += [f"p_{e}" for e in expressions] + [f"L_{e}" for e in expressions]
    cols += [f"Lraw_{e}" for e in expressions]
    cols += [f"A_{e}" for e in expressions]
    return cols


def result_row(r: FrameResult, fps: float) -> list:
    def fmt(v):
        v = float(v)
        return "nan" if not np.isfinite(v) else f"{v:.6g}"

    row = [str(r.index), f"{r.index / fps:.6f}", str(int(r.success)), fmt(r.confidence)]
    row += [fmt(v) for v in r.t] + [fmt(v) for v in r.rvec] + [fmt(v) for v in r.euler_deg]
    row += [fmt(v) for v in r.landmarks_2d[:, 0]] + [fmt(v) for v in r.landmarks_2d[:, 1]]
    L3 = r.landmarks_3d_camera
    row += [fmt(v) for v in L3[:, 0]] + [fmt(v) for v in L3[:, 1]] + [fmt(v) for v in L3[:, 2]]
    row += [fmt(v) for v in r.posterior] + [fmt(v) for v in r.L_scaled] + [fmt(v) for v in r.L]
    row += [fmt(v) for v in r.activation]
    return row


def draw_overlay(frame: np.ndarray, r: FrameResult, K: np.ndarray, expressions) -> np.ndarray:
    """Figure-8 style: red landmarks, a green head-pose arrow, expression probability bars."""
    img = frame.copy()
    h, w = img.shape[:2]
    sc = max(1, int(round(min(h, w) / 480)))
    if r.success:
        for (x, y), v in zip(r.landmarks_2d, r.visible):
            cv2.circle(img, (int(round(x)), int(round(y))), 2 * sc,
                       (0, 0, 255) if v else (0, 128, 255), -1, cv2.LINE_AA)
        nose = r.shape_head[12]
        tip = nose + np.array([0.0, 0.0, 60.0])
        P = np.array([nose, tip]) @ r.R.T + r.t
        if np.all(P[:, 2] > 0):
            uv = (P @ K.T)[:, :2] / P[:, 2:3]
            a, b = (tuple(int(round(c)) for c in p) for p in uv)
            cv2.arrowedLine(img, a, b, (0, 255, 0), 2 * sc, cv2.LINE_AA, tipLength=0.25)
    else:
        cv2.putText(img, "LOST", (10, 30 * sc), cv2.FONT_HERSHEY_SIMPLEX, sc, (0, 0, 255), 2 * sc)
    bw, bh, x0 = 60 * sc, 10 * sc, w - 62 * sc - 70 * sc
    for k, e in enumerate(expressions):
        y0 = 8 * sc + k * (bh + 4 * sc)
        p = float(r.posterior[k]) if k < len(r.posterior) else float("nan")
        cv2.rectangle(img, (x0, y0), (x0 + bw, y0 + bh), (80, 80, 80), 1)
        if np.isfinite(p):
            cv2.rectangle(img, (x0, y0), (x0 + int(round(bw * p)), y0 + bh), (0, 200, 255), -1)
        cv2.putText(img, e[:11], (x0 + bw + 4 * sc, y0 + bh - 1), cv2.FONT_HERSHEY_PLAIN,
                    0.8 * sc, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(img, f"{r.index}", (10, h - 10 * sc), cv2.FONT_HERSHEY_PLAIN, sc,
                (255, 255, 255), 1, cv2.LINE_AA)
    return img


# ---------------------------------------------------------------- tracking
def track_file(video: str | os.PathLike, out: str | os.PathLike, *, detectors: str | os.PathLike,
               model: str | os.PathLike | None, face: str | os.PathLike | None = None,
               K: np.ndarray | None = None, camera: str | os.PathLike | None = None,
               max_frames: int | None = None, overlay: bool = True,
               config: TrackerConfig | None = None, progress: bool = False,
               prior: str = "tv") -> dict:
    """Track ``video`` into ``out`` (track.csv, track.json, overlay.mp4). Returns the summary."""
    from facemanifold.io.video import iter_video

    video = Path(video)
    out = Path(out)
    first, fps = open_video(video)
    H, W = first.shape[:2]
    # camera
    cam_src = "--K"
    if K is None:
        cam_path = Path(camera) if camera else video.parent / "camera.json"
        if not cam_path.is_file():
            raise InputError(f"no camera intrinsics: {cam_path} not found; pass --camera "
                             "camera.json or --K fx,fy,cx,cy")
        K, size = load_camera(cam_path)
        if size is not None and tuple(size) != (W, H):
            raise InputError(f"{cam_path}: image_size {list(size)} but the video is {W}x{H}")
        cam_src = str(cam_path)
    K = check_K(K, (W, H))
    # face mesh, model, detectors
    face = Path(face) if face else video.parent / "face.ply"
    mesh = load_face_mesh(face)
    prior_kind = prior
    prior, S0_model = load_prior(model, prior_kind)
    S0_ply = ply_landmarks(face, mesh)
    det = LandmarkDetectors.load(detectors)
    if det.n_landmarks != N_LANDMARKS:
        raise InputError(f"detectors {detectors} have {det.n_landmarks} landmarks, expected "
                         f"{N_LANDMARKS}")
    # S0 of X~ = S~ - S0 must be the landmarks of the mesh the rays hit: the back-projected
    # points lie on that mesh, so any other S0 (e.g. a model trained on an older face
    # asset) adds its offset to every X~ as a constant bias. The model itself only sees
    # deformations, so its S0 is needed only when the mesh lists no landmarks.
    S0 = S0_ply
    if S0 is None:
        S0 = S0_model if S0_model is not None else getattr(det, "neutral_shape_", None)
    s0_offset = (float(np.max(np.linalg.norm(S0_model - S0, axis=1)))
                 if S0_model is not None else None)
    if S0 is None:
        raise InputError(f"no neutral landmark positions: {face} lists no landmark vertices and "
                         "no model was given")
    surface = FaceSurface(mesh, S0)  # raises on a model/mesh mismatch
    expressions = tuple(getattr(prior, "expressions", EXPRESSIONS))
    tracker = Tracker(det, surface, K, prior, config=config)
    results: list[FrameResult] = []
    t0 = time.perf_counter()
    frames = iter_video(video, max_frames=max_frames)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="track", unit="frame")
    for frame in frames:
        if frame.shape[:2] != (H, W):
            raise FileFormatError(f"{video}: frame {len(results)} changes size")
        results.append(tracker.step(frame))
    elapsed = time.perf_counter() - t0
    n = len(results)
    ok = np.array([r.success for r in results])
    # ---- write (only now: every input has been checked)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(csv_columns(expressions))
    for r in results:
        wr.writerow(result_row(r, fps))
    write_text(out / "track.csv", buf.getvalue())
    if overlay:
        with atomic_temp_path(out / "overlay.mp4") as tmp:
            vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
            if not vw.isOpened():
                raise FileFormatError("cannot open an MPEG-4 writer for overlay.mp4")
            try:
                for r, frame in zip(results, iter_video(video, max_frames=n)):
                    vw.write(draw_overlay(frame, r, K, expressions))
            finally:
                vw.release()
    summary = {
        "format": "facemanifold.track", "version": 1,
        "video": str(video), "n_frames": n, "fps": fps, "image_size": [W, H],
        "camera": {"K": K.tolist(), "source": cam_src},
        "face_mesh": str(face), "model": str(model) if model else "none",
        "prior": type(prior).__name__, "prior_kind": prior_kind, "detectors": str(detectors), "detector_method": det.method,
        "neutral_shape": "face mesh landmarks" if S0_ply is not None else "model",
        "model_S0_offset_mm": s0_offset,
        "expressions": list(expressions),
        "columns_note": "pose_T mm and pose_R axis-angle radians of the head->camera pose "
                        "(X_cam = R X_head + T); yaw/pitch/roll degrees (geometry.py); x/y "
                        "pixels; X/Y/Z camera-frame mm; p_ posterior; L_ scaled activation "
                        "(L / L_max of training); Lraw_ manifold coordinate; A_ activation estimate "
                        "(within-group posterior x L_, see facemanifold.manifold.groups)",
        "success_rate": float(ok.mean()) if n else 0.0,
        "lost_frames": int((~ok).sum()),
        "tracking_fps": n / elapsed if elapsed > 0 else None,
        "stage_ms_per_frame": {k: 1000 * v / max(n, 1) for k, v in tracker.timings.items()},
        "config": {k: v for k, v in vars(tracker.config).items()},
        "versions": {"facemanifold": __version__, "numpy": np.__version__,
                     "opencv": cv2.__version__, "python": platform.python_version()},
    }
    write_json(out / "track.json", summary)
    return summary


#: default cap on detector training frames (the demo's 864 fit; 800 at 640x480 need ~3 GB)
DETECTOR_TRAINING_FRAMES = 1000


def training_frames(render_dirs, max_frames: int = DETECTOR_TRAINING_FRAMES):
    """Frames of rendered folders with their ground truth, at most ``max_frames`` of them,
    evenly spaced over all folders' frames: (gray frames (h, w) uint8, landmarks_2d
    (F, n, 2), euler_deg (F, 3), visible (F, n), neutral shape (n, 3), stride, the mean
    spacing). Gray, because the detectors read gray only (800 frames at 640 x 480: 250 MB
    instead of 740)."""
    from facemanifold.io.groundtruth import load_groundtruth  # training data, not tracking
    from facemanifold.io.video import iter_video

    dirs = [Path(d) for d in render_dirs]
    if not dirs:
        raise InputError("train-detectors: no render folders given")
    if max_frames < 1:
        raise InputError(f"train-detectors: max_frames must be >= 1, got {max_frames}")
    gts = [load_groundtruth(d) for d in dirs]
    total = sum(g.n_frames for g in gts)
    keep = np.zeros(total, bool)
    keep[np.round(np.linspace(0, total - 1, min(total, max_frames))).astype(int)] = True
    frames, L, euler, vis = [], [], [], []
    S0 = None
    start = 0
    for d, gt in zip(dirs, gts):
        S0 = gt.neutral_shape if S0 is None else S0
        for f, img in enumerate(iter_video(d / "video.mp4", max_frames=gt.n_frames)):
            if not keep[start + f]:
                continue
            frames.append(to_gray(img))
            L.append(gt.landmarks_2d[f])
            euler.append(gt.euler_deg[f])
            vis.append(gt.visible[f])
        start += gt.n_frames
    stride = round(total / max(len(frames), 1), 2)
    return frames, np.array(L), np.array(euler), np.array(vis), np.asarray(S0, float), stride


def train_detectors_from_renders(render_dirs, out: str | os.PathLike, *, method: str = "linear",
                                 n_views: int = 3, max_frames: int = DETECTOR_TRAINING_FRAMES,
                                 patch_size: int = 15, train_radius: int = 6) -> dict:
    """Train landmark detectors on rendered folders (video.mp4 + groundtruth.json): the
    patch experts, the upper-lid regressor and the pose-bias correction (at the tracker's
    default search settings)."""
    frames, L, euler, vis, S0, stride = training_frames(render_dirs, max_frames)
    det = LandmarkDetectors(method=method, n_views=n_views, patch_size=patch_size,
                            train_radius=train_radius)
    t0 = time.perf_counter()
    det.fit(frames, L, euler, vis, neutral_shape=S0)
    det.save(out)
    return {"frames": len(frames), "stride": stride, "seconds": time.perf_counter() - t0,
            "out": str(out), "method": method, "n_views": n_views}
