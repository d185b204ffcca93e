"""``.ljson`` (menpo's landmark JSON): row-first points read as (x, y), missing points, round
trips, malformed files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.ljson import LandmarkGroup, read_ljson, write_ljson


def _ljson_v3(points_yx, labels=None):
    return {"version": 3, "groups": {"LJSON": {
        "landmarks": {"points": points_yx, "connectivity": [[0, 1]]},
        "labels": labels or [{"label": "all", "mask": list(range(len(points_yx)))}]}}}


def test_ljson_reads_row_first_points_as_xy(tmp_path):
    p = tmp_path / "a.ljson"
    p.write_text(json.dumps(_ljson_v3([[10.0, 20.0], None, [5, 6.5]])))
    g = read_ljson(p)["LJSON"]
    np.testing.assert_allclose(g.points[[0, 2]], [[20, 10], [6.5, 5]])
    assert np.isnan(g.points[1]).all()
    assert g.labels == {"all": [0, 1, 2]} and g.connectivity == [(0, 1)]
    # version 2: one group at the top level
    v2 = {"version": 2, "landmarks": {"points": [[1, 2]]}, "labels": []}
    p.write_text(json.dumps(v2))
    np.testing.assert_allclose(read_ljson(p)["LJSON"].points, [[2, 1]])


def test_ljson_round_trip(tmp_path):
    pts = np.array([[1.5, 2.5], [np.nan, np.nan], [300.0, 200.0]])
    groups = {"face": LandmarkGroup(pts, {"a": [0, 2]}, [(0, 2)]),
              "pupils": LandmarkGroup(pts[:1])}
    write_ljson(tmp_path / "r.ljson", groups)
    back = read_ljson(tmp_path / "r.ljson")
    assert list(back) == ["face", "pupils"]
    np.testing.assert_allclose(back["face"].points, pts)
    assert back["face"].labels == {"a": [0, 2]} and back["face"].connectivity == [(0, 2)]
    with pytest.raises(InputError, match="at least one"):
        write_ljson(tmp_path / "n.ljson", {})
    with pytest.raises(InputError, match=r"\(n, 2\)"):
        write_ljson(tmp_path / "n.ljson", {"g": LandmarkGroup(np.zeros(4))})


@pytest.mark.parametrize("doc, match", [
    ("[1, 2]", "not a landmark JSON object"),
    ('{"version": 1}', "version 1"),
    ('{"version": 3, "groups": {}}', "non-empty 'groups'"),
    ('{"version": 3, "groups": {"g": {}}}', "no landmarks.points"),
    ('{"version": 3, "groups": {"g": {"landmarks": {"points": [[1, 2, 3]]}}}}', "point 0"),
    ('{"version": 3, "groups": {"g": {"landmarks": {"points": [[1, "a"]]}}}}', "point 0"),
    ('{"version": 3, "groups": {"g": {"landmarks": {"points": [[1, 2]]}, '
     '"labels": [{"label": "x", "mask": [3]}]}}}', "indexes past"),
    ("{not json", "not readable JSON"),
])
def test_ljson_malformed_files(tmp_path, doc, match):
    p = tmp_path / "bad.ljson"
    p.write_text(doc)
    with pytest.raises(FileFormatError, match=match):
        read_ljson(p)
