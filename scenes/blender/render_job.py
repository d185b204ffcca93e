"""Render one scene spec under bpy and write its ground truth (run in a child process).

    python -m scenes.blender.render_job --spec SPEC.toml --out STAGING_DIR
        [--quality preview|eval] [--gt-only] [--frames-png] [--markers] [--max-frames N]

``facemanifold render`` (facemanifold/render.py) starts this in a child process,
because Blender can abort the whole process, and moves the outputs from the
staging folder into place only when this exits 0. Protocol on stdout:
``@@progress DONE TOTAL`` per frame, ``@@error KIND MESSAGE`` on failure (exit 2 for
bad input, 1 for anything else). Blender's own chatter goes to stdout too.

World frame: Blender's world in mm (X right, Y forward (depth), Z up). The camera sits
at the origin looking along +Y, so world -> OpenCV camera is x = X, y = -Z, z = Y.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from facemanifold import appearance as ap
from facemanifold.errors import FaceManifoldError, InputError
from facemanifold.geometry import project
from facemanifold.io.atomic import write_json
from facemanifold.io.camera import write_camera
from facemanifold.io.face_mesh import FaceMesh, write_face_mesh
from facemanifold.io.groundtruth import N_IBUG68, Camera, GroundTruth, save_groundtruth
from facemanifold.landmarks import EXPRESSIONS, IBUG68_INDICES, LANDMARK_NAMES
from facemanifold.scenespec import SceneSpec, load_spec, spec_summary
from scenes.blender import conventions as cv

#: The camera: at the world origin, looking along world +Y, up = world +Z (OpenCV R, t; mm).
R_CAM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
T_CAM = np.zeros(3)

#: rows of the 68 iBUG landmarks that are the 42 (facemanifold.landmarks order)
SUBSET_42 = np.asarray(IBUG68_INDICES)

QUALITY = {
    # samples, denoise, light bounces (max, diffuse, glossy), skin pore bump
    # (face_materials.set_skin_bump: "finite" = the material's Bump node as built, "analytic" =
    # the same normal from the exact gradient, "none")
    # preview: 1 spp; the sub-pixel pore bump is dropped (its change to a 640x480 frame is far
    # below the 1-spp noise)
    "preview": {"samples": 1, "denoise": False, "bounces": (2, 1, 1), "skin_bump": "none"},
    # eval: 5 spp, no denoiser (OIDN wipes out the skin's fine albedo texture that point
    # trackers lock onto); noise re-seeded per frame (like sensor noise); the pore bump from
    # its analytic gradient (cheaper than the Bump node, the same normal to well within the
    # noise). The procedural skin shader dominates the cost; bounces barely matter.
    "eval": {"samples": 5, "denoise": False, "bounces": (4, 2, 2), "skin_bump": "analytic"},
}
MARKER_SAMPLES = 16
#: key times of a motion-blurred frame f: f + shutter * (-1/2, -1/4, 0, 1/4, 1/2); Cycles'
#: motion steps 3 samples the shutter at these same 2^(3-1) + 1 = 5 times
SHUTTER_KEYS = (-0.5, -0.25, 0.0, 0.25, 0.5)
MOTION_STEPS = 3
# A landmark is visible unless something lies more than this far in front of it along the line
# of sight: a corner tucked a millimetre into a lid crease still counts as seen.
VISIBILITY_EPS_MM = 2.0
# An outline landmark lies on the silhouette, where the line of sight grazes the skin: its
# visibility is that of a point this far past it (outwards, across the outline in the
# image), which only something else (the occluder, the nose or an ear) can hide.
OUTLINE_VISIBILITY_MM = 4.0


def emit(kind: str, *parts) -> None:
    print(f"@@{kind} " + " ".join(str(p) for p in parts), flush=True)


def build_face_rig(spec: SceneSpec):
    """The built-in face, or an imported mesh rigged from its 68 landmarks (FaceRig either way)."""
    if spec.face.asset == "imported":
        from scenes.blender.face_import import import_face

        fs = spec.face
        try:
            return import_face(fs.mesh, texture_path=fs.texture, landmarks68=np.asarray(fs.ibug68),
                               scale_to_mm=fs.scale_to_mm, add_eyes=fs.add_eyes)
        except FileNotFoundError as exc:  # gone since the spec was checked
            raise InputError(f"face: {exc}") from None
        except RuntimeError as exc:  # a bpy importer operator refused the file
            if not str(exc).startswith("Error:"):
                raise
            msg = str(exc).removeprefix("Error:").strip()
            raise InputError(f"face.mesh: cannot import {fs.mesh} ({msg})") from None
    from scenes.blender import face_builder

    return face_builder.build_face(identity=spec.face.identity)


# --------------------------------------------------------------------------- scene set-up


def setup_scene(spec: SceneSpec, quality: str, markers: bool, keep_frames: bool = True,
                threads: int | None = None):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    r = scene.render
    r.engine = "CYCLES"
    r.resolution_x, r.resolution_y = spec.camera.width, spec.camera.height
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.fps = max(1, int(round(spec.fps)))
    r.fps_base = r.fps / spec.fps
    r.use_motion_blur = spec.video.motion_blur > 0
    if r.use_motion_blur:  # the shutter is centred on the frame: frame f's truth holds at time f
        r.motion_blur_shutter = spec.video.motion_blur
        r.motion_blur_position = "CENTER"
    r.use_persistent_data = True  # keep the synced scene between frames
    r.threads_mode = "FIXED"
    r.threads = max(1, threads or os.cpu_count() or 1)
    r.image_settings.file_format = "PNG"
    # a backdrop is composited behind the face's alpha (the camera sees no world there)
    composited = spec.background.composited
    r.image_settings.color_mode = "RGBA" if composited else "RGB"
    r.image_settings.color_depth = "8"
    # frames that only feed the video are deleted afterwards: store them uncompressed (the PNG
    # encoder runs on one thread after the render: ~0.02 s per 640x480 frame at level 15)
    r.image_settings.compression = 15 if keep_frames else 0
    r.film_transparent = composited
    scene.frame_start, scene.frame_end = 0, spec.frames - 1
    c = scene.cycles
    c.device = "CPU"
    q = QUALITY[quality]
    c.samples = MARKER_SAMPLES if markers else (spec.samples or q["samples"])
    c.use_adaptive_sampling = False
    # keep Cycles' light tree (the default): without it lights are picked by power, not by
    # orientation, and a 1-spp face gets far noisier and darker
    c.use_light_tree = True
    c.use_denoising = bool(q["denoise"]) and not markers
    if c.use_denoising:  # the default OIDN settings add ~3 s per frame
        c.denoiser = "OPENIMAGEDENOISE"
        c.denoising_prefilter = "NONE"
        c.denoising_quality = "FAST"
    c.max_bounces, c.diffuse_bounces, c.glossy_bounces = q["bounces"]
    c.transmission_bounces = 2
    c.transparent_max_bounces = 4
    c.volume_bounces = 0
    c.caustics_reflective = c.caustics_refractive = False
    c.seed = spec.seed
    c.use_animated_seed = True  # per-frame noise pattern, deterministic in (seed, frame)
    if markers:  # linear, unclipped pixel values for the centroid test; camera rays only
        c.max_bounces = c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = 0
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.look = "None"
    return scene


def setup_camera(scene, spec: SceneSpec):
    import bpy
    from mathutils import Matrix

    data = bpy.data.cameras.new("camera")
    data.sensor_fit = "HORIZONTAL"  # sensor width spans the image width, as in CameraSpec.K
    data.sensor_width = spec.camera.sensor_width_mm
    data.lens = spec.camera.lens_mm
    data.shift_x = data.shift_y = 0.0
    data.clip_start = spec.camera.clip_start_mm * cv.M_PER_MM
    data.clip_end = spec.camera.clip_end_mm * cv.M_PER_MM
    cam = bpy.data.objects.new("camera", data)
    scene.collection.objects.link(cam)
    cam.matrix_world = Matrix(cv.camera_matrix_world(R_CAM, T_CAM).tolist())
    scene.camera = cam
    bpy.context.view_layer.update()
    # self-check: Blender's camera must be the one the ground truth describes
    K_bl = cv.camera_intrinsics(data.lens, data.sensor_width, data.sensor_height, data.sensor_fit,
                                spec.camera.width, spec.camera.height, data.shift_x, data.shift_y)
    R_bl, t_bl = cv.camera_extrinsics(np.array(cam.matrix_world))
    K = spec.camera.K()
    if not (np.allclose(K_bl, K, atol=1e-6) and np.allclose(R_bl, R_CAM, atol=1e-6)
            and np.allclose(t_bl, T_CAM, atol=1e-6)):
        raise RuntimeError(f"camera self-check failed: K {K_bl} vs {K}, R {R_bl}, t {t_bl}")
    return cam, K


def setup_world(scene, spec: SceneSpec, markers: bool):
    import bpy

    world = bpy.data.worlds.new("world")
    if world.node_tree is None:  # 5.0 worlds come with nodes; use_nodes is deprecated
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background") or world.node_tree.nodes.new("ShaderNodeBackground")
    color = (0.0, 0.0, 0.0) if markers else spec.world.color
    bg.inputs["Color"].default_value = (*color, 1.0)
    bg.inputs["Strength"].default_value = 0.0 if markers else spec.world.strength
    scene.world = world


def setup_lights(scene, spec: SceneSpec) -> list[dict]:
    import bpy
    from mathutils import Matrix

    target = cv.camera_to_world_m(np.array([[0.0, 0.0, spec.camera.distance_mm]]), R_CAM, T_CAM)[0]
    jitter = spec.light_jitter()
    used = []
    for i, (ls, jit) in enumerate(zip(spec.lights, jitter)):
        kind = {"point": "POINT", "area": "AREA", "sun": "SUN"}[ls.type]
        data = bpy.data.lights.new(f"light_{i}", kind)
        data.color = ls.color
        power = ls.power_w * jit["power_scale"]
        data.energy = power
        if kind == "AREA":
            data.shape = "SQUARE"
            data.size = ls.size_mm * cv.M_PER_MM
        elif kind == "POINT":
            data.shadow_soft_size = ls.size_mm * cv.M_PER_MM
        pos_cam = np.asarray(ls.position_mm) + np.asarray(jit["offset_mm"])
        pos = cv.camera_to_world_m(pos_cam[None], R_CAM, T_CAM)[0]
        ob = bpy.data.objects.new(f"light_{i}", data)
        M = np.eye(4)
        M[:3, :3] = cv.look_at_rotation(pos, target)
        M[:3, 3] = pos
        ob.matrix_world = Matrix(M.tolist())
        scene.collection.objects.link(ob)
        used.append({"type": ls.type, "position_mm": pos_cam.tolist(), "power": power,
                     "size_mm": ls.size_mm, "color": list(ls.color)})
    return used


def _emission_material(name: str, color, strength: float):
    import bpy

    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    em = nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*color, 1.0)
    em.inputs["Strength"].default_value = strength
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(em.outputs["Emission"], out.inputs["Surface"])
    mat.cycles.emission_sampling = "NONE"  # markers are seen, not used as lights: no light tree
    return mat


def _primitive(name: str, shape: str, size_m, segments=(32, 16)):
    import bmesh
    import bpy

    bm = bmesh.new()
    if shape == "box":
        bmesh.ops.create_cube(bm, size=1.0)
    else:
        bmesh.ops.create_uvsphere(bm, u_segments=segments[0], v_segments=segments[1], radius=0.5)
    bmesh.ops.scale(bm, vec=tuple(size_m), verts=bm.verts)
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    for p in me.polygons:
        p.use_smooth = shape != "box"
    return bpy.data.objects.new(name, me)


def setup_occluder(scene, spec: SceneSpec):
    import bpy

    if spec.occluder is None:
        return None
    oc = spec.occluder
    # size_mm is given in camera axes (x right, y down, z depth) -> world X, Z, Y
    size_world = np.abs(R_CAM.T @ np.asarray(oc.size_mm)) * cv.M_PER_MM
    ob = _primitive("occluder", oc.shape, size_world)
    mat = bpy.data.materials.new("occluder")
    mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*oc.color, 1.0)
    ob.data.materials.append(mat)
    scene.collection.objects.link(ob)
    return ob


def setup_markers(scene, radius_mm: float):
    """Test mode: one emissive sphere per iBUG-68 landmark."""
    mat = _emission_material("marker", (1.0, 1.0, 1.0), 1.0)
    markers = []
    for k in range(N_IBUG68):
        ob = _primitive(f"marker_{k:02d}", "ellipsoid", [2 * radius_mm * cv.M_PER_MM] * 3, (16, 8))
        ob.data.materials.append(mat)
        scene.collection.objects.link(ob)
        markers.append(ob)
    return markers


# --------------------------------------------------------------------------- per frame


def occluded_by_triangles(points_cam: np.ndarray, verts_cam: np.ndarray, tris: np.ndarray,
                          eps_mm: float = VISIBILITY_EPS_MM) -> np.ndarray:
    """(n,) bool: a triangle crosses the camera ray to each point more than ``eps_mm`` before it.

    Pure numpy; camera at the origin, points and vertices in the camera frame (mm, z forward).
    Triangles are projected to normalised image coordinates, candidate (point, triangle)
    pairs are found by 2D bounding box and depth, and the hit depth is interpolated
    perspective-correctly (``1/z`` is linear on the image). Works on 1-D per-coordinate
    arrays with ``take`` (gathers from (n, 2) arrays and strided columns are several times
    slower); every per-pair test is the same arithmetic as the first version's.
    """
    P = np.asarray(points_cam, dtype=float)
    V = np.asarray(verts_cam, dtype=float)
    T = np.asarray(tris)
    out = np.zeros(len(P), bool)
    if len(T) == 0 or len(P) == 0:
        return out
    z = np.ascontiguousarray(V[:, 2])
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u, v = V[:, 0] / zs, V[:, 1] / zs
    pz = np.ascontiguousarray(P[:, 2])
    pu, pv = P[:, 0] / pz, P[:, 1] / pz
    ulo, uhi, vlo, vhi = pu.min(), pu.max(), pv.min(), pv.max()
    # cull with per-vertex bit flags, gathered once per corner: a triangle is kept if it is wholly
    # in front of the camera, has a corner nearer than the farthest point, and is not wholly on
    # one side of the points' bounding box (exact: no triangle that could cover a point is lost)
    flags = front.view(np.uint8) | ((z < pz.max() - eps_mm).view(np.uint8) << 1)
    flags |= ((u < ulo).view(np.uint8) << 2) | ((u > uhi).view(np.uint8) << 3)
    flags |= ((v < vlo).view(np.uint8) << 4) | ((v > vhi).view(np.uint8) << 5)
    ta, tb, tc = (np.ascontiguousarray(T[:, k], dtype=np.intp) for k in range(3))
    fa, fb, fc = flags.take(ta), flags.take(tb), flags.take(tc)
    f_all = fa & fb & fc
    keep = np.flatnonzero(((f_all & 0b111101) == 1) & (((fa | fb | fc) & 2) != 0))
    ta, tb, tc = ta.take(keep), tb.take(keep), tc.take(keep)
    ua, ub, uc = u.take(ta), u.take(tb), u.take(tc)
    lo_u = np.minimum(np.minimum(ua, ub), uc)
    hi_u = np.maximum(np.maximum(ua, ub), uc)
    # candidate (point, triangle) pairs: points sorted by u, a u-range per triangle by bisection
    order = np.argsort(pu, kind="stable")
    us = pu.take(order)
    first = np.searchsorted(us, lo_u, side="left")
    count = np.searchsorted(us, hi_u, side="right") - first
    sel = np.flatnonzero(count)
    if len(sel) == 0:
        return out
    count = count.take(sel)
    jj = np.repeat(sel, count)
    starts = np.cumsum(count) - count
    ii = order.take(np.repeat(first.take(sel) - starts, count) + np.arange(len(jj)))
    # v-range and depth per pair (gathered only for the u-candidates)
    ta, tb, tc = ta.take(jj), tb.take(jj), tc.take(jj)
    va, vb, vc = v.take(ta), v.take(tb), v.take(tc)
    pvi = pv.take(ii)
    za, zb, zc = z.take(ta), z.take(tb), z.take(tc)
    pzi = pz.take(ii) - eps_mm
    keep = ((np.minimum(np.minimum(va, vb), vc) <= pvi) & (np.maximum(np.maximum(va, vb), vc) >= pvi)
            & (np.minimum(np.minimum(za, zb), zc) < pzi))
    k = np.flatnonzero(keep)
    if len(k) == 0:
        return out
    ii, pvi, pzi = ii.take(k), pvi.take(k), pzi.take(k)
    ta, tb, tc = ta.take(k), tb.take(k), tc.take(k)
    va, vb, vc, za, zb, zc = va.take(k), vb.take(k), vc.take(k), za.take(k), zb.take(k), zc.take(k)
    ua, ub, uc = u.take(ta), u.take(tb), u.take(tc)
    pui = pu.take(ii)
    # barycentric coordinates on the image (same arithmetic as before, per pair)
    v0u, v0v = ub - ua, vb - va
    v1u, v1v = uc - ua, vc - va
    v2u, v2v = pui - ua, pvi - va
    den = v0u * v1v - v1u * v0v
    good = np.abs(den) > 1e-18
    den = np.where(good, den, 1.0)
    l1 = (v2u * v1v - v1u * v2v) / den
    l2 = (v0u * v2v - v2u * v0v) / den
    l0 = 1.0 - l1 - l2
    inside = good & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
    z_hit = 1.0 / (l0 / za + l1 / zb + l2 / zc)
    hit = inside & (z_hit < pzi)
    out[ii[hit]] = True
    return out

class OccluderGeometry:
    """Evaluated triangles of the render objects, in the camera frame, refreshed per frame.

    Meshes without modifiers or shape keys (eyes, teeth, mouth, occluder) never change shape:
    their vertices are read once and only their ``matrix_world`` is applied per frame. Deformed
    meshes (the skin) are read through the position attribute (the fast path). Vertices are
    kept as (3, n) rows, so one small matrix product per object maps them straight into the
    camera frame and ``occluded_by_triangles`` gets contiguous x, y, z rows; the triangles of
    all objects are concatenated once."""

    def __init__(self, objects):
        self.objects = [ob for ob in objects if ob is not None]
        self._tris: dict[str, tuple[int, np.ndarray]] = {}  # name -> (vertex count, triangles)
        self._rigid: dict[str, np.ndarray] = {}  # name -> (3, n) float64 local vertices
        self._bufs: dict[str, np.ndarray] = {}
        self._all_tris: tuple[tuple, np.ndarray] | None = None

    @staticmethod
    def _is_rigid(ob) -> bool:
        return ob.type == "MESH" and len(ob.modifiers) == 0 and ob.data.shape_keys is None

    def _local_vertices(self, ob, me, n: int) -> np.ndarray:
        """(3, n) float64 object-space vertices of the evaluated mesh ``me``."""
        co = self._rigid.get(ob.name)
        if co is not None and co.shape[1] == n:
            return co
        buf = self._bufs.get(ob.name)
        if buf is None or len(buf) != 3 * n:
            buf = self._bufs[ob.name] = np.empty(3 * n, np.float32)
        pos = me.attributes.get("position")
        if pos is not None and pos.data_type == "FLOAT_VECTOR":
            pos.data.foreach_get("vector", buf)  # fast path: ~200x faster than vertices "co"
        else:
            me.vertices.foreach_get("co", buf)
        co = buf.reshape(-1, 3).T.astype(float, order="C")
        if self._is_rigid(ob):
            self._rigid[ob.name] = co
        return co

    def _mesh_arrays(self, ob, depsgraph, cam_from_world: np.ndarray):
        ob_eval = ob.evaluated_get(depsgraph)
        owned = ob.type != "MESH"
        me = ob_eval.to_mesh() if owned else ob_eval.data
        try:
            n = len(me.vertices)
            co = self._local_vertices(ob, me, n)
            cached = self._tris.get(ob.name)
            if cached is None or cached[0] != n:
                me.calc_loop_triangles()
                tris = np.empty(len(me.loop_triangles) * 3, np.int32)
                me.loop_triangles.foreach_get("vertices", tris)
                cached = self._tris[ob.name] = (n, tris.reshape(-1, 3))
        finally:
            if owned:
                ob_eval.to_mesh_clear()
        C = cam_from_world @ np.array(ob_eval.matrix_world)  # object -> camera (mm)
        return C[:3, :3] @ co + C[:3, 3:], cached[1]

    def camera_frame(self, depsgraph, R_cam, t_cam):
        """(V, 3) camera-frame vertices (mm; a view of contiguous (3, V) rows) and (F, 3) tris."""
        cam_from_world = np.eye(4)
        cam_from_world[:3, :3] = np.asarray(R_cam, float) / cv.M_PER_MM
        cam_from_world[:3, 3] = t_cam
        verts, tris = [], []
        for ob in self.objects:
            v, t = self._mesh_arrays(ob, depsgraph, cam_from_world)
            verts.append(v)
            tris.append(t)
        key = tuple((v.shape[1], id(t)) for v, t in zip(verts, tris))
        if self._all_tris is None or self._all_tris[0] != key:
            bases = np.cumsum([0] + [v.shape[1] for v in verts[:-1]])
            self._all_tris = (key, np.concatenate([t + b for t, b in zip(tris, bases)]))
        return np.concatenate(verts, axis=1).T, self._all_tris[1]


def visibility_raycast(scene, depsgraph, X_world_m: np.ndarray, cam_pos_m: np.ndarray,
                       skip: set[str]) -> np.ndarray:
    """(n,) bool via ``scene.ray_cast`` against everything in the scene (the slow reference;
    used to cross-check ``occluded_by_triangles`` on the first and last frames)."""
    from mathutils import Vector

    origin0 = Vector(cam_pos_m.tolist())
    vis = np.ones(len(X_world_m), bool)
    for k, X in enumerate(X_world_m):
        d = X - cam_pos_m
        dist = float(np.linalg.norm(d))
        direction = Vector((d / dist).tolist())
        remaining = dist - VISIBILITY_EPS_MM * cv.M_PER_MM
        origin = origin0
        while remaining > 0:
            hit, loc, _n, _i, ob, _m = scene.ray_cast(depsgraph, origin, direction, distance=remaining)
            if not hit:
                break
            if ob is not None and ob.name in skip:  # test markers are not occluders
                step = (loc - origin).length + 1e-5
                origin = origin + direction * step
                remaining -= step
                continue
            vis[k] = False
            break
    return vis


def _skin_world_landmarks_m(rig, depsgraph, idx: np.ndarray) -> np.ndarray:
    """Skin vertices ``idx`` straight from the evaluated skin mesh and its matrix_world
    (self-check), world m."""
    ob = rig.skin.evaluated_get(depsgraph)
    me = ob.data  # the evaluated mesh (to_mesh() would copy it: ~10 ms)
    buf = np.empty(len(me.vertices) * 3, np.float32)
    me.attributes["position"].data.foreach_get("vector", buf)
    co = buf.reshape(-1, 3)[idx].astype(float)
    M = np.array(ob.matrix_world)
    return co @ M[:3, :3].T + M[:3, 3]


def skin_points_head_mm(rig, depsgraph, idx: np.ndarray) -> np.ndarray:
    """(n, 3) evaluated skin vertices ``idx``, head frame mm: ``FaceRig.landmarks_head_mm``'s
    arithmetic for any vertex list (the 68 iBUG vertices; the 42 are rows of them)."""
    from scenes.blender.face_rig import head_mm_from_local_m

    ob = rig.skin.evaluated_get(depsgraph)
    me = ob.data
    n = len(me.vertices)
    buf = getattr(rig, "_buf68", None)
    if buf is None or buf.shape[0] != 3 * n:
        buf = rig._buf68 = np.empty(3 * n, dtype=np.float32)
    rig._read_positions(me, buf)
    co = buf.reshape(-1, 3)[idx].astype(np.float64)
    M = rig._local_to_root(ob)
    return head_mm_from_local_m(co @ M[:3, :3].T + M[:3, 3])


# --------------------------------------------------------------------------- border render
# Only the pixels near the geometry are path traced: the rest of the frame shows the uniform
# world, whose 8-bit values (dither included) are the same in every frame. A background-only
# frame is rendered once; each frame renders a border rectangle around the projected geometry
# and is composited onto it. Cycles samples a pixel the same way with or without a border, so
# the result is byte-identical to a full render (tests/blender/test_render.py checks it).

#: pixels of margin around the projected vertices (the Gaussian pixel filter reaches ~1 px)
BORDER_MARGIN_PX = 6
#: above this share of the frame a border saves nothing worth the compositing
BORDER_MAX_SHARE = 0.8


def border_rect(verts_cam: np.ndarray, K: np.ndarray, width: int, height: int,
                margin_px: int = BORDER_MARGIN_PX):
    """(col0, col1, row0, row1) inclusive pixel rectangle (OpenCV rows, top first) holding every
    pixel the vertices can touch, or None when a full render is needed (a vertex at or behind
    the camera plane, nothing on screen, or a rectangle covering most of the frame)."""
    V = np.asarray(verts_cam, dtype=float)
    if len(V) == 0:
        return None
    z = V[:, 2]
    if z.min() <= 1e-6:
        return None
    u = K[0, 0] * V[:, 0] / z + K[0, 1] * V[:, 1] / z + K[0, 2]
    v = K[1, 1] * V[:, 1] / z + K[1, 2]
    c0 = max(0, int(np.floor(u.min() + 0.5)) - margin_px)
    c1 = min(width - 1, int(np.floor(u.max() + 0.5)) + margin_px)
    r0 = max(0, int(np.floor(v.min() + 0.5)) - margin_px)
    r1 = min(height - 1, int(np.floor(v.max() + 0.5)) + margin_px)
    if c0 > c1 or r0 > r1 or (c1 - c0 + 1) * (r1 - r0 + 1) > BORDER_MAX_SHARE * width * height:
        return None
    return c0, c1, r0, r1


def set_border(scene, rect) -> None:
    """Blender's render border for ``rect`` (None: the full frame), one pixel wider on each
    side than asked so that rounding of the fractions never loses a pixel."""
    r = scene.render
    if rect is None:
        r.use_border = False
        return
    W, H = r.resolution_x, r.resolution_y
    c0, c1, r0, r1 = rect
    r.use_border = True
    r.use_crop_to_border = False
    r.border_min_x = max(0.0, (c0 - 1) / W)
    r.border_max_x = min(1.0, (c1 + 2) / W)
    r.border_min_y = max(0.0, (H - 1 - r1 - 1) / H)  # Blender counts rows from the bottom
    r.border_max_y = min(1.0, (H - 1 - r0 + 2) / H)


def render_background(scene, objects, path: Path) -> np.ndarray:
    """(H, W, 3) uint8 BGR frame of the scene without ``objects`` (the world as every frame shows
    it where no geometry is; (H, W, 4) BGRA, transparent, when a backdrop is composited)."""
    import bpy
    import cv2

    hidden = [(ob, ob.hide_render) for ob in objects if ob is not None]
    for ob, _ in hidden:
        ob.hide_render = True
    set_border(scene, None)
    try:
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    finally:
        for ob, was in hidden:
            ob.hide_render = was
        path.unlink(missing_ok=True)
    if img is None:
        raise RuntimeError(f"cannot read the background frame {path}")
    return img


def _only_these_render(scene, objects) -> bool:
    """True when ``objects`` (whose vertices bound the border) are all the geometry that renders:
    anything else could move in front of the world."""
    names = {ob.name for ob in objects}
    return all(ob.name in names for ob in scene.objects
               if ob.type not in ("CAMERA", "LIGHT", "ARMATURE", "EMPTY") and not ob.hide_render)


@dataclass
class FrameFinish:
    """What each rendered frame gets after Cycles, in this order: the border render pasted
    onto ``base`` (the once-rendered background frame; None: full frames), the render's alpha
    over ``backdrop`` ((H, W, 3) BGR; None: the world is the background), seeded sensor noise
    of ``noise_sigma`` grey levels (0: none)."""

    base: np.ndarray | None = None
    backdrop: np.ndarray | None = None
    noise_sigma: float = 0.0
    seed: int = 0
    compression: int = 0  # PNG level of a rewritten frame


def finish_frame(path: Path, finish: FrameFinish, rect, frame: int) -> None:
    """Apply ``finish`` to the rendered PNG at ``path`` (``rect``: the border, or None)."""
    import cv2

    if rect is None and finish.backdrop is None and finish.noise_sigma <= 0:
        return
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    ref = finish.base if finish.base is not None else finish.backdrop
    if img is None or (ref is not None and img.shape[:2] != ref.shape[:2]):
        raise RuntimeError(f"rendered frame {path}: cannot read it back")
    if rect is not None:
        c0, c1, r0, r1 = rect
        out = finish.base.copy()
        out[r0:r1 + 1, c0:c1 + 1] = img[r0:r1 + 1, c0:c1 + 1]
        img = out
    if finish.backdrop is not None:
        img = ap.alpha_over(img, finish.backdrop)
    img = ap.sensor_noise(img, finish.noise_sigma, finish.seed, frame)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, finish.compression]):
        raise RuntimeError(f"cannot write {path}")


# --------------------------------------------------------------------------- main job


@dataclass
class JobScene:
    """The set-up Blender scene of one job: what the per-frame steps need of it."""

    scene: Any
    rig: Any  # FaceRig
    K: np.ndarray  # (3, 3) px
    cam_pos_m: np.ndarray  # (3,) camera position, Blender world (m)
    lights: list[dict]  # the lights used, for render.json
    occluder: Any  # the occluder object or None
    markers: list  # test-mode markers at the 68 landmarks (empty unless --markers)
    occluders: OccluderGeometry  # everything that can hide a landmark
    idx68: np.ndarray  # (68,) skin vertex of each iBUG-68 landmark (the 42 are rows IBUG68_INDICES)
    # outline landmarks found per view: (iBUG index, rows of its candidates in the skin read
    # after the 68, outward direction in the head frame), one per point; empty: every
    # landmark is its fixed vertex (imported faces)
    outline: tuple = ()
    read_idx: np.ndarray | None = None  # skin vertices read per frame: idx68, then candidates

    @property
    def moving(self) -> list:
        """The objects that move between frames (face and occluder)."""
        return [ob for ob in [*self.rig.objects, self.occluder] if ob is not None]


@dataclass
class FrameTruth:
    """One frame's ground truth: the 68 iBUG landmarks (68, 3) in the head and camera frames
    (mm), their visibility (68,), and the camera-frame vertices (V, 3) of every occluding
    mesh. ``head``, ``camera``, ``visible``: the 42 (rows ``IBUG68_INDICES``)."""

    head68: np.ndarray
    camera68: np.ndarray
    visible68: np.ndarray
    verts_cam: np.ndarray

    @property
    def head(self) -> np.ndarray:
        return self.head68[SUBSET_42]

    @property
    def camera(self) -> np.ndarray:
        return self.camera68[SUBSET_42]

    @property
    def visible(self) -> np.ndarray:
        return self.visible68[SUBSET_42]


def set_up_scene(spec: SceneSpec, *, markers: bool, marker_radius_mm: float,
                 keep_frames: bool, threads: int | None = None) -> JobScene:
    """Scene, face rig, camera, world, lights, occluder and (test mode) markers."""
    scene = setup_scene(spec, spec.quality, markers, keep_frames=keep_frames, threads=threads)
    rig = build_face_rig(spec)
    if not markers:
        from scenes.blender.face_materials import set_skin_bump

        for mat in rig.skin.data.materials:
            set_skin_bump(mat, QUALITY[spec.quality]["skin_bump"])
    if rig.root.parent is not None:
        raise RuntimeError("face root has a parent: its matrix_world cannot be set directly")
    cam, K = setup_camera(scene, spec)
    setup_world(scene, spec, markers)
    lights = [] if markers else setup_lights(scene, spec)
    occluder = setup_occluder(scene, spec)
    marker_obs = setup_markers(scene, marker_radius_mm) if markers else []
    if markers:  # only the markers render: face and occluder hidden (they still occlude rays)
        for ob in list(rig.objects) + ([occluder] if occluder is not None else []):
            ob.hide_render = True
    idx68 = np.asarray(getattr(rig, "lm68_vertex_indices", ()), dtype=np.int64)
    if idx68.shape != (N_IBUG68,) or not np.array_equal(idx68[SUBSET_42], rig.landmark_vertex_indices):
        raise RuntimeError("face rig: its 68 iBUG vertices must hold the 42 landmark vertices "
                           "as rows IBUG68_INDICES")
    if spec.video.motion_blur > 0:
        import bpy

        # motion keys: linear between the shutter times, the root's rotation as XYZ Euler
        # angles kept continuous from key to key (key_motion)
        bpy.context.preferences.edit.keyframe_new_interpolation_type = "LINEAR"
        rig.root.rotation_mode = "XYZ"
        for ob in [*rig.objects, occluder, *marker_obs]:
            if ob is not None:
                ob.cycles.use_motion_blur = True
                ob.cycles.use_deform_motion = True
                ob.cycles.motion_steps = MOTION_STEPS
    outline, read_idx, start = [], [idx68], 0
    for k, (rows, outward) in sorted((getattr(rig, "outline_candidates", None) or {}).items()):
        outline.append((k, slice(start, start + len(rows)), outward))
        read_idx.append(rows)
        start += len(rows)
    return JobScene(scene=scene, rig=rig, K=K, cam_pos_m=np.array(cam.matrix_world.translation),
                    lights=lights, occluder=occluder, markers=marker_obs,
                    occluders=OccluderGeometry(list(rig.objects) + [occluder]), idx68=idx68,
                    outline=tuple(outline), read_idx=np.concatenate(read_idx))


def neutral_shape(js: JobScene, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``S0`` (n, 3) head-frame mm: the landmarks with every activation at zero (head at the
    pose R, t mm)."""
    import bpy

    js.rig.set_activations(dict.fromkeys(EXPRESSIONS, 0.0))
    js.rig.root.matrix_world = _root_matrix(R, t)
    return np.asarray(js.rig.landmarks_head_mm(bpy.context.evaluated_depsgraph_get()), dtype=float)


def frame_ground_truth(js: JobScene, f: int, R: np.ndarray, t: np.ndarray,
                       activations: np.ndarray, occluder_mm: np.ndarray | None, *,
                       cross_check: bool) -> tuple[FrameTruth, float, int]:
    """Pose frame ``f`` (head pose R, t mm; activations (8,); occluder centre, camera mm)
    and read its ground truth. With ``cross_check`` the landmarks are checked against the
    evaluated skin and the visibility against Blender's ray caster. Returns (truth, the
    landmark self-check error in mm (0 without the check), visibility disagreements)."""
    import bpy

    rig = js.rig
    rig.root.matrix_world = _root_matrix(R, t)
    rig.set_activations({e: float(activations[k]) for k, e in enumerate(EXPRESSIONS)})
    if js.occluder is not None:
        js.occluder.location = cv.camera_to_world_m(occluder_mm[None], R_CAM, T_CAM)[0].tolist()
    js.scene.frame_current = f
    depsgraph = bpy.context.evaluated_depsgraph_get()  # evaluates drivers / shape keys
    X_head, C_head = face_points_head_mm(js, depsgraph)  # (68, 3), outline candidates
    X_cam = X_head @ R.T + t
    X_world = cv.camera_to_world_m(X_cam, R_CAM, T_CAM)
    self_check_mm = 0.0
    if cross_check:  # the rig must agree with the pose we wrote
        direct = _skin_world_landmarks_m(rig, depsgraph, js.idx68)
        self_check_mm = float(np.abs(direct - X_world).max() / cv.M_PER_MM)
        if self_check_mm > 0.05:
            raise RuntimeError(f"frame {f}: landmarks_head_mm() disagrees with the evaluated skin "
                               f"by {self_check_mm:.3f} mm (root transform not the head frame?)")
    if js.outline:
        X_head, X_cam = outline_landmarks(js, R, t, X_head, X_cam, C_head)
        X_world = cv.camera_to_world_m(X_cam, R_CAM, T_CAM)
    if js.markers:
        for m, p in zip(js.markers, X_world):
            m.location = p.tolist()
        depsgraph = bpy.context.evaluated_depsgraph_get()
    V_occ, T_occ = js.occluders.camera_frame(depsgraph, R_CAM, T_CAM)
    vis = ~occluded_by_triangles(X_cam, V_occ, T_occ)
    if js.outline:  # an outline point is seen edge-on: test the ray just past it instead
        keys = [k for k, _, _ in js.outline]
        vis[keys] = ~occluded_by_triangles(past_outline(X_cam, keys), V_occ, T_occ)
    disagree = 0
    if cross_check:
        ref = visibility_raycast(js.scene, depsgraph, X_world, js.cam_pos_m,
                                 {m.name for m in js.markers})
        disagree = int(np.sum(ref != vis))
    return (FrameTruth(head68=X_head, camera68=X_cam, visible68=vis, verts_cam=V_occ),
            self_check_mm, disagree)


def face_points_head_mm(js: JobScene, depsgraph) -> tuple[np.ndarray, np.ndarray]:
    """(68, 3) the iBUG vertices and (m, 3) the outline's candidates (``js.outline``), head
    frame mm, from one read of the evaluated skin."""
    P = skin_points_head_mm(js.rig, depsgraph, js.read_idx)
    return P[:N_IBUG68], P[N_IBUG68:]


def past_outline(X_cam: np.ndarray, keys) -> np.ndarray:
    """(len(keys), 3) camera mm: each outline point ``keys`` of ``X_cam`` (68, 3) moved
    ``OUTLINE_VISIBILITY_MM`` outwards across the outline in the image (the normal of the
    line through its neighbours, away from the 68 points' centre)."""
    uv = X_cam[:, :2] / X_cam[:, 2:3]  # normalised image coordinates
    centre = uv.mean(axis=0)
    past = []
    for k in keys:
        tang = uv[min(k + 1, 16)] - uv[max(k - 1, 0)]
        n = np.array([tang[1], -tang[0]])
        n *= np.sign(np.dot(n, uv[k] - centre)) / max(np.linalg.norm(n), 1e-12)
        past.append(X_cam[k] + OUTLINE_VISIBILITY_MM * np.array([n[0], n[1], 0.0]))
    return np.array(past)


def outline_landmarks(js: JobScene, R, t, X_head, X_cam, C_head):
    """The face-outline landmarks of this view: each of ``js.outline``'s iBUG points on a
    side turned away from the camera (its outward direction points away along the line of
    sight: both sides, slightly, in a frontal view) becomes the silhouette point of its
    cross-section (``facemanifold.geometry.silhouette_point``), as annotators mark the
    outline there; on the side turned towards the camera the fixed vertex is in plain view
    and stays ("landmark marching", Zhu et al. 2016). ``C_head``: the candidates
    (``face_points_head_mm``). Returns (X_head, X_cam) (68, 3) with the marched rows
    replaced."""
    from facemanifold.geometry import silhouette_point

    C_cam = C_head @ R.T + t
    X_head, X_cam = X_head.copy(), X_cam.copy()
    for k, sl, outward in js.outline:
        if np.dot(R @ outward, X_cam[k]) < 0.0:  # turned towards the camera
            continue
        i = silhouette_point(C_cam[sl], X_cam[k], R @ outward, js.K)
        X_head[k], X_cam[k] = C_head[sl][i], C_cam[sl][i]
    return X_head, X_cam


def key_motion(js: JobScene, spec: SceneSpec, f: int) -> None:
    """Motion blur: key the face root, its activations, the occluder and (test mode) the
    markers at the shutter times around frame ``f`` (``SHUTTER_KEYS`` x the shutter, the
    spec's own smoothstep values there, linear in between), replacing the previous frame's
    keys. Cycles samples the scene at these times; frame ``f`` itself is a key, so its
    ground truth is the pose the shutter is centred on."""
    import bpy
    from mathutils import Matrix

    times = f + spec.video.motion_blur * np.asarray(SHUTTER_KEYS)
    R, t, _ = spec.head_pose(times)
    act = spec.activations(times)
    occ = spec.occluder_positions_mm(times)
    rig = js.rig
    for ob in (rig.root, js.occluder, *js.markers):  # the previous frame's keys (not the
        ad = None if ob is None else ob.animation_data  # rig's drivers, which live there too)
        if ad is not None and ad.action is not None:
            action, ad.action = ad.action, None
            bpy.data.actions.remove(action)
    marker_world = []
    for k in range(len(times) if js.markers else 0):  # the markers follow the skin
        rig.root.matrix_world = _root_matrix(R[k], t[k])
        rig.set_activations({e: float(act[k, i]) for i, e in enumerate(EXPRESSIONS)})
        X, C = face_points_head_mm(js, bpy.context.evaluated_depsgraph_get())
        X_cam = X @ R[k].T + t[k]
        if js.outline:  # the outline as the ground truth has it at that time
            X, X_cam = outline_landmarks(js, R[k], t[k], X, X_cam, C)
        marker_world.append(cv.camera_to_world_m(X_cam, R_CAM, T_CAM))
    euler = None
    for k, tau in enumerate(times):
        loc, quat, _ = Matrix(cv.root_matrix_world(R[k], t[k], R_CAM, T_CAM).tolist()).decompose()
        euler = quat.to_euler("XYZ") if euler is None else quat.to_euler("XYZ", euler)
        rig.root.location, rig.root.rotation_euler = loc, euler
        rig.root.keyframe_insert("location", frame=tau)
        rig.root.keyframe_insert("rotation_euler", frame=tau)
        rig.insert_keyframes(tau, {e: float(act[k, i]) for i, e in enumerate(EXPRESSIONS)})
        if js.occluder is not None:
            js.occluder.location = cv.camera_to_world_m(occ[k][None], R_CAM, T_CAM)[0].tolist()
            js.occluder.keyframe_insert("location", frame=tau)
        for m, p in zip(js.markers, marker_world[k] if marker_world else ()):
            m.location = p.tolist()
            m.keyframe_insert("location", frame=tau)


def _root_matrix(R: np.ndarray, t: np.ndarray):
    from mathutils import Matrix

    return Matrix(cv.root_matrix_world(R, t, R_CAM, T_CAM).tolist())


def render_frame(js: JobScene, path: Path, verts_cam: np.ndarray, finish: FrameFinish,
                 f: int) -> int:
    """Render the posed frame ``f`` to the PNG ``path``: only the border around ``verts_cam``
    (V, 3) when ``finish`` has a background frame, else the full frame; then finish it
    (``finish_frame``). Returns the number of pixels path traced."""
    import bpy

    scene = js.scene
    W, H = scene.render.resolution_x, scene.render.resolution_y
    rect = border_rect(verts_cam, js.K, W, H) if finish.base is not None else None
    if finish.base is not None:
        set_border(scene, rect)
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    finish_frame(path, finish, rect, f)
    if rect is None:
        return W * H
    return (rect[1] - rect[0] + 1) * (rect[3] - rect[2] + 1)


def ground_truth(spec: SceneSpec, js: JobScene, neutral: np.ndarray, truths: list[FrameTruth],
                 head_pose: tuple[np.ndarray, np.ndarray, np.ndarray], activations: np.ndarray,
                 *, markers: bool) -> GroundTruth:
    """The job's :class:`GroundTruth` from its per-frame truths and the spec's head pose
    (R (F, 3, 3), t (F, 3) mm, euler (F, 3) deg) and activations (F, 8)."""
    n_frames = len(truths)
    R_all, t_all, eul_all = head_pose
    lm68 = getattr(js.rig, "lm68_vertex_indices", None)
    lm68_2d = np.stack([project(tr.camera68, js.K) for tr in truths])
    return GroundTruth(
        image_size=(spec.camera.width, spec.camera.height),
        fps=spec.fps,
        camera=Camera(K=js.K, R=R_CAM, t=T_CAM),
        landmark_names=list(LANDMARK_NAMES),
        ibug68=list(IBUG68_INDICES),
        expressions=list(EXPRESSIONS),
        neutral_shape=neutral,
        frame_index=np.arange(n_frames),
        landmarks_2d=lm68_2d[:, SUBSET_42],
        landmarks_3d_camera=np.stack([tr.camera for tr in truths]),
        landmarks_3d_head=np.stack([tr.head for tr in truths]),
        visible=np.stack([tr.visible for tr in truths]),
        head_R=R_all[:n_frames],
        head_t=t_all[:n_frames],
        euler_deg=eul_all[:n_frames],
        activations=activations[:n_frames],
        landmarks68_2d=lm68_2d,
        landmarks68_3d_camera=np.stack([tr.camera68 for tr in truths]),
        landmarks68_3d_head=np.stack([tr.head68 for tr in truths]),
        visible68=np.stack([tr.visible68 for tr in truths]),
        extra={
            "world_frame": "Blender world in mm: X right, Y forward (depth), Z up; "
                           "camera at the origin looking along +Y",
            "face_landmark_vertices": [int(i) for i in np.asarray(js.rig.landmark_vertex_indices)],
            **({"face_ibug68_vertices": [int(i) for i in np.asarray(lm68)]}
               if lm68 is not None else {}),
            "scene": {"name": spec.name, "seed": spec.seed, "markers": bool(markers)},
            # the person of the built-in family (facemanifold.identity): seed and parameters
            **({"identity": spec.face.identity.to_dict()} if spec.face.identity is not None
               else {}),
        },
    )


def write_mesh_and_camera(out: Path, spec: SceneSpec, js: JobScene) -> None:
    """``face.ply`` (the neutral mesh, head frame mm, with its landmark vertices) and
    ``camera.json`` (the calibration a tracker needs next to video.mp4)."""
    verts, faces = js.rig.neutral_mesh_head_mm()
    lm68 = getattr(js.rig, "lm68_vertex_indices", None)
    write_camera(out / "camera.json", js.K, (spec.camera.width, spec.camera.height))
    write_face_mesh(out / "face.ply", FaceMesh(
        vertices=np.asarray(verts, float), faces=np.asarray(faces),
        landmark_vertices=np.asarray(js.rig.landmark_vertex_indices, dtype=np.int64),
        ibug68_vertices=None if lm68 is None else np.asarray(lm68, dtype=np.int64)))


def write_video_and_sheet(out: Path, spec: SceneSpec, gt: GroundTruth, frames_dir: Path | None,
                          *, keep_frames: bool) -> float:
    """``video.mp4`` from the frame PNGs in ``frames_dir`` (None: ground truth only, no
    video) and ``contact_sheet.png`` (landmarks on the frames, or on black frames).
    Returns the video encoding time (s)."""
    from facemanifold.viz.contact_sheet import pick_frames, write_contact_sheet

    picks = pick_frames(gt.n_frames)
    t_video = 0.0
    if frames_dir is not None:
        import cv2

        from facemanifold.io.video import write_video

        t0 = time.perf_counter()
        pngs = [frames_dir / f"{f:05d}.png" for f in range(gt.n_frames)]
        write_video(out / "video.mp4", pngs, spec.fps, crf=spec.video.crf)
        t_video = time.perf_counter() - t0
        images = [cv2.imread(str(pngs[f])) for f in picks]
    else:
        images = [np.zeros((spec.camera.height, spec.camera.width, 3), np.uint8) for _ in picks]
    write_contact_sheet(out / "contact_sheet.png", images, [gt.landmarks_2d[f] for f in picks],
                        [gt.visible[f] for f in picks], [f"frame {f}" for f in picks],
                        legend=["visible", "hidden"])
    if frames_dir is not None and not keep_frames:
        shutil.rmtree(frames_dir)
    return t_video


@dataclass
class LoopStats:
    """What the frame loop measured, for render.json (seconds unless noted)."""

    ground_truth_s: float = 0.0
    render_s: float = 0.0
    render_frames_s: list[float] = field(default_factory=list)
    #: process CPU seconds per rendered frame (all threads): robust on a busy machine
    render_frames_cpu_s: list[float] = field(default_factory=list)
    ground_truth_cpu_s: float = 0.0  # the whole loop's CPU time, without rendering only
    rendered_px: int = 0  # path traced pixels (a full frame counts W x H)
    self_check_mm: float = 0.0
    visibility_disagreements: int = 0  # numpy test vs scene.ray_cast, first and last frame


def run_frames(js: JobScene, spec: SceneSpec, n_frames: int, frames_dir: Path | None,
               finish: FrameFinish) -> tuple[list[FrameTruth], LoopStats]:
    """Per frame: pose the scene (with motion blur: key the shutter's motion), read its
    ground truth and, with a ``frames_dir``, render it to ``frames_dir/NNNNN.png``."""
    R_all, t_all, _ = spec.head_pose()
    act_all = spec.activations()
    occ_all = spec.occluder_positions_mm()
    truths: list[FrameTruth] = []
    st = LoopStats()
    c_loop = time.process_time()  # (process_time is slow with Blender's threads: not per frame)
    for f in range(n_frames):
        t0 = time.perf_counter()
        if spec.video.motion_blur > 0:
            key_motion(js, spec, f)
        truth, check_mm, disagree = frame_ground_truth(
            js, f, R_all[f], t_all[f], act_all[f], occ_all[f] if js.occluder is not None else None,
            cross_check=f == 0 or f == n_frames - 1)
        st.self_check_mm = max(st.self_check_mm, check_mm)
        st.visibility_disagreements += disagree
        truths.append(truth)
        t1 = time.perf_counter()
        st.ground_truth_s += t1 - t0
        if frames_dir is not None:
            c1 = time.process_time()
            st.rendered_px += render_frame(js, frames_dir / f"{f:05d}.png", truth.verts_cam,
                                           finish, f)
            st.render_frames_s.append(time.perf_counter() - t1)
            st.render_frames_cpu_s.append(time.process_time() - c1)
            st.render_s += st.render_frames_s[-1]
        emit("progress", f + 1, n_frames)
    if frames_dir is None:
        st.ground_truth_cpu_s = time.process_time() - c_loop
    return truths, st


def render_info(args, spec: SceneSpec, js: JobScene, n_frames: int, st: LoopStats, *,
                border_render: bool, t_setup: float, t_video: float, t_start: float,
                video: dict | None = None) -> dict:
    """The content of render.json (``video``: the identity of video.mp4, None without
    one)."""
    import bpy

    render = not args.gt_only
    return {
        "spec": spec_summary(spec),
        "quality": spec.quality,
        "seed": spec.seed,
        "frames": n_frames,
        "video": video,
        "gt_only": bool(args.gt_only),
        "markers": bool(args.markers),
        "samples": int(js.scene.cycles.samples),
        "skin_bump": None if args.markers else QUALITY[spec.quality]["skin_bump"],
        "threads": int(js.scene.render.threads),
        "lights": js.lights,
        "appearance": appearance_info(spec, js, markers=bool(args.markers)),
        "bpy_version": bpy.app.version_string,
        "timings_s": {
            "setup": t_setup,
            "ground_truth_total": st.ground_truth_s,
            "ground_truth_per_frame": st.ground_truth_s / n_frames,
            "render_total": st.render_s,
            "render_per_frame": st.render_s / n_frames if render else None,
            "render_frames": [round(x, 4) for x in st.render_frames_s],
            "render_frames_cpu": [round(x, 4) for x in st.render_frames_cpu_s],
            "ground_truth_cpu_per_frame": st.ground_truth_cpu_s / n_frames if not render else None,
            "video_encode": t_video,
            "total": time.perf_counter() - t_start,
        },
        "border_render": border_render,
        # share of the frames' pixels that were path traced (1.0 without the border render)
        "rendered_pixel_share": (st.rendered_px / (n_frames * spec.camera.width * spec.camera.height)
                                 if render else None),
        "self_check_max_mm": st.self_check_mm,
        "visibility_raycast_disagreements": st.visibility_disagreements,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def appearance_info(spec: SceneSpec, js: JobScene, *, markers: bool) -> dict:
    """What the frames were rendered with (render.json ``appearance``): camera, lighting
    (rig and the lights as placed, jitter included), background, video."""
    from facemanifold.io.video import X264_PRESET

    cam, bg, vid = spec.camera, spec.background, spec.video
    return {
        "camera": {"resolution": [cam.width, cam.height], "f_px": cam.f_px,
                   "focal_mm": cam.lens_mm, "sensor_width_mm": cam.sensor_width_mm,
                   "distance_mm": cam.distance_mm},
        "lighting": {"rig": spec.lighting.rig, "jitter": spec.lighting.jitter,
                     "lights": [] if markers else js.lights},
        "background": {"kind": bg.kind, "composited": bg.composited,
                       "world_color": list(spec.world.color), "world_strength": spec.world.strength,
                       "color": None if bg.color is None else list(bg.color),
                       "colors": None if bg.colors is None else [list(c) for c in bg.colors],
                       "angle_deg": bg.angle_deg, "texture_seed": bg.texture_seed,
                       "image": None if bg.image is None else str(bg.image), "blur_px": bg.blur_px},
        "video": {"codec": "h264", "pix_fmt": "yuv420p", "crf": vid.crf, "preset": X264_PRESET,
                  "noise_sigma": 0.0 if markers else vid.noise_sigma,
                  "motion_blur": vid.motion_blur, "motion_blur_position": "center"},
    }


def run_job(args) -> None:
    """Set up the scene, run the frames (ground truth, rendering), then write the outputs
    into ``args.out`` (module docstring)."""
    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = load_spec(args.spec).with_quality(args.quality)
    n_frames = spec.frames if args.max_frames is None else min(spec.frames, args.max_frames)
    js = set_up_scene(spec, markers=args.markers, marker_radius_mm=args.marker_radius_mm,
                      keep_frames=bool(args.frames_png), threads=args.threads)
    t_setup = time.perf_counter() - t_start
    R_all, t_all, eul_all = spec.head_pose()
    neutral = neutral_shape(js, R_all[0], t_all[0])
    frames_dir = None if args.gt_only else out / "frames"
    finish = FrameFinish(noise_sigma=0.0 if args.markers else spec.video.noise_sigma,
                         seed=spec.seed, compression=1 if args.frames_png else 0)
    if frames_dir is not None:
        frames_dir.mkdir(exist_ok=True)
        finish.backdrop = spec.background.backdrop(spec.camera.width, spec.camera.height)
        # the border render needs a background that is the same in every frame: no motion
        # blur (the geometry's extent over the shutter is not the frame's)
        if (not args.markers and not args.full_frames and spec.video.motion_blur == 0
                and _only_these_render(js.scene, js.moving)):
            finish.base = render_background(js.scene, js.moving, frames_dir / "background.png")
    truths, stats = run_frames(js, spec, n_frames, frames_dir, finish)
    gt = ground_truth(spec, js, neutral, truths, (R_all, t_all, eul_all), spec.activations(),
                      markers=args.markers)
    save_groundtruth(out / "groundtruth.json", gt)
    write_mesh_and_camera(out, spec, js)
    t_video = write_video_and_sheet(out, spec, gt, frames_dir, keep_frames=bool(args.frames_png))
    video = None
    if frames_dir is not None:  # what a track of this video records too (track.json)
        from facemanifold.io.video import video_sha256

        video = {"sha256": video_sha256(out / "video.mp4"), "frames": n_frames,
                 "image_size": [spec.camera.width, spec.camera.height]}
    write_json(out / "render.json", render_info(
        args, spec, js, n_frames, stats, border_render=finish.base is not None, t_setup=t_setup,
        t_video=t_video, t_start=t_start, video=video))


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m scenes.blender.render_job", description=__doc__.splitlines()[0])
    p.add_argument("--spec", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--quality", choices=tuple(QUALITY), default=None)
    p.add_argument("--gt-only", action="store_true")
    p.add_argument("--frames-png", action="store_true")
    p.add_argument("--markers", action="store_true",
                   help="test mode: render only small emissive spheres at the 68 landmarks")
    p.add_argument("--marker-radius-mm", type=float, default=1.0)
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--full-frames", action="store_true",
                   help="path trace every pixel (no border render around the geometry; same image)")
    p.add_argument("--threads", type=int, default=None,
                   help="Cycles render threads (default: every CPU)")
    return p.parse_args(argv)


def die_with_parent() -> None:
    """Linux: have the kernel send this process SIGTERM when its parent dies, so a killed
    caller (a Dask worker, a CLI run) leaves no Blender rendering on (prctl
    PR_SET_PDEATHSIG); elsewhere, nothing."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--" in argv:  # Blender convention: our arguments come after "--"
        argv = argv[argv.index("--") + 1:]
    args = parse_args(argv)
    die_with_parent()
    try:
        run_job(args)
    except InputError as exc:
        emit("error", "input", str(exc).replace("\n", " "))
        return 2
    except FaceManifoldError as exc:
        emit("error", "input", str(exc).replace("\n", " "))
        return 2
    except Exception as exc:  # noqa: BLE001 - report anything else with its traceback
        traceback.print_exc(file=sys.stdout)
        emit("error", "internal", f"{type(exc).__name__}: {exc}".replace("\n", " "))
        return 1
    return 0


if __name__ == "__main__":
    sys.stdout.reconfigure(line_buffering=True)
    sys.exit(main())
