"""The shared track.csv reader: columns, blank lines, empty cells, and clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from facemanifold.errors import FileFormatError
from facemanifold.io.track import read_track_csv


def test_reads_columns_skips_blank_lines_and_reads_empty_cells_as_nan(tmp_path):
    (tmp_path / "track.csv").write_text("frame,success,x_0\n0,1,3.5\n\n1,0,\n")
    tr = read_track_csv(tmp_path)  # a folder holding track.csv
    np.testing.assert_array_equal(tr["frame"], [0, 1])
    assert tr["x_0"][0] == 3.5 and np.isnan(tr["x_0"][1])


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("frame,success\n", "no frames"),
    ("frame,success\n0,1\n1\n", "ragged"),
    ("frame,success\n0,yes\n", "non-numeric"),
    ("time,success\n0,1\n", "missing columns: frame"),
])
def test_bad_files_get_clear_errors(tmp_path, text, message):
    path = tmp_path / "track.csv"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=message):
        read_track_csv(path)


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_track_csv(tmp_path / "nope.csv")
    (tmp_path / "track.csv").write_bytes(b"\xff\xfe\x00\x01garbage")
    with pytest.raises(FileFormatError):
        read_track_csv(tmp_path / "track.csv")
