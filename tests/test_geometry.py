"""geometry.py: the project's rigid-geometry and camera conventions, round trips and errors."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import InputError
from facemanifold.geometry import (
    R_FRONTAL,
    backproject_rays,
    check_points,
    euler_to_rotation,
    intrinsics,
    project,
    project_head,
    rodrigues,
    rotation_angle_deg,
    rotation_to_euler,
    rotation_to_rodrigues,
    transform,
)


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_euler_round_trip_and_conventions():
    rng = np.random.default_rng(0)
    for _ in range(50):
        e = rng.uniform([-80, -85, -180], [80, 85, 180])
        R = euler_to_rotation(*e)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rotation_to_euler(R), e, atol=1e-9)
    np.testing.assert_array_equal(euler_to_rotation(0, 0, 0), R_FRONTAL)
    # a frontal face: head x -> image right, head y (up) -> image up (camera -y)
    K = intrinsics(800.0, 640, 480)
    t = np.array([0.0, 0.0, 600.0])
    uv = project_head(np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float), R_FRONTAL, t, K)
    assert uv[1, 0] > uv[0, 0] and uv[2, 1] < uv[0, 1]
    # positive yaw turns the face towards image right: the nose tip (head +z) moves right
    nose = np.array([[0.0, 0.0, 30.0]])
    assert (project_head(nose, euler_to_rotation(20, 0, 0), t, K)[0, 0]
            > project_head(nose, R_FRONTAL, t, K)[0, 0])
    # positive pitch tilts the face down: the nose tip moves down the image
    assert (project_head(nose, euler_to_rotation(0, 20, 0), t, K)[0, 1]
            > project_head(nose, R_FRONTAL, t, K)[0, 1])


def test_rodrigues_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = _random_rotation(rng)
        r = rotation_to_rodrigues(R)
        assert np.linalg.norm(r) <= np.pi + 1e-12
        np.testing.assert_allclose(rodrigues(r), R, atol=1e-10)
    for r in (np.zeros(3), np.array([1e-14, 0, 0]), np.array([0.0, 0.0, np.pi]),
              np.array([np.pi, 0, 0]) * (1 - 1e-9), np.array([0.3, -0.2, 0.9])):
        R = rodrigues(r)
        np.testing.assert_allclose(rodrigues(rotation_to_rodrigues(R)), R, atol=1e-8)
    axis = np.array([0.0, 1.0, 0.0])
    assert rotation_angle_deg(np.eye(3), rodrigues(np.deg2rad(30) * axis)) == pytest.approx(30)


def test_projection_and_back_projection_round_trip():
    """project_head(P) lies on the ray backproject_rays gives for its pixel, with or without
    skew, and the ray's points project back onto the pixel."""
    rng = np.random.default_rng(2)
    for K in (intrinsics(888.9, 640, 480),
              np.array([[700.0, 2.5, 301.0], [0.0, 690.0, 255.0], [0.0, 0.0, 1.0]])):
        R = euler_to_rotation(*rng.uniform(-30, 30, 3))
        t = np.array([5.0, -8.0, 650.0])
        P = rng.uniform(-80, 80, (60, 3))
        uv = project_head(P, R, t, K)
        rays = backproject_rays(uv, K)
        np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-14)
        Xc = transform(P, R, t)
        cam_dirs = Xc / np.linalg.norm(Xc, axis=1, keepdims=True)
        np.testing.assert_allclose(rays, cam_dirs, atol=1e-12)
        for s in (1.0, 250.0, 1e4):
            np.testing.assert_allclose(project(s * rays, K), uv, atol=1e-9)
        # the same rays in the head frame start at the camera centre -R^T t
        o = -R.T @ t
        head = (P - o) / np.linalg.norm(P - o, axis=1, keepdims=True)
        np.testing.assert_allclose(rays @ R, head, atol=1e-12)
    # the principal point looks down the optical axis
    K = intrinsics(500.0, 100, 80)
    np.testing.assert_allclose(backproject_rays(np.array([[49.5, 39.5]]), K), [[0, 0, 1]])


def test_transform_and_project_values():
    K = intrinsics(100.0, 200, 100, cx=100.0, cy=50.0)
    np.testing.assert_allclose(project(np.array([[10.0, -5.0, 100.0]]), K), [[110.0, 45.0]])
    R = euler_to_rotation(90, 0, 0)
    np.testing.assert_allclose(transform(np.array([[1.0, 0, 0]]), R, np.zeros(3)),
                               [R[:, 0]], atol=1e-15)


@pytest.mark.parametrize(("call", "message"), [
    (lambda: project(np.array([[0.0, 0.0, -1.0]]), np.eye(3)), "behind the camera"),
    (lambda: project(np.zeros((3, 2)), np.eye(3)), "expected shape"),
    (lambda: project_head(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3)), "expected shape"),
    (lambda: transform(np.full((2, 3), np.nan), np.eye(3), np.zeros(3)), "NaN"),
    (lambda: backproject_rays(np.zeros((4, 3)), np.eye(3)), "expected shape"),
    (lambda: backproject_rays(np.zeros((1, 2)), np.eye(4)), "pinhole"),
    (lambda: backproject_rays(np.zeros((1, 2)), np.ones((3, 3))), "pinhole"),
    (lambda: rotation_to_euler(np.eye(2)), "rotation"),
    (lambda: rotation_to_euler(2 * np.eye(3)), "not a rotation"),
    (lambda: rotation_to_rodrigues(np.diag([1.0, 1.0, -1.0])), "not a rotation"),
    (lambda: check_points([[1.0, np.inf]], 2), "NaN or inf"),
], ids=["behind", "project-shape", "head-shape", "nan", "rays-shape", "rays-K-shape",
        "rays-K-form", "euler-shape", "not-orthonormal", "reflection", "inf"])
def test_bad_inputs_raise(call, message):
    with pytest.raises(InputError, match=message):
        call()
