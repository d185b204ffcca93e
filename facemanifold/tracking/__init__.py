"""The tracker (paper section 4, Algorithm 3): LK, landmark detectors, back-projection,
manifold inference and robust head pose, from video pixels alone."""
