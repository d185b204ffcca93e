"""The demo's scene specs, authored from the shipped ones in ``scenes/``.

- ``train_spec``: ``scenes/train/<expr>.toml`` (neutral -> apex -> neutral), shortened
  to ``train_frames``;
- ``combined_train_spec`` (``--quick``): the eight of them, shortened and played one after
  another in one frontal sequence, with each expression's frame block;
- ``views_spec``: ``scenes/views.toml``, the detectors' head-motion sequence;
- ``test_spec``: ``scenes/test.toml``, the test sequence;
- ``test_alt_spec``: ``scenes/test_alt.toml``, the second test sequence (never used for
  tuning; graded activations on slow ramps);
- ``heldout_spec``: a training spec re-timed, with another apex and seed, for the
  evaluations' held-out shapes.

A spec shorter than its source is *retimed*: every key frame scaled (``retime``), so the
same poses and expressions play in fewer frames. Every spec takes the demo's render
quality and, when set, its resolution. The held-out specs, to render by hand::

    python -m facemanifold.demo.scenes heldout_specs/
    for f in heldout_specs/*.toml; do
        facemanifold render "$f" --out "heldout/$(basename "$f" .toml)" --gt-only
    done
    facemanifold evaluate denoise MODEL heldout/* --out eval_denoise
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

from facemanifold.demo.config import DemoConfig
from facemanifold.io.atomic import write_text
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.resources import scenes_dir
from facemanifold.scenespec import dumps_spec

SCENES = scenes_dir()
TRAIN_DIR = SCENES / "train"
#: Held-out variant of a training spec: its four expression keys move to these frames
#: (a slower onset than the training specs' 4, 16, 23, 35, so the shapes fall between
#: the training frames), in this many frames.
HELDOUT_KEY_FRAMES = (3, 19, 24, 40)
HELDOUT_FRAMES = 44


def _load(path: Path) -> dict:
    return tomllib.loads(Path(path).read_text(encoding="utf-8"))


def retime(keys: list[dict], scale: float, offset: int = 0) -> list[dict]:
    """Key frames scaled by ``scale`` and shifted by ``offset``, kept strictly increasing."""
    out, last = [], -1
    for k in keys:
        k = dict(k)
        f = max(int(round(k["frame"] * scale)) + offset, last + 1)
        k["frame"], last = f, f
        out.append(k)
    return out


def _retimed(doc: dict, frames: int, name: str) -> dict:
    """``doc`` (pose and expression keys) played in ``frames`` frames instead of its own
    (more if its keys need them: each key keeps a frame of its own), renamed ``name``."""
    if frames == doc["frames"]:
        return doc
    s = (frames - 1) / (doc["frames"] - 1)
    doc["pose"] = retime(doc["pose"], s)
    doc["expressions"] = retime(doc["expressions"], s)
    last = max(k["frame"] for k in doc["pose"] + doc["expressions"])
    doc["frames"] = max(frames, last + 1)
    doc["name"] = name
    return doc


def _for_demo(doc: dict, cfg: DemoConfig, *, quality: bool = False) -> str:
    """The spec text with the demo's resolution (when set) and, with ``quality``, its
    render quality."""
    if quality:
        doc["quality"] = cfg.quality
    if cfg.resolution is not None:
        doc.setdefault("camera", {})["resolution"] = list(cfg.resolution)
    return dumps_spec(doc)


def test_spec(cfg: DemoConfig) -> str:
    """``scenes/test.toml`` in ``cfg.test_frames`` frames."""
    return _for_demo(_retimed(_load(SCENES / "test.toml"), cfg.test_frames, "test_quick"), cfg)


def test_alt_spec(cfg: DemoConfig) -> str:
    """``scenes/test_alt.toml`` in ``cfg.test_alt_frames`` frames (None: as shipped)."""
    doc = _load(SCENES / "test_alt.toml")
    return _for_demo(_retimed(doc, cfg.test_alt_frames or doc["frames"], "test_alt_quick"), cfg)


def views_spec(cfg: DemoConfig) -> str:
    """``scenes/views.toml`` in ``cfg.views_frames`` frames, at the demo's render quality:
    head poses held in turn (yaw +-28, pitch +-12, roll +-8 deg) with an eye action during
    each hold and a face expression on the way to the next, for the detectors' view bins,
    the eyelid regressor and the pose-bias correction."""
    doc = _retimed(_load(SCENES / "views.toml"), cfg.views_frames, "views_quick")
    return _for_demo(doc, cfg, quality=True)


def train_spec(expression: str, cfg: DemoConfig) -> str:
    """``scenes/train/<expression>.toml`` in ``cfg.train_frames`` frames."""
    doc = _load(TRAIN_DIR / f"{expression}.toml")
    if cfg.train_frames != doc["frames"]:
        s = cfg.train_frames / doc["frames"]
        doc["expressions"] = retime(doc["expressions"], s)
        doc["frames"] = cfg.train_frames
    return _for_demo(doc, cfg)


def combined_train_spec(cfg: DemoConfig) -> tuple[str, dict[str, list[int]]]:
    """The eight training specs, time-compressed to ``train_frames`` each and played one
    after another (frontal, like the training specs), and each expression's frame block
    ``[start, stop)``.

    Frontal on purpose: with head motion the ground truth's head-frame landmarks carry
    rounding noise, so the neutral holds are no longer exact duplicates and the
    manifold's default Tensor Voting scale collapses.
    """
    base = _load(TRAIN_DIR / "joy.toml")
    n = cfg.train_frames
    keys, blocks = [], {}
    for k, e in enumerate(EXPRESSIONS):
        doc = _load(TRAIN_DIR / f"{e}.toml")
        keys += retime(doc["expressions"], n / doc["frames"], offset=k * n)
        blocks[e] = [k * n, (k + 1) * n]
    total = n * len(EXPRESSIONS)
    doc = {"name": "train_combined", "fps": base["fps"], "frames": total, "seed": 3,
           "quality": cfg.quality, "face": base["face"], "camera": base["camera"],
           "pose": [{"frame": 0}], "expressions": keys}
    return _for_demo(doc, cfg), blocks


def heldout_spec(train_spec: str | Path, *, seed: int = 7, apex: float = 0.95) -> str:
    """TOML text of the held-out variant of one training spec: the same face, camera and
    expression, keys at ``HELDOUT_KEY_FRAMES`` in ``HELDOUT_FRAMES`` frames, the apex
    scaled by ``apex`` and another ``seed``."""
    doc = _load(train_spec)
    keys = doc.get("expressions", [])
    if len(keys) != len(HELDOUT_KEY_FRAMES):
        raise ValueError(f"{train_spec}: expected {len(HELDOUT_KEY_FRAMES)} expression keys, "
                         f"got {len(keys)}")
    for key, frame in zip(keys, HELDOUT_KEY_FRAMES):
        key["frame"] = frame
        for e in EXPRESSIONS:
            if e in key:
                key[e] = round(float(key[e]) * apex, 6)
    doc["name"] = str(doc.get("name", Path(train_spec).stem)).replace("train_", "heldout_")
    doc["seed"], doc["frames"] = seed, HELDOUT_FRAMES
    return dumps_spec(doc)


def write_heldout_specs(out_dir: str | Path, *, seed: int = 7) -> list[Path]:
    """``out_dir/<expr>.toml``: the held-out variant of each training spec."""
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
