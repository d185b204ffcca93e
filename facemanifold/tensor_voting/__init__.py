"""N-D Tensor Voting: local dimension, tangent and normal spaces of sampled manifolds.

The inference engine of paper section 3 (Liao & Medioni, CVPR 2008), following the
N-D formulation of Mordohai & Medioni (JMLR 2010). Samples are encoded as ball
tensors, a *ball pass* gives every sample a tensor, eq. 3 splits it into components
(normal spaces of growing dimension weighted by eigen-gaps), and an *oriented pass*
lets every sample vote with those components. Points that are not samples receive
the oriented votes with a zero tensor (``TensorVoting.query``), which is what the
manifold traversal of Algorithms 1 and 2 calls at every step.

Conventions
-----------
Tensors are ``D x D`` (``D`` the ambient dimension), eigenvalues sorted
``lambda_1 >= ... >= lambda_D``, ``lambda_{D+1} := 0``. A structure of intrinsic
(tangent) dimension ``d`` has normal dimension ``D - d`` and eigen-gap
``lambda_{D-d} - lambda_{D-d+1}`` (eq. 3). The estimated dimension is the ``d`` in
``1 .. max_dim`` with the largest gap; the tangent basis is the eigenvectors of the
``d`` smallest eigenvalues. Tangent signs are arbitrary (a tangent ``h`` and ``-h``
are the same answer); callers that walk along a tangent align signs themselves.

Votes
-----
For a voter at ``x`` and a receiver at ``y``: ``v = y - x``, ``l = |v|``.

* Ball pass (unoriented voters): ``B(v) = exp(-l^2/sigma^2) (I - v v^T / l^2)``, so
  the ball-pass tensor is ``W I - sum_j w_j vhat_j vhat_j^T``, ``W = sum_j w_j``
  (self votes and coincident points are left out: they carry no orientation).
* Oriented pass: a voter's tensor is decomposed by eq. 3 into components
  ``g_t P_t``, ``P_t = I - H_t H_t^T`` the projector on the normal space of a
  ``t``-dimensional tangent space ``H_t`` (its ``t`` smallest eigenvectors),
  ``g_0 = lambda_D`` (the ball component) and ``g_t = lambda_{D-t} - lambda_{D-t+1}``.
  A voter casts its components ``t = 0 .. d_voter`` (its own ball-pass dimension
  estimate); the omitted higher-dimensional components, whose weights sum to
  ``lambda_1 - lambda_{D - d_voter}``, are by that estimate the less salient ones, and
  casting them would multiply the rank of every vote. Component ``t`` votes with
  ``v_n = P_t v``, ``sin(theta) = |v_n| / l``:

  - ``v_n = 0`` (receiver in the voter's tangent space): ``exp(-l^2/sigma^2) P_t``;
  - otherwise ``exp(-l^2/sigma^2) (P_t - nhat nhat^T) + DF c c^T`` with
    ``nhat = v_n/|v_n|``, ``that = (v - v_n)/|v - v_n|`` and the normal of the
    osculating circle ``c = cos(2 theta) nhat - sin(2 theta) that``.

* Decay. Flat part: ``exp(-l^2/sigma^2)`` (the ball decay, so the vote is continuous
  at ``theta = 0``). Curved part: ``DF = exp(-(s^2 + c kappa^2)/sigma^2)`` with arc
  length ``s = l theta / sin(theta)``, curvature ``kappa = 2 sin(theta)/l`` and
  ``c = curvature_penalty * sigma^4`` (which makes the decay scale-free:
  ``DF = exp(-s^2/sigma^2 - curvature_penalty (sigma kappa)^2)``); ``DF = 0`` for
  ``theta > 45`` degrees.
* Voter strength. Ball-pass tensors are divided by the median over samples of their
  largest eigenvalue, so a typical sample votes with unit strength and isolated
  samples (few, distant neighbours) vote weakly. Saliencies are therefore in units of
  "typical voters" and comparable between queries of one fitted model.

Scale
-----
``sigma`` is the one free parameter. Default rule: the median over samples of the
distance to the ``k``-th nearest other sample (``k = 8``). Voters are limited to the
``max_voters`` nearest samples within ``radius * sigma`` (``radius = 3``: farther
votes weigh less than ``exp(-9) ~ 1e-4``).

Fast high-dimensional path
--------------------------
Every vote is ``scalar * I`` plus a low-rank term living in the span of the offset
``v`` and the voter's tangent vectors, so the tensor accumulated at a receiver is
``T = a I + U S U^T`` with ``U`` of ``r = m (d_voter + 1)`` columns for ``m`` voters
(``S`` is block-diagonal and negative semi-definite: every eigenvalue of ``T`` is at
most ``a``). With the Gram matrix ``U^T U = L L^T`` (Cholesky), the nonzero
eigenvalues of ``U S U^T`` are those of the small ``r x r`` matrix ``L^T S L``; the
remaining ``D - r`` eigenvalues of ``T`` equal ``a``. When ``r >= D`` (low ambient
dimension) the ``D x D`` tensor is formed and decomposed directly. Per-voter
quantities (tangent rows, component weights) are precomputed in ``fit``; queries
find their voters by brute force (one matrix-vector product) up to a few thousand
samples and with a KD-tree beyond. The matrices are small: pin BLAS to one thread
(``OPENBLAS_NUM_THREADS=1``, set before numpy is imported; the library never sets
it) for the lowest latency on shared CPUs. ``fit`` and the exact solver's Gram
products are several times slower on a loaded machine without it; the fast
single-point query avoids BLAS calls large enough to be threaded, so it is not.

Fast single-point solver
------------------------
The traversal (Algorithms 1 and 2) asks for ``dim = 1`` at one point at a time:
only the two smallest eigenpairs of ``T`` matter (tangent and saliency). With
1-D voters the vote of voter ``j`` is ``(w0 + w1) I - W_j``, ``W_j`` positive
semi-definite of rank 2 in ``span(v_j, e_j)``: ``T = a I - R^T K R`` with ``R``
(2m, D) the gathered rows ``[v_j; e_j]`` and ``K`` block-diagonal (2 x 2 blocks
from the per-voter vote algebra, computed on length-``m`` arrays). ``solver="fast"``
(the default) finds the two largest eigenpairs of ``W = R^T K R`` by subspace
iteration applied through ``R`` (never forming a Gram or ``D x D`` matrix),
started from the nearest sample's oriented-pass tangent and the weighted sum of
the voters' unit normals. On a sampled manifold the spectrum of ``W`` is
``mu_1 ~ a``, ``mu_2 ~ a/2``, then a noise cluster ``~ a/40``, so each step divides
the subspace error by ~30 (median on a noisy curve in R^126: 5e-2, 1e-3, 4e-5
after 0, 1, 2 steps). Rayleigh-Ritz from step 2 on; it stops when the block
residual is below ``3e-4`` times the eigen-gap ``mu_1 - mu_2`` (the saliency):
the tangent is then within ~3e-4 rad (0.02 degrees) of the exact eigenvector and
the saliency within ~1e-7 (relative), and falls back to the exact solve if not
converged after ``_FAST_MAX_ITER`` steps. With few voters (``m <= 8``, sparse
manifolds: ``mu_3 / mu_2 ~ 0.5``, slow iteration) the ``2m x 2m`` Gram matrix of the
vote factors is decomposed instead (exact). ``solver="exact"`` keeps the LAPACK path.
The per-call cost is dominated by call overhead (a few microseconds per numpy
call): the products go through scipy's BLAS (``scipy.linalg.blas.dgemm``), whose
call overhead at these sizes is a third of numpy's ``matmul``, with a numpy
fallback; without scipy the query path is numpy-only (stock Blender; scipy is
imported lazily for ``fit``, the KD-tree, BLAS and the exact solver's LAPACK calls).

References
----------
Liao, W.-K. and Medioni, G., "3D Face Tracking and Expression Inference from a 2D
Sequence Using Manifold Learning", CVPR 2008, section 3 and eq. 3.
Mordohai, P. and Medioni, G., "Dimensionality Estimation, Manifold Learning and
Function Approximation using Tensor Voting", JMLR 11, 2010.

Layout
------
``_kernel`` (the ball pass and the vote algebra), ``_solvers`` (the exact and fast
eigen-solvers), ``_estimator`` (``TensorVoting``: fit and query), ``_backend`` (scipy's
BLAS/LAPACK, lazily). The public names are those below.
"""

from facemanifold.tensor_voting._estimator import (
    DEFAULT_MAX_DIM,
    DEFAULT_SIGMA_NEIGHBOR,
    TensorVoting,
    TensorVotingQuery,
    tensor_voting,
)

__all__ = ["DEFAULT_MAX_DIM", "DEFAULT_SIGMA_NEIGHBOR", "TensorVoting", "TensorVotingQuery",
           "tensor_voting"]
