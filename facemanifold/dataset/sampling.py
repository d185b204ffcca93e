"""Item k of a dataset: its seed and its scene spec, drawn from a :class:`DatasetSpec`.

Pure Python + numpy. Item k draws from ``numpy.random.SeedSequence(seed, spawn_key=(k,
crc32(section)))``, one stream per section (``frames``, ``fps``, ``quality``,
``samples``, each value section, ``pose``, ``expressions``, ``occluder``): an item
depends only on the dataset spec, the dataset seed and k (not on the number of items,
their order or the machine), and changing one section's distributions leaves the other
sections' draws as they were. The item's scene seed (render noise, lighting jitter) is
``SeedSequence(seed, spawn_key=(k,)).generate_state(1)[0] >> 1`` (31 bits).

Trajectories (head pose, degrees and mm, keyed in the scene spec):

- ``stops``: ``stops`` poses, each channel drawn from its distribution, the first at frame
  0 and the last held to the end; each held ``hold_frames``; the travel frames between
  them split at random (each share U(0.5, 1.5), at least one frame); smoothstep between
  keys (ease in and out).
- ``walk``: control points every ``step_frames`` frames: the first drawn from each
  channel's distribution, then Gaussian steps (sd ``step_deg`` / ``step_mm``) reflected at
  the distribution's bounds; a shape-preserving cubic (PCHIP: C1, never outside the
  bounds) through them, written as a key every frame.
- ``still``: one drawn pose.

Expression schedule: ``events`` events, in turn, one per equal slot of the clip, each
starting at a random frame of its slot. Kinds: ``single`` (an ``expression`` at ``apex``),
``mixture`` (a ``face`` expression and an ``eye`` action at once, each at its own
``apex`` draw), ``partial`` (an ``expression`` at ``partial_apex``) and ``blink`` (the
``blink`` eye action at ``blink_apex``, with its own short timing). Each goes neutral -> apex
(onset) -> held -> neutral (offset); durations that do not fit the slot shrink in
proportion (an event in a slot of fewer than 3 frames is dropped).

Occluder: present with ``probability``; crosses the face from one side to the other
(direction 50/50) in ``sweep_frames`` frames starting at a random frame, ``depth_mm`` in
front of the head centre (at its nearest to the camera during the sweep) and ``height_mm``
below it (camera y), centred on the head's position at the middle of the sweep; it starts and ends 110 mm + half its width to the
side of the head.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from facemanifold.dataset.distributions import Node
from facemanifold.dataset.spec import DatasetSpec, ExpressionDist, OccluderDist, PoseDist
from facemanifold.errors import InputError
from facemanifold.scenespec import (
    CameraSpec,
    dumps_spec,
    interpolate_keys,
    loads_spec,
    parse_spec,
)

_ANGLE_DECIMALS = 3  # degrees and mm in the item's scene spec
_ACTIVATION_DECIMALS = 4
OCCLUDER_CLEARANCE_MM = 110.0  # start/end of a sweep: this far + half the width beside the head


@dataclass(frozen=True)
class Item:
    """Item ``k``: its name, scene seed, scene spec (a dict for ``dumps_spec``) and what was
    drawn beyond the scene spec's own keys (``draw``: trajectory, expression events,
    occluder)."""

    k: int
    name: str
    seed: int
    scene: dict
    draw: dict = field(default_factory=dict)

    def spec_text(self) -> str:
        """The item's scene spec as TOML (what ``spec.toml`` holds)."""
        return dumps_spec(self.scene)


def item_name(spec: DatasetSpec, k: int) -> str:
    return f"{spec.name}_{k:06d}"


def item_seed(dataset_seed: int, k: int) -> int:
    """Item k's scene seed, in [0, 2^31)."""
    ss = np.random.SeedSequence(dataset_seed, spawn_key=(k,))
    return int(ss.generate_state(1, np.uint32)[0] >> 1)


def stream(dataset_seed: int, k: int, section: str) -> np.random.Generator:
    """Item k's random stream for ``section``."""
    ss = np.random.SeedSequence(dataset_seed, spawn_key=(k, zlib.crc32(section.encode())))
    return np.random.default_rng(ss)


def _r(x: float, nd: int = _ANGLE_DECIMALS) -> float:
    return round(float(x), nd) + 0.0  # + 0.0: no "-0.0" in the spec


# --------------------------------------------------------------------------- pose


def _split(total: int, parts: int, rng: np.random.Generator) -> list[int]:
    """``total`` frames in ``parts`` integer shares >= 1 (random, each weight U(0.5, 1.5))."""
    w = rng.uniform(0.5, 1.5, size=parts)
    extra = total - parts
    share = np.floor(w / w.sum() * extra).astype(int)
    share[: extra - int(share.sum())] += 1  # hand out what flooring left
    return [1 + int(s) for s in share]


def _reflect(x: float, lo: float, hi: float) -> float:
    if hi <= lo:
        return lo
    w = hi - lo
    y = (x - lo) % (2 * w)
    return lo + (2 * w - y if y > w else y)


def _pose_channels(p: PoseDist) -> list[Node]:
    return [p.yaw, p.pitch, p.roll, *p.translation_mm]


def _pose_key(frame: int, v) -> dict:
    return {"frame": int(frame), "yaw": _r(v[0]), "pitch": _r(v[1]), "roll": _r(v[2]),
            "translation_mm": [_r(x) for x in v[3:6]]}


def draw_pose(p: PoseDist, frames: int, rng: np.random.Generator) -> tuple[list[dict], str]:
    """The ``[[pose]]`` keys and the trajectory's kind."""
    kind = p.trajectory.draw(rng)
    channels = _pose_channels(p)
    draw = lambda: [c.draw(rng) for c in channels]  # noqa: E731
    if kind == "still" or frames == 1:
        return [_pose_key(0, draw())], kind
    if kind == "stops":
        n = min(p.stops.draw(rng), frames)
        poses = [draw() for _ in range(n)]
        holds = [p.hold_frames.draw(rng) for _ in range(n)]
        if n == 1:
            return [_pose_key(0, poses[0])], kind
        travel = frames - 1 - sum(holds)
        if travel < n - 1:
            holds, travel = [0] * n, frames - 1
        moves = _split(travel, n - 1, rng)
        keys, f = [], 0
        for i in range(n):
            keys.append(_pose_key(f, poses[i]))
            if holds[i] > 0:
                f += holds[i]
                keys.append(_pose_key(f, poses[i]))
            if i < n - 1:
                f += moves[i]
        return keys, kind
    # walk
    step = p.step_frames.draw(rng)
    sd_deg, sd_mm = p.step_deg.draw(rng), p.step_mm.draw(rng)
    n_ctrl = math.ceil((frames - 1) / step) + 1
    bounds = [c.support() for c in channels]
    sds = [sd_deg] * 3 + [sd_mm] * 3
    ctrl = np.empty((n_ctrl, 6))
    ctrl[0] = draw()
    for j in range(1, n_ctrl):
        for c in range(6):
            ctrl[j, c] = _reflect(ctrl[j - 1, c] + rng.normal(0.0, sds[c]), *bounds[c])
    from scipy.interpolate import PchipInterpolator

    t = np.arange(n_ctrl) * step
    values = PchipInterpolator(t, ctrl, axis=0)(np.arange(frames))
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    values = np.clip(values, lo, hi)  # PCHIP stays within the data; this only trims rounding
    return [_pose_key(f, values[f]) for f in range(frames)], kind


# --------------------------------------------------------------------------- expressions


def _fit(durations: list[int], room: int, minimum: list[int]) -> list[int] | None:
    """Shrink ``durations`` (frames) in proportion to sum to at most ``room``."""
    total = sum(durations)
    if total <= room:
        return durations
    if sum(minimum) > room:
        return None
    scaled = [max(m, int(d * room / total)) for d, m in zip(durations, minimum)]
    while sum(scaled) > room:  # the minimums can push it over: take from the longest
        i = max(range(len(scaled)), key=lambda j: scaled[j] - minimum[j])
        scaled[i] -= 1
    return scaled


def _event(e: ExpressionDist, rng: np.random.Generator) -> tuple[str, dict, list[int]]:
    kind = e.kind.draw(rng)
    if kind == "mixture":
        values = {e.face.draw(rng): e.apex.draw(rng), e.eye.draw(rng): e.apex.draw(rng)}
    elif kind == "blink":
        values = {e.blink.draw(rng): e.blink_apex.draw(rng)}
    elif kind == "partial":
        values = {e.expression.draw(rng): e.partial_apex.draw(rng)}
    else:
        values = {e.expression.draw(rng): e.apex.draw(rng)}
    if kind == "blink":
        timing = [e.blink_close_frames.draw(rng), e.blink_hold_frames.draw(rng),
                  e.blink_open_frames.draw(rng)]
    else:
        timing = [e.onset_frames.draw(rng), e.hold_frames.draw(rng), e.offset_frames.draw(rng)]
    return kind, {k: _r(v, _ACTIVATION_DECIMALS) for k, v in values.items()}, timing


def draw_expressions(e: ExpressionDist, frames: int,
                     rng: np.random.Generator) -> tuple[list[dict], list[dict]]:
    """The ``[[expressions]]`` keys and the events (kind, values, key frames)."""
    n = e.events.draw(rng)
    keys, events = [], []
    for i in range(n):
        kind, values, timing = _event(e, rng)
        s0, s1 = (i * frames) // n, ((i + 1) * frames) // n - 1  # the slot, inclusive
        timing = _fit(timing, s1 - s0, [1, 0, 1])
        if timing is None:
            continue
        on, hold, off = timing
        start = int(rng.integers(s0, s1 - (on + hold + off), endpoint=True))
        at = [start, start + on, start + on + hold, start + on + hold + off]
        keys.append({"frame": at[0]})
        keys.append({"frame": at[1], **values})
        if hold > 0:
            keys.append({"frame": at[2], **values})
        keys.append({"frame": at[3]})
        events.append({"kind": kind, "values": values,
                       "frames": [at[0], at[1], at[2], at[3]]})
    return keys, events


# --------------------------------------------------------------------------- occluder


def draw_occluder(o: OccluderDist, frames: int, pose_keys: list[dict], distance_mm: float,
                  rng: np.random.Generator) -> dict | None:
    """The ``[occluder]`` table (with ``keys``), or None when this item has none."""
    present = rng.uniform() < o.probability
    shape = o.shape.draw(rng)
    size = [_r(x) for x in o.size_mm.draw(rng)]
    color = [_r(x, _ACTIVATION_DECIMALS) for x in o.color.draw(rng)]
    depth, height = o.depth_mm.draw(rng), o.height_mm.draw(rng)
    sweep = o.sweep_frames.draw(rng)
    direction = 1.0 if rng.uniform() < 0.5 else -1.0
    if not present:
        return None
    span = min(sweep, frames - 1)
    start = int(rng.integers(0, frames - 1 - span, endpoint=True)) if frames > 1 else 0
    kf = [k["frame"] for k in pose_keys]
    during = interpolate_keys(kf, [k["translation_mm"] for k in pose_keys],
                              [*range(start, start + span + 1), start + span / 2.0])
    head = np.array([0.0, 0.0, distance_mm]) + during[-1]  # at the middle of the sweep
    y = head[1] + height
    z = distance_mm + during[:-1, 2].min() - depth  # in front of the head all the way
    reach = OCCLUDER_CLEARANCE_MM + size[0] / 2.0
    ends = [head[0] - direction * reach, head[0] + direction * reach]
    keys = [{"frame": start, "position_mm": [_r(ends[0]), _r(y), _r(z)]}]
    if span > 0:
        keys.append({"frame": start + span, "position_mm": [_r(ends[1]), _r(y), _r(z)]})
    else:
        keys[0]["position_mm"][0] = _r(head[0])  # a single frame: in front of the face
    return {"shape": shape, "size_mm": size, "color": color, "keys": keys}


# --------------------------------------------------------------------------- the item


def draw_item(spec: DatasetSpec, k: int) -> Item:
    """Item ``k`` of ``spec`` (see the module docstring for every distribution)."""
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
        raise InputError(f"item: must be an integer >= 0, got {k!r}")
    k = int(k)
    rs = lambda section: stream(spec.seed, k, section)  # noqa: E731
    frames = spec.frames.draw(rs("frames"))
    scene: dict = {"name": item_name(spec, k), "fps": spec.fps.draw(rs("fps")),
                   "frames": frames, "seed": item_seed(spec.seed, k),
                   "quality": spec.quality.draw(rs("quality"))}
    if spec.samples is not None:
        scene["samples"] = spec.samples.draw(rs("samples"))
    for section, node in spec.values:
        scene[section] = node.draw(rs(section))
    pose, trajectory = draw_pose(spec.pose, frames, rs("pose"))
    exprs, events = draw_expressions(spec.expressions, frames, rs("expressions"))
    draw: dict = {"trajectory": trajectory, "expressions": events, "occluder": False}
    scene["pose"] = pose
    if exprs:
        scene["expressions"] = exprs
    if spec.occluder is not None:
        camera = scene.get("camera")
        distance = (camera.get("distance_mm", CameraSpec.distance_mm)
                    if isinstance(camera, dict) else CameraSpec.distance_mm)
        if isinstance(distance, bool) or not isinstance(distance, int | float):
            distance = CameraSpec.distance_mm  # the scene spec reports the bad value itself
        occ = draw_occluder(spec.occluder, frames, pose, float(distance), rs("occluder"))
        if occ is not None:
            scene["occluder"] = occ
            draw["occluder"] = True
    return Item(k=k, name=scene["name"], seed=scene["seed"], scene=scene, draw=draw)


def validate_item(item: Item) -> str | None:
    """None when the item's scene spec, as written to spec.toml, is valid; else the scene
    spec's field-named error."""
    try:
        loads_spec(item.spec_text(), name=item.name)
    except InputError as exc:
        return str(exc)
    return None


def check_scene_keys(spec: DatasetSpec) -> None:
    """Refuse a dataset spec whose value sections draw keys the scene spec does not know
    (each section on its own, with item 0's draw; other bad draws are per-item failures)."""
    for section, node in spec.values:
        doc = {"frames": 1, section: node.draw(stream(spec.seed, 0, section))}
        try:
            parse_spec(doc, name=spec.name)
        except InputError as exc:
            if str(exc).endswith(": unknown key"):
                raise InputError(f"{exc} (the scene spec of this version has no such key; "
                                 "see scenes/README.md)") from None
