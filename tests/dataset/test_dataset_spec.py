"""Dataset specs: the distribution syntax and the spec's validation, each error naming its
field (pure Python, no Blender)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from facemanifold.dataset import load_dataset_spec, loads_dataset_spec
from facemanifold.dataset.distributions import parse_node
from facemanifold.errors import InputError

DATASETS = Path(__file__).resolve().parents[2] / "scenes" / "datasets"


def _err(text: str) -> str:
    with pytest.raises(InputError) as exc:
        loads_dataset_spec(text)
    return str(exc.value)


# ------------------------------------------------------------------ distributions
def test_distribution_syntax_draws_what_it_says():
    rng = np.random.default_rng(0)
    assert parse_node(3.5, "x").draw(rng) == 3.5
    assert parse_node("joy", "x").draw(rng) == "joy"
    u = [parse_node({"uniform": [2, 3]}, "x").draw(rng) for _ in range(500)]
    assert 2 <= min(u) and max(u) <= 3 and isinstance(u[0], float) and np.ptp(u) > 0.9
    n = [parse_node({"normal": [0, 10], "clip": [-1, 1]}, "x").draw(rng) for _ in range(500)]
    assert min(n) == -1 and max(n) == 1
    i = [parse_node({"int": [1, 3]}, "x").draw(rng) for _ in range(300)]
    assert set(i) == {1, 2, 3} and all(type(v) is int for v in i)
    c = [parse_node({"choice": ["a", "b"], "weights": [1, 0]}, "x").draw(rng) for _ in range(50)]
    assert set(c) == {"a"}
    nested = parse_node({"choice": [{"kind": "solid", "color": [{"uniform": [0, 1]}, 0, 0]}]},
                        "background").draw(rng)
    assert nested["kind"] == "solid" and 0 <= nested["color"][0] <= 1 and nested["color"][1:] == [0, 0]
    assert parse_node([320, 240], "camera.resolution").draw(rng) == [320, 240]


@pytest.mark.parametrize("value, field", [
    ({"uniform": [3, 1]}, "camera.focal_mm.uniform"),
    ({"uniform": [1]}, "camera.focal_mm.uniform"),
    ({"normal": [0, -1]}, "camera.focal_mm.normal"),
    ({"normal": [0, 1], "clip": [2, 1]}, "camera.focal_mm.clip"),
    ({"int": [1.5, 3]}, "camera.focal_mm.int"),
    ({"choice": []}, "camera.focal_mm.choice"),
    ({"choice": [1, 2], "weights": [1]}, "camera.focal_mm.weights"),
    ({"choice": [1, 2], "weights": [0, 0]}, "camera.focal_mm.weights"),
    ({"uniform": [1, 2], "clip": [1, 2]}, "camera.focal_mm.clip"),
    ({"uniform": [1, 2], "int": [1, 2]}, "camera.focal_mm"),
    ({"choice": [{"uniform": [2, 1]}]}, "camera.focal_mm.choice[0].uniform"),
])
def test_bad_distributions_name_their_field(value, field):
    with pytest.raises(InputError) as exc:
        parse_node(value, "camera.focal_mm")
    assert str(exc.value).startswith(field + ":"), str(exc.value)


# ------------------------------------------------------------------ the spec
@pytest.mark.parametrize("text, field", [
    ("fps = 25", "frames"),
    ("frames = {uniform = [10, 20]}", "frames"),  # frames are integers
    ("frames = {int = [0, 20]}", "frames"),
    ("frames = 10\nseed = -1", "seed"),
    ("frames = 10\nquality = {choice = ['preview', 'best']}", "quality"),
    ("frames = 10\nbogus = 1", "bogus"),
    ("frames = 10\n[pose]\nheading = 3", "pose.heading"),
    ("frames = 10\n[pose]\ntrajectory = 'spin'", "pose.trajectory"),
    ("frames = 10\n[pose]\nyaw = {uniform = [-100, 0]}", "pose.yaw"),
    ("frames = 10\n[pose]\ntrajectory = 'walk'\nyaw = {normal = [0, 10]}", "pose.yaw"),
    ("frames = 10\n[pose]\ntranslation_mm = [0, 0]", "pose.translation_mm"),
    ("frames = 10\n[pose]\nstops = 0", "pose.stops"),
    ("frames = 10\n[expressions]\nkind = 'smile'", "expressions.kind"),
    ("frames = 10\n[expressions]\nexpression = {choice = ['joy', 'smile']}", "expressions.expression"),
    ("frames = 10\n[expressions]\nface = 'blink_left'", "expressions.face"),
    ("frames = 10\n[expressions]\napex = {uniform = [0.5, 1.5]}", "expressions.apex"),
    ("frames = 10\n[expressions]\nonset_frames = {uniform = [1, 3]}", "expressions.onset_frames"),
    ("frames = 10\n[occluder]\nprobability = 2", "occluder.probability"),
    ("frames = 10\n[occluder]\ncolor = [0.5, 0.5, 2]", "occluder.color[2]"),
    ("frames = 10\n[occluder]\nwidth = 3", "occluder.width"),
    ("frames = 10\n[camera]\nfocal_mm = {uniform = [50]}", "camera.focal_mm.uniform"),
    ("frames = 10\n[face]\nasset = 'imported'", "face.asset"),
    ("frames = 10\nname = 'a/b'", "name"),
])
def test_spec_errors_name_their_field(text, field):
    msg = _err(text)
    assert msg.startswith(field + ":"), msg


def test_load_names_the_file_and_reports_malformed_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("frames = 10\n[pose]\nstops = -1\n")
    with pytest.raises(InputError, match=r"^bad.toml: pose.stops:"):
        load_dataset_spec(p)
    p.write_text("frames = = 3")
    with pytest.raises(InputError, match="malformed TOML"):
        load_dataset_spec(p)
    with pytest.raises(InputError, match="not found"):
        load_dataset_spec(tmp_path / "missing.toml")


def test_defaults_and_value_sections():
    spec = loads_dataset_spec("frames = 10\n[camera]\nfocal_mm = {uniform = [35, 85]}\n",
                              name="d")
    assert spec.name == "d" and spec.seed == 0 and spec.occluder is None
    assert [s for s, _ in spec.values] == ["camera"]  # only the sections it gives
    assert spec.pose.trajectory.strings() == ("stops",)


@pytest.mark.parametrize("path", sorted(DATASETS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_dataset_specs_draw_valid_scene_specs(path):
    from facemanifold.dataset import draw_item
    from facemanifold.dataset.sampling import check_scene_keys, validate_item

    spec = load_dataset_spec(path)
    check_scene_keys(spec)
    for k in range(40):
        assert validate_item(draw_item(spec, k)) is None, k
