"""Old names of the tracking flows, for ``facemanifold/demo.py`` and ``facemanifold/report.py``
until they call the new ones (``facemanifold.tracking.track_video`` / ``train_detectors``,
``facemanifold.io.camera``). Delete this module then."""

from __future__ import annotations

from facemanifold.io.camera import read_camera, write_camera
from facemanifold.tracking.training import train_detectors as train_detectors_from_renders
from facemanifold.tracking.video import track_video as track_file

__all__ = ["load_camera", "track_file", "train_detectors_from_renders", "write_camera"]


def load_camera(path):
    """(K, image_size) of ``camera.json`` (facemanifold.io.camera.read_camera)."""
    cam = read_camera(path)
    return cam.K, cam.image_size
