"""The tracker (paper section 4, Algorithm 3): LK, landmark detectors, back-projection,
manifold inference and robust head pose, from video pixels alone.

Modules: ``optical_flow`` (pyramidal LK + forward-backward check), ``pose`` (eq. 10 by
robust Levenberg-Marquardt), ``backproject`` (rays onto the posed neutral mesh),
``detectors`` (per-landmark linear patch experts or Real AdaBoost), ``initialise``
(face box + detector-driven pose search), ``tracker`` (the Algorithm 3 loop; its prior is
any ``facemanifold.manifold.prior.Prior``), ``run`` (files in, files out), ``synthetic``
(a ray-cast textured face for tests and benchmarks).

A session::

    facemanifold render scenes/views.toml --out renders/views
    facemanifold train-detectors renders/train/* renders/views --out models/detectors.npz
    facemanifold track renders/test/video.mp4 --model models/model.npz \\
        --detectors models/detectors.npz --out runs/test      # camera.json + face.ply
    facemanifold evaluate tracking runs/test renders/test --out runs/test/eval
"""
