"""camera.json: write -> read, --K parsing, and clear errors for bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.camera import (
    CAMERA_FORMAT,
    CameraFile,
    check_K,
    parse_K,
    read_camera,
    write_camera,
)

K = np.array([[444.444444, 0.0, 159.5], [0.0, 444.444444, 119.5], [0.0, 0.0, 1.0]])


def test_round_trip(tmp_path):
    write_camera(tmp_path / "camera.json", K, (320, 240))
    cam = read_camera(tmp_path / "camera.json")
    assert isinstance(cam, CameraFile)
    np.testing.assert_array_equal(cam.K, K)
    assert cam.image_size == (320, 240)
    doc = json.loads((tmp_path / "camera.json").read_text())
    assert doc["format"] == CAMERA_FORMAT and doc["version"] == 1


def test_image_size_is_optional_and_other_keys_are_ignored(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps({"K": K.tolist(), "note": "mine"}))
    cam = read_camera(tmp_path / "c.json")
    assert cam.image_size is None
    np.testing.assert_array_equal(cam.K, K)


@pytest.mark.parametrize("text", [
    "{",                                                    # not JSON
    "[1, 2]",                                               # not an object
    json.dumps({"image_size": [320, 240]}),                 # no K
    json.dumps({"K": [[1, 0], [0, 1]]}),                    # not 3x3
    json.dumps({"K": [[-400, 0, 160], [0, 400, 120], [0, 0, 1]]}),  # negative focal length
    json.dumps({"K": [[400, 0, 160], [0, 400, 120], [0, 1, 1]]}),   # not a pinhole matrix
    json.dumps({"K": K.tolist(), "image_size": [320]}),     # image_size not (w, h)
    json.dumps({"K": K.tolist(), "image_size": ["a", 2]}),
])
def test_bad_files_get_clear_errors(tmp_path, text):
    (tmp_path / "camera.json").write_text(text)
    with pytest.raises(FileFormatError, match="not a camera file"):
        read_camera(tmp_path / "camera.json")


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_camera(tmp_path / "nope.json")
    (tmp_path / "camera.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(FileFormatError):
        read_camera(tmp_path / "camera.json")


def test_parse_and_check_K():
    np.testing.assert_array_equal(parse_K("444.444444,444.444444,159.5,119.5"), K)
    with pytest.raises(InputError, match="fx,fy,cx,cy"):
        parse_K("1,2,3")
    with pytest.raises(InputError, match="pinhole"):
        parse_K("0,400,160,120")
    np.testing.assert_array_equal(check_K(K, (320, 240)), K)
    with pytest.raises(InputError, match="principal point"):
        check_K(K, (100, 100))
