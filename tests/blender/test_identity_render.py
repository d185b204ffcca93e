"""Identities rendered (``facemanifold render --gt-only``): groundtruth.json records the
identity; the seed alone decides the face (another seed is another face, the same seed the
same one); every expression still moves an identity's landmarks; and a spec that gives the
recorded parameters as ``[face.identity]`` renders the same face again.

Six tiny ground-truth-only renders (no pixels), a few seconds each.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _render_fixtures import write_spec
from _schema_fixtures import validate

from facemanifold.cli import main
from facemanifold.identity import PARAMETER_NAMES, draw_identity, identity_from_dict
from facemanifold.io.groundtruth import GroundTruth, load_groundtruth
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.scenespec import dumps_spec

pytestmark = pytest.mark.blender

SEED, OTHER = 7, 123456  # two people of the family
HEAD = """\
frames = {frames}
seed = 1
{face}
[camera]
resolution = [320, 240]
distance_mm = 650.0
[[pose]]
frame = 0
"""


def _expression_keys() -> str:
    """Frame 0 neutral, frame k (1..8) the k-th expression at 1 (the others 0 there)."""
    keys = "[[expressions]]\nframe = 0\n"
    for k, e in enumerate(EXPRESSIONS, start=1):
        keys += f"[[expressions]]\nframe = {k}\n{e} = 1.0\n"
    return keys


SWEEP_FRAMES = len(EXPRESSIONS) + 1


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    """name -> render folder: neutral one-frame faces of SEED (twice) and OTHER, the
    expression sweep of SEED, and the sweep again from SEED's recorded parameters."""
    root = tmp_path_factory.mktemp("identity")
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(root / "cache"))
        mp.setenv("BLENDER_USER_RESOURCES", str(root / "user"))

        def render(name: str, spec: Path) -> Path:
            folder = root / "out" / name
            assert main(["render", str(spec), "--out", str(folder), "--gt-only",
                         "--no-progress"]) == 0, name
            out[name] = folder
            return folder

        def seeded(seed: int, frames: int = 1, keys: str = "") -> str:
            return HEAD.format(frames=frames, face=f"[face]\nidentity_seed = {seed}") + keys

        for name, seed in (("a", SEED), ("a_again", SEED), ("b", OTHER)):
            render(name, write_spec(root, name, seeded(seed)))
        render("none", write_spec(root, "none", HEAD.format(frames=1, face="")))
        sweep = render("sweep", write_spec(root, "sweep", seeded(SEED, SWEEP_FRAMES,
                                                                 _expression_keys())))
        # (d): the recorded parameters, all of them, as [face.identity] (no identity_seed)
        record = json.loads((sweep / "groundtruth.json").read_text())["identity"]
        doc = {"frames": SWEEP_FRAMES, "seed": 1,
               "face": {"identity": dict(record["parameters"])},
               "camera": {"resolution": [320, 240], "distance_mm": 650.0},
               "pose": [{"frame": 0}]}
        spec = root / "reproduce.toml"
        spec.write_text(dumps_spec(doc) + _expression_keys())
        render("reproduce", spec)
    return out


def _gt(folder: Path) -> tuple[GroundTruth, dict]:
    return load_groundtruth(folder), json.loads((folder / "groundtruth.json").read_text())


def test_groundtruth_records_the_identity(renders):
    for name in ("a", "sweep"):
        _, doc = _gt(renders[name])
        validate("groundtruth", renders[name] / "groundtruth.json")
        rec = doc["identity"]
        assert rec["seed"] == SEED and list(rec["parameters"]) == list(PARAMETER_NAMES)
        assert rec == draw_identity(SEED).to_dict()  # every value, exactly (JSON floats)
        assert identity_from_dict(rec) == draw_identity(SEED)
    # the built-in face records no identity
    assert "identity" not in _gt(renders["none"])[1]


def test_the_seed_decides_the_face(renders):
    (a, _), (again, _), (b, _), (none, _) = (_gt(renders[n]) for n in ("a", "a_again", "b",
                                                                        "none"))
    for arr in ("landmarks_3d_head", "landmarks68_3d_head", "landmarks_2d", "neutral_shape"):
        np.testing.assert_array_equal(getattr(again, arr), getattr(a, arr), err_msg=arr)
    for other, label in ((b, f"identity_seed {OTHER}"), (none, "the built-in face")):
        d = np.linalg.norm(other.landmarks68_3d_head[0] - a.landmarks68_3d_head[0], axis=1)
        assert d.max() > 1.0, f"identity_seed {SEED} vs {label}: {d.max():.3f} mm apart at most"
        assert np.linalg.norm(other.neutral_shape - a.neutral_shape, axis=1).max() > 1.0
    # the neutral frame does not depend on the rest of the spec: the sweep's frame 0 is it
    sweep, _ = _gt(renders["sweep"])
    np.testing.assert_allclose(sweep.landmarks68_3d_head[0], a.landmarks68_3d_head[0],
                               atol=1e-6)


def test_every_expression_moves_an_identitys_landmarks(renders):
    gt, _ = _gt(renders["sweep"])
    assert gt.n_frames == SWEEP_FRAMES and gt.expressions == list(EXPRESSIONS)
    np.testing.assert_array_equal(gt.activations[0], 0.0)
    np.testing.assert_array_equal(gt.activations[1:], np.eye(len(EXPRESSIONS)))
    L = gt.landmarks_3d_head
    moved = {e: float(np.linalg.norm(L[k] - L[0], axis=1).max())
             for k, e in enumerate(EXPRESSIONS, start=1)}
    weak = {e: round(m, 3) for e, m in moved.items() if not m > 1.0}
    assert not weak, f"expressions that move no landmark by more than 1 mm: {weak} (mm)"


def test_recorded_parameters_render_the_same_face(renders):
    (sweep, sdoc), (rep, rdoc) = _gt(renders["sweep"]), _gt(renders["reproduce"])
    assert rdoc["identity"] == {"seed": None, "parameters": sdoc["identity"]["parameters"]}
    for arr in ("landmarks_3d_head", "landmarks68_3d_head", "landmarks_3d_camera",
                "neutral_shape"):
        np.testing.assert_allclose(getattr(rep, arr), getattr(sweep, arr), atol=1e-6,
                                   err_msg=arr)
    np.testing.assert_allclose(rep.landmarks_2d, sweep.landmarks_2d, atol=1e-6)
    np.testing.assert_array_equal(rep.visible, sweep.visible)
