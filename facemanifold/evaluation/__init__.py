"""Evaluations of the expression-manifold model and the tracker (paper section 5), one
module each; each has a library function that writes CSV + JSON + PNG into a folder:

- ``dimensionality``: Table 1, the share of training samples voted 1-D;
- ``denoise``: Figure 7, Tensor Voting against naive and shrinkage PCA;
- ``recognition``: expression and activation level from true held-out shapes;
- ``tracking``: any tracker's output against the renderer's ground truth (Figures 8-10);
- ``benchmark``: our tracker, dlib and MediaPipe on the same frames, one core;
- ``synthesis``: Algorithm 1 sweeps (Figure 11);
- ``figure4``: Tensor Voting on a noisy 2-D curve (Figure 4).

Their targets are rows of ``facemanifold.targets``; their command lines are in
``facemanifold.cli.evaluate`` (and ``cli.benchmark``, ``cli.synthesize``, ``cli.figure4``).
"""
