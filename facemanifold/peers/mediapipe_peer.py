"""MediaPipe FaceMesh (``mediapipe==0.10.14``, the last wheel that ships its TFLite models
and the ``solutions`` API): 468 points, 478 with the refined irises, of which the
iBUG-68 points in :data:`facemanifold.peers.mapping.IBUG68_SUBSET` are reported."""

from __future__ import annotations

import contextlib
import time
import warnings

import numpy as np

from facemanifold.errors import InputError
from facemanifold.peers._base import PeerBase, PeerResult, check_image, quiet_native_stderr, require
from facemanifold.peers.mapping import IBUG68_SUBSET, facemesh_to_ibug68

_START_GRACE_S = 0.25


class MediaPipePeer(PeerBase):
    """FaceMesh through ``mediapipe.solutions.face_mesh``.

    Parameters
    ----------
    static_image : every frame on its own (face detection each time); False is FaceMesh's
        video mode, where a frame's landmarks seed the next one's search
    max_faces : faces reported per frame at most
    refine : the attention mesh (478 points: refined eyes, lips and irises)
    min_detection_confidence, min_tracking_confidence : FaceMesh's own thresholds

    Pixels: FaceMesh's normalised coordinates put the image's corner at 0 and its far
    edge at 1, so ``px = x * W - 0.5`` (OpenCV's pixel centres).
    """

    name = "mediapipe"
    ibug68 = IBUG68_SUBSET

    def __init__(self, *, static_image: bool = True, max_faces: int = 4, refine: bool = True,
                 min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5):
        if int(max_faces) != max_faces or max_faces < 1:
            raise InputError(f"mediapipe max_faces must be an integer >= 1, got {max_faces!r}")
        for what, v in (("min_detection_confidence", min_detection_confidence),
                        ("min_tracking_confidence", min_tracking_confidence)):
            if not 0.0 <= v <= 1.0:
                raise InputError(f"mediapipe {what} must be in [0, 1], got {v!r}")
        with quiet_native_stderr():
            face_mesh = require("mediapipe.python.solutions.face_mesh", "mediapipe")
            self._mesh = face_mesh.FaceMesh(
                static_image_mode=bool(static_image), max_num_faces=int(max_faces),
                refine_landmarks=bool(refine), min_detection_confidence=float(min_detection_confidence),
                min_tracking_confidence=float(min_tracking_confidence))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                # the graph opens its models on worker threads, which log as they do;
                # one blank frame waits for them
                self._mesh.process(np.zeros((64, 64, 3), np.uint8))
        self.static_image = bool(static_image)
        self._started = False

    def detect_all(self, image_bgr: np.ndarray) -> list[PeerResult]:
        """Every face FaceMesh reports, largest first."""
        img = check_image(image_bgr, "mediapipe")
        H, W = img.shape[:2]
        rgb = np.ascontiguousarray(img[:, :, ::-1])
        quiet = contextlib.nullcontext() if self._started else quiet_native_stderr()
        with quiet, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # protobuf's GetPrototype() deprecation notice
            res = self._mesh.process(rgb)
            if res.multi_face_landmarks and not self._started:
                # the graph's worker threads log their first landmark inference (TFLite,
                # absl), sometimes just after process() returns
                time.sleep(_START_GRACE_S)
                self._started = True
        out = []
        for face in res.multi_face_landmarks or ():
            pts = np.array([[p.x * W - 0.5, p.y * H - 0.5] for p in face.landmark], dtype=float)
            lm, idx = facemesh_to_ibug68(pts)
            box = np.concatenate([pts.min(axis=0), pts.max(axis=0)])
            out.append(PeerResult(box=box, landmarks=lm, ibug68=idx, score=None, points=pts))
        out.sort(key=lambda r: -(r.box[2] - r.box[0]) * (r.box[3] - r.box[1]))
        return out

    def close(self) -> None:
        mesh, self._mesh = getattr(self, "_mesh", None), None
        if mesh is not None:
            mesh.close()
