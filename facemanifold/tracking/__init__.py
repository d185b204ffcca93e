"""The tracker (paper section 4, Algorithm 3): LK, landmark detectors, back-projection,
manifold inference and robust head pose, from video pixels alone.

Public API (files in, files out; imported on first use, so that importing this package
stays cheap)::

    track_video(video, out, detectors=..., model=...)   # -> track.csv, track.json, overlay.mp4
    train_detectors(render_dirs, out)                   # -> detectors.npz
    load_prior(model, kind)                             # -> (prior, model neutral shape)

Modules: ``video`` (``track_video``), ``training`` (``train_detectors``,
``training_frames``), ``priors`` (``load_prior``), ``optical_flow`` (pyramidal LK +
forward-backward check), ``pose`` (eq. 10 by robust Levenberg-Marquardt), ``backproject``
(rays onto the posed neutral mesh), ``detectors`` (per-landmark linear patch experts or
Real AdaBoost), ``initialise`` (face box + detector-driven pose search), ``tracker`` (the
Algorithm 3 loop; its prior is any ``facemanifold.manifold.prior.Prior``). File formats
live in ``facemanifold.io`` (``camera``, ``face_mesh``, ``track``, ``video``); a synthetic
textured face for tests and benchmarks in ``facemanifold.testing.video``.

A session::

    facemanifold render scenes/views.toml --out renders/views
    facemanifold train-detectors renders/train/* renders/views --out models/detectors.npz
    facemanifold track renders/test/video.mp4 --model models/model.npz \\
        --detectors models/detectors.npz --out runs/test      # camera.json + face.ply
    facemanifold evaluate tracking runs/test renders/test --out runs/test/eval
"""

from __future__ import annotations

import importlib

#: shape priors ``track_video`` / ``load_prior`` accept: the model's Tensor Voting
#: manifolds, shrinkage PCA (eq. 13) of the model's training samples, one PCA subspace per
#: expression (both sized by validation on those samples), or none
PRIORS = ("tv", "spca", "pca_per_expression", "none")
#: default cap on detector training frames (evenly spaced over all render folders)
DETECTOR_TRAINING_FRAMES = 1000

_API = {
    "track_video": "facemanifold.tracking.video",
    "train_detectors": "facemanifold.tracking.training",
    "training_frames": "facemanifold.tracking.training",
    "load_prior": "facemanifold.tracking.priors",
}
__all__ = ["DETECTOR_TRAINING_FRAMES", "PRIORS", *_API]


def __getattr__(name: str):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
