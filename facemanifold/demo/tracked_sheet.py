"""The demo's tracked-frames contact sheet: reads the test render and the track, draws
with :func:`facemanifold.viz.tracked_sheet.tracked_contact_sheet`, writes the PNG."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from facemanifold.io.atomic import atomic_temp_path


def write_tracked_sheet(render_dir: str | os.PathLike, track_dir: str | os.PathLike,
                        path: str | os.PathLike, *, n: int = 12, columns: int = 4) -> dict:
    """``n`` tracked test frames, evenly spaced, as a PNG at ``path``; returns the frames
    shown and the mean 2-D error over the tracked ones."""
    import cv2

    from facemanifold.geometry import rodrigues
    from facemanifold.io.camera import read_camera
    from facemanifold.io.groundtruth import load_groundtruth
    from facemanifold.io.track import read_track
    from facemanifold.io.video import iter_video
    from facemanifold.viz.contact_sheet import pick_frames
    from facemanifold.viz.tracked_sheet import tracked_contact_sheet

    render_dir, track_dir = Path(render_dir), Path(track_dir)
    tr = read_track(track_dir)
    success, uv, rvec, X = tr.success, tr.landmarks_2d, tr.rvec, tr.landmarks_3d_camera
    gt = load_groundtruth(render_dir)
    K = read_camera(render_dir / "camera.json").K
    n_frames = min(len(success), gt.n_frames)
    picks = sorted(set(pick_frames(n_frames, n)))
    shown = [(f, img) for f, img in enumerate(iter_video(render_dir / "video.mp4",
                                                         max_frames=n_frames)) if f in picks]
    frames = [f for f, _ in shown]
    R = np.stack([rodrigues(rvec[f]) if success[f] else np.full((3, 3), np.nan) for f in frames])
    sheet, errs = tracked_contact_sheet([img for _, img in shown], frames, uv[frames],
                                        gt.landmarks_2d[frames], success[frames], R, X[frames],
                                        K, columns=columns)
    with atomic_temp_path(path) as tmp:
        if not cv2.imwrite(str(tmp), sheet):
            raise OSError(f"cannot write {path}")
    return {"frames": picks, "mean_px_on_sheet": float(np.mean(errs)) if errs else None}
