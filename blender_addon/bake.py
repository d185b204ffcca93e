"""Blender side of the deformation: find the face, bake Algorithm 1 into shape keys,
drive them from the scene's sliders (no Python runs during playback).

For each expression ``e`` the model is evaluated at knots ``0 = s_0 < ... < s_K-1 = 1``
of the slider (``model_io.bake_knots``); knot ``k >= 1`` becomes the shape key
``FM_<e>_<k>`` = rest + ``W @ D_k`` (``deform.deformation_weights``), and its value is
driven by the hat function of knot ``k`` evaluated on ``scene.facemanifold.<e>``
(a Blender *simple expression*: evaluated natively, no Python, works under
``frame_set`` and playback and with auto-run scripts disabled). The mesh therefore
follows the piecewise-linear interpolation of the curved manifold path through
the knots; expressions add.

Face conventions (shared with ``scenes/blender/face_builder.py``):
- landmarks: 42 vertex indices in ``facemanifold.landmarks`` order, in the custom
  property ``facemanifold_landmarks`` of the object or its mesh, or one vertex group
  per landmark named ``FM_<landmark name>``;
- mesh local -> head frame mm: ``x = 1000 X, y = 1000 Z, z = -1000 Y`` (Blender
  metres, Z up, face towards -Y), or the 12 numbers (3 x 4, row-major) in the
  object's custom property ``facemanifold_head_from_local``.
"""

from __future__ import annotations

import time

import bpy
import numpy as np

from . import deform, model_io
from ._compat import landmarks

LM_PROP = "facemanifold_landmarks"
HEAD_PROP = "facemanifold_head_from_local"
ROOT_PROP = "facemanifold_root"
MODEL_PROP = "facemanifold_model"
KEY_PREFIX = "FM_"
VGROUP_PREFIX = "FM_"

#: Default mesh-local (metres) -> head frame (mm) map (conventions.B_HEAD_FROM_ROOT x 1000).
H_DEFAULT = 1000.0 * np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class FaceError(ValueError):
    """The object cannot be driven (message is shown in the UI)."""


# --------------------------------------------------------------------------- the face
def landmark_indices(obj) -> np.ndarray | None:
    """(42,) vertex indices of the landmarks, or None where the object carries none."""
    if obj is None or obj.type != "MESH":
        return None
    for holder in (obj, obj.data):
        if LM_PROP in holder:
            idx = np.asarray(list(holder[LM_PROP]), dtype=np.int64)
            if idx.size != landmarks.N_LANDMARKS:
                raise FaceError(f"{obj.name}: {LM_PROP} has {idx.size} entries, expected {landmarks.N_LANDMARKS}")
            if idx.min() < 0 or idx.max() >= len(obj.data.vertices):
                raise FaceError(f"{obj.name}: {LM_PROP} indexes vertices the mesh does not have")
            return idx
    groups = {vg.name: vg.index for vg in obj.vertex_groups}
    names = [VGROUP_PREFIX + n for n in landmarks.LANDMARK_NAMES]
    if not all(n in groups for n in names):
        return None
    best = {groups[n]: (-1.0, -1) for n in names}
    for v in obj.data.vertices:
        for g in v.groups:
            if g.group in best and g.weight > best[g.group][0]:
                best[g.group] = (g.weight, v.index)
    idx = np.array([best[groups[n]][1] for n in names], dtype=np.int64)
    if idx.min() < 0:
        raise FaceError(f"{obj.name}: a landmark vertex group ({VGROUP_PREFIX}*) is empty")
    return idx


def find_face(obj):
    """The mesh with landmarks at or under ``obj`` (the built-in face's root selects its skin)."""
    if obj is None:
        return None
    stack = [obj]
    while stack:
        o = stack.pop(0)
        if landmark_indices(o) is not None:
            return o
        stack.extend(o.children)
    return None


def require_face(context):
    obj = context.active_object
    if obj is None:
        raise FaceError("no active object: select the face mesh (or add one with Add Face)")
    face = find_face(obj)
    if face is None:
        kind = "mesh" if obj.type == "MESH" else obj.type.lower()
        raise FaceError(
            f"{obj.name} ({kind}) carries no face landmarks: use Add Face, or store the 42 "
            f"landmark vertex indices in the custom property '{LM_PROP}'")
    return face


def face_root(face):
    """The object whose transform places the head: the built-in face's root, else the mesh."""
    o = face
    while o is not None:
        if o.get(ROOT_PROP):
            return o
        o = o.parent
    return face


def head_from_local(obj) -> tuple[np.ndarray, np.ndarray]:
    """(H (3, 3), h0 (3,)): X_head_mm = H X_local + h0."""
    if HEAD_PROP in obj:
        m = np.asarray(list(obj[HEAD_PROP]), dtype=float)
        if m.size != 12 or not np.all(np.isfinite(m)) or abs(np.linalg.det(m.reshape(3, 4)[:, :3])) < 1e-12:
            raise FaceError(f"{obj.name}: {HEAD_PROP} must be 12 finite numbers (3 x 4, invertible)")
        m = m.reshape(3, 4)
        return m[:, :3], m[:, 3]
    return H_DEFAULT.copy(), np.zeros(3)


def rest_local(obj) -> np.ndarray:
    """(n, 3) rest vertex positions in mesh-local units (the basis shape key if any)."""
    me = obj.data
    n = len(me.vertices)
    buf = np.empty(3 * n, dtype=np.float32)
    src = me.shape_keys.reference_key.data if me.shape_keys else me.vertices
    src.foreach_get("co", buf)
    return buf.reshape(n, 3).astype(float)


def mesh_edges(obj) -> np.ndarray:
    me = obj.data
    e = np.empty(2 * len(me.edges), dtype=np.int32)
    me.edges.foreach_get("vertices", e)
    return e.reshape(-1, 2)


def evaluated_local(obj, depsgraph=None) -> np.ndarray:
    """(n, 3) evaluated vertex positions (shape keys, drivers, modifiers) in mesh-local units."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    ob_eval = obj.evaluated_get(depsgraph)
    me = ob_eval.to_mesh()
    try:
        buf = np.empty(3 * len(me.vertices), dtype=np.float32)
        me.vertices.foreach_get("co", buf)
    finally:
        ob_eval.to_mesh_clear()
    return buf.reshape(-1, 3).astype(float)


def to_head(obj, P_local: np.ndarray) -> np.ndarray:
    H, h0 = head_from_local(obj)
    return P_local @ H.T + h0


# --------------------------------------------------------------------------- baking
def knots_of(obj, expression: str) -> np.ndarray | None:
    v = obj.data.get(f"facemanifold_knots_{expression}")
    return None if v is None else np.asarray(list(v), dtype=float)


def plan_bake(obj, src: model_io.ManifoldSource, *, max_knots: int = 48, tol_mm: float = 0.02) -> dict:
    """Everything the bake writes, computed without touching the scene (errors come first)."""
    t0 = time.perf_counter()
    idx = landmark_indices(obj)
    if idx is None:
        raise FaceError(f"{obj.name} carries no face landmarks")
    H, h0 = head_from_local(obj)
    P_loc = rest_local(obj)
    try:
        W = deform.deformation_weights(P_loc @ H.T + h0, idx, mesh_edges(obj))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise FaceError(f"{obj.name}: {exc}") from exc
    t_w = time.perf_counter() - t0
    Hinv = np.linalg.inv(H)
    exprs = [e for e in landmarks.EXPRESSIONS if e in src.expressions]
    if not exprs:
        raise FaceError("the model has none of the eight expressions")
    plan = {"rest": P_loc, "W": W, "knots": {}, "shapes": {}, "idx": idx}
    chord = 0.0
    for e in exprs:
        s, D = model_io.bake_knots(src, e, max_knots=max_knots, tol_mm=tol_mm)
        plan["knots"][e] = s
        chord = max(chord, max(model_io._chord_error(src, e, a, b, 0.5 * (a + b))
                               for a, b in zip(s[:-1], s[1:])))
        plan["shapes"][e] = [P_loc + (W @ D[k]) @ Hinv.T for k in range(1, len(s))]  # mm -> local
    plan["chord_error_mm"] = chord  # largest landmark error midway between knots
    plan["seconds_weights"] = t_w
    plan["seconds"] = time.perf_counter() - t0
    return plan


def clear_bake(obj) -> int:
    """Remove the shape keys and drivers a previous bake made; returns how many keys went."""
    key = obj.data.shape_keys
    if key is None:
        return 0
    names = [kb.name for kb in key.key_blocks if kb.name.startswith(KEY_PREFIX)]
    for name in names:
        kb = key.key_blocks[name]
        kb.driver_remove("value")
        obj.shape_key_remove(kb)
    for k in list(obj.data.keys()):
        if k.startswith("facemanifold_knots_"):
            del obj.data[k]
    if names and len(key.key_blocks) == 1:  # a lone basis key does nothing: drop it
        obj.shape_key_clear()
    return len(names)


def apply_bake(obj, scene, plan: dict, model_path: str) -> int:
    """Write the planned shape keys and their drivers; returns the number of keys."""
    clear_bake(obj)
    if obj.data.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    n = 0
    for e, s in plan["knots"].items():
        for k, co in enumerate(plan["shapes"][e], start=1):
            kb = obj.shape_key_add(name=f"{KEY_PREFIX}{e}_{k:02d}", from_mix=False)
            kb.data.foreach_set("co", co.astype(np.float32).ravel())
            kb.slider_min, kb.slider_max, kb.value = 0.0, 1.0, 0.0
            fc = kb.driver_add("value")
            for m in list(fc.modifiers):
                fc.modifiers.remove(m)
            drv = fc.driver
            drv.type = "SCRIPTED"
            var = drv.variables.new()
            var.name, var.type = "s", "SINGLE_PROP"
            var.targets[0].id_type = "SCENE"
            var.targets[0].id = scene
            var.targets[0].data_path = f"facemanifold.{e}"
            drv.expression = model_io.driver_expression(s, k, "s")
            n += 1
        obj.data[f"facemanifold_knots_{e}"] = [float(v) for v in s]
    obj[MODEL_PROP] = model_path
    obj.data.update()
    return n
