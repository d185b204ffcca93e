"""Drawing item k of a dataset: deterministic per (seed, k), independent of the number of
items and their order, per-section streams, and the trajectories, expression schedules
and occluders the docs promise (pure numpy, no Blender)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from facemanifold.dataset import draw_item, item_seed, loads_dataset_spec
from facemanifold.dataset.sampling import check_scene_keys, validate_item
from facemanifold.errors import InputError
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.scenespec import loads_spec

FULL = """
name = "t"
seed = 11
frames = {int = [20, 60]}
[camera]
resolution = [320, 240]
focal_mm = {uniform = [35, 85]}
distance_mm = {normal = [700, 50], clip = [550, 850]}
[lighting]
jitter = {uniform = [0, 0.2]}
[pose]
trajectory = {choice = ["stops", "walk", "still"]}
yaw = {uniform = [-30, 30]}
pitch = {uniform = [-10, 10]}
roll = {uniform = [-5, 5]}
translation_mm = [{uniform = [-20, 20]}, {uniform = [-10, 10]}, {uniform = [-40, 40]}]
[expressions]
events = {int = [0, 4]}
[occluder]
probability = 0.5
"""


@pytest.fixture(scope="module")
def spec():
    return loads_dataset_spec(FULL)


def test_item_is_deterministic_and_independent_of_count_and_order(spec):
    forward = [draw_item(spec, k) for k in range(30)]
    backward = [draw_item(spec, k) for k in reversed(range(30))][::-1]
    assert [i.scene for i in forward] == [i.scene for i in backward]
    again = loads_dataset_spec(FULL)  # a fresh parse draws the same
    assert draw_item(again, 17).spec_text() == forward[17].spec_text()
    # items differ from each other, and another dataset seed changes them
    assert len({i.spec_text() for i in forward}) == 30
    other = loads_dataset_spec(FULL.replace("seed = 11", "seed = 12"))
    assert draw_item(other, 17).scene["pose"] != forward[17].scene["pose"]
    assert forward[17].seed == item_seed(11, 17) and 0 <= forward[17].seed < 2**31
    assert forward[17].name == "t_000017"


def test_sections_draw_from_their_own_streams(spec):
    """Changing the occluder's distributions leaves every other section's draws alone."""
    changed = loads_dataset_spec(FULL.replace("probability = 0.5", "probability = 0.9\n"
                                              "depth_mm = {uniform = [120, 130]}"))
    for k in range(10):
        a, b = draw_item(spec, k).scene, draw_item(changed, k).scene
        for key in ("frames", "camera", "lighting", "pose", "expressions", "seed"):
            assert a.get(key) == b.get(key), (k, key)


def test_every_item_is_a_valid_scene_spec_that_round_trips(spec):
    for k in range(40):
        item = draw_item(spec, k)
        assert validate_item(item) is None, k
        assert tomllib.loads(item.spec_text()) == item.scene
        s = loads_spec(item.spec_text(), name=item.name)
        assert s.frames == item.scene["frames"] and s.seed == item.seed


def test_pose_trajectories_stay_in_their_ranges(spec):
    kinds = set()
    for k in range(60):
        item = draw_item(spec, k)
        s = loads_spec(item.spec_text())
        eul, t = s.euler_deg(), s.head_translation_mm() - [0, 0, s.camera.distance_mm]
        assert np.all(np.abs(eul[:, 0]) <= 30 + 1e-9) and np.all(np.abs(eul[:, 1]) <= 10 + 1e-9)
        assert np.all(np.abs(eul[:, 2]) <= 5 + 1e-9)
        assert np.all(np.abs(t) <= np.array([20, 10, 40]) + 1e-9)
        kind = item.draw["trajectory"]
        kinds.add(kind)
        frames = [p["frame"] for p in item.scene["pose"]]
        if kind == "walk":  # a key every frame, smooth: no jump larger than a few degrees
            assert frames == list(range(s.frames))
            assert np.abs(np.diff(eul, axis=0)).max() < 6
        elif kind == "still":
            assert len(frames) == 1 and np.ptp(eul, axis=0).max() == 0
        else:  # keyed stops: first at frame 0, the last pose held to the end
            assert frames[0] == 0 and frames[-1] == s.frames - 1
    assert kinds == {"stops", "walk", "still"}


def test_expression_schedules_cover_every_kind_and_stay_in_their_slots(spec):
    kinds, seen = set(), set()
    for k in range(80):
        item = draw_item(spec, k)
        s = loads_spec(item.spec_text())
        A = s.activations()
        events = item.draw["expressions"]
        n = len(events)
        for i, ev in enumerate(events):
            kinds.add(ev["kind"])
            seen.update(ev["values"])
            f0, f1, f2, f3 = ev["frames"]
            assert f0 < f1 <= f2 < f3 <= s.frames - 1
            lo, hi = (i * s.frames) // n, ((i + 1) * s.frames) // n - 1
            assert lo <= f0 and f3 <= hi  # its own slot: events never overlap
            for e, v in ev["values"].items():
                assert A[f1, EXPRESSIONS.index(e)] == pytest.approx(v)
                assert A[f0, EXPRESSIONS.index(e)] == 0 and A[f3, EXPRESSIONS.index(e)] == 0
            if ev["kind"] == "mixture":
                face, eye = ev["values"]
                assert face in EXPRESSIONS[:5] and eye in EXPRESSIONS[5:]
            if ev["kind"] == "partial":
                assert 0.3 <= next(iter(ev["values"].values())) <= 0.8
            if ev["kind"] == "blink":
                assert f3 - f0 <= 8 and next(iter(ev["values"])) in EXPRESSIONS[5:]
        if not events:
            assert "expressions" not in item.scene and np.all(A == 0)
    assert kinds == {"single", "mixture", "partial", "blink"}
    assert seen == set(EXPRESSIONS)


def test_occluder_appears_with_its_probability_and_crosses_the_face(spec):
    n = 200
    present = 0
    for k in range(n):
        item = draw_item(spec, k)
        occ = item.scene.get("occluder")
        assert (occ is not None) == item.draw["occluder"]
        if occ is None:
            continue
        present += 1
        s = loads_spec(item.spec_text())
        pos = s.occluder_positions_mm()
        head = s.head_translation_mm()
        f0, f1 = occ["keys"][0]["frame"], occ["keys"][-1]["frame"]
        sweep = slice(f0, f1 + 1)
        assert np.all(pos[sweep, 2] < head[sweep, 2] - 50)  # in front of the face throughout
        x0, x1 = occ["keys"][0]["position_mm"][0], occ["keys"][-1]["position_mm"][0]
        mid = (f0 + f1) // 2
        assert np.sign(x0 - head[mid, 0]) != np.sign(x1 - head[mid, 0])  # side to side
    assert 0.4 * n < present < 0.6 * n


def test_short_clips_and_tight_slots():
    spec = loads_dataset_spec("frames = {int = [1, 4]}\n[expressions]\nevents = 3\n"
                              "[occluder]\n[pose]\ntrajectory = {choice = ['stops', 'walk']}")
    for k in range(50):
        assert validate_item(draw_item(spec, k)) is None, k


def test_identity_and_appearance_draws_at_the_dict_level():
    """The identity and appearance sections are drawn key by key into the scene spec (the
    renderer validates their names); nested choices pick whole tables."""
    spec = loads_dataset_spec("""
frames = 5
[face]
identity_seed = {int = [0, 2]}
[face.identity]
jaw_width = {uniform = [-1, 1]}
[lighting]
rig = {choice = ["studio", "side", "dim"]}
[background]
choice = [{kind = "solid", color = [0.2, 0.2, 0.2]},
          {kind = "texture", texture_seed = {int = [0, 1000]}}]
[video]
noise_sigma = {uniform = [0, 4]}
crf = {int = [18, 28]}
""")
    seeds, rigs, kinds = set(), set(), set()
    for k in range(60):
        sc = draw_item(spec, k).scene
        seeds.add(sc["face"]["identity_seed"])
        assert -1 <= sc["face"]["identity"]["jaw_width"] <= 1
        rigs.add(sc["lighting"]["rig"])
        bg = sc["background"]
        kinds.add(bg["kind"])
        assert set(bg) == ({"kind", "color"} if bg["kind"] == "solid" else {"kind", "texture_seed"})
        assert 0 <= sc["video"]["noise_sigma"] <= 4 and 18 <= sc["video"]["crf"] <= 28
        assert tomllib.loads(draw_item(spec, k).spec_text()) == sc
    assert seeds == {0, 1, 2} and rigs == {"studio", "side", "dim"} and kinds == {"solid", "texture"}
    # no section is written that the dataset spec does not give
    plain = draw_item(loads_dataset_spec("frames = 40"), 0).scene
    assert set(plain) == {"name", "fps", "frames", "seed", "quality", "pose", "expressions"}


def test_unknown_scene_keys_are_refused_up_front():
    spec = loads_dataset_spec("frames = 5\n[camera]\nheading = {uniform = [0, 1]}")
    with pytest.raises(InputError, match=r"^camera.heading: unknown key"):
        check_scene_keys(spec)
    # a bad draw of a known key is the item's failure, not the spec's
    spec = loads_dataset_spec("frames = 5\n[camera]\ndistance_mm = {choice = [650, 20]}")
    check_scene_keys(spec)
    errors = {validate_item(draw_item(spec, k)) for k in range(20)}
    assert None in errors and any(e and e.startswith("camera.distance_mm") for e in errors)


def test_item_number_is_checked(spec):
    with pytest.raises(InputError, match="item"):
        draw_item(spec, -1)
