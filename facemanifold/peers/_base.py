"""The peer interface: one result type, the protocol every runner follows, the missing-extra
error and the helpers the runners share (lazy imports, quiet native start-up)."""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from facemanifold.errors import FaceManifoldError, InputError

#: The install command a missing peer names.
INSTALL_HINT = "pip install 'facemanifold[peers]'"


class MissingPeerError(FaceManifoldError, ImportError):
    """A peer tracker's package is not installed (the ``peers`` extra)."""


@dataclass(frozen=True)
class PeerResult:
    """One face as a peer tracker reports it, in OpenCV pixels (centre of the top-left
    pixel = (0, 0)).

    box : (4,) float, ``x0, y0, x1, y1`` of the face (the detector's box; FaceMesh: the
        extent of its mesh)
    landmarks : (n, 2) float, the points the peer has for iBUG-68 points
    ibug68 : (n,) int, the iBUG-68 index (0-based) of each row of ``landmarks``
    score : the detector's confidence (dlib: HOG score), None where the peer gives none
    points : the peer's own points where they are more than ``landmarks`` (FaceMesh:
        (478, 2) px), else None
    """

    box: np.ndarray
    landmarks: np.ndarray
    ibug68: np.ndarray
    score: float | None = None
    points: np.ndarray | None = None

    def ibug68_points(self) -> np.ndarray:
        """(68, 2) float: the landmarks in iBUG-68 order, NaN where the peer has none."""
        out = np.full((68, 2), np.nan)
        out[np.asarray(self.ibug68, dtype=int)] = self.landmarks
        return out

    def contains(self, xy) -> bool:
        """Whether pixel ``xy`` (2,) lies in the box."""
        x, y = float(xy[0]), float(xy[1])
        x0, y0, x1, y1 = (float(v) for v in self.box)
        return x0 <= x <= x1 and y0 <= y <= y1


@runtime_checkable
class Peer(Protocol):
    """A face tracker run by the toolkit: ``detect_all`` finds every face in one BGR frame,
    ``detect`` the most prominent one (None when no face)."""

    name: str
    #: the iBUG-68 indices (0-based) its landmarks stand for, in its landmark order
    ibug68: tuple[int, ...]

    def detect_all(self, image_bgr: np.ndarray) -> list[PeerResult]: ...

    def detect(self, image_bgr: np.ndarray) -> PeerResult | None: ...

    def close(self) -> None: ...


class PeerBase:
    """Shared behaviour: ``detect`` is the first of ``detect_all``; a context manager that
    closes the peer."""

    name = "peer"
    ibug68: tuple[int, ...] = ()

    def detect_all(self, image_bgr: np.ndarray) -> list[PeerResult]:  # pragma: no cover
        raise NotImplementedError

    def detect(self, image_bgr: np.ndarray) -> PeerResult | None:
        faces = self.detect_all(image_bgr)
        return faces[0] if faces else None

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_image(image_bgr: np.ndarray, who: str) -> np.ndarray:
    """A BGR uint8 (H, W, 3) frame, contiguous. Raises InputError."""
    img = np.asarray(image_bgr)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or min(img.shape[:2]) < 1:
        raise InputError(f"{who}: image must be BGR uint8 (H, W, 3), got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img)


def require(module: str, peer: str):
    """Import ``module`` for ``peer``; a missing package raises MissingPeerError with the
    install hint."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pkg_resources / protobuf deprecation notices
        try:
            return importlib.import_module(module)
        except ImportError as exc:
            raise MissingPeerError(f"the {peer} peer needs the '{module.split('.')[0]}' "
                                   f"package ({exc}); install it with: {INSTALL_HINT}") from None


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Send file descriptor 2 to a temporary file while native libraries start (TensorFlow
    Lite and absl log there); what they wrote is replayed to stderr if the block raises."""
    try:
        sys.stderr.flush()
    except (AttributeError, OSError, ValueError):
        pass
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        failed = False
        try:
            yield
        except BaseException:
            failed = True
            raise
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if failed:
                tmp.seek(0)
                text = tmp.read().decode("utf-8", "replace")
                if text:
                    print(text, end="", file=sys.stderr)
