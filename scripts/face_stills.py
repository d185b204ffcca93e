"""Render stills of the built-in face at neutral and at each expression apex, for a person to look at.

    .venv/bin/python scripts/face_stills.py -- --out /tmp/face_stills [--size 640 480]
        [--samples 16] [--views front,three_quarter,profile] [--only joy,surprise]

Writes ``<out>/<view>_<expression>.png`` (Cycles, CPU) and a contact sheet
``<out>/sheet_<view>.png`` when OpenCV is available.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

VIEWS = {  # yaw (deg, + turns the face to the subject's left), pitch (deg, + looks down),
    # camera distance (m), look-at target (root-local metres: X left, Y back, Z up)
    "front": (0.0, 0.0, 0.62, (0.0, 0.0, -0.035)),
    "three_quarter": (35.0, -5.0, 0.62, (0.0, 0.0, -0.035)),
    "profile": (80.0, 0.0, 0.62, (0.0, 0.0, -0.035)),
    "closeup_eyes": (0.0, 0.0, 0.30, (0.0, 0.0, -0.005)),
    "closeup_eye_left": (10.0, 0.0, 0.12, (0.032, 0.0, 0.0)),
    "closeup_mouth": (15.0, 5.0, 0.16, (0.0, 0.0, -0.065)),
}


def main(argv=None) -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if argv is None and "--" in sys.argv else (argv or [])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/face_stills")
    ap.add_argument("--size", type=int, nargs=2, default=(640, 480))
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--views", default="front,three_quarter")
    ap.add_argument("--only", default="")
    args = ap.parse_args(argv)

    import bpy
    import numpy as np
    from mathutils import Matrix

    from facemanifold.landmarks import EXPRESSIONS
    from scenes.blender.face_builder import build_face

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = args.size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.view_settings.view_transform = "Standard"  # AgX (the default) washes out skin and lips
    world = bpy.data.worlds.new("w")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.25, 0.27, 0.3, 1)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    scene.world = world

    rig = build_face()
    cam_data = bpy.data.cameras.new("cam")
    cam_data.lens = 50.0
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    for name, loc, power, size in (("key", (0.5, -0.9, 0.5), 35.0, 0.4),
                                   ("fill", (-0.7, -0.7, 0.1), 14.0, 0.6),
                                   ("rim", (0.2, 0.8, 0.6), 15.0, 0.3)):
        ld = bpy.data.lights.new(name, "AREA")
        ld.energy = power
        ld.size = size
        lo = bpy.data.objects.new(name, ld)
        lo.location = loc
        d = -np.asarray(loc) / np.linalg.norm(loc)
        lo.rotation_euler = Matrix(_look(d)).to_euler()
        scene.collection.objects.link(lo)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    exprs = ["neutral", *EXPRESSIONS]
    if args.only:
        exprs = [e for e in exprs if e in args.only.split(",")]
    written = []
    for view in args.views.split(","):
        yaw, pitch, dist, target = VIEWS[view]
        target = np.asarray(target, dtype=float)
        # camera orbits the head (head frame = world here: X left, -Y front, Z up)
        a, p = math.radians(yaw), math.radians(pitch)
        pos = target + dist * np.array([math.sin(a) * math.cos(p), -math.cos(a) * math.cos(p), -math.sin(p)])
        cam.location = pos.tolist()
        cam.rotation_euler = Matrix(_look(target - pos)).to_euler()
        for e in exprs:
            rig.set_activations(dict.fromkeys(EXPRESSIONS, 0.0))
            if e != "neutral":
                rig.set_activations({e: 1.0})
            scene.render.filepath = str(out / f"{view}_{e}.png")
            bpy.ops.render.render(write_still=True)
            written.append(scene.render.filepath)
        _sheet(out, view, exprs)
    print("\n".join(written))
    return 0


def _look(direction):
    import numpy as np

    f = np.asarray(direction, float)
    f /= np.linalg.norm(f)
    z = -f
    x = np.cross((0.0, 0.0, 1.0), z)
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z]).tolist()


def _sheet(out, view, exprs):
    try:
        import cv2
        import numpy as np
    except ImportError:
        return
    ims = [cv2.imread(str(out / f"{view}_{e}.png")) for e in exprs]
    ims = [cv2.putText(im, e, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
           for im, e in zip(ims, exprs) if im is not None]
    if not ims:
        return
    cols = 3
    while len(ims) % cols:
        ims.append(np.zeros_like(ims[0]))
    rows = [np.hstack(ims[i:i + cols]) for i in range(0, len(ims), cols)]
    sheet = np.vstack(rows)
    scale = min(1.0, 1800 / sheet.shape[1])
    sheet = cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(out / f"sheet_{view}.png"), sheet)


if __name__ == "__main__":
    raise SystemExit(main())
