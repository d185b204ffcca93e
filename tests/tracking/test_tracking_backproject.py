"""Back-projection onto the posed neutral mesh: exactly projected surface points come back."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from facemanifold.errors import FileFormatError, InputError
from facemanifold.geometry import euler_to_rotation, intrinsics, project_head
from facemanifold.io.face_mesh import read_face_mesh
from facemanifold.testing.video import SyntheticFace
from facemanifold.tracking.backproject import FaceSurface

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
        read_face_mesh(tmp_path / "missing.ply")
    bad = tmp_path / "bad.ply"
    bad.write_text("not a mesh")
    with pytest.raises(FileFormatError):
        read_face_mesh(bad)
    good = tmp_path / "face.ply"
    surface.mesh.export(good)
    assert len(read_face_mesh(good).faces) == len(surface.mesh.faces)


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


def _trimesh_first_hits(mesh, o, d):
    """Reference: trimesh's ray caster, first hit per ray (inf: none)."""
    locs, ray_idx, _ = mesh.ray.intersects_location(np.repeat(o[None], len(d), axis=0), d,
                                                    multiple_hits=False)
    s = np.full(len(d), np.inf)
    if len(ray_idx):
        s[ray_idx] = np.einsum("ij,ij->i", np.reshape(locs, (-1, 3)) - o, d[ray_idx])
    return s


def _reference_backproject(surface, uv, R, t, radius=15.0):
    """The documented semantics written with trimesh only: the first hit on the landmark's
    patch (triangles with a vertex within ``radius`` of S0_i); else the first whole-mesh
    hit if within max_jump of the reference; else the ray point nearest the reference."""
    mesh, S0 = surface.mesh, surface.neutral_shape
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    o = -R.T @ t
    ray = np.column_stack([(uv - K[:2, 2]) / np.diag(K)[:2], np.ones(len(uv))])
    d = ray / np.linalg.norm(ray, axis=1, keepdims=True) @ R
    pts, hit = np.zeros((len(uv), 3)), np.zeros(len(uv), bool)
    whole = _trimesh_first_hits(mesh, o, d)
    for i in range(len(uv)):
        sel = np.min(np.linalg.norm(V[F] - S0[i], axis=2), axis=1) < radius
        patch = trimesh.Trimesh(V, F[sel], process=False)
        s = _trimesh_first_hits(patch, o, d[i:i + 1])[0]
        if np.isfinite(s):
            pts[i], hit[i] = o + s * d[i], True
        elif np.isfinite(whole[i]) and np.linalg.norm(o + whole[i] * d[i] - S0[i]) <= surface.max_jump:
            pts[i], hit[i] = o + whole[i] * d[i], True
        else:
            pts[i] = o + max((S0[i] - o) @ d[i], 0.0) * d[i]
    return pts, hit, o, d


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fast_ray_casting_equals_trimesh(surface, seed):
    """The culled vectorised Moller-Trumbore (patches, then the whole mesh) gives what the
    same rules give with trimesh's general ray caster, on random poses and detections
    (some far off the landmark, some off the face)."""
    rng = np.random.default_rng(seed)
    R = euler_to_rotation(*rng.uniform([-45, -25, -15], [45, 25, 15]))
    t = np.array([*rng.uniform(-40, 40, 2), rng.uniform(400, 800)])
    uv = project_head(surface.neutral_shape, R, t, K) + rng.normal(0.0, 6.0, (42, 2))
    uv[rng.choice(42, 4, replace=False)] += rng.uniform(-60, 60, (4, 2))  # beyond the patch
    uv[rng.integers(42)] = rng.uniform(0, 640), rng.uniform(0, 480)
    res = surface.backproject(uv, R, t, K)
    pts, hit, o, d = _reference_backproject(surface, uv, R, t)
    np.testing.assert_array_equal(res.hit, hit)
    np.testing.assert_allclose(res.points, pts, atol=1e-6)
    # the whole-mesh first hit itself, for every ray (hits and misses)
    np.testing.assert_allclose(surface.mesh_first_hits(o, d), _trimesh_first_hits(surface.mesh, o, d),
                               atol=1e-6)
