"""Back-projection onto the posed neutral mesh: exactly projected surface points come back."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from facemanifold.errors import FileFormatError, InputError
from facemanifold.geometry import euler_to_rotation, intrinsics, project_head
from facemanifold.tracking.backproject import FaceSurface, backproject_landmarks, load_face_mesh
from facemanifold.tracking.synthetic import SyntheticFace

K = intrinsics(500.0, 320, 240)


@pytest.fixture(scope="module")
def surface():
    face = SyntheticFace()
    mesh = face.mesh(step=3.0)
    # put S0 exactly on the mesh (the analytic landmarks are up to ~0.5 mm off the facets)
    S0, _, _ = trimesh.proximity.closest_point(mesh, face.neutral_shape)
    return FaceSurface(mesh, S0)


@pytest.mark.parametrize("pose", [(0, 0, 0), (20, -10, 5), (-25, 8, -6)])
def test_projected_mesh_points_recovered(surface, pose):
    R = euler_to_rotation(*pose)
    t = np.array([10.0, -5.0, 550.0])
    S = surface.neutral_shape
    uv = project_head(S, R, t, K)
    res = surface.backproject(uv, R, t, K)
    vis = np.ones(len(S), bool)
    if pose[0]:  # landmarks hidden behind the nose hit the nose instead: skip those
        Xc = S @ R.T + t
        depth_hit = (res.points @ R.T + t)[:, 2]
        vis = np.abs(depth_hit - Xc[:, 2]) < 1.0
        assert vis.sum() >= 38
    assert res.hit.all()
    assert np.abs(res.points[vis] - S[vis]).max() < 0.01
    X = backproject_landmarks(uv, R, t, K, surface)
    assert X.shape == (126,)
    assert np.abs(X.reshape(42, 3)[vis]).max() < 0.01


def test_moved_points_stay_on_surface(surface):
    R, t = euler_to_rotation(10, 5, 0), np.array([0.0, 0.0, 600.0])
    uv = project_head(surface.neutral_shape, R, t, K) + [3.0, -2.0]
    res = surface.backproject(uv, R, t, K)
    _, dist, _ = trimesh.proximity.closest_point(surface.mesh, res.points)
    assert res.hit.all() and dist.max() < 1e-6
    np.testing.assert_allclose(project_head(res.points, R, t, K), uv, atol=1e-6)


def test_miss_falls_back_to_closest_point_on_ray(surface):
    R, t = euler_to_rotation(0, 0, 0), np.array([0.0, 0.0, 600.0])
    uv = project_head(surface.neutral_shape, R, t, K)
    uv[0] = [2.0, 2.0]  # far off the face: the ray misses the mesh
    res = surface.backproject(uv, R, t, K)
    assert not res.hit[0] and res.hit[1:].all()
    np.testing.assert_allclose(project_head(res.points[:1], R, t, K), uv[:1], atol=1e-6)


def test_mismatch_and_bad_files(surface, tmp_path):
    with pytest.raises(InputError, match="mismatch"):
        FaceSurface(surface.mesh, surface.neutral_shape + [0, 0, 10.0])
    with pytest.raises(InputError):
        surface.backproject(np.zeros((41, 2)), np.eye(3), np.array([0, 0, 500.0]), K)
    with pytest.raises(FileFormatError):
        load_face_mesh(tmp_path / "missing.ply")
    bad = tmp_path / "bad.ply"
    bad.write_text("not a mesh")
    with pytest.raises(FileFormatError):
        load_face_mesh(bad)
    good = tmp_path / "face.ply"
    surface.mesh.export(good)
    assert len(load_face_mesh(good).faces) == len(surface.mesh.faces)


def test_far_hit_through_a_hole_is_rejected():
    """A ray missing the landmark's patch and hitting another part of the head (through an
    eye opening, say) falls back to the ray point nearest the landmark."""
    front = trimesh.creation.box(extents=(20.0, 20.0, 1.0))  # around the landmark, z ~ 0
    back = trimesh.creation.box(extents=(200.0, 200.0, 1.0))
    back.apply_translation([0.0, 0.0, -80.0])  # the back of the head
    mesh = trimesh.util.concatenate([front, back])
    S0 = np.array([[0.0, 0.0, 0.5], [5.0, 0.0, 0.5], [0.0, 5.0, 0.5]])
    R = euler_to_rotation(0.0, 0.0, 0.0)
    t = np.array([0.0, 0.0, 600.0])
    target = np.array([[0.0, 0.0, 0.5], [30.0, 0.0, 0.5], [0.0, 5.0, 0.5]])  # #1 off the front
    uv = project_head(target, R, t, K)
    res = FaceSurface(mesh, S0).backproject(uv, R, t, K)
    assert res.hit[[0, 2]].all() and not res.hit[1]
    assert np.linalg.norm(res.points[1] - S0[1]) < 30.0  # not the 80-mm-deep back plane
    far = FaceSurface(mesh, S0, max_jump=1e9).backproject(uv, R, t, K)
    assert far.hit[1] and far.points[1, 2] < -70.0
