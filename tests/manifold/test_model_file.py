"""The model file: round trip, and every kind of bad file gets a FileFormatError."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from _manifold_fixtures import synthetic_model

from facemanifold.errors import FileFormatError
from facemanifold.manifold.model import FORMAT, VERSION, ExpressionModel
from facemanifold.testing.shapes import deformation


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.npz"
    synthetic_model().save(path)
    return path


def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write(path, arrays, **extra):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays, **extra)
    return path


def _with_meta(arrays, **changes):
    meta = json.loads(arrays["meta_json"].tobytes().decode())
    meta.update(changes)
    out = dict(arrays)
    out["meta_json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return out


def test_round_trip_is_exact(saved):
    model = synthetic_model()
    loaded = ExpressionModel.load(saved)
    X = deformation("surprise", 0.6) + np.random.default_rng(0).normal(0, 0.3, 126)
    a, b = model.infer(X, noise_mm=0.3), loaded.infer(X, noise_mm=0.3)
    assert np.array_equal(a.X_hat, b.X_hat) and np.array_equal(a.posterior, b.posterior)
    assert np.array_equal(a.L, b.L)
    assert loaded.table1() == model.table1()
    assert np.array_equal(loaded.neutral_shape, model.S0_)
    assert loaded.provenance_ == {"test": True}
    assert np.array_equal(loaded.synthesize("joy", 3.0), model.synthesize("joy", 3.0))
    # self-describing metadata
    meta = json.loads(_arrays(saved)["meta_json"].tobytes())
    assert meta["format"] == FORMAT and meta["version"] == VERSION
    assert len(meta["landmark_names"]) == 42 and len(meta["expressions"]) == 8
    assert set(meta["manifolds"]["joy"]) == {"sigma", "L_max", "n_samples"}
    # the live traversal works after a load (the engine is refitted from the samples)
    L = loaded.manifolds_["joy"].L_[10]
    assert np.abs(loaded.synthesize("joy", L, method="traverse")
                  - loaded.manifolds_["joy"].samples_[10]).max() < 0.02


def test_no_temporary_files_left(saved):
    assert sorted(p.name for p in saved.parent.iterdir()) == ["model.npz"]


def _bad_files(saved, tmp):
    arrays = _arrays(saved)
    data = saved.read_bytes()
    (tmp / "random.npz").write_bytes(np.random.default_rng(0).bytes(5000))
    (tmp / "truncated.npz").write_bytes(data[: len(data) // 2])
    (tmp / "truncated_end.npz").write_bytes(data[:-30])
    (tmp / "empty.npz").write_bytes(b"")
    (tmp / "text.npz").write_text("hello")
    missing = dict(arrays)
    del missing["joy__samples"]
    _write(tmp / "missing.npz", missing)
    no_meta = dict(arrays)
    del no_meta["meta_json"]
    _write(tmp / "no_meta.npz", no_meta)
    shape = dict(arrays)
    shape["synthesis_table_joy"] = arrays["synthesis_table_joy"][:, :100]
    _write(tmp / "shape.npz", shape)
    _write(tmp / "version.npz", _with_meta(arrays, version=VERSION + 1))
    _write(tmp / "format.npz", _with_meta(arrays, format="something.else"))
    _write(tmp / "names.npz", _with_meta(arrays, landmark_names=["a"] * 42))
    nan = dict(arrays)
    nan["blink_left__mix_var"] = arrays["blink_left__mix_var"].copy()
    nan["blink_left__mix_var"][0, 3] = np.nan
    _write(tmp / "nan.npz", nan)
    inf = dict(arrays)
    inf["neutral_shape"] = arrays["neutral_shape"] + np.inf
    _write(tmp / "inf.npz", inf)
    tamper = dict(arrays)
    tamper["L_max_joy"] = np.asarray(float(arrays["L_max_joy"]) * 2)
    _write(tmp / "tamper.npz", tamper)
    unsorted = dict(arrays)
    unsorted["synthesis_L_anger"] = arrays["synthesis_L_anger"][::-1].copy()
    _write(tmp / "unsorted.npz", unsorted)
    pickled = dict(arrays)
    pickled["joy__samples"] = np.array([{"evil": 1}] * 3, dtype=object)
    with open(tmp / "pickle.npz", "wb") as fh:
        np.savez(fh, **pickled)
    badjson = dict(arrays)
    badjson["meta_json"] = np.frombuffer(b"{not json", dtype=np.uint8)
    _write(tmp / "badjson.npz", badjson)
    strmeta = dict(arrays)
    strmeta["meta_json"] = np.array(["{}"])
    _write(tmp / "strmeta.npz", strmeta)
    foreign = tmp / "foreign.npz"
    _write(foreign, {"a": np.arange(3)})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("readme.txt", "not numpy")
    (tmp / "zip.npz").write_bytes(buf.getvalue())
    return sorted(tmp.glob("*.npz"))


def test_bad_files_raise_file_format_error(saved, tmp_path):
    files = _bad_files(saved, tmp_path)
    assert len(files) == 20
    for path in files:
        with pytest.raises(FileFormatError) as info:
            ExpressionModel.load(path)
        assert str(path) in str(info.value), path.name
    with pytest.raises(FileFormatError, match="not found"):
        ExpressionModel.load(tmp_path / "nope.npz")


def test_specific_messages(saved, tmp_path):
    _bad_files(saved, tmp_path)
    cases = {"version.npz": "version", "missing.npz": "joy__samples", "shape.npz": "shape",
             "nan.npz": "NaN", "pickle.npz": "pickle", "no_meta.npz": "meta_json",
             "tamper.npz": "tampered", "truncated.npz": "NPZ", "random.npz": "NPZ"}
    for name, word in cases.items():
        with pytest.raises(FileFormatError, match=word):
            ExpressionModel.load(tmp_path / name)
