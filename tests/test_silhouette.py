"""``geometry.silhouette_point``: the outline point of a cross-section in a view."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import InputError
from facemanifold.geometry import euler_to_rotation, intrinsics, project, silhouette_point


@pytest.mark.parametrize("yaw", [-40.0, -15.0, 0.0, 20.0, 45.0])
def test_a_circles_outline_is_where_the_line_of_sight_grazes_it(yaw):
    """A horizontal circle (r = 60 mm) 600 mm in front of the camera, seen after a turn by
    ``yaw``: the chosen point is the tangent point of the rays from the camera (its
    projection is the circle's image edge), to within the sampling of the circle."""
    K = intrinsics(800.0, 640, 480)
    theta = np.linspace(-np.pi, np.pi, 3601)
    circle = np.column_stack([60.0 * np.sin(theta), np.zeros_like(theta), 60.0 * np.cos(theta)])
    R = euler_to_rotation(yaw, 0.0, 0.0)
    centre = np.array([0.0, 0.0, 600.0])
    cam = circle @ R.T + centre
    # only the half on the subject's +x side, as a face's outline row is
    half = circle[:, 0] > 0
    i = silhouette_point(cam[half], centre + R @ np.array([30.0, 0, 0]), R @ np.array([1.0, 0, 0]),
                         K)
    u = project(cam[half], K)[:, 0]
    outward = np.sign((project((centre + R @ np.array([[10.0, 0, 0]]).T.ravel())[None], K)
                       - project(centre[None], K))[0, 0])
    assert u[i] == (u.max() if outward > 0 else u.min())
    # the tangent condition: the ray to the point is perpendicular to the circle's normal
    p = cam[half][i]
    normal = (p - centre) / 60.0
    assert abs(np.dot(normal, p / np.linalg.norm(p))) < 0.01


def test_bad_candidates_raise():
    with pytest.raises(InputError):
        silhouette_point(np.zeros((3, 2)), np.zeros(3), np.ones(3), np.eye(3))
