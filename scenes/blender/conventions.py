"""Blender <-> OpenCV / facemanifold conversions, in one place (numpy only; no bpy import).

Frames used by the render job:
- Blender world: metres, Z up. The world frame of groundtruth.json is this frame
  scaled to millimetres.
- Blender camera: looks down its local -Z with +Y up. OpenCV camera: looks down +Z
  with +Y down, x right. ``F = diag(1, -1, -1)`` maps one to the other.
- Head frame (facemanifold, mm): x subject's left, y up, z out of the face. The face
  root's local axes (Blender style, metres): X subject's left, Y back of the head, Z up.
"""

from __future__ import annotations

import numpy as np

#: Blender camera axes -> OpenCV camera axes (flip y and z).
F_CV = np.diag([1.0, -1.0, -1.0])
#: Face root local axes (metres) -> head frame axes: x_h = X, y_h = Z, z_h = -Y (scale 1000 apart).
B_HEAD_FROM_ROOT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
M_PER_MM = 1e-3  # Blender scenes are in metres, facemanifold in millimetres


def camera_extrinsics(cam_matrix_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blender camera ``matrix_world`` (4, 4) -> OpenCV world->camera (R (3, 3), t (3,) mm)."""
    Mw = np.asarray(cam_matrix_world, dtype=float)
    R_bl = Mw[:3, :3].T  # world -> Blender camera axes (camera matrices carry no scale)
    R = F_CV @ R_bl  # flip to OpenCV axes
    t = F_CV @ (-R_bl @ Mw[:3, 3]) / M_PER_MM  # camera centre to the origin, in mm
    return R, t


def camera_matrix_world(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse of ``camera_extrinsics``: OpenCV world->camera (mm) -> Blender ``matrix_world``."""
    R_bl = F_CV @ np.asarray(R, dtype=float)  # F is its own inverse
    M = np.eye(4)
    M[:3, :3] = R_bl.T  # camera axes expressed in the world
    M[:3, 3] = -R_bl.T @ (F_CV @ np.asarray(t, dtype=float)) * M_PER_MM  # camera centre, metres
    return M


def camera_intrinsics(lens_mm: float, sensor_width_mm: float, sensor_height_mm: float,
                      sensor_fit: str, width: int, height: int, shift_x: float = 0.0,
                      shift_y: float = 0.0) -> np.ndarray:
    """Blender camera data -> OpenCV K (3, 3), pixel centres at integers (notes/blender-headless)."""
    fit = sensor_fit
    if fit == "AUTO":  # AUTO fits the larger image side
        fit = "HORIZONTAL" if width >= height else "VERTICAL"
    viewfac = width if fit == "HORIZONTAL" else height
    sensor = sensor_width_mm if fit == "HORIZONTAL" or sensor_fit == "AUTO" else sensor_height_mm
    f = lens_mm / sensor * viewfac  # square pixels
    cx = width / 2.0 - shift_x * viewfac - 0.5  # -0.5: OpenCV puts the top-left pixel centre at 0
    cy = height / 2.0 + shift_y * viewfac - 0.5  # Blender shift_y is up, OpenCV v is down
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def root_matrix_world(R_head: np.ndarray, t_head: np.ndarray, R_cam: np.ndarray,
                      t_cam: np.ndarray) -> np.ndarray:
    """Face root ``matrix_world`` (4, 4, metres) placing the head at pose (R_head, t_head).

    ``X_cam = R_head X_head + t_head`` and ``X_cam = R_cam X_world + t_cam`` (mm) give
    ``X_world = R_cam^T (R_head B p_root_mm + t_head - t_cam)``.
    """
    Rc = np.asarray(R_cam, dtype=float)
    M = np.eye(4)
    M[:3, :3] = Rc.T @ np.asarray(R_head, dtype=float) @ B_HEAD_FROM_ROOT  # root axes in the world
    M[:3, 3] = Rc.T @ (np.asarray(t_head, dtype=float) - np.asarray(t_cam, dtype=float)) * M_PER_MM
    return M


def camera_to_world_m(X_cam_mm: np.ndarray, R_cam: np.ndarray, t_cam: np.ndarray) -> np.ndarray:
    """(n, 3) OpenCV camera mm -> (n, 3) Blender world metres."""
    return (np.asarray(X_cam_mm) - np.asarray(t_cam)) @ np.asarray(R_cam) * M_PER_MM


def world_m_to_camera(X_world_m: np.ndarray, R_cam: np.ndarray, t_cam: np.ndarray) -> np.ndarray:
    """(n, 3) Blender world metres -> (n, 3) OpenCV camera mm."""
    return (np.asarray(X_world_m) / M_PER_MM) @ np.asarray(R_cam).T + np.asarray(t_cam)


def head_mm_to_root_local_m(X_head_mm: np.ndarray) -> np.ndarray:
    """(n, 3) head frame mm -> face root local metres (X = x_h, Y = -z_h, Z = y_h)."""
    return np.asarray(X_head_mm, dtype=float) @ B_HEAD_FROM_ROOT * M_PER_MM


def root_local_m_to_head_mm(X_local_m: np.ndarray) -> np.ndarray:
    """(n, 3) face root local metres -> head frame mm."""
    return np.asarray(X_local_m, dtype=float) @ B_HEAD_FROM_ROOT.T / M_PER_MM


def look_at_rotation(position: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(3, 3) world rotation of a Blender light/camera at ``position`` whose -Z looks at ``target``."""
    fwd = np.asarray(target, dtype=float) - np.asarray(position, dtype=float)
    fwd /= np.linalg.norm(fwd)
    z = -fwd  # Blender lights and cameras emit / look along local -Z
    x = np.cross(np.asarray(up, dtype=float), z)
    if np.linalg.norm(x) < 1e-9:  # looking straight along up: any perpendicular will do
        x = np.cross((0.0, 1.0, 0.0), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])
