"""track.csv / track.json: one schema, write -> read as a Track, and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facemanifold.errors import FileFormatError
from facemanifold.io.track import (
    TRACK_FORMAT,
    Track,
    read_track,
    track_columns,
    write_track_csv,
    write_track_json,
)
from facemanifold.landmarks import EXPRESSIONS, N_LANDMARKS


def _track(F=5, E=8, seed=0, lost=(2,)) -> Track:
    rng = np.random.default_rng(seed)
    n = N_LANDMARKS

    def a(*shape, scale=1.0):
        x = rng.normal(size=(F, *shape)) * scale
        x[list(lost)] = np.nan
        return x

    success = np.ones(F, bool)
    success[list(lost)] = False
    return Track(frame=np.arange(F), timestamp=np.arange(F) / 25.0, success=success,
                 confidence=rng.uniform(size=F), t=a(3, scale=100), rvec=a(3), euler_deg=a(3),
                 landmarks_2d=a(n, 2, scale=100), landmarks_3d_camera=a(n, 3, scale=300),
                 expressions=tuple(EXPRESSIONS[:E]), posterior=a(E), L=a(E), Lraw=a(E),
                 activation=a(E))


def _close(a, b):  # the file keeps 6 significant digits
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-12, equal_nan=True)


def test_round_trip(tmp_path):
    tr = _track()
    write_track_csv(tmp_path / "track.csv", tr)
    write_track_json(tmp_path / "track.json", {"n_frames": 5})
    header = (tmp_path / "track.csv").read_text().splitlines()[0].split(",")
    assert header == track_columns(EXPRESSIONS)
    assert header[:4] == ["frame", "timestamp", "success", "confidence"]
    got = read_track(tmp_path)  # a folder holding track.csv
    np.testing.assert_array_equal(got.frame, tr.frame)
    np.testing.assert_array_equal(got.success, tr.success)
    assert got.expressions == EXPRESSIONS
    for name in ("timestamp", "confidence", "t", "rvec", "euler_deg", "landmarks_2d",
                 "landmarks_3d_camera", "posterior", "L", "Lraw", "activation"):
        assert getattr(got, name).shape == getattr(tr, name).shape, name
        _close(getattr(got, name), getattr(tr, name))
    assert got.meta == {"format": TRACK_FORMAT, "version": 1, "n_frames": 5}
    # writing what was read gives the same bytes
    write_track_csv(tmp_path / "again.csv", got)
    assert (tmp_path / "again.csv").read_bytes() == (tmp_path / "track.csv").read_bytes()
    assert read_track(tmp_path / "again.csv").meta is None  # track.json belongs to track.csv


def test_columns_are_named_by_landmark_and_expression(tmp_path):
    tr = _track(lost=())
    write_track_csv(tmp_path / "track.csv", tr)
    rows = [line.split(",") for line in (tmp_path / "track.csv").read_text().splitlines()]
    col = {c: k for k, c in enumerate(rows[0])}
    f, i, e = 3, 17, "joy"
    k = EXPRESSIONS.index(e)
    assert float(rows[f + 1][col[f"x_{i}"]]) == pytest.approx(tr.landmarks_2d[f, i, 0], rel=1e-5)
    assert float(rows[f + 1][col[f"Z_{i}"]]) == pytest.approx(tr.landmarks_3d_camera[f, i, 2], rel=1e-5)
    assert float(rows[f + 1][col["pose_Ry"]]) == pytest.approx(tr.rvec[f, 1], rel=1e-5)
    assert float(rows[f + 1][col["pitch"]]) == pytest.approx(tr.euler_deg[f, 1], rel=1e-5)
    assert float(rows[f + 1][col[f"L_{e}"]]) == pytest.approx(tr.L[f, k], rel=1e-5)
    assert float(rows[f + 1][col[f"Lraw_{e}"]]) == pytest.approx(tr.Lraw[f, k], rel=1e-5)
    assert float(rows[f + 1][col[f"A_{e}"]]) == pytest.approx(tr.activation[f, k], rel=1e-5)


def test_missing_expression_columns(tmp_path):
    write_track_csv(tmp_path / "track.csv", _track(E=3))
    text = (tmp_path / "track.csv").read_text().splitlines()
    header = text[0].split(",")
    keep = [k for k, c in enumerate(header) if not c.startswith(("A_", "Lraw_"))]
    (tmp_path / "track.csv").write_text(
        "\n".join(",".join(line.split(",")[k] for k in keep) for line in text) + "\n")
    got = read_track(tmp_path / "track.csv")
    assert got.expressions == EXPRESSIONS[:3]
    assert got.activation is None and got.Lraw is None and got.L.shape == (5, 3)
    p = got.per_expression(got.posterior, ["joy", "sadness", "surprise"])
    _close(p[:, 0], got.posterior[:, 2])
    _close(p[:, 2], got.posterior[:, 0])
    assert np.isnan(p[:, 1]).all()  # sadness: not in this track
    assert np.isnan(got.per_expression(got.activation, ["joy"])).all()


def test_bad_files_get_clear_errors(tmp_path):
    path = tmp_path / "track.csv"
    path.write_text("frame,success,pose_Tx\n0,1,3\n")
    with pytest.raises(FileFormatError, match="missing columns: timestamp"):
        read_track(path)
    tr = read_track(path, required=())
    assert np.isnan(tr.t[0, 1]) and tr.t[0, 0] == 3 and tr.landmarks_2d.shape == (1, 42, 2)
    path.write_text("frame,success\n0.5,1\n")
    with pytest.raises(FileFormatError, match="integers"):
        read_track(path, required=())
    path.write_text("frame,success\n0,1\n")
    (tmp_path / "track.json").write_text("{")
    with pytest.raises(FileFormatError, match="track.json: unreadable"):
        read_track(path, required=())
    (tmp_path / "track.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(FileFormatError, match="not a facemanifold track.json"):
        read_track(path, required=())
    with pytest.raises(FileFormatError, match="not found"):
        read_track(tmp_path / "nope.csv")


def test_writer_checks_shapes(tmp_path):
    tr = _track()
    bad = Track(**{**vars(tr), "activation": None})
    with pytest.raises(ValueError, match="activation"):
        write_track_csv(tmp_path / "track.csv", bad)
    assert not (tmp_path / "track.csv").exists()
