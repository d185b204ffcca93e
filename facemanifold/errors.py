"""Exception types users can catch. Every message names the offending input."""


class FaceManifoldError(Exception):
    """Base class for all errors raised deliberately by facemanifold."""


class InputError(FaceManifoldError, ValueError):
    """Bad user input: wrong shape, NaN, out-of-range parameter, bad spec field."""


class FileFormatError(FaceManifoldError, ValueError):
    """A file is missing, unreadable, truncated, foreign or of the wrong version."""


class NotFittedError(FaceManifoldError, RuntimeError):
    """An estimator was used before ``fit``."""
