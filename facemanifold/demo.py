"""The end-to-end demo (``facemanifold demo``): the stage graph.

Stages (each resumable, see :mod:`facemanifold.pipeline`; outputs under ``DIR``)::

    figure4         figure4.png                      Tensor Voting on a 2-D curve (Figure 4)
    render_train    renders/train/<expr>/            the eight training sequences (video + GT),
                    renders/views/                   and a head-motion sequence for the detectors
    render_heldout  renders/heldout/<expr>/          held-out ground truth (full run only)
    render_test     renders/test/ (+ camera.json)    the test sequence
    train           model/model.npz                  eight expression manifolds
    dimensionality  eval/dimensionality/             Table 1
    denoise         eval/denoise/                    Figure 7 protocol
    recognition     eval/recognition/                expression from true held-out shapes
    detectors       model/detectors.npz              per-landmark detectors
    track           track/ (track.csv, overlay.mp4)  Algorithm 3 on the test video
    score           eval/tracking/                   tracker vs ground truth (Figures 9-10)
    contact_sheet   tracked_contact_sheet.png        tracked frames, landmarks, pose axes
    synthesize      synthesis/blink_left/            Algorithm 1 blink sweep (Figure 11)
    report          metrics.json, report.html

``--quick`` renders smaller (320x240, preview quality) and shorter: the eight training
specs time-compressed into one frontal sequence (one Blender start instead of eight; the
blocks are split back into the eight expressions' samples), a shorter head-motion sequence
for the detectors, a time-compressed test clip, no separate held-out renders (the test
clip's ground truth is the held-out set) and a lighter denoising protocol.

The videos are rendered at ``preview`` quality by default (``--quality eval`` follows the
specs: 5 samples per pixel, about 4x slower), so the full run fits in about 20 minutes on
two cores.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import platform
import subprocess
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

from facemanifold.io.atomic import write_json, write_text
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.pipeline import StageRunner

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SYNTH_EXPRESSION = "blink_left"


@dataclass(frozen=True)
class DemoConfig:
    """Settings of one demo run (stored in the stage markers: a change redoes the stage)."""

    quick: bool = False
    quality: str = "preview"  # video renders; "eval" follows the specs (5 spp, slower)
    resolution: tuple[int, int] | None = None  # None: the specs' own (640x480)
    train_frames: int = 40  # per training sequence
    test_frames: int = 330
    views_frames: int = 544  # 32 per stop
    heldout: bool = True
    detector_frames: int = 1000  # all of the demo's training and views frames (864)
    noise_px: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    repeats: int = 10
    per_expression: int = 20
    sigma_factors: tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
    synth_frames: int = 20
    render_workers: int = 2

    @classmethod
    def make(cls, quick: bool, quality: str | None = None) -> DemoConfig:
        if not quick:
            return cls(quality=quality or "preview")
        return cls(quick=True, quality=quality or "preview", resolution=(320, 240),
                   train_frames=12, test_frames=90, views_frames=40, heldout=False,
                   detector_frames=150, noise_px=(1.0, 3.0, 5.0), repeats=3, per_expression=6,
                   sigma_factors=(), synth_frames=10)

    def key(self) -> dict:
        return json.loads(json.dumps(asdict(self)))


# ------------------------------------------------------------------ scene specs
def _load(path: Path) -> dict:
    return tomllib.loads(Path(path).read_text(encoding="utf-8"))


def _dump(doc: dict) -> str:
    from facemanifold.evaluation.heldout import dumps_spec

    return dumps_spec(doc)


def retime(keys: list[dict], scale: float, offset: int = 0) -> list[dict]:
    """Key frames scaled by ``scale`` and shifted by ``offset``, kept strictly increasing."""
    out, last = [], -1
    for k in keys:
        k = dict(k)
        f = max(int(round(k["frame"] * scale)) + offset, last + 1)
        k["frame"], last = f, f
        out.append(k)
    return out


def _set_camera(doc: dict, cfg: DemoConfig) -> dict:
    if cfg.resolution is not None:
        doc.setdefault("camera", {})["resolution"] = list(cfg.resolution)
    return doc


def test_spec(cfg: DemoConfig) -> str:
    doc = _load(SCENES / "test.toml")
    if cfg.test_frames != doc["frames"]:
        s = (cfg.test_frames - 1) / (doc["frames"] - 1)
        doc["pose"] = retime(doc["pose"], s)
        doc["expressions"] = retime(doc["expressions"], s)
        last = max(k["frame"] for k in doc["pose"] + doc["expressions"])
        doc["frames"] = max(cfg.test_frames, last + 1)
        doc["name"] = "test_quick"
    return _dump(_set_camera(doc, cfg))


def train_spec(expression: str, cfg: DemoConfig) -> str:
    doc = _load(SCENES / "train" / f"{expression}.toml")
    if cfg.train_frames != doc["frames"]:
        s = cfg.train_frames / doc["frames"]
        doc["expressions"] = retime(doc["expressions"], s)
        doc["frames"] = cfg.train_frames
    return _dump(_set_camera(doc, cfg))


#: Head motion for the combined quick training sequence and the detector sequence.
def combined_train_spec(cfg: DemoConfig) -> tuple[str, dict[str, list[int]]]:
    """The eight training specs, time-compressed to ``train_frames`` each and played one
    after another (frontal, like the training specs), and each expression's frame block
    ``[start, stop)``.

    Frontal on purpose: with head motion the ground truth's head-frame landmarks carry
    ~1e-4 mm of rounding noise, so the neutral holds are no longer exact duplicates and the
    manifold's default Tensor Voting scale collapses (Table 1 falls from 100 % to 66-90 %).
    """
    base = _load(SCENES / "train" / "joy.toml")
    n = cfg.train_frames
    keys, blocks = [], {}
    for k, e in enumerate(EXPRESSIONS):
        doc = _load(SCENES / "train" / f"{e}.toml")
        keys += retime(doc["expressions"], n / doc["frames"], offset=k * n)
        blocks[e] = [k * n, (k + 1) * n]
    total = n * len(EXPRESSIONS)
    doc = {"name": "train_combined", "fps": base["fps"], "frames": total, "seed": 3,
           "quality": cfg.quality, "face": base["face"], "camera": base["camera"],
           "pose": [{"frame": 0}], "expressions": keys}
    return _dump(_set_camera(doc, cfg)), blocks


#: views sequence: head poses held in turn, each with an eye action during the hold and a
#: face expression on the way to the next pose. The twelve eye stops are, for each eye action,
#: a half fraction of the 2^3 design yaw +-28 x pitch +-12 x roll +-8 (the other half for the
#: other blink), so every action meets both signs of every angle and every pair of signs; five
#: more, nearer the front, hold each face expression once together with an eye action.
_VIEW_STOPS = (((-28, 11, -7), ("blink_left",), "joy"),
               ((27, -12, 8), ("blink_right",), "surprise"),
               ((-26, -10, 7), ("eyes_close",), "anger"),
               ((26, -11, -6), ("blink_left",), "sadness"),
               ((-28, 12, 8), ("blink_right",), "disgust"),
               ((12, 12, -8), ("joy", "blink_left"), "surprise"),
               ((28, 10, 8), ("eyes_close",), "joy"),
               ((28, 12, -7), ("blink_right",), "anger"),
               ((-10, 8, 5), ("anger", "blink_left"), "disgust"),
               ((-27, -12, 6), ("blink_left",), "sadness"),
               ((27, -10, -7), ("eyes_close",), "disgust"),
               ((-15, -12, 8), ("surprise", "blink_right"), "joy"),
               ((29, 11, 7), ("blink_left",), "anger"),
               ((14, -8, -5), ("sadness", "blink_right"), "surprise"),
               ((-28, -11, -8), ("blink_right",), "surprise"),
               ((-27, 12, -8), ("eyes_close",), "sadness"),
               ((0, 0, 0), ("disgust", "eyes_close"), "joy"))


def views_spec(cfg: DemoConfig) -> str:
    """A head-motion sequence (yaw +-28, pitch +-12 deg) for the detectors' view bins, the
    eyelid regressor and the pose-bias correction (the training sequences are frontal, and
    a lid regressor that never saw a closed eye at 28 deg of yaw reads it open): the head
    holds a pose while an eye action plays (every action at both yaw extremes, some mixed
    with a face expression), then moves to the next pose while a face expression plays.
    Another seed; never the test sequence."""
    base = _load(SCENES / "train" / "joy.toml")
    n = cfg.views_frames
    seg = (n - 1) / len(_VIEW_STOPS)  # frames per stop: hold, then move
    pose = [{"frame": 0, "yaw": 0, "pitch": 0, "roll": 0, "translation_mm": [0.0, 0.0, 0.0]}]
    keys = [{"frame": 0}]
    for i, ((y, p, r), eye, face) in enumerate(_VIEW_STOPS):
        t0 = i * seg
        arrive, leave = int(round(t0 + 0.3 * seg)), int(round(t0 + 0.6 * seg))
        tr = [3.0 * ((i % 3) - 1), 2.0 * ((i % 2) - 0.5), 10.0 * (i % 2)]
        for f in (arrive, leave):
            if f > pose[-1]["frame"]:
                pose.append({"frame": f, "yaw": y, "pitch": p, "roll": r, "translation_mm": tr})
        # eye action during the hold; face expression while moving on
        events = ((int(round(t0 + 0.45 * seg)), int(round(t0 + 0.6 * seg)), eye),
                  (int(round(t0 + 0.8 * seg)), int(round(t0 + seg)), (face,)))
        for peak, stop, names in events:
            if peak > keys[-1]["frame"] and stop > peak and stop <= n - 1:
                keys += [{"frame": peak, **{e: 1.0 for e in names}}, {"frame": stop}]
    doc = {"name": "views", "fps": base["fps"], "frames": n, "seed": 11,
           "quality": cfg.quality, "face": base["face"], "camera": base["camera"],
           "lighting": {"jitter": 0.05}, "pose": pose, "expressions": keys}
    return _dump(_set_camera(doc, cfg))


# ------------------------------------------------------------------ helpers
class _ProgressModel:
    """Delegates to an ExpressionModel; ``project`` calls advance a tqdm bar."""

    def __init__(self, model, bar):
        self._model, self._bar = model, bar

    def __getattr__(self, name):
        return getattr(self._model, name)

    def project(self, *a, **k):
        out = self._model.project(*a, **k)
        self._bar.update(1)
        return out


def _render_many(jobs: list[tuple[str, Path, Path, dict]], workers: int, desc: str,
                 runner: StageRunner | None = None, group: str = "render") -> dict:
    """Render (name, spec, out, kwargs) jobs, ``workers`` Blender children at a time; a bar
    counts finished sequences (one child alone shows its frames). With ``runner`` each
    sequence is its own sub-stage ``<group>.<name>``, keyed by its spec text and render
    options only: an interrupted stage resumes after the sequences it finished, and a
    change of other demo settings (e.g. ``detector_frames``) renders nothing again."""
    from tqdm import tqdm

    from facemanifold.render import render_scene

    def one(name, spec, out, kw, progress):
        def fn():
            res = render_scene(spec, out, progress=progress, **kw)
            return {"frames": res.info["frames"], "seconds": res.info["timings_s"]["total"]}
        if runner is None:
            return fn()
        outputs = [Path(out) / "groundtruth.json"]
        if not kw.get("gt_only"):
            outputs.append(Path(out) / "video.mp4")
        return runner.run(f"{group}.{name}", fn, outputs=outputs,
                          key={"spec": Path(spec).read_text(encoding="utf-8"), "kw": kw})

    infos: dict[str, dict] = {}
    if len(jobs) == 1 or workers <= 1:
        for name, spec, out, kw in jobs:
            infos[name] = one(name, spec, out, kw, True)
        return infos
    with tqdm(total=len(jobs), desc=desc, unit="seq") as bar, \
            concurrent.futures.ThreadPoolExecutor(workers) as pool:
        futs = {pool.submit(one, name, spec, out, kw, False): name for name, spec, out, kw in jobs}
        for fut in concurrent.futures.as_completed(futs):
            infos[futs[fut]] = fut.result()
            bar.update(1)
    return infos


def machine_info() -> dict:
    info = {"platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "hostname": platform.node()}
    try:
        info["cpu_affinity"] = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem = Path("/proc/meminfo").read_text().split("\n", 1)[0].split()
        info["memory_gb"] = round(int(mem[1]) / 1024**2, 1)
    except (OSError, IndexError, ValueError):
        pass
    try:
        root = Path(__file__).resolve().parents[1]
        info["git_commit"] = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                                            capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    from facemanifold import __version__

    info["facemanifold"] = __version__
    return info


# ------------------------------------------------------------------ the demo
@dataclass
class Demo:
    out: Path
    cfg: DemoConfig
    force: bool = False
    runner: StageRunner = field(init=False)

    def __post_init__(self):
        self.out = Path(self.out)
        self.runner = StageRunner(self.out, force=self.force)

    # paths
    def p(self, *parts) -> Path:
        return self.out.joinpath(*parts)

    @property
    def train_dirs(self) -> list[Path]:
        if self.cfg.quick:
            return [self.p("renders", "train", "combined")]
        return [self.p("renders", "train", e) for e in EXPRESSIONS]

    @property
    def heldout_dirs(self) -> list[Path]:
        return [self.p("renders", "heldout", e) for e in EXPRESSIONS] if self.cfg.heldout else []

    @property
    def views_dir(self) -> Path | None:
        return self.p("renders", "views") if self.cfg.views_frames else None

    @property
    def test_dir(self) -> Path:
        return self.p("renders", "test")

    # ---------------------------------------------------------------- stages
    def run(self) -> dict:
        t_start = time.perf_counter()
        load_start = os.getloadavg()
        key = self.cfg.key()
        R = self.runner
        self.p().mkdir(parents=True, exist_ok=True)
        R.run("figure4", self.figure4, outputs=[self.p("figure4.png")])
        views = [self.views_dir] if self.views_dir is not None else []
        R.run("render_train", self.render_train, key=key,
              outputs=[d / f for d in self.train_dirs + views
                       for f in ("groundtruth.json", "video.mp4")])
        if self.cfg.heldout:
            R.run("render_heldout", self.render_heldout, key=key,
                  outputs=[d / "groundtruth.json" for d in self.heldout_dirs])
        R.run("render_test", self.render_test, key=key,
              outputs=[self.test_dir / f for f in ("video.mp4", "groundtruth.json", "face.ply",
                                                   "camera.json")])
        R.run("train", self.train, key=key, deps=["render_train"],
              outputs=[self.p("model", "model.npz")])
        R.run("dimensionality", self.dimensionality, key=key, deps=["train"],
              outputs=[self.p("eval", "dimensionality", "dimensionality.json")])
        held = ["render_heldout"] if self.cfg.heldout else ["render_test"]
        R.run("denoise", self.denoise, key=key, deps=["train", *held],
              outputs=[self.p("eval", "denoise", "denoise.json")])
        R.run("recognition", self.recognition, key=key, deps=["train", *held],
              outputs=[self.p("eval", "recognition", "recognition.json")])
        R.run("detectors", self.detectors, key=key, deps=["render_train"],
              outputs=[self.p("model", "detectors.npz")])
        R.run("track", self.track, key=key, deps=["train", "detectors", "render_test"],
              outputs=[self.p("track", f) for f in ("track.csv", "track.json", "overlay.mp4")])
        R.run("score", self.score, key=key, deps=["track"],
              outputs=[self.p("eval", "tracking", "metrics.json")])
        R.run("contact_sheet", self.contact_sheet, key=key, deps=["track"],
              outputs=[self.p("tracked_contact_sheet.png")])
        R.run("synthesize", self.synthesize, key=key, deps=["train"],
              outputs=[self.p("synthesis", SYNTH_EXPRESSION, "strip.png")])
        # the report always runs (cheap): it reflects the timings of this run
        from facemanifold.report import write_report

        metrics = self.metrics(load_start=load_start)
        t0 = time.perf_counter()
        write_report(self.out, metrics)  # a first pass, to time it
        metrics["timings"]["report"] = round(time.perf_counter() - t0, 3)
        metrics["timings"]["total"] = round(sum(metrics["timings"].values()), 3)
        metrics["this_run_wall_s"] = round(time.perf_counter() - t_start, 3)
        write_json(self.p("metrics.json"), metrics)
        write_report(self.out, metrics)
        return metrics

    def figure4(self):
        from facemanifold.demos.figure4 import run_figure4_demo

        return {"summary": run_figure4_demo(self.p("figure4.png"), seed=0)}

    def _spec(self, name: str, text: str) -> Path:
        path = self.p("specs", f"{name}.toml")
        write_text(path, text)
        return path

    def render_train(self):
        """The training sequences and the detectors' head-motion sequence, in one pool."""
        q = {"quality": self.cfg.quality}
        views = []
        if self.views_dir is not None:
            views = [("views", self._spec("views", views_spec(self.cfg)), self.views_dir, q)]
        if self.cfg.quick:
            text, blocks = combined_train_spec(self.cfg)
            spec = self._spec("train_combined", text)
            write_json(self.p("specs", "train_combined_blocks.json"), blocks)
            jobs = [("combined", spec, self.train_dirs[0], q), *views]
        else:
            blocks = None
            jobs = [(e, self._spec(f"train_{e}", train_spec(e, self.cfg)), d, q)
                    for e, d in zip(EXPRESSIONS, self.train_dirs)] + views
        info = _render_many(jobs, self.cfg.render_workers, "render train", self.runner,
                            "render_train")
        return {"renders": info, "blocks": blocks}

    def render_heldout(self):
        from facemanifold.evaluation.heldout import TRAIN_DIR, heldout_spec

        jobs = [(e, self._spec(f"heldout_{e}", heldout_spec(TRAIN_DIR / f"{e}.toml")), d,
                 {"gt_only": True}) for e, d in zip(EXPRESSIONS, self.heldout_dirs)]
        return {"renders": _render_many(jobs, self.cfg.render_workers, "render held-out",
                                        self.runner, "render_heldout")}

    def render_test(self):
        from facemanifold.io.groundtruth import load_groundtruth
        from facemanifold.tracking.run import write_camera

        spec = self._spec("test", test_spec(self.cfg))
        info = _render_many([("test", spec, self.test_dir, {"quality": self.cfg.quality})], 1,
                            "render test", self.runner, "render_test")
        gt = load_groundtruth(self.test_dir)
        write_camera(self.test_dir / "camera.json", gt.camera.K, gt.image_size)  # the calibration
        return {"renders": info, "frames": gt.n_frames, "image_size": list(gt.image_size)}

    def train(self):
        import datetime

        from facemanifold import __version__
        from facemanifold.manifold.data import load_sequences, training_samples
        from facemanifold.manifold.model import ExpressionModel

        seqs = load_sequences(self.train_dirs, "groundtruth")
        if self.cfg.quick:
            blocks = self.runner.results.get("render_train", {}).get("blocks") or json.loads(
                self.p("specs", "train_combined_blocks.json").read_text())
            s = seqs[0]
            samples = {e: s.X[(s.frames >= a) & (s.frames < b)] for e, (a, b) in blocks.items()}
            prov = {e: [{"path": str(s.path.resolve()), "frames": int(len(samples[e])),
                         "source": "groundtruth", "block": blocks[e]}] for e in EXPRESSIONS}
        else:
            samples, prov = training_samples(seqs)
            for v in prov.values():
                for item in v:
                    item["path"] = str(Path(item["path"]).resolve())
        t0 = time.perf_counter()
        model = ExpressionModel(seed=0)
        model.fit(samples, S0=seqs[0].S0, projection=seqs[0].projection, provenance={
            "source": "groundtruth", "sequences": prov, "facemanifold_version": __version__,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")})
        model.provenance_["training_seconds"] = round(time.perf_counter() - t0, 3)
        model.save(self.p("model", "model.npz"))
        return {"frames": {e: int(len(v)) for e, v in samples.items()}}

    def _model(self):
        from facemanifold.manifold.model import ExpressionModel

        return ExpressionModel.load(self.p("model", "model.npz"))

    def dimensionality(self):
        from facemanifold.evaluation.dimensionality import evaluate_dimensionality

        s = evaluate_dimensionality(self._model(), self.p("eval", "dimensionality"),
                                    factors=self.cfg.sigma_factors or None)
        return {"target_met": s["target_met"]}

    def denoise(self):
        from tqdm import tqdm

        from facemanifold.evaluation.denoise import evaluate_denoise
        from facemanifold.manifold.data import load_sequences

        model = self._model()
        held = self.heldout_dirs or [self.test_dir]
        seqs = load_sequences(held, "groundtruth")
        train = {p["path"] for v in model.provenance_.get("sequences", {}).values() for p in v}
        with tqdm(total=len(self.cfg.noise_px), desc="denoise", unit="level") as bar:
            s = evaluate_denoise(_ProgressModel(model, bar), seqs, self.p("eval", "denoise"),
                                 noise_px=self.cfg.noise_px, repeats=self.cfg.repeats,
                                 per_expression=self.cfg.per_expression, training_paths=train)
        return {"targets": s["targets"]}

    def recognition(self):
        from facemanifold.evaluation.recognition import evaluate_recognition
        from facemanifold.manifold.data import load_sequences

        seqs = load_sequences(self.heldout_dirs or [self.test_dir], "groundtruth")
        s = evaluate_recognition(self._model(), seqs, self.p("eval", "recognition"))
        return {"accuracy": s["accuracy"]}

    def detectors(self):
        from facemanifold.tracking.run import train_detectors_from_renders

        dirs = self.train_dirs + ([self.views_dir] if self.views_dir else [])
        return train_detectors_from_renders(dirs, self.p("model", "detectors.npz"),
                                            max_frames=self.cfg.detector_frames)

    def track(self):
        from facemanifold.tracking.run import track_file

        s = track_file(self.test_dir / "video.mp4", self.p("track"),
                       detectors=self.p("model", "detectors.npz"),
                       model=self.p("model", "model.npz"), progress=True)
        return {k: s[k] for k in ("n_frames", "success_rate", "lost_frames", "tracking_fps")}

    def score(self):
        from facemanifold.evaluation.tracking import evaluate_tracking

        m = evaluate_tracking(self.p("track"), self.test_dir, self.p("eval", "tracking"))
        return {"success_rate": m["success_rate"]}

    def contact_sheet(self):
        from facemanifold.report import tracked_contact_sheet

        return tracked_contact_sheet(self.test_dir, self.p("track"),
                                     self.p("tracked_contact_sheet.png"))

    def synthesize(self):
        from facemanifold.evaluation.synthesis import roundtrip_px, synthesize_sweep, write_summary

        model = self._model()
        out = self.p("synthesis", SYNTH_EXPRESSION)
        s = synthesize_sweep(model, SYNTH_EXPRESSION, out, frames=self.cfg.synth_frames)
        s["training_roundtrip_max_px"] = roundtrip_px(model, SYNTH_EXPRESSION)
        write_summary(out, s)
        return s

    # ---------------------------------------------------------------- metrics
    def metrics(self, *, load_start) -> dict:
        """metrics.json (``timings``: seconds of each stage when it last ran; ``total`` their
        sum is added by :meth:`run`, with ``this_run_wall_s``)."""
        def jload(*parts):
            try:
                return json.loads(self.p(*parts).read_text(encoding="utf-8"))
            except (OSError, ValueError):
                return None

        dim = jload("eval", "dimensionality", "dimensionality.json") or {}
        den = jload("eval", "denoise", "denoise.json") or {}
        trk = jload("eval", "tracking", "metrics.json") or {}
        tj = jload("track", "track.json") or {}
        syn = jload("synthesis", SYNTH_EXPRESSION, "synthesis.json") or {}
        rec = jload("eval", "recognition", "recognition.json") or {}
        ex = trk.get("expressions", {})

        def g(d, *ks):
            for k in ks:
                if not isinstance(d, dict):
                    return None
                d = d.get(k)
            return d

        tracking = {
            "mean_px": g(trk, "landmarks_2d_px", "mean"),
            "p95_px": g(trk, "landmarks_2d_px", "p95"),
            "nme": g(trk, "nme_outer_eye", "mean"),
            "rot_err_deg": g(trk, "rotation_deg", "mean"),
            "trans_err_mm": g(trk, "translation_mm", "mean"),
            "expr_accuracy": ex.get("accuracy"),
            "L_pearson": ex.get("pearson_L", {}),
            "activation_pearson": ex.get("pearson_activation", {}),
            "blink_f1": {eye: g(ex, "blink", eye, "f1") for eye in ("left", "right")},
            "fps": tj.get("tracking_fps"),
            "success_rate": trk.get("success_rate"),
            "lost_frames": trk.get("lost_frames"),
            "frames": trk.get("frames"),
            "landmarks_3d_mm": g(trk, "landmarks_3d_mm", "mean"),
            "auc_nme_0.08": g(trk, "nme_outer_eye", "auc_at_0.08"),
        }
        timings = {k: round(v, 3) for k, v in self.runner.timings.items() if "." not in k}
        return {
            "format": "facemanifold.demo", "version": 1,
            "mode": "quick" if self.cfg.quick else "full",
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "dimensionality": {r["expression"]: r["percent_1d"] / 100.0 for r in dim.get("rows", [])},
            "denoise": [{k: r[k] for k in ("method", "noise", "mean_px", "max_px", "within_2px")}
                        for r in den.get("rows", [])],
            "tracking": tracking,
            "recognition": {"accuracy": rec.get("accuracy"),
                            "spearman": {r["expression"]: r.get("spearman")
                                         for r in rec.get("rows", [])}},
            "synthesis": {k: syn.get(k) for k in ("expression", "frames", "L_max",
                                                  "max_displacement_px",
                                                  "training_roundtrip_max_px")},
            "figure4": g(self.runner.results, "figure4", "summary"),
            "targets": _targets(dim, den, trk, tj, self.cfg, rec),
            "timings": timings,
            "reused": {k: v for k, v in self.runner.reused.items() if "." not in k},
            "load_average": {"start": [round(x, 2) for x in load_start],
                             "end": [round(x, 2) for x in os.getloadavg()],
                             "stages_1min": {k: v for k, v in self.runner.loads.items()
                                             if "." not in k}},
            "machine": machine_info(),
            "config": self.cfg.key(),
        }


def _targets(dim, den, trk, tj, cfg: DemoConfig, rec=None) -> list[dict]:
    """Checks shown in the report: name, value, target text, passed (None: no target)."""
    scale = 1.0 if cfg.resolution is None else cfg.resolution[0] / 640.0
    out = []

    def add(group, name, value, target, passed, note=""):
        out.append({"group": group, "name": name, "value": value, "target": target,
                    "passed": None if passed is None else bool(passed), "note": note})

    for r in dim.get("rows", []):
        add("Table 1", f"{r['expression']}: % samples 1-D", round(r["percent_1d"], 1),
            f">= {dim.get('target_percent', 90):.0f} % (paper {r['paper_percent_1d']:.1f} %)",
            r["percent_1d"] >= dim.get("target_percent", 90.0))
    t = den.get("targets", {})
    if t:
        add("Figure 7", "Tensor Voting best on every metric from the 2nd noise level",
            "yes" if t["tv_best_from_second_level"] else f"no ({len(t['failures'])} misses)",
            "yes", t["tv_best_from_second_level"])
        add("Figure 7", "mean error below the best PCA at the highest noise",
            f"{100 * t['highest_level_reduction_vs_best_pca']:.0f} %", ">= 25 %",
            t["highest_level_target_met"])
    if rec and rec.get("accuracy") is not None:
        acc_t = rec.get("targets", {}).get("accuracy", 0.95)
        add("Recognition", "expression recognised from true held-out shapes",
            round(rec["accuracy"], 3), f">= {acc_t}", rec["accuracy"] >= acc_t)
    tg = trk.get("targets", {})
    if trk:
        lm = trk["landmarks_2d_px"]
        res = "" if scale == 1.0 else f" (scaled to this {cfg.resolution[0]}-px-wide video)"
        if lm.get("mean") is not None:
            tgt = tg.get("landmarks_2d_mean_px", 1.5) * scale
            add("Tracking", "2-D landmark error, mean (px)", round(lm["mean"], 2),
                f"<= {tgt:.2f}{res}", lm["mean"] <= tgt)
            tgt = tg.get("landmarks_2d_p95_px", 4.0) * scale
            add("Tracking", "2-D landmark error, 95th percentile (px)", round(lm["p95"], 2),
                f"<= {tgt:.2f}{res}", lm["p95"] <= tgt)
        add("Tracking", "lost frames", trk["lost_frames"], f"<= {tg.get('lost_frames', 0)}",
            trk["lost_frames"] <= tg.get("lost_frames", 0))
        rot = trk["rotation_deg"].get("mean")
        if rot is not None:
            add("Tracking", "head rotation error, mean (deg)", round(rot, 2),
                f"<= {tg.get('rotation_mean_deg', 1.5)}", rot <= tg.get("rotation_mean_deg", 1.5))
        ex = trk.get("expressions", {})
        acc = ex.get("accuracy")
        add("Tracking", "expression recognised (frames with a clear expression)",
            None if acc is None else round(acc, 3), ">= 0.90",
            None if acc is None else acc >= 0.90)
        for expr, r in (ex.get("pearson_activation") or ex.get("pearson_L") or {}).items():
            if r is not None:  # None: the expression is absent from the test clip
                add("Tracking", f"Pearson r, estimated vs true activation: {expr}", round(r, 3),
                    ">= 0.95", r >= 0.95)
        for eye in ("left", "right"):
            f1 = (ex.get("blink", {}).get(eye) or {}).get("f1")
            if f1 is not None:
                add("Tracking", f"blink F1, {eye} eye", round(f1, 3), ">= 0.95", f1 >= 0.95)
        fps = tj.get("tracking_fps")
        if fps is not None:
            add("Tracking", "speed (frames/s, this machine, shared CPU)", round(fps, 1),
                ">= 30 (paper: real time)", fps >= 30.0,
                note="the machine's load average is listed beside the timings")
    return out


def run_demo(out: str | os.PathLike, *, quick: bool = False, force: bool = False,
             quality: str | None = None) -> dict:
    cfg = DemoConfig.make(quick, quality)
    print(f"[demo] {'quick' if quick else 'full'} run into {out} "
          f"(load average {os.getloadavg()[0]:.1f}, {os.cpu_count()} CPUs)", flush=True)
    sys.stdout.flush()
    metrics = Demo(Path(out), cfg, force=force).run()
    return metrics
