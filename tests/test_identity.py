"""Identities of the built-in face (facemanifold.identity, no Blender): the seeded draw,
its bounds, the groundtruth record's round trip, checked overrides, derived colours, the
scene spec's ``[face] identity_seed`` / ``[face.identity]`` keys, and the parameter table
in scenes/README.md.

Written over :data:`PARAMETERS` (the table may still grow): no test names a shape
parameter; where one needs a numeric and a choice parameter it picks them by kind.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from _schema_fixtures import validate

from facemanifold.errors import InputError
from facemanifold.identity import (
    DEFAULT_VALUES,
    GREY_AGES,
    HAIR_COLOURS,
    MAX_IDENTITY_SEED,
    PARAMETER_NAMES,
    PARAMETERS,
    check_value,
    draw_identity,
    identity_from_dict,
    make_identity,
    parameter_table,
)
from facemanifold.scenespec import loads_spec

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "scenes" / "README.md"
NUMERIC = next(p for p in PARAMETERS if p.kind in ("normal", "uniform"))
CHOICE = next(p for p in PARAMETERS if p.kind == "choice")
SEEDS = range(200)
BODY = "[[pose]]\nframe = 0\nyaw = 5\n"  # after [face]: a spec's top keys come first


def _spec(face: str):
    return loads_spec(f"frames = 2\n{face}\n{BODY}")


def _bad_values(p) -> list:
    """Values ``p`` refuses: wrong types, and out of its range or options."""
    if p.kind == "choice":
        return ["not_an_option", 1, None]
    if p.kind == "seed":
        return [-1, MAX_IDENTITY_SEED + 1, 1.5, True, "7"]
    lo, hi = p.bounds
    return [hi + 0.01 * (hi - lo) + 1e-6, lo - 0.01 * (hi - lo) - 1e-6, "0.1", True, None,
            float("nan")]


# --------------------------------------------------------------------------- the draw


def test_draw_is_deterministic_and_depends_on_the_seed():
    a, b = draw_identity(11), draw_identity(11)
    assert a == b and a.seed == 11
    assert [n for n, _ in a.values] == list(PARAMETER_NAMES)
    others = [draw_identity(s) for s in (12, 0, MAX_IDENTITY_SEED)]
    for o in others:
        # every continuous parameter differs (a tie has probability zero)
        for p in PARAMETERS:
            if p.kind in ("normal", "uniform", "seed"):
                assert o[p.name] != a[p.name], p.name


def test_every_drawn_value_lies_in_its_bounds_or_options():
    seen = {p.name: set() for p in PARAMETERS if p.kind == "choice"}
    for s in SEEDS:
        ident = draw_identity(s)
        for p in PARAMETERS:
            v = ident[p.name]
            if p.kind == "choice":
                assert v in p.options, (s, p.name, v)
                seen[p.name].add(v)
                continue
            lo, hi = p.bounds
            assert not isinstance(v, bool) and lo <= v <= hi, (s, p.name, v)
            assert isinstance(v, int if p.kind == "seed" else float), (s, p.name, v)
            assert check_value(p.name, v) == v
    # 200 draws reach every option of weight >= 4 % (the rarest misses with p < 1e-3)
    for p in PARAMETERS:
        if p.kind == "choice":
            common = {o for o, w in zip(p.options, p.weights) if w / sum(p.weights) >= 0.04}
            assert common <= seen[p.name], p.name


def test_draws_spread_over_their_distributions():
    """Means and spreads follow the table: normal parameters centre on ``a`` with sd near
    ``b`` (clipping at 2.5 sd trims little), uniform ones cover their range."""
    draws = [draw_identity(s) for s in range(400)]
    for p in PARAMETERS:
        if p.kind not in ("normal", "uniform"):
            continue
        x = np.array([d[p.name] for d in draws])
        lo, hi = p.support
        if p.kind == "normal":
            assert abs(x.mean() - p.a) < 0.2 * p.b, p.name
            assert 0.8 * p.b < x.std() < 1.2 * p.b, p.name
        else:
            assert x.min() < lo + 0.05 * (hi - lo) and x.max() > hi - 0.05 * (hi - lo), p.name


@pytest.mark.parametrize("seed", [-1, MAX_IDENTITY_SEED + 1, True, False, 3.0, "3", None])
def test_draw_refuses_bad_seeds(seed):
    with pytest.raises(InputError, match=r"^face\.identity_seed: must be an integer"):
        draw_identity(seed)


def test_draw_accepts_the_ends_of_the_seed_space():
    assert draw_identity(0).seed == 0
    assert draw_identity(MAX_IDENTITY_SEED).seed == MAX_IDENTITY_SEED


# --------------------------------------------------------------------------- records


@pytest.mark.parametrize("ident", [draw_identity(3), draw_identity(MAX_IDENTITY_SEED),
                                   make_identity(None, {}),
                                   make_identity(5, {CHOICE.name: CHOICE.options[-1]})],
                         ids=["seed3", "seedmax", "default", "override"])
def test_groundtruth_record_round_trips(ident):
    doc = ident.to_dict()
    assert set(doc) == {"seed", "parameters"} and doc["seed"] == ident.seed
    assert list(doc["parameters"]) == list(PARAMETER_NAMES)
    back = identity_from_dict(json.loads(json.dumps(doc)))  # through groundtruth.json's text
    assert back == ident
    assert back.to_dict() == doc


def test_record_errors_name_the_field():
    doc = draw_identity(4).to_dict()
    with pytest.raises(InputError, match=r"^identity: expected"):
        identity_from_dict([])
    with pytest.raises(InputError, match=r"^identity: expected"):
        identity_from_dict({"seed": 4})
    missing = {**doc, "parameters": {k: v for k, v in doc["parameters"].items()
                                     if k != NUMERIC.name}}
    with pytest.raises(InputError, match=rf"^identity\.parameters: missing {NUMERIC.name}$"):
        identity_from_dict(missing)
    bad = {**doc, "parameters": {**doc["parameters"], CHOICE.name: "not_an_option"}}
    with pytest.raises(InputError, match=rf"^identity\.parameters\.{CHOICE.name}: must be one of"):
        identity_from_dict(bad)
    with pytest.raises(InputError, match=r"^identity\.seed: must be an integer or null"):
        identity_from_dict({**doc, "seed": "4"})


def test_no_seed_gives_the_built_in_face():
    ident = make_identity(None, {})
    assert ident.seed is None and ident.as_dict() == DEFAULT_VALUES
    assert make_identity() == ident
    assert list(DEFAULT_VALUES) != [] and set(DEFAULT_VALUES) == set(PARAMETER_NAMES)
    for name, v in DEFAULT_VALUES.items():
        assert check_value(name, v) == v, name  # the defaults are valid values
    # shape parameters are 0 on the built-in face
    for p in PARAMETERS:
        if p.kind == "normal" and p.a == 0:
            assert DEFAULT_VALUES[p.name] == 0.0, p.name


def test_overrides_replace_single_values():
    lo, hi = NUMERIC.bounds
    value = lo + 0.25 * (hi - lo)
    option = next(o for o in CHOICE.options if o != draw_identity(9)[CHOICE.name])
    ident = make_identity(9, {NUMERIC.name: value, CHOICE.name: option})
    drawn = draw_identity(9).as_dict()
    assert ident.seed == 9
    assert ident[NUMERIC.name] == value and ident[CHOICE.name] == option
    assert {k: v for k, v in ident.as_dict().items() if k not in (NUMERIC.name, CHOICE.name)} \
        == {k: v for k, v in drawn.items() if k not in (NUMERIC.name, CHOICE.name)}
    # an integer for a numeric parameter is a number (TOML's 0 for 0.0)
    p = next(p for p in PARAMETERS if p.kind in ("normal", "uniform")
             and math.floor(p.bounds[1]) >= p.bounds[0])
    n = math.floor(p.bounds[1])
    assert make_identity(None, {p.name: n})[p.name] == n
    assert isinstance(make_identity(None, {p.name: n})[p.name], float)
    # without a seed the overrides sit on the built-in face
    base = make_identity(None, {NUMERIC.name: value})
    assert base.as_dict() == {**DEFAULT_VALUES, NUMERIC.name: value}
    # every value of every parameter's range can be given: its bounds and every option
    for p in PARAMETERS:
        for v in (p.options if p.kind == "choice" else p.bounds):
            assert make_identity(None, {p.name: v})[p.name] == v, (p.name, v)


def test_unknown_override_is_named():
    with pytest.raises(InputError, match=r"^face\.identity\.no_such_thing: unknown identity "
                                         r"parameter \(known: "):
        make_identity(None, {"no_such_thing": 0.0})


@pytest.mark.parametrize("p", PARAMETERS, ids=lambda p: p.name)
def test_bad_override_values_are_named(p):
    for v in _bad_values(p):
        with pytest.raises(InputError, match=rf"^face\.identity\.{p.name}: must "):
            make_identity(None, {p.name: v})
        with pytest.raises(InputError, match=rf"^face\.identity\.{p.name}: must "):
            make_identity(1, {p.name: v})


# --------------------------------------------------------------------------- colours


@pytest.mark.parametrize("undertone", [-1.0, 0.0, 1.0])
def test_skin_darkens_as_skin_tone_grows(undertone):
    tones = np.linspace(0.0, 1.0, 41)
    rgb = np.array([make_identity(None, {"skin_tone": t, "skin_undertone": undertone}).skin_rgb()
                    for t in tones])
    assert rgb.shape == (41, 3) and np.all((rgb >= 0) & (rgb <= 1))
    assert np.all(np.diff(rgb, axis=0) <= 1e-12)  # no channel brightens
    luminance = rgb @ np.array([0.2126, 0.7152, 0.0722])  # linear Rec.709
    assert np.all(np.diff(luminance) < 0)
    assert luminance[0] > 10 * luminance[-1]  # light to dark, not a shade


def test_undertone_warms_the_skin():
    cool, warm = (make_identity(None, {"skin_undertone": u}).skin_rgb() for u in (-1.0, 1.0))
    assert warm[0] > cool[0] and warm[2] < cool[2]


@pytest.mark.parametrize("colour", list(HAIR_COLOURS))
def test_hair_greys_with_age(colour):
    ages = np.linspace(18.0, 95.0, 78)
    idents = [make_identity(None, {"hair_colour": colour, "age": a}) for a in ages]
    grey = np.array([i.grey_share() for i in idents])
    assert np.all(np.diff(grey) >= 0) and grey[0] == 0 and grey[-1] > 0.5
    young = ages <= GREY_AGES[0]
    assert np.all(grey[young] == 0) and np.all(np.diff(grey[~young]) > 0)
    hair = np.array([np.concatenate(i.hair_rgb()) for i in idents])  # dark + light strands
    np.testing.assert_allclose(hair[young], np.concatenate(HAIR_COLOURS[colour])[None]
                               .repeat(young.sum(), 0))
    # greyer: every colour converges on the same grey, so the distance to another
    # colour's hair of the same age shrinks steadily
    other = next(c for c in HAIR_COLOURS if c != colour)
    them = np.array([np.concatenate(make_identity(None, {"hair_colour": other, "age": a})
                                    .hair_rgb()) for a in ages])
    gap = np.linalg.norm(hair - them, axis=1)
    assert np.all(np.diff(gap[~young]) < 0)
    np.testing.assert_allclose(gap, gap[0] * (1 - grey), rtol=1e-9)


# --------------------------------------------------------------------------- scene specs


def test_identity_seed_in_a_spec():
    spec = _spec("[face]\nidentity_seed = 42")
    assert spec.face.identity == draw_identity(42)
    assert _spec('[face]\nasset = "builtin"\nidentity_seed = 0').face.identity == draw_identity(0)


def test_face_identity_table_in_a_spec():
    lo, hi = NUMERIC.bounds
    value = lo + 0.75 * (hi - lo)
    option = CHOICE.options[-1]
    table = f'[face.identity]\n{NUMERIC.name} = {value!r}\n{CHOICE.name} = "{option}"'
    seeded = _spec(f"[face]\nidentity_seed = 42\n{table}").face.identity
    assert seeded == make_identity(42, {NUMERIC.name: value, CHOICE.name: option})
    assert seeded[NUMERIC.name] == value and seeded[CHOICE.name] == option
    alone = _spec(table).face.identity  # [face.identity] alone: on the built-in face
    assert alone.seed is None
    assert alone.as_dict() == {**DEFAULT_VALUES, NUMERIC.name: value, CHOICE.name: option}
    # every parameter given: the record of a drawn identity, as [face.identity]
    drawn = draw_identity(77).as_dict()
    rows = "\n".join(f"{k} = {json.dumps(v)}" for k, v in drawn.items())
    full = _spec(f"[face.identity]\n{rows}").face.identity
    assert full.seed is None and full.as_dict() == drawn


def test_no_identity_keys_is_the_built_in_face():
    assert _spec("").face.identity is None
    assert _spec('[face]\nasset = "builtin"').face.identity is None


@pytest.mark.parametrize("value", ["-1", '"7"', "1.5", "true", str(MAX_IDENTITY_SEED + 1)])
def test_bad_identity_seed_in_a_spec_is_named(value):
    with pytest.raises(InputError, match=r"^face\.identity_seed: must "):
        _spec(f"[face]\nidentity_seed = {value}")


def test_bad_face_identity_in_a_spec_is_named():
    with pytest.raises(InputError, match=r"^face\.identity\.no_such_thing: unknown identity"):
        _spec("[face]\nidentity_seed = 1\n[face.identity]\nno_such_thing = 1.0")
    hi = NUMERIC.bounds[1]
    with pytest.raises(InputError, match=rf"^face\.identity\.{NUMERIC.name}: must lie in"):
        _spec(f"[face.identity]\n{NUMERIC.name} = {hi + 1.0!r}")
    with pytest.raises(InputError, match=rf"^face\.identity\.{NUMERIC.name}: must be a finite"):
        _spec(f'[face.identity]\n{NUMERIC.name} = "big"')
    with pytest.raises(InputError, match=rf"^face\.identity\.{CHOICE.name}: must be one of"):
        _spec(f'[face.identity]\n{CHOICE.name} = "not_an_option"')
    with pytest.raises(InputError, match=r"^face\.identity: must be a table"):
        _spec("[face]\nidentity = 3")
    with pytest.raises(InputError, match=r"^face\.identity_sed: unknown key"):
        _spec("[face]\nidentity_sed = 3")


@pytest.mark.parametrize("key, text", [
    ("identity_seed", "identity_seed = 3\n"),
    ("identity", f"[face.identity]\n{NUMERIC.name} = 0.0\n"),
])
def test_identity_keys_refused_on_an_imported_face(tmp_path, key, text):
    (tmp_path / "face.ply").write_text("ply\n")
    (tmp_path / "lm.json").write_text(json.dumps({"ibug68_vertex_indices": list(range(68))}))
    head = '[face]\nasset = "imported"\nmesh = "face.ply"\nlandmarks = "lm.json"\n'
    with pytest.raises(InputError, match=rf"^face\.{key}: identities belong to the built-in "
                                         r"face \(asset = \"builtin\"\)"):
        loads_spec(f"frames = 2\n{head}{text}{BODY}", base=tmp_path)


# --------------------------------------------------------------------------- schemas


def test_groundtruth_schema_describes_the_identity_record(tmp_path):
    from facemanifold.testing.shapes import synthetic_render

    render = synthetic_render(tmp_path / "r", "joy", n_frames=2)
    doc = json.loads((render / "groundtruth.json").read_text())
    for ident in (draw_identity(3), make_identity(None, {})):
        validate("groundtruth", {**doc, "identity": json.loads(json.dumps(ident.to_dict()))})
    rec = draw_identity(3).to_dict()
    for bad in ({**rec, "seed": "3"}, {**rec, "seed": -1}, {"seed": 3},
                {**rec, "parameters": list(rec["parameters"])},
                {**rec, "parameters": {**rec["parameters"], CHOICE.name: [1]}},
                {**rec, "extra": 1}):
        with pytest.raises(jsonschema.ValidationError):
            validate("groundtruth", {**doc, "identity": bad})


def test_scene_schema_takes_identity_keys_on_the_built_in_face_only():
    quick = tomllib.loads((ROOT / "scenes" / "quick.toml").read_text(encoding="utf-8"))
    drawn = draw_identity(8).as_dict()
    for face in ({"identity_seed": 8}, {"asset": "builtin", "identity_seed": 0},
                 {"identity": drawn},
                 {"identity_seed": 8, "identity": {CHOICE.name: CHOICE.options[0]}}):
        validate("scene", {**quick, "face": face})
    imported = {"asset": "imported", "mesh": "m.obj", "landmarks": "m.json"}
    validate("scene", {**quick, "face": imported})
    for face in ({**imported, "identity_seed": 1}, {**imported, "identity": {}},
                 {"identity_seed": -1}, {"identity_seed": "1"}, {"identity": 3},
                 {"identity_sed": 1}):
        with pytest.raises(jsonschema.ValidationError):
            validate("scene", {**quick, "face": face})


# --------------------------------------------------------------------------- the README


def render_parameter_table(rows: list[dict]) -> str:
    """scenes/README.md's identity table (markdown) from :func:`parameter_table` rows."""
    def cell(s: str) -> str:
        return s.replace("|", "\\|")

    lines = ["| name | distribution | unit | meaning |", "|---|---|---|---|"]
    lines += [f"| `{r['name']}` | {cell(r['distribution'])} | {cell(r['unit'])} | "
              f"{cell(r['meaning'])} |" for r in rows]
    return "\n".join(lines)


def test_readme_identity_table_is_the_parameter_table():
    expected = render_parameter_table(parameter_table())
    m = re.search(r"<!-- identity-table:start -->\n(.*?)\n?<!-- identity-table:end -->",
                  README.read_text(encoding="utf-8"), re.S)
    assert m is not None, "scenes/README.md: no <!-- identity-table:start/end --> markers"
    if m.group(1).strip() != expected:
        print(expected)
        pytest.fail("scenes/README.md's identity table differs from "
                    "facemanifold.identity.parameter_table(); paste this between the "
                    f"markers:\n\n{expected}\n")
    assert [r["name"] for r in parameter_table()] == list(PARAMETER_NAMES)
