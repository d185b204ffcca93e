"""Video files: read frames with OpenCV, write MPEG-4 atomically.

The renderer writes ``video.mp4`` with ``write_video``; the tracker reads it (or any
video OpenCV can decode) with ``read_video`` / ``iter_video``. Frames are BGR uint8
(H, W, 3), OpenCV's native order.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.atomic import atomic_temp_path


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float
    n_frames: int  # as decoded (not the container's estimate)


def _open(path: Path):
    import cv2

    if not path.exists():
        raise FileFormatError(f"video not found: {path}")
    if not path.is_file():
        raise FileFormatError(f"video: not a file: {path}")
    if path.stat().st_size == 0:
        raise FileFormatError(f"video is empty (0 bytes): {path}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise FileFormatError(f"video: OpenCV cannot open {path} (corrupt or unsupported codec)")
    return cap


def iter_video(path: str | os.PathLike, *, max_frames: int | None = None) -> Iterator[np.ndarray]:
    """Yield BGR uint8 frames (H, W, 3). Raises ``FileFormatError`` if none decode."""
    import cv2

    path = Path(path)
    cap = _open(path)
    n = 0
    try:
        while max_frames is None or n < max_frames:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            if frame.ndim == 2:
                frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
            n += 1
            yield frame
    finally:
        cap.release()
    if n == 0:
        raise FileFormatError(f"video: no frame could be decoded from {path} (corrupt or empty)")


def probe_video(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """Check that a video decodes: (its first frame, BGR uint8 (H, W, 3); its fps, 25 when the
    container records none). Raises ``FileFormatError``."""
    import cv2

    path = Path(path)
    cap = _open(path)
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    cap.release()
    first = next(iter_video(path, max_frames=1))
    return first, (fps if fps > 0 else 25.0)


def read_video(path: str | os.PathLike, *, max_frames: int | None = None) -> tuple[np.ndarray, VideoInfo]:
    """All frames as one array (F, H, W, 3) BGR uint8, plus ``VideoInfo``."""
    import cv2

    path = Path(path)
    cap = _open(path)
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    cap.release()
    frames = list(iter_video(path, max_frames=max_frames))
    arr = np.stack(frames)
    return arr, VideoInfo(path, arr.shape[2], arr.shape[1], fps, arr.shape[0])


def video_info(path: str | os.PathLike) -> VideoInfo:
    """Size, fps and the decoded frame count (decodes the whole file)."""
    import cv2

    path = Path(path)
    cap = _open(path)
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    cap.release()
    n = sum(1 for _ in iter_video(path))
    return VideoInfo(path, w, h, fps, n)


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray | str | os.PathLike],
                fps: float, *, fourcc: str = "mp4v") -> int:
    """Write BGR frames (arrays, or image file paths read with OpenCV) as MPEG-4, atomically.

    Returns the number of frames written. All frames must share one size.
    """
    import cv2

    if not fps > 0:
        raise InputError(f"write_video: fps must be > 0, got {fps}")
    n = 0
    with atomic_temp_path(path) as tmp:
        writer = None
        try:
            for item in frames:
                img = item
                if not isinstance(item, np.ndarray):
                    img = cv2.imread(str(item), cv2.IMREAD_COLOR)
                    if img is None:
                        raise FileFormatError(f"write_video: cannot read frame image {item}")
                if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                    raise InputError(f"write_video: frames must be (H, W, 3) uint8, got "
                                     f"{img.shape} {img.dtype}")
                if writer is None:
                    size = (img.shape[1], img.shape[0])
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*fourcc), float(fps), size)
                    if not writer.isOpened():
                        raise FileFormatError(f"write_video: OpenCV cannot open a {fourcc} writer")
                elif (img.shape[1], img.shape[0]) != size:
                    raise InputError(f"write_video: frame {n} is {img.shape[1]}x{img.shape[0]}, "
                                     f"expected {size[0]}x{size[1]}")
                writer.write(img)
                n += 1
        finally:
            if writer is not None:
                writer.release()
        if n == 0:
            raise InputError("write_video: no frames")
    return n
