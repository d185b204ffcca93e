"""Scene specs: TOML files describing one rendered sequence (format in scenes/README.md).

Pure Python (``tomllib`` + numpy): a spec is loaded and validated here, and the
per-frame head pose, expression activations and occluder position are computed
here too, so the ground truth of a sequence is known (and testable) without Blender.

Conventions
-----------
- Frames are numbered ``0 .. frames - 1``.
- Head pose keys give ``[yaw, pitch, roll]`` degrees (``facemanifold.geometry``)
  and ``translation_mm``, an offset in camera axes (OpenCV: x right, y down,
  z forward) from the nominal head position ``[0, 0, camera.distance_mm]``.
  The head pose of a frame maps head to camera: ``X_cam = R X_head + t``.
- Positions of lights and the occluder are in camera axes, mm.
- Between two keys every channel follows a smoothstep ``3s^2 - 2s^3``: it hits
  each key exactly, has zero velocity there (ease in / ease out), is C1, and never
  leaves the range of its two keys. Before the first key and after the last,
  values hold.
- Expression keys list activations in ``[0, 1]``; an expression a key does not
  name is 0 at that key.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from facemanifold.errors import InputError
from facemanifold.geometry import euler_to_rotation, intrinsics
from facemanifold.identity import MAX_IDENTITY_SEED, Identity, make_identity
from facemanifold.io.video import DEFAULT_CRF
from facemanifold.landmarks import EXPRESSIONS

QUALITIES = ("preview", "eval")
LIGHT_TYPES = ("point", "area", "sun")
OCCLUDER_SHAPES = ("ellipsoid", "box")
LIGHTING_RIGS = ("default", "studio", "side", "overhead", "warm", "cool", "dim")
BACKGROUND_KINDS = ("solid", "gradient", "texture")
#: camera.resolution bounds (width, height), inclusive
MIN_RESOLUTION = (320, 240)
MAX_RESOLUTION = (1920, 1080)
#: most frames a scene may have (an hour at 25 fps; more is a typo, not a scene)
MAX_FRAMES = 90_000


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class FaceSpec:
    """``builtin``: the procedural rigged face. ``imported``: an OBJ/PLY head mesh (head-frame
    axes: x subject's left, y up, z out of the face) rigged from its 68 iBUG landmarks by
    ``scenes.blender.face_import`` (same eight controls as the built-in face)."""

    asset: str = "builtin"  # "builtin" or "imported"
    mesh: Path | None = None  # imported: .obj or .ply
    landmarks: Path | None = None  # imported: JSON, see scenes/README.md
    texture: Path | None = None  # imported: optional image for the mesh's UVs
    scale_to_mm: float = 1.0  # imported: mesh units -> mm
    add_eyes: bool = True  # imported: add eyeballs at the fitted eye centres
    ibug68: tuple | None = None  # imported: 68 vertex indices (ints) or 68 points (mesh units)
    identity: Identity | None = None  # builtin: a person of the family (None: the built-in face)


@dataclass(frozen=True)
class CameraSpec:
    width: int = 640
    height: int = 480
    focal_mm: float | None = 50.0
    sensor_width_mm: float = 36.0
    focal_px: float | None = None
    distance_mm: float = 650.0
    clip_start_mm: float = 50.0
    clip_end_mm: float = 5000.0

    @property
    def f_px(self) -> float:
        """Focal length in pixels (the sensor width spans the image width)."""
        if self.focal_px is not None:
            return float(self.focal_px)
        return float(self.focal_mm) / self.sensor_width_mm * self.width

    @property
    def lens_mm(self) -> float:
        """Blender lens for ``sensor_width_mm`` giving ``f_px``."""
        return self.f_px * self.sensor_width_mm / self.width

    def K(self) -> np.ndarray:
        """Intrinsics (3, 3), OpenCV pixels, principal point at the image centre."""
        return intrinsics(self.f_px, self.width, self.height)


@dataclass(frozen=True)
class LightSpec:
    type: str = "area"
    position_mm: tuple[float, float, float] = (300.0, -300.0, 0.0)
    power_w: float = 20.0  # point/area: watts; sun: strength (W/m^2)
    size_mm: float = 300.0  # area: edge length; point: radius
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class WorldSpec:
    color: tuple[float, float, float] = (0.05, 0.05, 0.06)
    strength: float = 1.0


@dataclass(frozen=True)
class PoseKey:
    frame: int
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ExpressionKey:
    frame: int
    values: dict[str, float] = field(default_factory=dict)

    def vector(self) -> np.ndarray:
        return np.array([self.values.get(e, 0.0) for e in EXPRESSIONS])


@dataclass(frozen=True)
class OccluderKey:
    frame: int
    position_mm: tuple[float, float, float]


@dataclass(frozen=True)
class OccluderSpec:
    shape: str = "ellipsoid"
    size_mm: tuple[float, float, float] = (80.0, 100.0, 30.0)  # full extents x, y, z
    color: tuple[float, float, float] = (0.6, 0.45, 0.35)
    keys: tuple[OccluderKey, ...] = ()


@dataclass(frozen=True)
class LightingSpec:
    jitter: float = 0.0  # relative, seed-determined: power *= 1 + U(-j, j), position += U(-j, j) * 100 mm
    rig: str | None = "default"  # a LIGHTING_RIGS name, None when the spec lists [[lights]]


@dataclass(frozen=True)
class BackgroundSpec:
    """What the camera sees behind the face. ``solid`` without ``color``: the world colour
    as Cycles renders it ([world]). Any other background is a backdrop image composited
    behind the face's alpha (it does not light the face; the [world] colour still does)."""

    kind: str = "solid"
    color: tuple[float, float, float] | None = None  # solid: sRGB [0, 1]
    colors: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None  # gradient
    angle_deg: float = 0.0  # gradient direction: 0 top -> bottom, 90 left -> right
    texture_seed: int | None = None  # texture: a procedural backdrop ...
    image: Path | None = None  # ... or an image file
    blur_px: float = 0.0  # Gaussian blur sigma of the backdrop (px), an out-of-focus look

    @property
    def composited(self) -> bool:
        """True unless the camera sees the world shader itself (solid without a colour)."""
        return not (self.kind == "solid" and self.color is None)

    def backdrop(self, width: int, height: int) -> np.ndarray | None:
        """(H, W, 3) uint8 BGR backdrop, or None for the world colour (not composited)."""
        from facemanifold import appearance as ap

        if not self.composited:
            return None
        if self.kind == "solid":
            img = ap.solid_image(self.color, width, height)
        elif self.kind == "gradient":
            img = ap.gradient_image(self.colors, self.angle_deg, width, height)
        elif self.image is not None:
            img = ap.image_backdrop(self.image, width, height)
        else:
            img = ap.procedural_texture(self.texture_seed, width, height)
        return ap.blur(img, self.blur_px)


@dataclass(frozen=True)
class VideoSpec:
    noise_sigma: float = 0.0  # grey levels of seeded Gaussian sensor noise on each 8-bit frame
    motion_blur: float = 0.0  # Cycles shutter, in frames, centred on each frame; 0 = off
    crf: int = DEFAULT_CRF  # H.264 constant rate factor of video.mp4


@dataclass(frozen=True)
class SceneSpec:
    name: str
    fps: float
    frames: int
    seed: int
    quality: str
    face: FaceSpec
    camera: CameraSpec
    lights: tuple[LightSpec, ...]
    world: WorldSpec
    lighting: LightingSpec
    pose: tuple[PoseKey, ...]
    expressions: tuple[ExpressionKey, ...]
    occluder: OccluderSpec | None
    background: BackgroundSpec = BackgroundSpec()
    video: VideoSpec = VideoSpec()
    samples: int | None = None  # overrides the quality preset's Cycles samples
    source: Path | None = None
    raw: dict = field(default_factory=dict, compare=False)

    # ---- per-frame values (pure numpy) -------------------------------------------

    def frame_indices(self) -> np.ndarray:
        return np.arange(self.frames)

    def _times(self, frames) -> np.ndarray:
        return self.frame_indices() if frames is None else np.asarray(frames, float).reshape(-1)

    def euler_deg(self, frames=None) -> np.ndarray:
        """(F, 3) yaw, pitch, roll per frame (or at the given, possibly fractional, frames)."""
        f = self._times(frames)
        if not self.pose:
            return np.zeros((len(f), 3))
        keys = [k.frame for k in self.pose]
        vals = np.array([[k.yaw, k.pitch, k.roll] for k in self.pose])
        return interpolate_keys(keys, vals, f)

    def head_translation_mm(self, frames=None) -> np.ndarray:
        """(F, 3) head origin in the camera frame (mm)."""
        f = self._times(frames)
        base = np.array([0.0, 0.0, self.camera.distance_mm])
        if not self.pose:
            return np.tile(base, (len(f), 1))
        keys = [k.frame for k in self.pose]
        vals = np.array([k.translation_mm for k in self.pose])
        return base + interpolate_keys(keys, vals, f)

    def head_pose(self, frames=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per frame head -> camera: R (F, 3, 3), t (F, 3) mm, euler (F, 3) degrees."""
        eul = self.euler_deg(frames)
        R = np.stack([euler_to_rotation(*e) for e in eul])
        return R, self.head_translation_mm(frames), eul

    def activations(self, frames=None) -> np.ndarray:
        """(F, 8) activations in ``EXPRESSIONS`` order."""
        f = self._times(frames)
        if not self.expressions:
            return np.zeros((len(f), len(EXPRESSIONS)))
        keys = [k.frame for k in self.expressions]
        vals = np.stack([k.vector() for k in self.expressions])
        return np.clip(interpolate_keys(keys, vals, f), 0.0, 1.0)

    def occluder_positions_mm(self, frames=None) -> np.ndarray | None:
        """(F, 3) occluder centre in the camera frame, or None without an occluder."""
        if self.occluder is None:
            return None
        keys = [k.frame for k in self.occluder.keys]
        vals = np.array([k.position_mm for k in self.occluder.keys])
        return interpolate_keys(keys, vals, self._times(frames))

    def light_jitter(self) -> list[dict]:
        """Seed-determined per-light jitter: [{"power_scale", "offset_mm"}] (same seed -> same)."""
        rng = np.random.default_rng(self.seed)
        j = self.lighting.jitter
        out = []
        for _ in self.lights:
            scale = 1.0 + j * rng.uniform(-1.0, 1.0)
            offset = j * 100.0 * rng.uniform(-1.0, 1.0, size=3)
            out.append({"power_scale": float(scale), "offset_mm": [float(x) for x in offset]})
        return out

    def with_quality(self, quality: str | None) -> SceneSpec:
        if quality is None:
            return self
        if quality not in QUALITIES:
            raise InputError(f"quality: must be one of {list(QUALITIES)}, got {quality!r}")
        from dataclasses import replace

        return replace(self, quality=quality)


# --------------------------------------------------------------------------- interpolation


def smoothstep(s: np.ndarray) -> np.ndarray:
    """``3 s^2 - 2 s^3`` on [0, 1] (clipped): 0 -> 0, 1 -> 1, zero slope at both ends."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def interpolate_keys(key_frames, key_values, frames) -> np.ndarray:
    """Smoothstep interpolation of keyed values.

    Parameters
    ----------
    key_frames : (k,) int, strictly increasing
    key_values : (k, d) float
    frames : (n,) frame numbers (may be fractional)

    Returns
    -------
    (n, d) float: exact at the keys, held constant outside ``[key_frames[0], key_frames[-1]]``.
    """
    kf = np.asarray(key_frames, dtype=float)
    kv = np.asarray(key_values, dtype=float)
    if kv.ndim == 1:
        kv = kv[:, None]
    if kf.ndim != 1 or len(kf) == 0 or kv.shape[0] != len(kf):
        raise InputError("interpolate_keys: need k >= 1 key frames and (k, d) values")
    if np.any(np.diff(kf) <= 0):
        raise InputError("interpolate_keys: key frames must be strictly increasing")
    f = np.asarray(frames, dtype=float).reshape(-1)
    if len(kf) == 1:
        return np.repeat(kv, len(f), axis=0)
    seg = np.clip(np.searchsorted(kf, f, side="right") - 1, 0, len(kf) - 2)
    f0, f1 = kf[seg], kf[seg + 1]
    w = smoothstep((f - f0) / (f1 - f0))[:, None]
    return (1.0 - w) * kv[seg] + w * kv[seg + 1]


# --------------------------------------------------------------------------- validation

_TOP_KEYS = {
    "name", "fps", "frames", "seed", "quality", "samples", "face", "camera", "lights", "world",
    "lighting", "background", "video", "pose", "expressions", "occluder",
}


class _Section:
    """Reads one TOML table, naming every field it complains about by its dotted path."""

    def __init__(self, table: Any, path: str):
        if not isinstance(table, dict):
            raise InputError(f"{path}: must be a table, got {type(table).__name__}")
        self.t = table
        self.path = path
        self.used: set[str] = set()

    def name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.t

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.t.get(key, default)

    def number(self, key: str, default: float | None = None, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None, required: bool = False) -> float | None:
        if key not in self.t:
            if required:
                raise InputError(f"{self.name(key)}: required")
            self.used.add(key)
            return default
        v = self.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{self.name(key)}: must be a finite number, got {v!r}")
        v = float(v)
        if gt is not None and not v > gt:
            raise InputError(f"{self.name(key)}: must be > {gt:g}, got {v:g}")
        if ge is not None and not v >= ge:
            raise InputError(f"{self.name(key)}: must be >= {ge:g}, got {v:g}")
        if le is not None and not v <= le:
            raise InputError(f"{self.name(key)}: must be <= {le:g}, got {v:g}")
        return v

    def integer(self, key: str, default: int | None = None, *, ge: int | None = None,
                le: int | None = None, required: bool = False) -> int | None:
        if key not in self.t:
            if required:
                raise InputError(f"{self.name(key)}: required")
            self.used.add(key)
            return default
        v = self.get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(f"{self.name(key)}: must be an integer, got {v!r}")
        if ge is not None and v < ge:
            raise InputError(f"{self.name(key)}: must be >= {ge}, got {v}")
        if le is not None and v > le:
            raise InputError(f"{self.name(key)}: must be <= {le}, got {v}")
        return int(v)

    def string(self, key: str, default: str | None = None, *, choices=None) -> str | None:
        if key not in self.t:
            self.used.add(key)
            return default
        v = self.get(key)
        if not isinstance(v, str):
            raise InputError(f"{self.name(key)}: must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise InputError(f"{self.name(key)}: must be one of {list(choices)}, got {v!r}")
        return v

    def vector(self, key: str, n: int, default=None, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None) -> tuple[float, ...] | None:
        if key not in self.t:
            self.used.add(key)
            return default
        v = self.get(key)
        if (not isinstance(v, list) or len(v) != n
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                       for x in v)):
            raise InputError(f"{self.name(key)}: must be a list of {n} finite numbers, got {v!r}")
        for x in v:
            if gt is not None and not x > gt:
                raise InputError(f"{self.name(key)}: every entry must be > {gt:g}, got {v!r}")
            if ge is not None and not x >= ge:
                raise InputError(f"{self.name(key)}: every entry must be >= {ge:g}, got {v!r}")
            if le is not None and not x <= le:
                raise InputError(f"{self.name(key)}: every entry must be <= {le:g}, got {v!r}")
        return tuple(float(x) for x in v)

    def done(self, allowed: set[str] | None = None) -> None:
        allowed = self.used if allowed is None else allowed
        unknown = sorted(set(self.t) - allowed)
        if unknown:
            raise InputError(f"{self.name(unknown[0])}: unknown key")


def _table_list(value: Any, path: str) -> list:
    if not isinstance(value, list):
        raise InputError(f"{path}: must be an array of tables ([[{path}]])")
    return value


def _check_key_frames(frames: list[int], path: str, n_frames: int) -> None:
    for i, f in enumerate(frames):
        if f > n_frames - 1:
            raise InputError(f"{path}[{i}].frame: {f} is past the last frame ({n_frames - 1})")
        if i and f <= frames[i - 1]:
            raise InputError(f"{path}[{i}].frame: key frames must be strictly increasing "
                             f"({frames[i - 1]} then {f})")


def _read_ibug68(path: Path) -> tuple:
    """``{"ibug68_vertex_indices": [68 ints]}`` or ``{"ibug68_points": [[x, y, z] x 68]}``."""
    import json

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"face.landmarks: {path} is not readable JSON ({exc})") from None
    keys = ("ibug68_vertex_indices", "ibug68_points")
    if not isinstance(doc, dict) or sum(k in doc for k in keys) != 1:
        raise InputError(f"face.landmarks: {path.name} needs exactly one of {list(keys)}")
    if "ibug68_vertex_indices" in doc:
        v = doc["ibug68_vertex_indices"]
        if (not isinstance(v, list) or len(v) != 68
                or any(isinstance(i, bool) or not isinstance(i, int) or i < 0 for i in v)):
            raise InputError(f"face.landmarks: ibug68_vertex_indices must be 68 non-negative "
                             f"integers (got {len(v) if isinstance(v, list) else type(v).__name__})")
        return tuple(v)
    v = doc["ibug68_points"]
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (68, 3) or not np.all(np.isfinite(arr)):
        raise InputError(f"face.landmarks: ibug68_points must be 68 finite [x, y, z] points "
                         f"(got shape {arr.shape})")
    return tuple(map(tuple, arr.tolist()))


def _resolve(base: Path | None, value: str, field_name: str) -> Path:
    p = Path(value).expanduser()
    if not p.is_absolute() and base is not None:
        p = base / p
    if not p.is_file():
        raise InputError(f"{field_name}: file not found: {p}")
    return p


def parse_spec(doc: dict, *, source: Path | None = None, name: str | None = None) -> SceneSpec:
    """Validate a parsed TOML document (dict) into a ``SceneSpec``."""
    top = _Section(doc, "")
    base = source.parent if source is not None else None
    spec_name = top.string("name", name or (source.stem if source else "scene"))
    fps = top.number("fps", 25.0, gt=0)
    n_frames = top.integer("frames", required=True, ge=1, le=MAX_FRAMES)
    seed = top.integer("seed", 0, ge=0)
    quality = top.string("quality", "preview", choices=QUALITIES)
    samples = top.integer("samples", None, ge=1)

    # face
    fs = _Section(top.get("face", {}), "face")
    asset = fs.string("asset", "builtin", choices=("builtin", "imported"))
    if asset == "builtin":
        identity = None
        if fs.has("identity_seed") or fs.has("identity"):
            seed_ = fs.integer("identity_seed", None, ge=0, le=MAX_IDENTITY_SEED)
            overrides = fs.get("identity", {})
            if not isinstance(overrides, dict):
                raise InputError("face.identity: must be a table of identity parameters "
                                 "([face.identity])")
            identity = make_identity(seed_, overrides)
        fs.done({"asset", "identity_seed", "identity"})
        face = FaceSpec(identity=identity)
    else:
        for req in ("mesh", "landmarks"):
            if not fs.has(req):
                raise InputError(f"face.{req}: required for an imported face")
        mesh = _resolve(base, fs.string("mesh"), "face.mesh")
        if mesh.suffix.lower() not in (".obj", ".ply"):
            raise InputError(f"face.mesh: {mesh.name} must be an .obj or .ply file")
        lms = _resolve(base, fs.string("landmarks"), "face.landmarks")
        tex = fs.string("texture")
        tex = _resolve(base, tex, "face.texture") if tex is not None else None
        add_eyes = fs.get("add_eyes", True)
        if not isinstance(add_eyes, bool):
            raise InputError(f"face.add_eyes: must be true or false, got {add_eyes!r}")
        scale = fs.number("scale_to_mm", 1.0, gt=0)
        for key in ("identity_seed", "identity"):
            if fs.has(key):
                raise InputError(f"face.{key}: identities belong to the built-in face "
                                 f"(asset = \"builtin\"), not to an imported mesh")
        fs.done()
        face = FaceSpec(asset=asset, mesh=mesh, landmarks=lms, texture=tex, scale_to_mm=scale,
                        add_eyes=add_eyes, ibug68=_read_ibug68(lms))

    # camera
    cs = _Section(top.get("camera", {}), "camera")
    res = cs.vector("resolution", 2, (640, 480), gt=0)
    if res is not None and any(int(x) != x for x in res):
        raise InputError(f"camera.resolution: must be two positive integers, got {list(res)}")
    if not all(lo <= int(x) <= hi for x, lo, hi in zip(res, MIN_RESOLUTION, MAX_RESOLUTION)):
        raise InputError(f"camera.resolution: must lie between {MIN_RESOLUTION[0]}x{MIN_RESOLUTION[1]}"
                         f" and {MAX_RESOLUTION[0]}x{MAX_RESOLUTION[1]}, got {int(res[0])}x{int(res[1])}")
    if any(int(x) % 2 for x in res):
        raise InputError(f"camera.resolution: width and height must be even (H.264 4:2:0 video), "
                         f"got {int(res[0])}x{int(res[1])}")
    if cs.has("focal_px") and cs.has("focal_mm"):
        raise InputError("camera.focal_px: give either focal_px or focal_mm (+ sensor_width_mm), not both")
    focal_px = cs.number("focal_px", None, gt=0)
    focal_mm = None if focal_px is not None else cs.number("focal_mm", 50.0, gt=0)
    camera = CameraSpec(
        width=int(res[0]), height=int(res[1]),
        focal_mm=focal_mm, focal_px=focal_px,
        sensor_width_mm=cs.number("sensor_width_mm", 36.0, gt=0),
        distance_mm=cs.number("distance_mm", 650.0, gt=0),
        clip_start_mm=cs.number("clip_start_mm", 50.0, gt=0),
        clip_end_mm=cs.number("clip_end_mm", 5000.0, gt=0),
    )
    cs.done()
    if camera.clip_end_mm <= camera.clip_start_mm:
        raise InputError("camera.clip_end_mm: must be > camera.clip_start_mm")
    if not camera.clip_start_mm < camera.distance_mm < camera.clip_end_mm:
        raise InputError("camera.distance_mm: must lie between clip_start_mm and clip_end_mm")

    # lights: explicit [[lights]], or a lighting rig
    lg = _Section(top.get("lighting", {}), "lighting")
    if "lights" in doc and lg.has("rig"):
        raise InputError("lighting.rig: give either a lighting rig or [[lights]], not both")
    rig = lg.string("rig", "default", choices=LIGHTING_RIGS)
    lighting = LightingSpec(jitter=lg.number("jitter", 0.0, ge=0, le=0.5),
                            rig=None if "lights" in doc else rig)
    lg.done()
    lights = []
    if "lights" in doc:
        for i, lt in enumerate(_table_list(top.get("lights"), "lights")):
            ls = _Section(lt, f"lights[{i}]")
            lights.append(LightSpec(
                type=ls.string("type", "area", choices=LIGHT_TYPES),
                position_mm=ls.vector("position_mm", 3, (300.0, -300.0, 0.0)),
                power_w=ls.number("power_w", 20.0, ge=0),
                size_mm=ls.number("size_mm", 300.0, gt=0),
                color=ls.vector("color", 3, (1.0, 1.0, 1.0), ge=0),
            ))
            ls.done()
    else:
        lights = list(rig_lights(rig, camera.distance_mm))

    ws = _Section(top.get("world", {}), "world")
    world = WorldSpec(color=ws.vector("color", 3, WorldSpec.color, ge=0),
                      strength=ws.number("strength", 1.0, ge=0))
    ws.done()
    background = _parse_background(top.get("background", {}), base)
    vs = _Section(top.get("video", {}), "video")
    crf = vs.integer("crf", DEFAULT_CRF, ge=0)
    if crf > 51:
        raise InputError(f"video.crf: must be <= 51, got {crf}")
    video = VideoSpec(noise_sigma=vs.number("noise_sigma", 0.0, ge=0, le=50),
                      motion_blur=vs.number("motion_blur", 0.0, ge=0, le=1), crf=crf)
    vs.done()

    # head pose keys
    pose = []
    for i, pk in enumerate(_table_list(top.get("pose", []), "pose")):
        ps = _Section(pk, f"pose[{i}]")
        pose.append(PoseKey(
            frame=ps.integer("frame", required=True, ge=0),
            yaw=ps.number("yaw", 0.0, ge=-90, le=90),
            pitch=ps.number("pitch", 0.0, ge=-60, le=60),
            roll=ps.number("roll", 0.0, ge=-90, le=90),
            translation_mm=ps.vector("translation_mm", 3, (0.0, 0.0, 0.0)),
        ))
        ps.done()
    _check_key_frames([k.frame for k in pose], "pose", n_frames)
    for i, k in enumerate(pose):
        if camera.distance_mm + k.translation_mm[2] <= camera.clip_start_mm + 150.0:
            raise InputError(f"pose[{i}].translation_mm: puts the head too close to the camera")

    # expression keys
    exprs = []
    for i, ek in enumerate(_table_list(top.get("expressions", []), "expressions")):
        es = _Section(ek, f"expressions[{i}]")
        frame = es.integer("frame", required=True, ge=0)
        values = {}
        for key in ek:
            if key == "frame":
                continue
            if key not in EXPRESSIONS:
                raise InputError(f"expressions[{i}].{key}: unknown expression id "
                                 f"(known: {', '.join(EXPRESSIONS)})")
            values[key] = es.number(key, ge=0.0, le=1.0)
        es.done()
        exprs.append(ExpressionKey(frame=frame, values=values))
    _check_key_frames([k.frame for k in exprs], "expressions", n_frames)

    # occluder
    occluder = None
    if "occluder" in doc:
        os_ = _Section(top.get("occluder"), "occluder")
        keys = []
        for i, ok in enumerate(_table_list(os_.get("keys", []), "occluder.keys")):
            oks = _Section(ok, f"occluder.keys[{i}]")
            keys.append(OccluderKey(frame=oks.integer("frame", required=True, ge=0),
                                    position_mm=oks.vector("position_mm", 3)))
            if keys[-1].position_mm is None:
                raise InputError(f"occluder.keys[{i}].position_mm: required")
            oks.done()
        if not keys:
            raise InputError("occluder.keys: at least one [[occluder.keys]] entry is required")
        _check_key_frames([k.frame for k in keys], "occluder.keys", n_frames)
        occluder = OccluderSpec(
            shape=os_.string("shape", "ellipsoid", choices=OCCLUDER_SHAPES),
            size_mm=os_.vector("size_mm", 3, (80.0, 100.0, 30.0), gt=0),
            color=os_.vector("color", 3, (0.6, 0.45, 0.35), ge=0, le=1),
            keys=tuple(keys),
        )
        os_.done()

    top.done(_TOP_KEYS)
    return SceneSpec(
        name=spec_name, fps=fps, frames=n_frames, seed=seed, quality=quality,
        face=face, camera=camera, lights=tuple(lights), world=world, lighting=lighting,
        pose=tuple(pose), expressions=tuple(exprs), occluder=occluder,
        background=background, video=video, samples=samples, source=source, raw=doc,
    )


def _colour(value: Any, field_name: str) -> tuple[float, float, float]:
    if (not isinstance(value, list) or len(value) != 3
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not 0 <= x <= 1
                   for x in value)):
        raise InputError(f"{field_name}: must be an sRGB colour [r, g, b] in [0, 1], got {value!r}")
    return tuple(float(x) for x in value)


def _parse_background(table: Any, base: Path | None) -> BackgroundSpec:
    """``[background]``: the keys each kind takes (scenes/README.md)."""
    bs = _Section(table, "background")
    kind = bs.string("kind", "solid", choices=BACKGROUND_KINDS)
    own = {"solid": {"color"}, "gradient": {"colors", "angle_deg"},
           "texture": {"texture_seed", "image"}}[kind] | {"kind", "blur_px"}
    for key in bs.t:
        if key not in own:
            raise InputError(f"background.{key}: not a key of a {kind!r} background "
                             f"(it takes {', '.join(sorted(own - {'kind'}))})")
    blur_px = bs.number("blur_px", 0.0, ge=0, le=50)
    if kind == "solid":
        color = _colour(bs.get("color"), "background.color") if bs.has("color") else None
        return BackgroundSpec(kind=kind, color=color, blur_px=blur_px)
    if kind == "gradient":
        colors = bs.get("colors")
        if not bs.has("colors"):
            raise InputError("background.colors: required for a gradient ([[r, g, b], [r, g, b]])")
        if not isinstance(colors, list) or len(colors) != 2:
            raise InputError(f"background.colors: must be two sRGB colours [[r, g, b], [r, g, b]], "
                             f"got {colors!r}")
        pair = tuple(_colour(c, f"background.colors[{i}]") for i, c in enumerate(colors))
        return BackgroundSpec(kind=kind, colors=pair, angle_deg=bs.number("angle_deg", 0.0),
                              blur_px=blur_px)
    if bs.has("texture_seed") == bs.has("image"):
        raise InputError("background.texture_seed: a texture background needs exactly one of "
                         "texture_seed (procedural) or image (a file)")
    if bs.has("image"):
        img = _resolve(base, bs.string("image"), "background.image")
        if img.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"):
            raise InputError(f"background.image: {img.name} is not a PNG/JPEG/BMP/TIFF/WebP image")
        return BackgroundSpec(kind=kind, image=img, blur_px=blur_px)
    return BackgroundSpec(kind=kind, texture_seed=bs.integer("texture_seed", ge=0), blur_px=blur_px)


# Lighting rigs: (type, offset from the nominal head position [0, 0, camera.distance_mm] in
# camera axes (x right, y down, z forward; mm), power (W), size (mm), colour temperature
# (K, None = white)). Every light aims at the head; "default" is the historical key + fill.
_KEY_FILL = (("area", (350.0, -250.0, -600.0), 20.0, 400.0),
             ("area", (-400.0, -100.0, -550.0), 8.0, 500.0))
LIGHTING_RIG_TABLE: dict[str, tuple] = {
    # key (image right, above the camera) + fill (left): soft area lights near the camera
    "default": tuple((*lt, None) for lt in _KEY_FILL),
    # three soft boxes: a large key, a broad fill opposite it, a rim light behind the head
    "studio": (("area", (450.0, -300.0, -450.0), 18.0, 600.0, None),
               ("area", (-500.0, -50.0, -450.0), 7.0, 600.0, None),
               ("area", (-350.0, -350.0, 250.0), 6.0, 300.0, None)),
    # one hard light from the subject's left, nearly square to the view: half the face in
    # shadow, hard cast shadows of the nose, brows and lids (a 5 mm point source)
    "side": (("point", (700.0, -80.0, -100.0), 80.0, 5.0, None),),
    # a ceiling panel above and in front of the head (60 degrees up), a faint bounce from below
    "overhead": (("area", (0.0, -600.0, -350.0), 30.0, 600.0, None),
                 ("area", (0.0, 150.0, -600.0), 4.0, 600.0, None)),
    # the default key + fill at the colour of tungsten (3000 K) / overcast shade (9000 K)
    "warm": tuple((*lt, 3000.0) for lt in _KEY_FILL),
    "cool": tuple((*lt, 9000.0) for lt in _KEY_FILL),
    # the default key + fill two stops (4x) darker
    "dim": tuple((t, p, w / 4.0, sz, None) for t, p, w, sz in _KEY_FILL),
}


def rig_lights(rig: str, distance_mm: float) -> tuple[LightSpec, ...]:
    """The lights of a ``LIGHTING_RIGS`` rig for a head at ``distance_mm`` (camera axes, mm)."""
    from facemanifold.appearance import blackbody_rgb

    if rig not in LIGHTING_RIG_TABLE:
        raise InputError(f"lighting.rig: must be one of {list(LIGHTING_RIGS)}, got {rig!r}")
    out = []
    for kind, offset, power, size, kelvin in LIGHTING_RIG_TABLE[rig]:
        pos = (offset[0], offset[1], offset[2] + distance_mm)
        color = (1.0, 1.0, 1.0)
        if kelvin is not None:  # unit luminance: the brightest channel 1, the power scaled
            rgb = blackbody_rgb(kelvin)
            color, power = tuple(c / max(rgb) for c in rgb), power * max(rgb)
        out.append(LightSpec(type=kind, position_mm=pos, power_w=power, size_mm=size, color=color))
    return tuple(out)


#: the lights of a spec without [[lights]] or [lighting] rig at the default 650 mm
DEFAULT_LIGHTS: tuple[LightSpec, ...] = rig_lights("default", 650.0)


def load_spec(path: str | os.PathLike) -> SceneSpec:
    """Read and validate a scene spec TOML file; errors are ``InputError`` naming the field."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"scene spec {path} is a directory, not a TOML file")
    if not path.is_file():
        raise InputError(f"scene spec not found: {path}")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: malformed TOML ({exc})") from None
    try:
        return parse_spec(doc, source=path.resolve())
    except InputError as exc:
        raise InputError(f"{path.name}: {exc}") from None


def loads_spec(text: str, *, name: str = "scene", base: Path | None = None) -> SceneSpec:
    """Validate a spec given as TOML text (paths resolve against ``base``)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{name}: malformed TOML ({exc})") from None
    src = (Path(base) / f"{name}.toml") if base is not None else None
    return parse_spec(doc, source=src, name=name)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dumps_spec(doc: dict) -> str:
    """A scene-spec dict (scalars, tables, arrays of tables, nested: ``[face.identity]``,
    ``[[occluder.keys]]``) as TOML text: the inverse of ``tomllib.loads`` for specs (keys in
    ``doc``'s order; ``loads_spec`` validates it)."""
    def is_tables(v) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    def table(d: dict, prefix: str) -> list[str]:
        lines = [f"{k} = {_toml_value(v)}" for k, v in d.items()
                 if not isinstance(v, dict) and not is_tables(v)]
        for k, v in d.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                lines += ["", f"[{name}]", *table(v, name)]
            elif is_tables(v):
                for item in v:
                    lines += ["", f"[[{name}]]", *table(item, name)]
        return lines

    return "\n".join(table(doc, "")) + "\n"


def spec_summary(spec: SceneSpec) -> dict:
    """A JSON-able echo of the validated spec (for render.json)."""
    def conv(x):
        if isinstance(x, Path):
            return str(x)
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        return x

    return {"source": str(spec.source) if spec.source else None, "document": conv(spec.raw)}
