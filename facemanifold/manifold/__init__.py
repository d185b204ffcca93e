"""The expression-manifold layer: eight 1-D Tensor Voting manifolds, their mixture
(paper eq. 8-9, 11), the additive mode, the PCA baselines and the model file."""

from facemanifold.manifold.expression_manifold import Curve, ExpressionManifold

__all__ = ["Curve", "ExpressionManifold"]
