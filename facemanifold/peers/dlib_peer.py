"""dlib: the HOG face detector, the iBUG-68 shape predictor and the 128-D face-recognition
network, all from the ``dlib-bin`` and ``face-recognition-models`` packages (the models
ship inside the wheel; nothing downloads)."""

from __future__ import annotations

import numpy as np

from facemanifold.errors import InputError
from facemanifold.peers._base import PeerBase, PeerResult, check_image, require

#: Length of dlib's face descriptor.
EMBEDDING_DIM = 128


class DlibPeer(PeerBase):
    """dlib's HOG + linear SVM frontal face detector and the iBUG-68 shape predictor (68
    points, iBUG order), with the 128-D face descriptor (:meth:`describe`).

    Parameters
    ----------
    upsample : times the image is doubled before detection (1: faces down to ~40 px wide,
        dlib's examples' default; 0 is about 4x faster and finds faces from ~80 px)
    threshold : HOG score threshold (dlib's default 0; lower finds more, with more false
        detections)
    """

    name = "dlib"
    ibug68 = tuple(range(68))

    def __init__(self, *, upsample: int = 1, threshold: float = 0.0):
        if int(upsample) != upsample or not 0 <= upsample <= 3:
            raise InputError(f"dlib upsample must be an integer in 0..3, got {upsample!r}")
        self.upsample = int(upsample)
        self.threshold = float(threshold)
        self._dlib = require("dlib", "dlib")
        models = require("face_recognition_models", "dlib")
        self._models = models
        self._detector = self._dlib.get_frontal_face_detector()
        self._predictor = self._dlib.shape_predictor(models.pose_predictor_model_location())
        self._encoder = None

    def detect_all(self, image_bgr: np.ndarray) -> list[PeerResult]:
        """Every face the detector finds, highest HOG score first."""
        rgb = np.ascontiguousarray(check_image(image_bgr, "dlib")[:, :, ::-1])
        rects, scores, _ = self._detector.run(rgb, self.upsample, self.threshold)
        out = []
        for rect, score in sorted(zip(rects, scores), key=lambda rs: -rs[1]):
            shape = self._predictor(rgb, rect)
            pts = np.array([[p.x, p.y] for p in shape.parts()], dtype=float)
            box = np.array([rect.left(), rect.top(), rect.right(), rect.bottom()], dtype=float)
            out.append(PeerResult(box=box, landmarks=pts, ibug68=np.arange(68), score=float(score)))
        return out

    def describe(self, image_bgr: np.ndarray, face: PeerResult) -> np.ndarray:
        """The 128-D face descriptor (dlib_face_recognition_resnet_model_v1) of ``face``, a
        result with all 68 points (this peer's). Euclidean distances below 0.6 mean the
        same person by dlib's convention."""
        if len(face.landmarks) != 68:
            raise InputError(f"dlib describe: needs the 68 iBUG points, got {len(face.landmarks)}")
        if self._encoder is None:
            self._encoder = self._dlib.face_recognition_model_v1(
                self._models.face_recognition_model_location())
        rgb = np.ascontiguousarray(check_image(image_bgr, "dlib")[:, :, ::-1])
        x0, y0, x1, y1 = (int(round(v)) for v in face.box)
        rect = self._dlib.rectangle(x0, y0, x1, y1)
        shape = self._dlib.full_object_detection(
            rect, [self._dlib.point(int(round(x)), int(round(y))) for x, y in face.landmarks])
        return np.array(self._encoder.compute_face_descriptor(rgb, shape), dtype=float)
