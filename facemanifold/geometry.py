"""Rigid geometry and the pinhole camera: the project's conventions in one place.

Frames
------
- Head frame (mm): ``x`` to the subject's left, ``y`` up, ``z`` out of the face.
- Camera frame: OpenCV, ``x`` right, ``y`` down, ``z`` forward (viewing direction).
- Pixels: OpenCV, origin at the centre of the top-left pixel.

Head pose ``(R, t)`` maps head to camera: ``X_cam = R @ X_head + t`` (mm).

Euler angles ``[yaw, pitch, roll]`` in degrees are relative to the frontal pose
``R_FRONTAL`` (the face looking straight at the camera)::

    R = R_FRONTAL @ Ry(yaw) @ Rx(pitch) @ Rz(roll)

with rotations about the head's own axes: yaw about ``y`` (up; positive turns
the face towards the subject's left, i.e. image right), pitch about ``x``
(positive tilts the face down), roll about ``z`` (the nose axis).
"""

from __future__ import annotations

import numpy as np

from facemanifold.errors import InputError

#: Head axes expressed in camera axes for a frontal face: head x -> camera x
#: (subject's left appears on image right), head y (up) -> camera -y, head z -> camera -z.
R_FRONTAL = np.diag([1.0, -1.0, -1.0])


def rot_x(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Head-to-camera rotation (3, 3) from [yaw, pitch, roll] degrees (module docstring)."""
    return R_FRONTAL @ rot_y(yaw) @ rot_x(pitch) @ rot_z(roll)


def rotation_to_euler(R: np.ndarray) -> np.ndarray:
    """Inverse of ``euler_to_rotation``: (3, 3) -> [yaw, pitch, roll] degrees.

    Unique for |pitch| < 90 degrees.
    """
    R = _check_rotation(R)
    M = R_FRONTAL.T @ R  # = Ry(yaw) Rx(pitch) Rz(roll)
    pitch = np.arcsin(np.clip(-M[1, 2], -1.0, 1.0))
    yaw = np.arctan2(M[0, 2], M[2, 2])
    roll = np.arctan2(M[1, 0], M[1, 1])
    return np.rad2deg(np.array([yaw, pitch, roll]))


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) radians -> rotation (3, 3)."""
    rvec = np.asarray(rvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(rvec))
    if theta < 1e-12:
        return np.eye(3)
    k = rvec / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * (Kx @ Kx)


def rotation_to_rodrigues(R: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) -> axis-angle (3,) radians (inverse of ``rodrigues``)."""
    R = _check_rotation(R)
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos_t)
    if theta < 1e-8:
        return np.zeros(3)
    if np.pi - theta < 1e-6:  # near 180 degrees: axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        i = int(np.argmax(axis))
        axis = B[:, i] / np.sqrt(B[i, i])
        return axis * theta
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * (theta / (2.0 * np.sin(theta)))


# OpenFace's head-pose angles (its ``pose_Rx, pose_Ry, pose_Rz``): Euler angles of its face
# model -> camera rotation, R = Rx Ry Rz (``Utilities::Euler2RotationMatrix``); the model's
# axes at zero rotation are the camera's, so our head frame is R_FRONTAL in the model frame.
def openface_rotation(euler_rad) -> np.ndarray:
    """OpenFace's Euler angles (..., 3) ``pose_Rx, pose_Ry, pose_Rz`` (radians) -> its
    model -> camera rotation (..., 3, 3) = Rx Ry Rz."""
    e = np.asarray(euler_rad, dtype=float)
    s1, s2, s3 = np.sin(e[..., 0]), np.sin(e[..., 1]), np.sin(e[..., 2])
    c1, c2, c3 = np.cos(e[..., 0]), np.cos(e[..., 1]), np.cos(e[..., 2])
    return np.stack([
        np.stack([c2 * c3, -c2 * s3, s2], -1),
        np.stack([c1 * s3 + c3 * s1 * s2, c1 * c3 - s1 * s2 * s3, -c2 * s1], -1),
        np.stack([s1 * s3 - c1 * c3 * s2, c3 * s1 + c1 * s2 * s3, c1 * c2], -1),
    ], -2)


def openface_euler(R) -> np.ndarray:
    """Inverse of :func:`openface_rotation`: (3, 3) -> ``pose_Rx, pose_Ry, pose_Rz``
    radians (unique for |pose_Ry| < 90 degrees)."""
    R = np.asarray(R, dtype=float)
    ry = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    rx = np.arctan2(-R[1, 2], R[2, 2])
    rz = np.arctan2(-R[0, 1], R[0, 0])
    return np.array([rx, ry, rz])


def head_rotation(euler_rad) -> np.ndarray:
    """OpenFace's ``pose_R*`` (..., 3) -> facemanifold's head -> camera rotation (..., 3, 3)."""
    return openface_rotation(euler_rad) @ R_FRONTAL


def openface_euler_of_head(R_head) -> np.ndarray:
    """facemanifold's head -> camera rotation (3, 3) -> OpenFace's ``pose_R*`` (3,) radians."""
    return openface_euler(np.asarray(R_head, dtype=float) @ R_FRONTAL.T)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle (degrees) between two rotations."""
    cos_t = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1.0) / 2.0
    return float(np.rad2deg(np.arccos(np.clip(cos_t, -1.0, 1.0))))


def intrinsics(focal_px: float, width: int, height: int, cx: float | None = None,
               cy: float | None = None) -> np.ndarray:
    """Pinhole K (3, 3); the principal point defaults to the image centre in OpenCV pixels."""
    cx = (width / 2.0 - 0.5) if cx is None else cx
    cy = (height / 2.0 - 0.5) if cy is None else cy
    return np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]])


def transform(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(n, 3) -> (n, 3): ``R @ p + t`` for each point."""
    points = check_points(points, 3)
    return points @ np.asarray(R).T + np.asarray(t).reshape(1, 3)


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (n, 3) mm -> pixels (n, 2). Points must be in front (z > 0)."""
    points_cam = check_points(points_cam, 3)
    z = points_cam[:, 2:3]
    if np.any(z <= 0):
        raise InputError("project: points behind the camera (z <= 0)")
    uvw = points_cam @ np.asarray(K).T
    return uvw[:, :2] / uvw[:, 2:3]


def project_head(points_head: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Head-frame points (n, 3) -> pixels (n, 2) under pose (R, t) (paper's F(P; theta), eq. 10)."""
    return project(transform(points_head, R, t), K)


def backproject_rays(pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (n, 2) -> unit ray directions (n, 3) in the camera frame: the inverse of
    ``project`` up to depth (``project(s * rays, K) == pixels`` for any s > 0).

    ``K`` is a pinhole intrinsics matrix (upper triangular, ``K[2] = [0, 0, 1]``), so
    ``K^-1 [u, v, 1]`` is solved in closed form.
    """
    pixels = check_points(pixels, 2, "pixels")
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or K[0, 0] == 0 or K[1, 1] == 0 or np.any(K[[1, 2, 2], [0, 0, 1]]) \
            or K[2, 2] != 1:
        raise InputError(f"K must be a (3, 3) pinhole intrinsics matrix, got {K.tolist()}")
    yc = (pixels[:, 1] - K[1, 2]) / K[1, 1]
    xc = (pixels[:, 0] - K[0, 2] - K[0, 1] * yc) / K[0, 0]
    rays = np.column_stack([xc, yc, np.ones(len(pixels))])
    rays /= np.sqrt(np.sum(rays**2, axis=1, keepdims=True))
    return rays


def check_points(points: np.ndarray, dim: int, name: str = "points") -> np.ndarray:
    """Validate an (n, dim) finite float array and return it as float64."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InputError(f"{name}: expected shape (n, {dim}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains NaN or inf")
    return arr


def _check_rotation(R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"expected a finite (3, 3) rotation, got shape {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise InputError("matrix is not a rotation (R^T R != I or det < 0)")
    return R


def silhouette_point(candidates_cam: np.ndarray, anchor_cam: np.ndarray,
                     outward_cam: np.ndarray, K: np.ndarray) -> int:
    """The row of ``candidates_cam`` (m, 3) camera mm, points of one cross-section of a
    surface, that projects furthest along the image direction of ``outward_cam`` (3,) from
    ``anchor_cam`` (3,): the section's silhouette point in that direction. This is how a
    face-outline landmark (iBUG 0-16) is found in each view ("landmark marching", Zhu et al.
    2016): the annotated outline is the occluding contour, not a fixed surface point."""
    C = check_points(candidates_cam, 3, "candidates_cam")
    a = np.asarray(anchor_cam, dtype=float).reshape(1, 3)
    o = np.asarray(outward_cam, dtype=float).reshape(1, 3)
    pa, po = project(np.vstack([a, a + 10.0 * o / max(np.linalg.norm(o), 1e-12)]), K)
    d = po - pa
    d /= max(float(np.linalg.norm(d)), 1e-12)
    return int(np.argmax((project(C, K) - pa) @ d))
