"""``.pts`` (iBUG) landmark files: round trips, the pixel convention, and malformed files
named in one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.pts import read_pts, write_pts

PTS = """version: 1
n_points:  3
{
1.000000 1.000000
10.5 20.25
640 480
}
"""


def test_pts_reads_one_based_files_as_opencv_pixels(tmp_path):
    p = tmp_path / "a.pts"
    p.write_text(PTS)
    np.testing.assert_allclose(read_pts(p), [[0, 0], [9.5, 19.25], [639, 479]])
    np.testing.assert_allclose(read_pts(p, one_based=False), [[1, 1], [10.5, 20.25], [640, 480]])


@pytest.mark.parametrize("one_based", [True, False])
def test_pts_round_trip(tmp_path, one_based):
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 500, (68, 2))
    write_pts(tmp_path / "b.pts", pts, one_based=one_based)
    np.testing.assert_allclose(read_pts(tmp_path / "b.pts", one_based=one_based), pts, atol=1e-6)
    text = (tmp_path / "b.pts").read_text()
    assert text.startswith("version: 1\nn_points: 68\n{\n") and text.endswith("}\n")
    first = [float(v) for v in text.splitlines()[3].split()]
    np.testing.assert_allclose(first, pts[0] + (1 if one_based else 0), atol=1e-6)
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically, no leftovers


@pytest.mark.parametrize("text, match", [
    ("version: 1\nn_points: 2\n1 2\n3 4\n", "no '{ ... }' block"),
    ("version: 1\nn_points: 2\n{\n1 2\n3 4\n", "no '{ ... }' block"),
    ("version: 2\nn_points: 1\n{\n1 2\n}\n", "version '2'"),
    ("version: 1\n{\n1 2\n}\n", "no n_points"),
    ("version: 1\nn_points: two\n{\n1 2\n}\n", "n_points is not an integer"),
    ("version: 1\nn_points: 3\n{\n1 2\n3 4\n}\n", "says 3, the file lists 2"),
    ("version: 1\nn_points: 2\n{\n1 2\n3 4 5\n}\n", "point 1 is not 'x y'"),
    ("version: 1\nn_points: 1\n{\n1 y\n}\n", "not numeric"),
    ("version: 1\nn_points: 1\n{\n1 nan\n}\n", "NaN or inf"),
    ("image_size: 3\nn_points: 1\n{\n1 2\n}\n", "unexpected header line"),
])
def test_pts_malformed_files(tmp_path, text, match):
    p = tmp_path / "bad.pts"
    p.write_text(text)
    with pytest.raises(FileFormatError, match=match) as exc:
        read_pts(p)
    assert "bad.pts" in str(exc.value) and "\n" not in str(exc.value)


def test_pts_missing_file_and_bad_points(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_pts(tmp_path / "none.pts")
    (tmp_path / "bin.pts").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(FileFormatError, match="not a readable text file"):
        read_pts(tmp_path / "bin.pts")
    with pytest.raises(InputError, match=r"\(n, 2\)"):
        write_pts(tmp_path / "x.pts", np.zeros((3, 3)))
    with pytest.raises(InputError, match="NaN"):
        write_pts(tmp_path / "x.pts", np.array([[1.0, np.nan]]))
    assert not (tmp_path / "x.pts").exists()
