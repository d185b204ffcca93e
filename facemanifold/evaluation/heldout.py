"""Held-out sequences for the evaluations: the training specs re-timed, with another seed.

``scenes/train/<expr>.toml`` go neutral -> apex -> neutral in 40 frames (keys at
frames 4, 16, 23, 35). The held-out variant of each keeps the face, camera and
expression but changes the timing (44 frames, keys at 3, 19, 24, 40: a slower
onset, so the shapes fall between the training frames), the apex (0.95) and the
seed. Render the ground truth only (fast) and evaluate::

    python -m facemanifold.evaluation.heldout heldout_specs/
    for f in heldout_specs/*.toml; do
        facemanifold render "$f" --out "heldout/$(basename "$f" .toml)" --gt-only
    done
    facemanifold evaluate denoise MODEL heldout/* --out eval_denoise

``scenes/test.toml`` (eight expressions in turn, blinks, two simultaneous pairs,
large head motion) can be added as a further held-out sequence.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

from facemanifold.io.atomic import write_text
from facemanifold.landmarks import EXPRESSIONS

TRAIN_DIR = Path(__file__).resolve().parents[2] / "scenes" / "train"
KEY_FRAMES = (3, 19, 24, 40)
N_FRAMES = 44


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
    """A scene-spec dict (scalars, tables, arrays of tables) as TOML text."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict | list)
             or (isinstance(v, list) and not (v and isinstance(v[0], dict)))]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def heldout_spec(train_spec: str | Path, *, seed: int = 7, apex: float = 0.95) -> str:
    """TOML text of the held-out variant of one training spec."""
    doc = tomllib.loads(Path(train_spec).read_text(encoding="utf-8"))
    keys = doc.get("expressions", [])
    if len(keys) != len(KEY_FRAMES):
        raise ValueError(f"{train_spec}: expected {len(KEY_FRAMES)} expression keys, got {len(keys)}")
    for key, frame in zip(keys, KEY_FRAMES):
        key["frame"] = frame
        for e in EXPRESSIONS:
            if e in key:
                key[e] = round(float(key[e]) * apex, 6)
    doc["name"] = str(doc.get("name", Path(train_spec).stem)).replace("train_", "heldout_")
    doc["seed"], doc["frames"] = seed, N_FRAMES
    return dumps_spec(doc)


def write_heldout_specs(out_dir: str | Path, *, seed: int = 7) -> list[Path]:
    out = Path(out_dir)
    paths = []
    for e in EXPRESSIONS:
        p = out / f"{e}.toml"
        write_text(p, heldout_spec(TRAIN_DIR / f"{e}.toml", seed=seed))
        paths.append(p)
    return paths


if __name__ == "__main__":  # pragma: no cover
    for p in write_heldout_specs(sys.argv[1] if len(sys.argv) > 1 else "heldout_specs"):
        print(p)
