"""facemanifold: 3D face tracking and expression inference with manifold learning.

The working version of Liao & Medioni, "3D Face Tracking and Expression Inference
from a 2D Sequence Using Manifold Learning" (CVPR 2008). This package is the core
library and never imports Blender; Blender code lives in ``scenes/`` and
``blender_addon/``.
"""

__version__ = "0.1.0"

from facemanifold.errors import FaceManifoldError, FileFormatError, InputError, NotFittedError

__all__ = [
    "__version__",
    "FaceManifoldError",
    "FileFormatError",
    "InputError",
    "NotFittedError",
]

# The Tensor Voting engine (paper section 3). Its functional twin stays in its module,
# ``facemanifold.tensor_voting.tensor_voting``, so the module name is not shadowed.
from facemanifold.tensor_voting import TensorVoting, TensorVotingQuery  # noqa: E402

__all__ += ["TensorVoting", "TensorVotingQuery"]
