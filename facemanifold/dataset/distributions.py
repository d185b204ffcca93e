"""Distributions in dataset specs: any value may be drawn instead of fixed.

Syntax (TOML), anywhere a dataset spec takes a value:

==========================================  ================================================
``3.0``, ``"joy"``, ``true``                fixed
``{uniform = [a, b]}``                      U(a, b), a <= b (floats)
``{normal = [mu, sd], clip = [a, b]}``      N(mu, sd^2); ``clip`` (optional) clamps to [a, b]
``{int = [a, b]}``                          an integer, uniform on a, a + 1, ..., b
``{choice = [x, y, ...], weights = [...]}`` one of the options (``weights``: optional, >= 0,
                                            normalised); options may be distributions,
                                            lists or tables themselves
``[d1, d2, d3]``                            a list: each entry drawn on its own
``{key = d, ...}`` (no keyword above)       a table: each value drawn on its own
==========================================  ================================================

A node is parsed once (:func:`parse_node`, errors name the field by its dotted path) and
drawn with a numpy ``Generator`` (:meth:`Node.draw`): numbers come out as Python ``int``
/ ``float``, lists as lists, tables as dicts, ready for a scene spec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from facemanifold.errors import InputError

#: the keywords that make a table a distribution, and the modifiers each allows
KEYWORDS: dict[str, tuple[str, ...]] = {
    "uniform": (), "normal": ("clip",), "int": (), "choice": ("weights",),
}


class Node:
    """A parsed value: ``draw(rng)`` gives a plain value; ``support()`` its numeric range."""

    path: str

    def draw(self, rng: np.random.Generator) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def support(self) -> tuple[float, float] | None:
        """(low, high) of the numbers it can draw (inf when unbounded), None if not a number."""
        return None

    def integral(self) -> bool:
        """Whether it draws integers only."""
        return False

    def strings(self) -> tuple[str, ...] | None:
        """Every string it can draw, or None if it can draw something else."""
        return None


@dataclass(frozen=True)
class Fixed(Node):
    value: Any
    path: str = ""

    def draw(self, rng):
        return self.value

    def support(self):
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int | float):
            return None
        return (float(v), float(v))

    def integral(self):
        return isinstance(self.value, int) and not isinstance(self.value, bool)

    def strings(self):
        return (self.value,) if isinstance(self.value, str) else None


@dataclass(frozen=True)
class Uniform(Node):
    low: float
    high: float
    path: str = ""

    def draw(self, rng):
        return float(rng.uniform(self.low, self.high))

    def support(self):
        return (self.low, self.high)


@dataclass(frozen=True)
class Normal(Node):
    mean: float
    sd: float
    clip: tuple[float, float] | None = None
    path: str = ""

    def draw(self, rng):
        x = float(rng.normal(self.mean, self.sd))
        if self.clip is not None:
            x = min(max(x, self.clip[0]), self.clip[1])
        return x

    def support(self):
        return self.clip if self.clip is not None else (-math.inf, math.inf)


@dataclass(frozen=True)
class Integer(Node):
    low: int
    high: int
    path: str = ""

    def draw(self, rng):
        return int(rng.integers(self.low, self.high, endpoint=True))

    def support(self):
        return (float(self.low), float(self.high))

    def integral(self):
        return True


@dataclass(frozen=True)
class Choice(Node):
    options: tuple[Node, ...]
    weights: tuple[float, ...] | None = None
    path: str = ""

    def draw(self, rng):
        p = None if self.weights is None else np.asarray(self.weights) / sum(self.weights)
        return self.options[int(rng.choice(len(self.options), p=p))].draw(rng)

    def support(self):
        sups = [o.support() for o in self.options]
        if any(s is None for s in sups):
            return None
        return (min(s[0] for s in sups), max(s[1] for s in sups))

    def integral(self):
        return all(o.integral() for o in self.options)

    def strings(self):
        out = []
        for o in self.options:
            s = o.strings()
            if s is None:
                return None
            out += s
        return tuple(out)


@dataclass(frozen=True)
class Vector(Node):
    items: tuple[Node, ...]
    path: str = ""

    def draw(self, rng):
        return [n.draw(rng) for n in self.items]


@dataclass(frozen=True)
class Table(Node):
    items: tuple[tuple[str, Node], ...]
    path: str = ""

    def draw(self, rng):
        return {k: n.draw(rng) for k, n in self.items}

    def get(self, key: str) -> Node | None:
        return dict(self.items).get(key)


# --------------------------------------------------------------------------- parsing


def _pair(v: Any, path: str, what: str, *, integers: bool = False) -> tuple:
    ok = (isinstance(v, list) and len(v) == 2
          and all(not isinstance(x, bool) and isinstance(x, int | float) and math.isfinite(x)
                  for x in v))
    if ok and integers:
        ok = all(isinstance(x, int) for x in v)
    if not ok:
        kind = "integers" if integers else "finite numbers"
        raise InputError(f"{path}: must be {what}, two {kind}, got {v!r}")
    return tuple(v)


def parse_node(value: Any, path: str) -> Node:
    """Parse a TOML value into a :class:`Node` (errors name ``path``, the field's dotted path)."""
    if isinstance(value, dict):
        found = [k for k in KEYWORDS if k in value]
        if not found:
            return Table(tuple((k, parse_node(v, f"{path}.{k}" if path else k))
                               for k, v in value.items()), path)
        if len(found) > 1:
            raise InputError(f"{path}: a distribution has one of {list(KEYWORDS)}, "
                             f"got {found}")
        kind = found[0]
        extra = sorted(set(value) - {kind, *KEYWORDS[kind]})
        if extra:
            allowed = ", ".join(KEYWORDS[kind]) or "nothing"
            raise InputError(f"{path}.{extra[0]}: unknown key in a {kind} distribution "
                             f"(it takes {allowed} besides {kind})")
        arg = value[kind]
        if kind == "uniform":
            a, b = _pair(arg, f"{path}.uniform", "[low, high]")
            if a > b:
                raise InputError(f"{path}.uniform: low must be <= high, got {arg!r}")
            return Uniform(float(a), float(b), path)
        if kind == "int":
            a, b = _pair(arg, f"{path}.int", "[low, high]", integers=True)
            if a > b:
                raise InputError(f"{path}.int: low must be <= high, got {arg!r}")
            return Integer(int(a), int(b), path)
        if kind == "normal":
            mu, sd = _pair(arg, f"{path}.normal", "[mean, sd]")
            if sd < 0:
                raise InputError(f"{path}.normal: sd must be >= 0, got {sd!r}")
            clip = None
            if "clip" in value:
                clip = _pair(value["clip"], f"{path}.clip", "[low, high]")
                if clip[0] > clip[1]:
                    raise InputError(f"{path}.clip: low must be <= high, got {value['clip']!r}")
                clip = (float(clip[0]), float(clip[1]))
            return Normal(float(mu), float(sd), clip, path)
        # choice
        if not isinstance(arg, list) or not arg:
            raise InputError(f"{path}.choice: must be a non-empty list of options, got {arg!r}")
        options = tuple(parse_node(o, f"{path}.choice[{i}]") for i, o in enumerate(arg))
        weights = None
        if "weights" in value:
            w = value["weights"]
            if (not isinstance(w, list) or len(w) != len(arg)
                    or any(isinstance(x, bool) or not isinstance(x, int | float)
                           or not math.isfinite(x) or x < 0 for x in w)
                    or sum(w) <= 0):
                raise InputError(f"{path}.weights: must be {len(arg)} numbers >= 0 (one per "
                                 f"option) with a positive sum, got {w!r}")
            weights = tuple(float(x) for x in w)
        return Choice(options, weights, path)
    if isinstance(value, list):
        return Vector(tuple(parse_node(v, f"{path}[{i}]") for i, v in enumerate(value)), path)
    if isinstance(value, bool | int | str):
        return Fixed(value, path)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InputError(f"{path}: must be finite, got {value!r}")
        return Fixed(value, path)
    raise InputError(f"{path}: must be a number, string, boolean, list, table or distribution, "
                     f"got {type(value).__name__}")


# --------------------------------------------------------------------------- expectations


def expect_number(node: Node, *, ge: float | None = None, le: float | None = None,
                  integer: bool = False, bounded: bool = False) -> Node:
    """Check that ``node`` draws numbers (integers with ``integer``) within [ge, le]; with
    ``bounded`` its range must be finite (e.g. the walls of a random walk)."""
    sup = node.support()
    kind = "an integer" if integer else "a number"
    if sup is None or (integer and not node.integral()):
        hint = " (use {int = [a, b]})" if integer else ""
        raise InputError(f"{node.path}: must be {kind} or a distribution of them{hint}")
    lo, hi = sup
    if bounded and not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(f"{node.path}: needs a bounded distribution (uniform, int, choice, "
                         "or normal with clip)")
    if ge is not None and lo < ge:
        extra = " (add clip = [low, high])" if isinstance(node, Normal) and node.clip is None else ""
        raise InputError(f"{node.path}: every draw must be >= {ge:g}, this one reaches "
                         f"{lo:g}{extra}")
    if le is not None and hi > le:
        extra = " (add clip = [low, high])" if isinstance(node, Normal) and node.clip is None else ""
        raise InputError(f"{node.path}: every draw must be <= {le:g}, this one reaches "
                         f"{hi:g}{extra}")
    return node


def expect_string(node: Node, choices: tuple[str, ...] | None = None) -> Node:
    """Check that ``node`` draws strings (from ``choices`` when given)."""
    got = node.strings()
    if got is None:
        raise InputError(f"{node.path}: must be a string or a choice of strings")
    if choices is not None:
        for s in got:
            if s not in choices:
                raise InputError(f"{node.path}: {s!r} is not one of {list(choices)}")
    return node
