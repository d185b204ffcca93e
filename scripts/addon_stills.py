"""Render stills of the add-on at work: the built-in face driven through the learned
manifolds (one still per expression at its apex, and a synthesized sequence, paper
Figure 11), plus contact sheets and a summary.

    .venv/bin/python scripts/addon_stills.py --out addon_stills [--model MODEL.npz]
        [--spec scenes/quick.toml] [--samples 8] [--sequence blink_left] [--frames 9]
        [--resolution W H] [--distance MM]

Without ``--model`` a model is trained on the spot from the built-in face's own rig
(16 activations per expression; ``ExpressionModel``, a few seconds) and saved as
``OUT/model.npz``. Runs under the ``bpy`` module with Cycles on the CPU (no GPU, no
display). Writes ``OUT/neutral.png``, ``OUT/apex_<expr>.png``, ``OUT/sequence/NNNN.png``,
``OUT/sheet_apex.png``, ``OUT/sheet_sequence.png`` and ``OUT/summary.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("addon_stills"))
    p.add_argument("--model", type=Path, default=None, help="model NPZ (default: train from the rig)")
    p.add_argument("--spec", type=Path, default=REPO / "scenes" / "quick.toml",
                   help="scene spec for camera, lights and resolution")
    p.add_argument("--samples", type=int, default=8, help="Cycles samples per pixel")
    p.add_argument("--sequence", default="blink_left", help="expression of the synthesized sequence")
    p.add_argument("--frames", type=int, default=9, help="frames of the sequence")
    p.add_argument("--resolution", type=int, nargs=2, default=None, metavar=("W", "H"),
                   help="image size (default: the spec's)")
    p.add_argument("--distance", type=float, default=450.0,
                   help="camera-to-face distance, mm (default: %(default)s)")
    return p.parse_args(argv)


def train_from_rig(rig, n: int = 16):
    """ExpressionModel trained on the built-in rig's own landmark paths (controls 0 .. 1)."""
    import bpy

    from facemanifold.landmarks import EXPRESSIONS
    from facemanifold.manifold.model import ExpressionModel

    def landmarks():
        rig.root.update_tag()
        return rig.landmarks_head_mm(bpy.context.evaluated_depsgraph_get())

    for e in EXPRESSIONS:
        rig.root[e] = 0.0
    S0 = landmarks()
    samples = {}
    for e in EXPRESSIONS:
        X = []
        for a in np.linspace(0.0, 1.0, n):
            rig.root[e] = float(a)
            X.append((landmarks() - S0).reshape(-1))
        rig.root[e] = 0.0
        samples[e] = np.array(X)
    landmarks()
    model = ExpressionModel(n_curve=61, n_perturb=1).fit(samples, S0=S0, provenance={"source": "built-in rig"})
    return model, samples


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    out = args.out
    (out / "sequence").mkdir(parents=True, exist_ok=True)
    import bpy
    import cv2
    from mathutils import Matrix

    import blender_addon
    from blender_addon import bake, operators
    from facemanifold.geometry import euler_to_rotation
    from facemanifold.landmarks import EXPRESSIONS
    from facemanifold.scenespec import load_spec
    from scenes.blender import conventions as cv
    from scenes.blender import render_job as rj

    t0 = time.perf_counter()
    spec = load_spec(args.spec)
    scene = rj.setup_scene(spec, "preview", False)
    scene.cycles.samples = args.samples
    if args.resolution:
        scene.render.resolution_x, scene.render.resolution_y = args.resolution
    rj.setup_camera(scene, spec)
    rj.setup_world(scene, spec, False)
    rj.setup_lights(scene, spec)
    blender_addon.register()
    try:
        assert bpy.ops.facemanifold.add_face() == {"FINISHED"}
        skin = bpy.context.active_object
        root = bake.face_root(skin)
        R = euler_to_rotation(-12.0, 4.0, 0.0)  # a little three-quarter view
        root.matrix_world = Matrix(cv.root_matrix_world(R, [0.0, -10.0, args.distance],
                                                        rj.R_CAM, rj.T_CAM).tolist())
        summary = {"spec": str(args.spec), "samples": args.samples}
        if args.model is None:
            from scenes.blender.face_rig import FaceRig

            rig = FaceRig(root, skin, [skin], bake.landmark_indices(skin))
            t1 = time.perf_counter()
            model, samples = train_from_rig(rig)
            summary["train_seconds"] = round(time.perf_counter() - t1, 2)
            model_path = model.save(out / "model.npz")
        else:
            model_path, samples = args.model, None
        t1 = time.perf_counter()
        assert bpy.ops.facemanifold.load_model(filepath=str(model_path)) == {"FINISHED"}
        summary["bake_seconds"] = round(time.perf_counter() - t1, 3)
        src = operators.get_model(str(model_path))  # the one load_model just read
        summary["backend"] = src.backend
        summary["shape_keys"] = len(skin.data.shape_keys.key_blocks) - 1
        idx = bake.landmark_indices(skin)
        P = bake.to_head(skin, bake.rest_local(skin))

        def render(path):
            scene.render.filepath = str(path)
            bpy.ops.render.render(write_still=True)

        render(out / "neutral.png")
        per = {}
        for e in EXPRESSIONS:
            setattr(scene.facemanifold, e, 1.0)
            Q = bake.to_head(skin, bake.evaluated_local(skin))
            lm_err = np.linalg.norm(Q[idx] - P[idx] - src.displacement(e, 1.0), axis=1).max()
            d = np.linalg.norm(Q - P, axis=1)
            per[e] = {"landmark_error_mm": round(float(lm_err), 4),
                      "max_landmark_mm": round(float(np.linalg.norm(src.displacement(e, 1.0), axis=1).max()), 3),
                      "max_vertex_mm": round(float(d.max()), 3)}
            if samples is not None:  # the learned manifold vs the rig it was trained on
                per[e]["model_vs_rig_mm"] = round(float(np.linalg.norm(
                    src.displacement(e, 1.0) - samples[e][-1].reshape(42, 3), axis=1).max()), 3)
            render(out / f"apex_{e}.png")
            setattr(scene.facemanifold, e, 0.0)
        summary["apex"] = per
        scene.frame_set(0)
        assert bpy.ops.facemanifold.synthesize(expression=args.sequence, frames=args.frames) == {"FINISHED"}
        seq = []
        for f in range(args.frames):
            scene.frame_set(f)
            render(out / "sequence" / f"{f:04d}.png")
            seq.append(round(float(getattr(scene.facemanifold, args.sequence)), 4))
        summary["sequence"] = {"expression": args.sequence, "activation": seq}

        def sheet(paths, cols, name):
            ims = [cv2.imread(str(p)) for p in paths]
            for im, p in zip(ims, paths):
                cv2.putText(im, Path(p).stem.replace("apex_", ""), (6, 18), cv2.FONT_HERSHEY_SIMPLEX,
                            0.5, (255, 255, 255), 1, cv2.LINE_AA)
            blank = np.zeros_like(ims[0])
            ims += [blank] * (-len(ims) % cols)
            rows = [np.hstack(ims[i : i + cols]) for i in range(0, len(ims), cols)]
            cv2.imwrite(str(out / name), np.vstack(rows))

        sheet([out / "neutral.png"] + [out / f"apex_{e}.png" for e in EXPRESSIONS], 3, "sheet_apex.png")
        sheet(sorted((out / "sequence").glob("*.png")), min(args.frames, 5), "sheet_sequence.png")
        summary["seconds"] = round(time.perf_counter() - t0, 2)
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        print(json.dumps(summary, indent=2))
    finally:
        blender_addon.unregister()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("FACEMANIFOLD_ADDON_BACKEND", "auto")
    sys.exit(main())
