"""The reference renderer: NumPy and OpenCV, one pose at a time, obviously correct.

It is the ground truth the JAX rasterizer (:mod:`jaxmocap.render.raster`) is compared
with in the tests.  :func:`render_hulls` / :func:`costs_hull_batch` (at the end) are the
per-pose loop an OpenCV user would write, one convex hull per piece: the speed baseline
of ``experiments/bench_render.py``, close to the exact reference but not equal to it.

* Posing: a NumPy port of :func:`jaxmocap.body.forward_kinematics` and
  :func:`jaxmocap.mesh.pose_vertices` (independent of the JAX code path).
* Label map: front-facing triangles (back faces culled; the meshes are closed and
  convex per segment) are filled with ``cv2.fillConvexPoly`` (8-connected, 8 bits of
  sub-pixel precision) back to front, in painter's order of their centroid depth.  The
  buffer holds the face index; the label of a pixel is the class of its face.
* Occluding edges (thesis 3.5.2): the mesh edges between a front- and a back-facing
  triangle, drawn with ``cv2.polylines`` per segment; an edge pixel is visible where the
  painter's buffer shows the edge's own segment or the background there (hidden parts
  removed by the nearer segments painted over them).
* F (eq. 2.5) and D_C (eq. 3.13) are counted with NumPy.

Conventions shared with the JAX renderer: pixel centres at integer coordinates; D_C of
a model without any visible edge pixel is the image diagonal (the value
:func:`jaxmocap.observation.edge_distance_map` gives an image without edges).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from ..body import (
    ANGLE_INDEX,
    BACKGROUND,
    JOINT_PARENTS,
    N_ANGLES,
    N_JOINTS,
    R_CAM_BODY,
    SEGMENT_JOINT,
    _JOINT_DOFS,
    _OFFSET_SEGMENT,
    JOINT_NAMES,
)
from ..camera import Camera
from ..mesh import BodyModel

_SHIFT = 8  # sub-pixel bits for the OpenCV drawing calls
_NEAR_MM = 10.0  # triangles with a vertex nearer than this are dropped


# ---------------------------------------------------------------------------
# Posing in NumPy
# ---------------------------------------------------------------------------

def _axis_rotation_np(a: float, axis: int) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    if axis == 0:
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 1:
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def segment_transforms_np(angles_rad, translation_mm, shape=None, proportions=None):
    """NumPy forward kinematics: (8, 3, 3) R_cam_segment and (8, 3) t_cam_segment_mm."""
    from ..body import Proportions

    a = np.asarray(angles_rad, dtype=np.float64)
    t = np.asarray(translation_mm, dtype=np.float64)
    if a.shape != (N_ANGLES,) or t.shape != (3,):
        raise ValueError(f"expected angles (20,) and translation (3,), got {a.shape} and {t.shape}")
    proportions = Proportions() if proportions is None else proportions
    shape = np.ones((8, 3)) if shape is None else np.asarray(shape, dtype=np.float64)
    scale_xyz = shape[:, [2, 0, 1]]
    offsets = proportions.joint_offsets_mm().copy()
    has = _OFFSET_SEGMENT >= 0
    offsets[has] *= scale_xyz[_OFFSET_SEGMENT[has]]
    R_cam = [None] * N_JOINTS
    p_cam = [None] * N_JOINTS
    for j, parent in enumerate(JOINT_PARENTS):
        R = np.eye(3)
        for name, axis in _JOINT_DOFS[JOINT_NAMES[j]]:
            R = R @ _axis_rotation_np(a[ANGLE_INDEX[name]], axis)
        if parent < 0:
            R_cam[j], p_cam[j] = R_CAM_BODY @ R, t
        else:
            R_cam[j] = R_cam[parent] @ R
            p_cam[j] = p_cam[parent] + R_cam[parent] @ offsets[j]
    seg = list(SEGMENT_JOINT)
    return np.stack([R_cam[j] for j in seg]), np.stack([p_cam[j] for j in seg])


@functools.lru_cache(maxsize=16)
def _topology(faces_bytes: bytes, n_faces: int):
    """Unique mesh edges (E, 2) and their two adjacent faces (E, 2) of a closed mesh."""
    faces = np.frombuffer(faces_bytes, dtype=np.int32).reshape(n_faces, 3)
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    owner = np.tile(np.arange(n_faces), 3)
    key = np.sort(half, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, owner = key[order], owner[order]
    if len(key) % 2 or not (np.all(key[0::2] == key[1::2])):
        raise ValueError("the model mesh is not closed (every edge must have exactly two faces)")
    return key[0::2].copy(), np.stack([owner[0::2], owner[1::2]], axis=1)


def mesh_topology(model: BodyModel):
    """(edges (E, 2), edge_faces (E, 2)) of the model's closed segment meshes."""
    f = np.ascontiguousarray(model.faces, dtype=np.int32)
    return _topology(f.tobytes(), len(f))


class _Static:
    """Per-model NumPy arrays, converted once."""

    def __init__(self, model: BodyModel):
        self.model = model
        self.v_local = np.asarray(model.vertices_local_mm, dtype=np.float64)
        self.faces = np.asarray(model.faces, dtype=np.int64)
        self.vseg = np.asarray(model.vertex_segment)
        self.fseg = np.asarray(model.face_segment)
        self.fcls = np.asarray(model.face_class, dtype=np.uint8)
        self.edges, self.edge_faces = mesh_topology(model)
        self.eseg = self.fseg[self.edge_faces[:, 0]]
        self.class_lut = np.concatenate([[BACKGROUND], self.fcls]).astype(np.uint8)
        self.seg_lut = np.concatenate([[-1], self.fseg]).astype(np.int32)

    @functools.cached_property
    def pieces(self) -> "_Pieces":
        """The convex pieces of the hull loop (:func:`render_hulls`), built on first use."""
        return _Pieces(self)


_STATIC: list = []


def _static(model: BodyModel) -> _Static:
    for s in _STATIC:
        if s.model is model:
            return s
    s = _Static(model)
    _STATIC[:] = ([s] + _STATIC)[:4]
    return s


def posed_vertices_np(model: BodyModel, angles_rad, translation_mm, shape=None) -> np.ndarray:
    """Camera-frame vertices (V, 3) mm of one pose, in NumPy."""
    st = _static(model)
    R, t = segment_transforms_np(angles_rad, translation_mm, shape, model.proportions)
    sc = (np.ones((8, 3)) if shape is None else np.asarray(shape, dtype=np.float64))[:, [2, 0, 1]]
    v = st.v_local * sc[st.vseg]
    return np.einsum("vij,vj->vi", R[st.vseg], v) + t[st.vseg]


# ---------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------

def _fixed(uv: np.ndarray) -> np.ndarray:
    return np.round(uv * (1 << _SHIFT)).astype(np.int32)


def render_reference(angles_rad, translation_mm, *, model: BodyModel, camera: Camera, shape=None):
    """Render one pose: ``(face_buffer (H, W) int32, -1 = background, edge_mask (H, W) bool)``.

    ``edge_mask`` holds the visible occluding-edge pixels.
    """
    st = _static(model)
    H, W = int(camera.height), int(camera.width)
    v_cam = posed_vertices_np(model, angles_rad, translation_mm, shape)
    uv, z = camera.project_np(v_cam)
    tri = v_cam[st.faces]  # (F, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    front = np.einsum("fi,fi->f", normal, tri[:, 0]) < 0.0
    ok = np.all(z[st.faces] > _NEAR_MM, axis=1)
    draw = np.flatnonzero(front & ok)
    depth = z[st.faces[draw]].mean(axis=1)
    draw = draw[np.argsort(-depth, kind="stable")]  # far to near
    fixed = _fixed(uv)
    buf = np.full((H, W), -1, np.int32)
    tri_px = fixed[st.faces]
    for f in draw:
        cv2.fillConvexPoly(buf, tri_px[f], int(f), lineType=cv2.LINE_8, shift=_SHIFT)

    # occluding edges: front/back-facing neighbours
    ef = st.edge_faces
    sil = (front[ef[:, 0]] != front[ef[:, 1]]) & ok[ef[:, 0]] & ok[ef[:, 1]]
    seg_buf = st.seg_lut[buf + 1]
    edges = np.zeros((H, W), bool)
    for s in np.unique(st.eseg[sil]):
        e = st.edges[sil & (st.eseg == s)]
        mask = np.zeros((H, W), np.uint8)
        cv2.polylines(mask, list(fixed[e]), False, 1, lineType=cv2.LINE_8, shift=_SHIFT)
        edges |= (mask > 0) & ((seg_buf == s) | (seg_buf < 0))
    return buf, edges


def render_labels_reference(angles_rad, translation_mm, *, model: BodyModel, camera: Camera, shape=None) -> np.ndarray:
    """The reference label map (H, W) uint8 of one pose (0 background, 1 head, 2 arms, 3 clothes)."""
    buf, _ = render_reference(angles_rad, translation_mm, model=model, camera=camera, shape=shape)
    return _static(model).class_lut[buf + 1]


def occluding_edges_reference(angles_rad, translation_mm, *, model: BodyModel, camera: Camera, shape=None) -> np.ndarray:
    """The model's visible occluding-edge pixels (H, W) bool of one pose."""
    return render_reference(angles_rad, translation_mm, model=model, camera=camera, shape=shape)[1]


# ---------------------------------------------------------------------------
# Costs
# ---------------------------------------------------------------------------

def non_overlap_ratio_np(model_labels: np.ndarray, observed_labels: np.ndarray) -> float:
    """F (thesis eq. 2.5): sum over the three classes of |A u B| - |A n B| over |A u B|.

    A class absent from both maps contributes 0.
    """
    F = 0.0
    for c in (1, 2, 3):
        a = observed_labels == c
        b = model_labels == c
        union = np.count_nonzero(a | b)
        if union:
            F += (union - np.count_nonzero(a & b)) / union
    return float(F)


def mean_edge_distance_np(edge_mask: np.ndarray, edge_distance_px: np.ndarray) -> float:
    """D_C (thesis eq. 3.13): the mean distance-map value over the edge pixels.

    Without edge pixels: the image diagonal."""
    n = np.count_nonzero(edge_mask)
    if n == 0:
        return float(np.hypot(*edge_mask.shape))
    return float(edge_distance_px[edge_mask].mean())


def observation_np(observation):
    """(labels, edge_distance_px) of an Observation as NumPy arrays (do it once per frame)."""
    if isinstance(observation, tuple):
        return observation
    return np.asarray(observation.labels), np.asarray(observation.edge_distance_px)


def _check_observation(labels_obs: np.ndarray, camera: Camera) -> None:
    if labels_obs.shape != (camera.height, camera.width):
        raise ValueError(
            f"observation is {labels_obs.shape[1]}x{labels_obs.shape[0]} but the camera is "
            f"{camera.width}x{camera.height}; build the observation at the camera's size"
        )


def costs_reference(angles_rad, translation_mm, observation, *, model: BodyModel, camera: Camera, shape=None):
    """(F, D_C) of one pose against an observation (an Observation or its NumPy pair)."""
    labels_obs, dist = observation_np(observation)
    _check_observation(labels_obs, camera)
    buf, edges = render_reference(angles_rad, translation_mm, model=model, camera=camera, shape=shape)
    labels = _static(model).class_lut[buf + 1]
    return non_overlap_ratio_np(labels, labels_obs), mean_edge_distance_np(edges, dist)


def _per_pose(costs_one, angles_rad, translation_mm, observation, model, camera, shape):
    """``costs_one`` over a batch: angles (N, 20), translation (N, 3) or (3,)."""
    a = np.asarray(angles_rad, dtype=np.float64)
    t = np.broadcast_to(np.asarray(translation_mm, dtype=np.float64), (len(a), 3))
    obs = observation_np(observation)
    out = np.array([costs_one(a[i], t[i], obs, model=model, camera=camera, shape=shape) for i in range(len(a))])
    return out[:, 0], out[:, 1]


def costs_reference_batch(angles_rad, translation_mm, observation, *, model: BodyModel, camera: Camera, shape=None):
    """The per-pose loop over a batch: angles (N, 20), translation (N, 3) or (3,)."""
    return _per_pose(costs_reference, angles_rad, translation_mm, observation, model, camera, shape)


# ---------------------------------------------------------------------------
# The per-pose loop as an OpenCV user would write it: one convex hull per piece
# ---------------------------------------------------------------------------
#
# Not exact (a piece's hull is not its visible triangles, and the painter's order is per
# piece, not per triangle), but what a user without this project would time against:
# the speed baseline of ``experiments/bench_render.py``.  Its agreement with the exact
# reference is measured there and in ``tests/test_render.py``.

class _Pieces:
    """Per model: the vertex indices of each convex piece (a segment's faces of one
    class: the upper arm is two, its sleeve and the bare arm) and of each segment."""

    def __init__(self, st: _Static):
        self.piece_vertices, self.piece_segment, self.piece_class = [], [], []
        for s in np.unique(st.fseg):
            for c in np.unique(st.fcls[st.fseg == s]):
                self.piece_vertices.append(np.unique(st.faces[(st.fseg == s) & (st.fcls == c)]))
                self.piece_segment.append(int(s))
                self.piece_class.append(int(c))
        self.segments = sorted(set(self.piece_segment))
        self.segment_vertices = {s: np.flatnonzero(st.vseg == s) for s in self.segments}
        self.class_lut = np.array([BACKGROUND] + self.piece_class, np.uint8)
        self.seg_lut = np.array([-1] + self.piece_segment, np.int32)


def render_hulls(angles_rad, translation_mm, *, model: BodyModel, camera: Camera, shape=None):
    """One pose as convex hulls: ``(label map (H, W) uint8, edge_mask (H, W) bool)``.

    Each piece's projected vertices -> ``cv2.convexHull`` -> one ``cv2.fillConvexPoly``,
    far to near by the piece's mean depth; the occluding edges are each segment's hull
    outline (``cv2.polylines``), kept where the painted buffer shows that segment or the
    background.  A piece with a vertex nearer than 10 mm is dropped.
    """
    pc = _static(model).pieces
    H, W = int(camera.height), int(camera.width)
    v_cam = posed_vertices_np(model, angles_rad, translation_mm, shape)
    uv, z = camera.project_np(v_cam)
    fixed = _fixed(uv)
    depth = np.array([z[v].mean() for v in pc.piece_vertices])
    buf = np.zeros((H, W), np.int32)  # 0 background, k + 1 piece k
    for k in np.argsort(-depth, kind="stable"):
        v = pc.piece_vertices[k]
        if z[v].min() > _NEAR_MM:
            cv2.fillConvexPoly(buf, cv2.convexHull(fixed[v]), int(k) + 1, lineType=cv2.LINE_8, shift=_SHIFT)
    seg_buf = pc.seg_lut[buf]
    edges = np.zeros((H, W), bool)
    mask = np.zeros((H, W), np.uint8)
    for s in pc.segments:
        v = pc.segment_vertices[s]
        if z[v].min() <= _NEAR_MM:
            continue
        mask[:] = 0
        cv2.polylines(mask, [cv2.convexHull(fixed[v])], True, 1, lineType=cv2.LINE_8, shift=_SHIFT)
        edges |= (mask > 0) & ((seg_buf == s) | (seg_buf < 0))
    return pc.class_lut[buf], edges


def costs_hull(angles_rad, translation_mm, observation, *, model: BodyModel, camera: Camera, shape=None):
    """(F, D_C) of one pose by :func:`render_hulls`."""
    labels_obs, dist = observation_np(observation)
    _check_observation(labels_obs, camera)
    labels, edges = render_hulls(angles_rad, translation_mm, model=model, camera=camera, shape=shape)
    return non_overlap_ratio_np(labels, labels_obs), mean_edge_distance_np(edges, dist)


def costs_hull_batch(angles_rad, translation_mm, observation, *, model: BodyModel, camera: Camera, shape=None):
    """(F (N,), D_C (N,)) of a batch by :func:`render_hulls`, one pose at a time."""
    return _per_pose(costs_hull, angles_rad, translation_mm, observation, model, camera, shape)


#: a sub-box of Table 2-1 around upper-body gestures (degrees), the test and benchmark
#: poses of the rasterizer (the body inside a 160x120 view at 1.3 to 1.5 m)
GESTURE_LO_DEG = np.array([-30, -15, -15, -10, -10, -10, -90, -60, -10, -90, -30, -80, -120, -120, -20, -100, -37, -20, -100, -37.0])
GESTURE_HI_DEG = np.array([30, 15, 15, 10, 10, 10, 20, 30, 80, 20, 60, 10, 0, 0, 20, 100, 27, 20, 100, 27.0])


def random_gesture_angles(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Uniform angles (rad) in the gesture box: (20,) or (n, 20)."""
    return np.deg2rad(rng.uniform(GESTURE_LO_DEG, GESTURE_HI_DEG, None if n is None else (n, N_ANGLES)))


def random_gesture_poses(rng: np.random.Generator, n: int):
    """(angles (n, 20) rad, translations (n, 3) mm): the gesture box, the root 1.3 to 1.5 m away."""
    a = random_gesture_angles(rng, n)
    t = np.stack([rng.uniform(-60, 60, n), rng.uniform(120, 200, n), rng.uniform(1300, 1500, n)], 1)
    return a, t


__all__ = [
    "GESTURE_LO_DEG",
    "GESTURE_HI_DEG",
    "random_gesture_angles",
    "random_gesture_poses",
    "posed_vertices_np",
    "segment_transforms_np",
    "mesh_topology",
    "render_reference",
    "render_labels_reference",
    "occluding_edges_reference",
    "non_overlap_ratio_np",
    "mean_edge_distance_np",
    "costs_reference",
    "costs_reference_batch",
    "render_hulls",
    "costs_hull",
    "costs_hull_batch",
]
