"""face.ply: write -> read with the landmark header, the bytes trimesh wrote before, other
PLY layouts, and clear errors for bad files."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from facemanifold.errors import FileFormatError
from facemanifold.io.face_mesh import FaceMesh, read_face_mesh, write_face_mesh


@pytest.fixture
def mesh():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(120, 3)) * 60.0
    F = rng.integers(0, 120, (200, 3))
    lm = rng.choice(120, 42, replace=False)
    ib = rng.choice(120, 68, replace=False)
    return FaceMesh(V, F, lm, ib)


def _trimesh_writer(path, verts, faces, landmark_idx, ibug68_idx=None):
    """The face.ply writer the renderer used before facemanifold.io.face_mesh (trimesh's
    export with the landmark comments spliced into its header)."""
    m = trimesh.Trimesh(verts, faces, process=False)
    lab = np.full(len(verts), -1, np.int32)
    lab[np.asarray(landmark_idx)] = np.arange(len(landmark_idx), dtype=np.int32)
    m.vertex_attributes["landmark"] = lab
    data = m.export(file_type="ply")
    lines = ["comment facemanifold face: head frame, mm",
             "comment landmark_vertex_indices " + " ".join(str(i) for i in landmark_idx)]
    if ibug68_idx is not None:
        lines.append("comment ibug68_vertex_indices " + " ".join(str(i) for i in ibug68_idx))
    head, sep, rest = data.partition(b"\nelement vertex")
    path.write_bytes(head + b"\n" + "\n".join(lines).encode("ascii") + sep + rest)


def test_round_trip(mesh, tmp_path):
    write_face_mesh(tmp_path / "face.ply", mesh)
    got = read_face_mesh(tmp_path / "face.ply")
    np.testing.assert_array_equal(got.vertices, mesh.vertices.astype(np.float32))
    assert got.vertices.dtype == np.float64
    np.testing.assert_array_equal(got.faces, mesh.faces)
    np.testing.assert_array_equal(got.landmark_vertices, mesh.landmark_vertices)
    np.testing.assert_array_equal(got.ibug68_vertices, mesh.ibug68_vertices)
    np.testing.assert_array_equal(got.neutral_shape, got.vertices[mesh.landmark_vertices])
    header = (tmp_path / "face.ply").read_bytes().split(b"end_header")[0].decode("ascii")
    assert "comment landmark_vertex_indices " + " ".join(map(str, mesh.landmark_vertices)) in header
    # the per-vertex landmark property: the position in the 42, -1 elsewhere
    lab = np.asarray(trimesh.load(tmp_path / "face.ply", process=False)
                     .metadata["_ply_raw"]["vertex"]["data"]["landmark"]).ravel()
    assert np.array_equal(np.nonzero(lab >= 0)[0][np.argsort(lab[lab >= 0])], mesh.landmark_vertices)


@pytest.mark.parametrize("ibug68", [True, False])
def test_bytes_are_those_trimesh_wrote(mesh, tmp_path, ibug68):
    ib = mesh.ibug68_vertices if ibug68 else None
    _trimesh_writer(tmp_path / "old.ply", mesh.vertices, mesh.faces, list(mesh.landmark_vertices),
                    None if ib is None else list(ib))
    write_face_mesh(tmp_path / "new.ply", FaceMesh(mesh.vertices, mesh.faces,
                                                   mesh.landmark_vertices, ib))
    assert (tmp_path / "new.ply").read_bytes() == (tmp_path / "old.ply").read_bytes()


def test_without_landmarks(mesh, tmp_path):
    write_face_mesh(tmp_path / "face.ply", FaceMesh(mesh.vertices, mesh.faces))
    got = read_face_mesh(tmp_path / "face.ply")
    assert got.landmark_vertices is None and got.ibug68_vertices is None
    assert got.neutral_shape is None
    assert b"landmark" not in (tmp_path / "face.ply").read_bytes().split(b"end_header")[0]


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_reads_other_ply_files_as_trimesh_does(mesh, tmp_path, encoding):
    m = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    m.export(tmp_path / "m.ply", encoding=encoding)
    got = read_face_mesh(tmp_path / "m.ply")
    ref = trimesh.load(tmp_path / "m.ply", force="mesh", process=False)
    np.testing.assert_array_equal(got.vertices, ref.vertices)
    np.testing.assert_array_equal(got.faces, ref.faces)


def test_polygons_become_triangle_fans(tmp_path):
    (tmp_path / "q.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 2 0\n4 0 1 2 3\n3 1 4 2\n")
    got = read_face_mesh(tmp_path / "q.ply")
    np.testing.assert_array_equal(got.faces, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])


def _with_header_line(data: bytes, old: bytes, new: bytes) -> bytes:
    head, sep, body = data.partition(b"end_header\n")
    assert old in head
    return head.replace(old, new) + sep + body


def test_bad_files_get_clear_errors(mesh, tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_face_mesh(tmp_path / "missing.ply")
    bad = tmp_path / "bad.ply"
    bad.write_text("not a mesh")
    with pytest.raises(FileFormatError, match="not a readable mesh"):
        read_face_mesh(bad)
    write_face_mesh(tmp_path / "face.ply", mesh)
    good = (tmp_path / "face.ply").read_bytes()
    bad.write_bytes(good[:len(good) // 2])  # truncated
    with pytest.raises(FileFormatError, match="not a readable mesh"):
        read_face_mesh(bad)
    lm = b"landmark_vertex_indices " + " ".join(map(str, mesh.landmark_vertices)).encode()
    cases = {
        b"landmark_vertex_indices 1 2 3": "3 landmark vertices listed, expected 42",
        lm.replace(lm.split()[-1], b"999"): "outside the mesh",
        lm.replace(lm.split()[-1], b"x"): "not a list of vertex indices",
    }
    for new, message in cases.items():
        bad.write_bytes(_with_header_line(good, lm, new))
        with pytest.raises(FileFormatError, match=message):
            read_face_mesh(bad)
    ib = b"ibug68_vertex_indices " + " ".join(map(str, mesh.ibug68_vertices)).encode()
    bad.write_bytes(_with_header_line(good, ib, b"ibug68_vertex_indices 1 2"))
    with pytest.raises(FileFormatError, match="2 ibug68 vertices listed, expected 68"):
        read_face_mesh(bad)
    bad.write_bytes(_with_header_line(good, b"format binary_little_endian", b"format binary_middle"))
    with pytest.raises(FileFormatError, match="unknown PLY format"):
        read_face_mesh(bad)


def test_bad_geometry(mesh, tmp_path):
    V = mesh.vertices.copy()
    V[3] = np.nan
    write_face_mesh(tmp_path / "nan.ply", FaceMesh(V, mesh.faces))
    with pytest.raises(FileFormatError, match="NaN"):
        read_face_mesh(tmp_path / "nan.ply")
    write_face_mesh(tmp_path / "empty.ply", FaceMesh(mesh.vertices, np.zeros((0, 3), int)))
    with pytest.raises(FileFormatError, match="no triangles"):
        read_face_mesh(tmp_path / "empty.ply")
    F = mesh.faces.copy()
    F[0, 0] = len(V)
    write_face_mesh(tmp_path / "range.ply", FaceMesh(mesh.vertices, F))
    with pytest.raises(FileFormatError, match="out of range"):
        read_face_mesh(tmp_path / "range.ply")
