"""The built-in face as a family of people: identity parameters, their distributions, and
the draw of an identity from its seed (no Blender here; the geometry that follows the
parameters is ``scenes/blender/face_identity.py``).

An identity is a flat record of named parameters (:data:`PARAMETERS`): head and face
shape, skin, eyes, brows and hair, age. ``draw_identity(seed)`` draws every parameter from
its distribution with a generator seeded by ``seed`` alone, so ``[face] identity_seed = N``
is the same person in every spec, dataset and release that keeps this table; explicit
``[face.identity]`` values override single draws. ``Identity.to_dict()`` is what
groundtruth.json records (``identity``) and ``identity_from_dict`` reads it back, so any
frame can be rendered again from its ground truth.

Shape parameters are relative or in mm of the built-in face (eyes 64 mm apart); 0 is the
built-in face. Colours are linear Rec.709 RGB (Blender's scene linear), in [0, 1]. The
distributions are tabled in scenes/README.md ("Identities"), from :func:`parameter_table`.
A spec without ``identity_seed`` or ``[face.identity]`` renders the built-in face itself
(no identity); ``[face.identity]`` alone starts from :data:`DEFAULT_VALUES`, the built-in
face's own values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from facemanifold.errors import InputError

#: the seed space of ``identity_seed``
MAX_IDENTITY_SEED = 2**31 - 1


@dataclass(frozen=True)
class Parameter:
    """One identity parameter: ``kind`` "normal" (mean ``a``, sd ``b``, clipped to
    ``clip``), "uniform" (``a`` .. ``b``), "choice" (``options`` with ``weights``) or
    "seed" (an integer 0 .. MAX_IDENTITY_SEED)."""

    name: str
    kind: str
    a: float = 0.0
    b: float = 0.0
    clip: tuple[float, float] | None = None
    options: tuple[str, ...] = ()
    weights: tuple[float, ...] = ()
    unit: str = ""
    meaning: str = ""
    limits: tuple[float, float] | None = None  # values a spec may give (default: the draws')

    def draw(self, rng: np.random.Generator) -> Any:
        if self.kind == "normal":
            return float(np.clip(rng.normal(self.a, self.b), *self.clip))
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        if self.kind == "choice":
            p = np.asarray(self.weights, float)
            return self.options[int(rng.choice(len(self.options), p=p / p.sum()))]
        return int(rng.integers(0, MAX_IDENTITY_SEED + 1))

    @property
    def bounds(self) -> tuple[float, float] | None:
        """The values a spec may give: ``limits``, else what the distribution draws."""
        return self.limits if self.limits is not None else self.support

    @property
    def support(self) -> tuple[float, float] | None:
        """The values the distribution draws (None for a choice)."""
        if self.kind == "normal":
            return self.clip
        if self.kind == "uniform":
            return (self.a, self.b)
        if self.kind == "seed":
            return (0, MAX_IDENTITY_SEED)
        return None

    def describe(self) -> str:
        if self.kind == "normal":
            return f"N({self.a:g}, {self.b:g}^2) clipped to [{self.clip[0]:g}, {self.clip[1]:g}]"
        if self.kind == "uniform":
            return f"U({self.a:g}, {self.b:g})"
        if self.kind == "choice":
            tot = sum(self.weights)
            return ", ".join(f"{o} {w / tot:.0%}" for o, w in zip(self.options, self.weights))
        return f"integer U(0, {MAX_IDENTITY_SEED})"


def _n(name, sd, unit, meaning, mean=0.0, k=2.5):
    return Parameter(name, "normal", mean, sd, (mean - k * sd, mean + k * sd), unit=unit,
                     meaning=meaning)


#: Every identity parameter, in draw order (the order is part of the seed's meaning).
PARAMETERS: tuple[Parameter, ...] = (
    # head and face shape
    _n("head_width", 0.07, "relative", "width of the whole head"),
    _n("face_length", 0.09, "relative", "height of the face below the eyes"),
    _n("forehead_height", 0.12, "relative", "height of the forehead above the brows"),
    _n("jaw_width", 0.15, "relative", "width of the lower face at the jaw"),
    _n("chin_length", 6.0, "mm", "chin extends downwards"),
    _n("chin_projection", 5.0, "mm", "chin forward"),
    _n("cheekbones", 4.5, "mm", "cheekbones outwards"),
    _n("cheek_fullness", 5.0, "mm", "lower cheeks outwards (lean to full)"),
    _n("brow_ridge", 3.0, "mm", "brow ridge forward"),
    _n("nose_length", 0.15, "relative", "nose tip and alae downwards"),
    _n("nose_width", 0.2, "relative", "width of the nose at the alae"),
    _n("nose_bridge", 0.25, "relative", "projection of the nose from the face"),
    _n("eye_spacing", 2.5, "mm", "each eye moves outwards"),
    _n("eye_size", 0.07, "relative", "scale of each eye (eyeball, lids, opening)"),
    _n("eye_tilt", 5.0, "deg", "canthal tilt: outer corners up"),
    _n("eye_socket", 2.5, "mm", "depth of the eye sockets (deep-set eyes)"),
    _n("upper_lid", 0.16, "relative", "height of the upper lid's arc (the eye's opening)"),
    _n("lower_lid", 0.18, "relative", "depth of the lower lid's arc"),
    _n("brow_height", 2.5, "mm", "brows (and the skin they sit on) higher above the eyes"),
    _n("brow_arch", 2.0, "mm", "the brows' outer halves raised (arched) or lowered (flat)"),
    _n("mouth_width", 0.12, "relative", "width of the mouth"),
    _n("lip_thickness", 0.28, "relative", "height and fullness of both lips"),
    _n("ear_size", 0.15, "relative", "size and protrusion of the ears"),
    Parameter("shape_seed", "seed", meaning="seed of the face's own local shape: "
              "DETAIL_BUMPS smooth bumps (scenes/blender/face_identity.py)"),
    Parameter("shape_detail", "uniform", 1.0, 2.5, unit="mm",
              meaning="sd of those bumps' heights (a spec may give 0 .. 4)", limits=(0.0, 4.0)),
    # skin
    Parameter("skin_tone", "uniform", 0.0, 1.0, unit="0 light .. 1 dark",
              meaning="position on the ten-tone skin scale SKIN_TONES (Monk-like)"),
    _n("skin_undertone", 0.5, "-1 cool .. 1 warm", "red/yellow balance of the skin", k=2.0),
    _n("lip_tone", 0.5, "-1 pale .. 1 dark", "lip colour: close to the skin or darker and redder",
       k=2.0),
    Parameter("texture_seed", "seed", meaning="seed of the skin's noise (pores, blotches, "
              "freckles)"),
    Parameter("freckles", "uniform", 0.0, 0.8, unit="0 .. 1", meaning="freckle density",
              limits=(0.0, 1.0)),
    # eyes, brows, hair
    Parameter("eye_colour", "choice",
              options=("dark_brown", "brown", "hazel", "green", "blue", "grey"),
              weights=(0.35, 0.25, 0.12, 0.08, 0.14, 0.06), meaning="iris colour (EYE_COLOURS)"),
    Parameter("hair_colour", "choice",
              options=("black", "dark_brown", "brown", "light_brown", "blond", "red", "auburn"),
              weights=(0.30, 0.25, 0.15, 0.10, 0.10, 0.04, 0.06),
              meaning="hair and brow colour (HAIR_COLOURS)"),
    Parameter("hair_style", "choice", options=("short", "high", "receding", "buzz", "bald"),
              weights=(0.35, 0.2, 0.2, 0.15, 0.1), meaning="hairline (HAIR_STYLES)"),
    Parameter("beard", "choice", options=("none", "stubble", "moustache", "goatee", "full"),
              weights=(0.60, 0.16, 0.09, 0.09, 0.06), meaning="facial hair (BEARD_STYLES)"),
    _n("brow_thickness", 0.25, "relative", "thickness and darkness of the brows"),
    # age
    Parameter("age", "uniform", 18.0, 70.0, unit="years",
              meaning="age cues: grey hair past 50, sagging jowls (a spec may give 10 .. 100)",
              limits=(10.0, 100.0)),
)
PARAMETER_NAMES = tuple(p.name for p in PARAMETERS)
_BY_NAME = {p.name: p for p in PARAMETERS}

#: the built-in face's own values (shape 0; its skin, eyes and hair)
DEFAULT_VALUES: dict[str, Any] = {
    **{p.name: 0.0 for p in PARAMETERS if p.kind == "normal"},
    "shape_seed": 0, "shape_detail": 0.0, "skin_tone": 0.31, "texture_seed": 0, "freckles": 0.5,
    "eye_colour": "blue",
    "hair_colour": "dark_brown", "hair_style": "short", "beard": "none", "age": 30.0,
}

#: ten skin tones, light to dark (linear RGB albedo), after the Monk Skin Tone scale's
#: swatches converted from sRGB; ``skin_tone`` interpolates between neighbours
SKIN_TONES = (
    (0.88, 0.74, 0.66), (0.83, 0.66, 0.55), (0.74, 0.56, 0.45), (0.64, 0.45, 0.33),
    (0.52, 0.34, 0.23), (0.40, 0.25, 0.16), (0.29, 0.17, 0.10), (0.19, 0.11, 0.065),
    (0.12, 0.068, 0.042), (0.07, 0.042, 0.028),
)
#: iris colours (linear RGB; the iris shader darkens and lightens it along its rings)
EYE_COLOURS = {
    "dark_brown": (0.05, 0.026, 0.011),
    "brown": (0.12, 0.062, 0.022),
    "hazel": (0.17, 0.11, 0.035),
    "green": (0.09, 0.16, 0.06),
    "blue": (0.22, 0.36, 0.48),
    "grey": (0.22, 0.24, 0.26),
}
#: hair colours (linear RGB): (dark strands, light strands)
HAIR_COLOURS = {
    "black": ((0.010, 0.008, 0.007), (0.030, 0.024, 0.020)),
    "dark_brown": ((0.018, 0.011, 0.007), (0.07, 0.042, 0.026)),
    "brown": ((0.045, 0.026, 0.014), (0.13, 0.075, 0.04)),
    "light_brown": ((0.10, 0.065, 0.035), (0.25, 0.16, 0.09)),
    "blond": ((0.25, 0.17, 0.08), (0.55, 0.42, 0.22)),
    "red": ((0.16, 0.045, 0.015), (0.36, 0.12, 0.04)),
    "auburn": ((0.07, 0.022, 0.010), (0.18, 0.06, 0.025)),
}
#: hair styles: (hairline shift mm, up positive; temple recession mm; hair coverage 0..1)
HAIR_STYLES = {
    "short": (0.0, 0.0, 1.0),
    "high": (12.0, 6.0, 1.0),
    "receding": (20.0, 28.0, 1.0),
    "buzz": (0.0, 2.0, 0.45),
    "bald": (0.0, 0.0, 0.0),
}
#: facial hair styles: the share of the style's area covered (stubble is a sparse full beard)
BEARD_STYLES = {"none": 0.0, "stubble": 0.3, "moustache": 0.85, "goatee": 0.85, "full": 0.85}
#: grey hair share as a function of age (years): none before 50, all by 100
GREY_AGES = (50.0, 100.0)


@dataclass(frozen=True)
class Identity:
    """One person of the built-in face family: ``seed`` (None when every value was given)
    and ``values`` (name -> value for every name in :data:`PARAMETER_NAMES`)."""

    seed: int | None
    values: tuple[tuple[str, Any], ...]

    def __getitem__(self, name: str) -> Any:
        return dict(self.values)[name]

    def as_dict(self) -> dict:
        return dict(self.values)

    def to_dict(self) -> dict:
        """The groundtruth.json record: ``{"seed": N or None, "parameters": {...}}``."""
        return {"seed": self.seed, "parameters": dict(self.values)}

    # derived appearance ------------------------------------------------------------
    def skin_rgb(self) -> tuple[float, float, float]:
        """Linear RGB skin albedo: the tone scale at ``skin_tone``, warmed or cooled."""
        t = float(self["skin_tone"]) * (len(SKIN_TONES) - 1)
        i = min(int(t), len(SKIN_TONES) - 2)
        c = (1 - (t - i)) * np.asarray(SKIN_TONES[i]) + (t - i) * np.asarray(SKIN_TONES[i + 1])
        u = float(self["skin_undertone"])
        c = c * np.array([1.0 + 0.04 * u, 1.0, 1.0 - 0.08 * u])
        return tuple(float(x) for x in np.clip(c, 0.0, 1.0))

    def lips_rgb(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(dark, light) linear RGB of the lips: the skin reddened and darkened by
        ``lip_tone``."""
        tone = np.asarray(self.skin_rgb())
        k = 1.0 + 0.35 * float(self["lip_tone"])
        red = np.array([0.62, 0.26, 0.27]) ** k
        lo = tone * red * 0.85 + np.array([0.02, 0.0, 0.0])
        hi = tone * red * 1.15 + np.array([0.03, 0.005, 0.005])
        return tuple(float(x) for x in lo), tuple(float(x) for x in np.clip(hi, 0, 1))

    def grey_share(self) -> float:
        a0, a1 = GREY_AGES
        return float(np.clip((float(self["age"]) - a0) / (a1 - a0), 0.0, 1.0))

    def hair_rgb(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(dark, light) linear RGB hair strands, greyed with age."""
        g = self.grey_share()
        grey = (np.array([0.16, 0.16, 0.165]), np.array([0.42, 0.42, 0.43]))
        out = []
        for c, gc in zip(HAIR_COLOURS[self["hair_colour"]], grey):
            out.append(tuple(float(x) for x in (1 - g) * np.asarray(c) + g * gc))
        return out[0], out[1]

    def iris_rgb(self):
        return EYE_COLOURS[self["eye_colour"]]

    def lid_heights(self) -> tuple[float, float]:
        """(upper, lower) lid arc heights relative to the built-in face's."""
        return (1.0 + float(self["upper_lid"]), 1.0 + float(self["lower_lid"]))

    def beard(self) -> tuple[str, float]:
        """(style name, cover 0..1) of the facial hair, for the beard mask."""
        kind = self["beard"]
        return ("full" if kind == "stubble" else kind, BEARD_STYLES[kind])

    def hair_style(self) -> tuple[float, float, float]:
        return HAIR_STYLES[self["hair_style"]]


def _check_seed(value: Any, field: str) -> int:
    """``value`` as a seed (an integer 0 .. MAX_IDENTITY_SEED); InputError names ``field``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_IDENTITY_SEED:
        raise InputError(f"{field}: must be an integer in [0, {MAX_IDENTITY_SEED}], got {value!r}")
    return int(value)


def draw_identity(seed: int) -> Identity:
    """The identity of ``identity_seed = seed``: every parameter drawn in table order from a
    generator seeded by ``seed`` alone."""
    seed = _check_seed(seed, "face.identity_seed")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x1DE4717]))
    return Identity(seed, tuple((p.name, p.draw(rng)) for p in PARAMETERS))


def check_value(name: str, value: Any, path: str = "face.identity") -> Any:
    """One parameter value, checked against its table row; InputError names ``path.name``."""
    p = _BY_NAME.get(name)
    if p is None:
        raise InputError(f"{path}.{name}: unknown identity parameter (known: "
                         f"{', '.join(PARAMETER_NAMES)})")
    if p.kind == "choice":
        if value not in p.options:
            raise InputError(f"{path}.{name}: must be one of {list(p.options)}, got {value!r}")
        return value
    if p.kind == "seed":
        return _check_seed(value, f"{path}.{name}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{path}.{name}: must be a finite number, got {value!r}")
    lo, hi = p.bounds
    if not lo - 1e-9 <= value <= hi + 1e-9:
        raise InputError(f"{path}.{name}: must lie in [{lo:g}, {hi:g}] ({p.unit}), got {value:g}")
    return float(value)


def make_identity(seed: int | None = None, overrides: dict | None = None,
                  path: str = "face.identity") -> Identity:
    """The identity drawn from ``seed`` (the built-in face's :data:`DEFAULT_VALUES` when
    None), with ``overrides`` (name -> value, each checked) put in place of single values."""
    values = dict(DEFAULT_VALUES) if seed is None else draw_identity(seed).as_dict()
    for k, v in (overrides or {}).items():
        values[k] = check_value(k, v, path)
    return Identity(seed, tuple((n, values[n]) for n in PARAMETER_NAMES))


def identity_from_dict(doc: Any, path: str = "identity") -> Identity:
    """The inverse of :meth:`Identity.to_dict` (groundtruth.json's record)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("parameters"), dict):
        raise InputError(f"{path}: expected {{'seed': ..., 'parameters': {{...}}}}")
    params = doc["parameters"]
    missing = [n for n in PARAMETER_NAMES if n not in params]
    if missing:
        raise InputError(f"{path}.parameters: missing {missing[0]}")
    values = {k: check_value(k, v, f"{path}.parameters") for k, v in params.items()}
    seed = doc.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise InputError(f"{path}.seed: must be an integer or null, got {seed!r}")
    return Identity(seed, tuple((n, values[n]) for n in PARAMETER_NAMES))


def parameter_table() -> list[dict]:
    """Rows (name, distribution, unit, meaning) for documentation."""
    return [{"name": p.name, "distribution": p.describe(), "unit": p.unit, "meaning": p.meaning}
            for p in PARAMETERS]
