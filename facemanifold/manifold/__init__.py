"""The expression-manifold layer: eight 1-D Tensor Voting manifolds, their mixture
(paper eq. 8-9, 11), the grouped inference, the PCA baselines, the prior protocol the
tracker uses and the model file.

Library::

    from facemanifold.manifold import ExpressionModel
    model = ExpressionModel().fit({expr: X_expr (n, 126), ...}, S0=S0)   # or .load(path)
    inf = model.infer(X_tilde)          # Inference: X_hat, posterior, L, L_scaled, activation
    X = model.synthesize("blink_left", 0.5, scaled=True)                 # Algorithm 1
    model.save("model.npz")

Command line (render folders from ``facemanifold render SPEC --out DIR --gt-only``)::

    facemanifold train train/* --out model.npz                  # prints Table 1
    facemanifold evaluate dimensionality model.npz --out eval/dim
    python -m facemanifold.demo.scenes heldout_specs/           # re-timed specs
    facemanifold evaluate denoise model.npz heldout/* --out eval/denoise      # Figure 7
    facemanifold evaluate recognition model.npz heldout/* --out eval/recognition
    facemanifold synthesize model.npz --expression blink_left --frames 20 --out synth
"""

from facemanifold.manifold.expression_manifold import Curve, ExpressionManifold
from facemanifold.manifold.groups import GroupedPrior
from facemanifold.manifold.model import ExpressionModel, FrontalProjection, ManifoldProjections
from facemanifold.manifold.prior import BatchInference, Inference, NoPrior, Prior, SubspacePrior

__all__ = ["BatchInference", "Curve", "ExpressionManifold", "ExpressionModel", "FrontalProjection",
           "GroupedPrior", "Inference", "ManifoldProjections", "NoPrior", "Prior", "SubspacePrior"]
