"""Synthetic expression manifolds with exact truth (no Blender).

Eight curved 1-D manifolds in R^126, one per expression id, made by rotating
groups of the 42 landmarks along arcs around pivots (a jaw, an eyelid about the
eyeball centre, brows about the skull, mouth corners about the nose base). The
angle of each group grows with the activation ``a`` in [0, 1] at its own rate
(``a**p``), so the curves are bent and not planar in R^126. ``synthetic_render``
writes a ``groundtruth.json`` render folder in the renderer's format, so the
training CLI and the evaluations can be exercised before (or without) Blender.

Head frame as in :mod:`facemanifold.landmarks`: x to the subject's left, y up,
z out of the face, mm.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from facemanifold.geometry import euler_to_rotation, intrinsics, rodrigues
from facemanifold.landmarks import EXPRESSIONS, IBUG68_INDICES, LANDMARK_NAMES, N_LANDMARKS

# Neutral face (42, 3), iBUG index -> (x, y, z) mm.
_NEUTRAL = {
    17: (-48, 18, 2), 18: (-38, 22, 8), 19: (-28, 24, 11), 20: (-18, 23, 13), 21: (-8, 20, 14),
    22: (8, 20, 14), 23: (18, 23, 13), 24: (28, 24, 11), 25: (38, 22, 8), 26: (48, 18, 2),
    28: (0, -10, 22), 29: (0, -20, 28), 30: (0, -32, 35),
    31: (-14, -38, 20), 32: (-7, -40, 24), 33: (0, -41, 26), 34: (7, -40, 24), 35: (14, -38, 20),
    36: (-44, 0, 8), 37: (-36, 4, 11), 38: (-27, 4, 11), 39: (-20, 0, 9), 40: (-27, -3, 11),
    41: (-36, -3, 11),
    42: (20, 0, 9), 43: (27, 4, 11), 44: (36, 4, 11), 45: (44, 0, 8), 46: (36, -3, 11),
    47: (27, -3, 11),
    48: (-25, -62, 12), 49: (-16, -57, 18), 50: (-6, -55, 21), 51: (0, -56, 22), 52: (6, -55, 21),
    53: (16, -57, 18), 54: (25, -62, 12), 55: (16, -67, 17), 56: (6, -69, 19), 57: (0, -69, 20),
    58: (-6, -69, 19), 59: (-16, -67, 17),
}


def _pos(*ibug: int) -> list[int]:
    return [IBUG68_INDICES.index(i) for i in ibug]


BROW_R, BROW_L = _pos(17, 18, 19, 20, 21), _pos(22, 23, 24, 25, 26)
BROW_R_IN, BROW_L_IN = _pos(19, 20, 21), _pos(22, 23, 24)
LID_R_UP, LID_L_UP = _pos(37, 38), _pos(43, 44)
LID_R_LO, LID_L_LO = _pos(40, 41), _pos(46, 47)
LIP_UP, LIP_LO = _pos(49, 50, 51, 52, 53), _pos(55, 56, 57, 58, 59)
CORNER_R, CORNER_L = _pos(48, 49, 59), _pos(54, 53, 55)
NOSTRILS = _pos(31, 32, 33, 34, 35)

X_AXIS, Z_AXIS = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
EYE_R, EYE_L = np.array([-32.0, 0, 0]), np.array([32.0, 0, 0])

# expression -> list of (landmark positions, pivot, axis, max angle deg, exponent p)
_RIGS: dict[str, list[tuple]] = {
    "surprise": [
        (BROW_R + BROW_L, (0, 0, -80), X_AXIS, -6.0, 1.0),
        (LIP_LO, (0, -20, -70), X_AXIS, 8.0, 1.6),
        (LID_R_UP, EYE_R, X_AXIS, -10.0, 0.7),
        (LID_L_UP, EYE_L, X_AXIS, -10.0, 0.7),
    ],
    "anger": [
        (BROW_R_IN, (-55, 20, 10), Z_AXIS, -9.0, 1.0),
        (BROW_L_IN, (55, 20, 10), Z_AXIS, 9.0, 1.0),
        (LIP_UP, (0, -40, -40), X_AXIS, 4.0, 1.8),
        (LIP_LO, (0, -80, -40), X_AXIS, -4.0, 1.8),
    ],
    "joy": [
        (CORNER_R, (0, -40, 0), Z_AXIS, -15.0, 1.0),
        (CORNER_L, (0, -40, 0), Z_AXIS, 15.0, 1.0),
        (LID_R_LO, EYE_R, X_AXIS, -12.0, 2.0),
        (LID_L_LO, EYE_L, X_AXIS, -12.0, 2.0),
    ],
    "disgust": [
        (LIP_UP + NOSTRILS, (0, -30, -40), X_AXIS, -7.0, 1.0),
        (BROW_R_IN, (-55, 20, 10), Z_AXIS, -5.0, 1.7),
        (BROW_L_IN, (55, 20, 10), Z_AXIS, 5.0, 1.7),
    ],
    "sadness": [
        (BROW_R_IN, (-55, 20, 10), Z_AXIS, 8.0, 1.0),
        (BROW_L_IN, (55, 20, 10), Z_AXIS, -8.0, 1.0),
        (CORNER_R, (0, -40, 0), Z_AXIS, 10.0, 1.5),
        (CORNER_L, (0, -40, 0), Z_AXIS, -10.0, 1.5),
    ],
    "eyes_close": [
        (LID_R_UP, EYE_R, X_AXIS, 35.0, 1.3),
        (LID_L_UP, EYE_L, X_AXIS, 35.0, 1.3),
        (LID_R_LO + LID_L_LO, (0, 0, 0), X_AXIS, -4.0, 2.0),
        (BROW_R + BROW_L, (0, 0, -80), X_AXIS, 2.5, 1.0),
    ],
    "blink_left": [
        (LID_L_UP, EYE_L, X_AXIS, 35.0, 1.0),
        (LID_L_LO, EYE_L, X_AXIS, -6.0, 2.0),
        (BROW_L, (0, 0, -80), X_AXIS, 1.5, 1.5),
    ],
    "blink_right": [
        (LID_R_UP, EYE_R, X_AXIS, 35.0, 1.0),
        (LID_R_LO, EYE_R, X_AXIS, -6.0, 2.0),
        (BROW_R, (0, 0, -80), X_AXIS, 1.5, 1.5),
    ],
}


def neutral_face() -> np.ndarray:
    """The synthetic neutral shape S0, (42, 3) head frame mm."""
    return np.array([_NEUTRAL[i] for i in IBUG68_INDICES], dtype=float)


def deformation(expression: str, a: np.ndarray | float) -> np.ndarray:
    """X = S - S0 for activation(s) ``a`` of one expression: (n,) -> (n, 126), scalar -> (126,)."""
    if expression not in _RIGS:
        raise KeyError(f"unknown expression {expression!r}; expected one of {EXPRESSIONS}")
    a_arr = np.atleast_1d(np.asarray(a, dtype=float))
    S0 = neutral_face()
    out = np.zeros((a_arr.size, N_LANDMARKS, 3))
    for k, ak in enumerate(a_arr):
        S = S0.copy()
        for idx, pivot, axis, max_deg, p in _RIGS[expression]:
            ang = np.deg2rad(max_deg) * np.clip(ak, 0.0, None) ** p
            R = rodrigues(np.asarray(axis) * ang)
            piv = np.asarray(pivot, dtype=float)
            S[idx] = (S0[idx] - piv) @ R.T + piv
        out[k] = S - S0
    out = out.reshape(a_arr.size, -1)
    return out[0] if np.ndim(a) == 0 else out


def activation_profile(n_frames: int, *, onset: float = 0.35, hold: float = 0.2,
                       apex: float = 1.0) -> np.ndarray:
    """Neutral -> apex -> neutral with smoothstep ramps (like ``scenes/train/*.toml``), (F,)."""
    t = np.linspace(0.0, 1.0, n_frames)
    up = np.clip(t / onset, 0, 1)
    down = np.clip((1.0 - t) / max(1.0 - onset - hold, 1e-9), 0, 1)
    s = np.minimum(up, down)
    return apex * (3 * s**2 - 2 * s**3)


def training_set(n_frames: int = 40, **profile) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """expression -> (X (n_frames, 126), activation (n_frames,)) for the eight expressions."""
    a = activation_profile(n_frames, **profile)
    return {e: (deformation(e, a), a) for e in EXPRESSIONS}


def synthetic_render(out_dir: str | os.PathLike, expression: str | dict[str, float], *,
                     n_frames: int = 40, seed: int = 0, onset: float = 0.35,
                     hold: float = 0.2, head_motion_deg: float = 5.0,
                     focal_px: float = 888.9, distance_mm: float = 650.0) -> Path:
    """Write ``out_dir/groundtruth.json`` for one noise-free sequence of ``expression``.

    ``expression`` is an id (neutral -> apex -> neutral) or a dict id -> apex activation
    for simultaneous expressions. The head moves rigidly (small yaw/pitch/roll sinusoids);
    the deformation in the head frame does not depend on it.
    """
    from facemanifold.io.groundtruth import Camera, GroundTruth, save_groundtruth

    rng = np.random.default_rng(seed)
    apexes = {expression: 1.0} if isinstance(expression, str) else dict(expression)
    prof = activation_profile(n_frames, onset=onset, hold=hold)
    acts = np.zeros((n_frames, len(EXPRESSIONS)))
    for e, ap in apexes.items():
        acts[:, EXPRESSIONS.index(e)] = ap * prof
    S0 = neutral_face()
    X = np.zeros((n_frames, 126))
    for e, ap in apexes.items():
        X += deformation(e, ap * prof)
    S = S0[None] + X.reshape(n_frames, N_LANDMARKS, 3)
    K = intrinsics(focal_px, 640, 480)
    phase = rng.uniform(0, 2 * np.pi, 3)
    t_idx = np.arange(n_frames)
    euler = head_motion_deg * np.sin(2 * np.pi * t_idx[:, None] / max(n_frames, 2) + phase)
    Rs = np.stack([euler_to_rotation(*e) for e in euler])
    ts = np.tile([0.0, 0.0, distance_mm], (n_frames, 1))
    cam = np.einsum("fij,fnj->fni", Rs, S) + ts[:, None]
    uv = cam @ K.T
    uv = uv[..., :2] / uv[..., 2:3]
    gt = GroundTruth(
        image_size=(640, 480), fps=25.0,
        camera=Camera(K=K, R=np.eye(3), t=np.zeros(3)),
        landmark_names=list(LANDMARK_NAMES), ibug68=list(IBUG68_INDICES),
        expressions=list(EXPRESSIONS), neutral_shape=S0, frame_index=t_idx,
        landmarks_2d=uv, landmarks_3d_camera=cam, landmarks_3d_head=S,
        visible=np.ones((n_frames, N_LANDMARKS), bool), head_R=Rs, head_t=ts,
        euler_deg=euler, activations=acts, extra={"synthetic": True},
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_groundtruth(out / "groundtruth.json", gt)
    return out
