"""Dataset specs: TOML files giving distributions over everything a scene spec fixes
(format in scenes/datasets/README.md).

A dataset spec is parsed and validated here (every error names its field by its dotted
path, as scene specs do); :mod:`facemanifold.dataset.sampling` draws item k's scene spec
from it. Values use the distribution syntax of :mod:`facemanifold.dataset.distributions`.

Sections
--------
- top level: ``name``, ``seed`` (the dataset seed), ``frames``, ``fps``, ``quality``,
  ``samples`` (all but ``name`` and ``seed`` may be distributions);
- value sections ``[face]``, ``[camera]``, ``[world]``, ``[lighting]``, ``[background]``,
  ``[video]`` and ``lights``: each key is drawn and written under the same key of the item's
  scene spec (the scene spec validates the names and ranges; a section is written only
  when the dataset spec has it);
- ``[pose]``: the head-pose trajectory (``stops``, ``walk`` or ``still``) within ranges;
- ``[expressions]``: the expression schedule (single expressions, face + eye mixtures,
  partial activations, blinks);
- ``[occluder]``: an occluder sweeping across the face, present with a probability.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from facemanifold.dataset.distributions import (
    Node,
    Vector,
    expect_number,
    expect_string,
    parse_node,
)
from facemanifold.errors import InputError
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.scenespec import OCCLUDER_SHAPES, QUALITIES, _Section

#: eye actions (the paper's eye group) and the five face expressions
EYE_ACTIONS: tuple[str, ...] = ("eyes_close", "blink_left", "blink_right")
FACE_EXPRESSIONS: tuple[str, ...] = tuple(e for e in EXPRESSIONS if e not in EYE_ACTIONS)
TRAJECTORIES = ("stops", "walk", "still")
EVENT_KINDS = ("single", "mixture", "partial", "blink")
#: sections copied into the item's scene spec key by key, each value drawn
VALUE_SECTIONS = ("face", "camera", "world", "lighting", "background", "video", "lights")
_TOP_KEYS = {"name", "seed", "frames", "fps", "quality", "samples", "pose", "expressions",
             "occluder", *VALUE_SECTIONS}


@dataclass(frozen=True)
class PoseDist:
    """Head-pose trajectory: ``stops`` (keyed poses, smoothstep between), ``walk`` (a smooth
    reflected random walk, a key every frame) or ``still`` (one pose)."""

    trajectory: Node
    yaw: Node  # degrees
    pitch: Node
    roll: Node
    translation_mm: tuple[Node, Node, Node]  # camera axes, offset from [0, 0, distance_mm]
    stops: Node  # stops: number of keyed poses
    hold_frames: Node  # stops: frames each pose is held
    step_frames: Node  # walk: frames between control points
    step_deg: Node  # walk: sd of a control point's step, degrees
    step_mm: Node  # walk: sd of a control point's step, mm


@dataclass(frozen=True)
class ExpressionDist:
    """Expression schedule: ``events`` events in turn, each of a drawn ``kind``."""

    events: Node
    kind: Node
    expression: Node  # single / partial
    face: Node  # mixture: the face expression
    eye: Node  # mixture: the eye action
    blink: Node  # blink: which eye action
    apex: Node  # single / mixture apex activation
    partial_apex: Node
    blink_apex: Node
    onset_frames: Node
    hold_frames: Node
    offset_frames: Node
    blink_close_frames: Node
    blink_hold_frames: Node
    blink_open_frames: Node


@dataclass(frozen=True)
class OccluderDist:
    """An occluder that sweeps across the face in front of it, in a drawn share of items."""

    probability: float
    shape: Node
    size_mm: Node  # 3 extents
    color: Node  # 3 values in [0, 1]
    depth_mm: Node  # in front of the head centre, towards the camera
    height_mm: Node  # vertical offset of the path (camera y, down) from the head centre
    sweep_frames: Node  # frames to cross the face (at most the clip)


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    seed: int
    frames: Node
    fps: Node
    quality: Node
    samples: Node | None
    values: tuple[tuple[str, Node], ...]  # (section, node) of the value sections given
    pose: PoseDist
    expressions: ExpressionDist
    occluder: OccluderDist | None
    source: Path | None = None
    raw: dict = field(default_factory=dict, compare=False)


# --------------------------------------------------------------------------- parsing


def _node(sec: _Section, key: str, default) -> Node:
    """The node at ``sec.key`` (``default`` parsed when absent)."""
    value = sec.get(key, default) if sec.has(key) else default
    return parse_node(value, sec.name(key))


def _vector3(sec: _Section, key: str, default, **bounds) -> Node:
    node = _node(sec, key, default)
    if not isinstance(node, Vector) or len(node.items) != 3:
        raise InputError(f"{node.path}: must be a list of 3 values or distributions")
    for item in node.items:
        expect_number(item, **bounds)
    return node


def _count(sec: _Section, key: str, default, ge: int) -> Node:
    return expect_number(_node(sec, key, default), ge=ge, integer=True)


def _parse_pose(table) -> PoseDist:
    ps = _Section(table, "pose")
    traj = expect_string(_node(ps, "trajectory", "stops"), TRAJECTORIES)
    walk = "walk" in traj.strings()
    pose = PoseDist(
        trajectory=traj,
        yaw=expect_number(_node(ps, "yaw", {"uniform": [-30.0, 30.0]}), ge=-90, le=90,
                          bounded=walk),
        pitch=expect_number(_node(ps, "pitch", {"uniform": [-15.0, 15.0]}), ge=-60, le=60,
                            bounded=walk),
        roll=expect_number(_node(ps, "roll", {"uniform": [-10.0, 10.0]}), ge=-90, le=90,
                           bounded=walk),
        translation_mm=tuple(_vector3(ps, "translation_mm", [
            {"uniform": [-20.0, 20.0]}, {"uniform": [-15.0, 15.0]}, {"uniform": [-40.0, 40.0]}],
            bounded=walk).items),
        stops=_count(ps, "stops", {"int": [2, 4]}, 1),
        hold_frames=_count(ps, "hold_frames", {"int": [0, 6]}, 0),
        step_frames=_count(ps, "step_frames", 10, 1),
        step_deg=expect_number(_node(ps, "step_deg", 6.0), ge=0),
        step_mm=expect_number(_node(ps, "step_mm", 8.0), ge=0),
    )
    ps.done()
    return pose


def _parse_expressions(table) -> ExpressionDist:
    es = _Section(table, "expressions")
    unit = {"ge": 0.0, "le": 1.0}
    ex = ExpressionDist(
        events=_count(es, "events", {"int": [1, 3]}, 0),
        kind=expect_string(_node(es, "kind", {"choice": list(EVENT_KINDS),
                                              "weights": [0.4, 0.25, 0.15, 0.2]}), EVENT_KINDS),
        expression=expect_string(_node(es, "expression", {"choice": list(EXPRESSIONS)}),
                                 EXPRESSIONS),
        face=expect_string(_node(es, "face", {"choice": list(FACE_EXPRESSIONS)}),
                           FACE_EXPRESSIONS),
        eye=expect_string(_node(es, "eye", {"choice": list(EYE_ACTIONS)}), EYE_ACTIONS),
        blink=expect_string(_node(es, "blink", {"choice": list(EYE_ACTIONS),
                                                "weights": [0.6, 0.2, 0.2]}), EYE_ACTIONS),
        apex=expect_number(_node(es, "apex", 1.0), **unit),
        partial_apex=expect_number(_node(es, "partial_apex", {"uniform": [0.3, 0.8]}), **unit),
        blink_apex=expect_number(_node(es, "blink_apex", 1.0), **unit),
        onset_frames=_count(es, "onset_frames", {"int": [4, 10]}, 1),
        hold_frames=_count(es, "hold_frames", {"int": [2, 8]}, 0),
        offset_frames=_count(es, "offset_frames", {"int": [4, 10]}, 1),
        blink_close_frames=_count(es, "blink_close_frames", {"int": [1, 3]}, 1),
        blink_hold_frames=_count(es, "blink_hold_frames", {"int": [0, 1]}, 0),
        blink_open_frames=_count(es, "blink_open_frames", {"int": [2, 4]}, 1),
    )
    es.done()
    return ex


def _parse_occluder(table) -> OccluderDist:
    os_ = _Section(table, "occluder")
    occ = OccluderDist(
        probability=os_.number("probability", 1.0, ge=0.0, le=1.0),
        shape=expect_string(_node(os_, "shape", {"choice": list(OCCLUDER_SHAPES)}),
                            OCCLUDER_SHAPES),
        size_mm=_vector3(os_, "size_mm", [{"uniform": [60.0, 100.0]},
                                          {"uniform": [80.0, 130.0]},
                                          {"uniform": [20.0, 40.0]}], ge=1.0),
        color=_vector3(os_, "color", [{"uniform": [0.35, 0.7]}, {"uniform": [0.25, 0.55]},
                                      {"uniform": [0.2, 0.45]}], ge=0.0, le=1.0),
        depth_mm=expect_number(_node(os_, "depth_mm", {"uniform": [100.0, 160.0]}), ge=0.0),
        height_mm=expect_number(_node(os_, "height_mm", {"uniform": [-40.0, 40.0]})),
        sweep_frames=_count(os_, "sweep_frames", {"int": [20, 40]}, 1),
    )
    os_.done()
    return occ


def parse_dataset_spec(doc: dict, *, source: Path | None = None) -> DatasetSpec:
    """Validate a parsed TOML document (dict) into a :class:`DatasetSpec`."""
    top = _Section(doc, "")
    name = top.string("name", source.stem if source is not None else "dataset")
    if not name or any(c in name for c in "/\\\0"):
        raise InputError(f"name: must be a non-empty name without path separators, got {name!r}")
    seed = top.integer("seed", 0, ge=0)
    frames = _count(top, "frames", None, 1) if top.has("frames") else None
    if frames is None:
        raise InputError("frames: required (a number of frames or a distribution of them)")
    fps = expect_number(_node(top, "fps", 25.0), ge=1e-6)
    quality = expect_string(_node(top, "quality", "preview"), QUALITIES)
    samples = _count(top, "samples", None, 1) if top.has("samples") else None
    values = []
    for sec in VALUE_SECTIONS:
        if sec not in doc:
            continue
        node = parse_node(top.get(sec), sec)
        if sec == "face":
            asset = node.get("asset") if hasattr(node, "get") else None
            if asset is not None and asset.strings() != ("builtin",):
                raise InputError("face.asset: a dataset draws built-in faces only (identity_seed, "
                                 "[face.identity]); render imported faces with scene specs")
        values.append((sec, node))
    pose = _parse_pose(top.get("pose", {}))
    expressions = _parse_expressions(top.get("expressions", {}))
    occluder = _parse_occluder(top.get("occluder")) if "occluder" in doc else None
    top.done(_TOP_KEYS)
    return DatasetSpec(name=name, seed=seed, frames=frames, fps=fps, quality=quality,
                       samples=samples, values=tuple(values), pose=pose,
                       expressions=expressions, occluder=occluder, source=source, raw=doc)


def loads_dataset_spec(text: str, *, name: str = "dataset") -> DatasetSpec:
    """Validate a dataset spec given as TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{name}: malformed TOML ({exc})") from None
    if "name" not in doc:
        doc = {"name": name, **doc}
    return parse_dataset_spec(doc)


def load_dataset_spec(path: str | os.PathLike) -> DatasetSpec:
    """Read and validate a dataset spec TOML file; errors are ``InputError`` naming the field."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"dataset spec not found: {path}")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: malformed TOML ({exc})") from None
    try:
        return parse_dataset_spec(doc, source=path.resolve())
    except InputError as exc:
        raise InputError(f"{path.name}: {exc}") from None
