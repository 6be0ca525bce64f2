"""Pose -> projected mesh -> facing -> compacted silhouette slots (one pose; vmap for batches).

Written for XLA on CPU: no per-face gathers of vertices (a triangle's facing is the sign
of its rest-frame plane equation evaluated at the camera centre expressed in the
segment's scaled frame, three multiply-adds per face), no scatter, no sort.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax

from ..body import default_shape, forward_kinematics, shape_to_xyz_scale
from ..camera import Camera
from ..mesh import BodyModel
from .fusion import materialize
from .structure import RenderStructure

#: Projected coordinates are clamped to this many pixels around the image so that the
#: fixed-point arithmetic of the hard rasterizer stays inside int32.
CLAMP_PX = 2048.0
SUBPIXEL = 256  # 8 bits of sub-pixel precision, as the reference's OpenCV calls


class Projected(NamedTuple):
    """One posed, projected mesh."""

    uv: jnp.ndarray  # (V, 2) px (clamped)
    front: jnp.ndarray  # (F,) bool, front-facing triangles
    face_depth: jnp.ndarray  # (F,) mm, centroid depth (painter's key of the reference)
    base_front: jnp.ndarray  # (Ncomp,) bool, facing of each component's base polygon
    #: (8, 3) S^-1 R^T t of each segment: the camera centre in the segment's scaled rest
    #: frame, negated; a rest-frame plane (normal n, offset d) faces the camera where
    #: d + n . eye_rest_neg < 0
    eye_rest_neg: jnp.ndarray


class Slots(NamedTuple):
    """Silhouette edges compacted into fixed slots (groups first), then the triangle edges."""

    a: jnp.ndarray  # (S, 2) start (px); group slots run the way their front face runs them
    b: jnp.ndarray  # (S, 2) end
    valid: jnp.ndarray  # (S,) bool
    overflow: jnp.ndarray  # () bool: a group had more silhouette edges than slots


def _segment_transforms(angles, translation, shape, model):
    kin = forward_kinematics(angles, translation, shape, model.proportions)
    return kin.R_cam_segment, kin.t_cam_segment_mm  # (8, 3, 3), (8, 3)


def _repeat_segments(x, counts):
    """Repeat per-segment rows (8, ...) by static counts, without a gather."""
    return jnp.concatenate([jnp.broadcast_to(x[s], (c,) + x.shape[1:]) for s, c in enumerate(counts) if c], axis=0)


def project(angles, translation, *, model: BodyModel, camera: Camera, structure: RenderStructure, shape=None) -> Projected:
    st = structure
    angles = jnp.asarray(angles, jnp.float32)
    translation = jnp.asarray(translation, jnp.float32)
    shape = default_shape() if shape is None else jnp.asarray(shape, jnp.float32)
    R, t = _segment_transforms(angles, translation, shape, model)
    scale = shape_to_xyz_scale(shape)  # (8, 3)
    RS = R * scale[:, None, :]  # R @ diag(scale)
    vcount = [b - a for a, b in st.segment_vertex_slices]
    fcount = [b - a for a, b in st.segment_face_slices]
    vl = jnp.asarray(st.rest_vertices)  # (V, 3)
    RSv = _repeat_segments(RS, vcount)  # (V, 3, 3)
    tv = _repeat_segments(t, vcount)
    v = tv + RSv[:, :, 0] * vl[:, None, 0] + RSv[:, :, 1] * vl[:, None, 1] + RSv[:, :, 2] * vl[:, None, 2]
    z = jnp.maximum(v[:, 2], 1.0)
    u = camera.fx * v[:, 0] / z + camera.cx
    w = camera.fy * v[:, 1] / z + camera.cy
    W, H = camera.width, camera.height
    uv = jnp.stack([jnp.clip(u, -CLAMP_PX, W + CLAMP_PX), jnp.clip(w, -CLAMP_PX, H + CLAMP_PX)], axis=-1)
    # camera centre in each segment's scaled rest frame, q = S^-1 R^T (0 - t) ... sign folded below
    q = jnp.einsum("sji,sj->si", R, t) / scale  # S^-1 R^T t, (8, 3)
    qf = _repeat_segments(q, fcount)  # (F, 3)
    n = jnp.asarray(st.face_normal)  # (F, 3) rest-frame normals
    front = _faces_camera(n, st.face_offset, qf)
    c = jnp.asarray(st.face_centroid)  # (F, 3) rest frame
    RSf = _repeat_segments(RS[:, 2, :], fcount)  # third row of R S, (F, 3)
    tz = _repeat_segments(t[:, 2], fcount)
    face_depth = tz + RSf[:, 0] * c[:, 0] + RSf[:, 1] * c[:, 1] + RSf[:, 2] * c[:, 2]
    if st.n_components:
        qb = q[jnp.asarray(st.base_segment)]
        nb = jnp.asarray(st.base_normal)
        base_front = (jnp.asarray(st.base_offset) + jnp.sum(nb * qb, axis=-1)) < 0.0
    else:
        base_front = jnp.zeros((0,), bool)
    return Projected(uv, front, face_depth, base_front, q)


@functools.lru_cache(maxsize=None)
def _candidate_planes(structure: RenderStructure):
    """Rest-frame planes (normal (G, Emax, 3), offset (G, Emax)) of each candidate edge's
    face a and face b (a component's base polygon where ``group_face_b`` is ``-1 - c``),
    and the padding mask (G, Emax).  Every group's faces lie in its segment
    (``group_segment``), whose scaled rest frame the planes are in."""
    st = structure
    fa, fb = np.asarray(st.group_face_a), np.asarray(st.group_face_b)
    face_segment = np.zeros(st.n_faces, np.int32)
    for s, (f0, f1) in enumerate(st.segment_face_slices):
        face_segment[f0:f1] = s
    real = np.asarray(st.group_edges) >= 0
    for g, s in enumerate(st.group_segment):
        faces = np.concatenate([fa[g][real[g]], fb[g][real[g] & (fb[g] >= 0)]])
        assert (face_segment[faces] == s).all(), f"group {g}'s faces are not all in its segment {s}"
    n_a, d_a = st.face_normal[np.maximum(fa, 0)], st.face_offset[np.maximum(fa, 0)]
    n_b, d_b = st.face_normal[np.maximum(fb, 0)], st.face_offset[np.maximum(fb, 0)]
    if st.n_components:
        base = np.clip(-1 - fb, 0, st.n_components - 1)
        n_b = np.where((fb < 0)[..., None], st.base_normal[base], n_b)
        d_b = np.where(fb < 0, st.base_offset[base], d_b)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return f32(n_a), f32(d_a), f32(n_b), f32(d_b), np.asarray(st.group_edges) < 0


def _select_bit(x, rank):
    """Position (int32) of the set bit of rank ``rank`` (0 = the lowest) in each uint32
    ``x``, by a binary search over popcounts of its low halves (for rank < popcount(x))."""
    pos = jnp.zeros(x.shape, jnp.uint32)
    rank = rank.astype(jnp.int32)
    for w in (16, 8, 4, 2, 1):
        low = lax.population_count(jnp.right_shift(x, pos) & jnp.uint32((1 << w) - 1)).astype(jnp.int32)
        up = rank >= low
        pos = pos + jnp.where(up, jnp.uint32(w), jnp.uint32(0))
        rank = rank - jnp.where(up, low, 0)
    return pos.astype(jnp.int32)


def compact_flags(flags, capacity: int):
    """(idx (G, capacity) int32, count (G,) int32): per row of ``flags`` (G, E) bool the
    indices of its first ``capacity`` flagged entries in order (E - 1 past its count).

    The flags are packed into 32-bit words and slot j's entry is the set bit of rank j,
    found by popcounts (:func:`_select_bit`), elementwise work that XLA on CPU vectorizes.
    Before, the running count of the flags (an associative-scan cumsum) and a binary
    search in it (``searchsorted``) were about half of the slots' 31 us a pose at 1,000
    poses; with the rest of :func:`silhouette_slots` the slots now take 7 and are bitwise
    the same (experiments/README.md, "Silhouette slots by bit select")."""
    G, E = flags.shape
    nw = (E + 31) // 32
    f = flags.astype(jnp.uint32)
    words = []  # (G, nw) as chains of ORs of the flag columns: one loop fusion (a sum over the bits is a reduce)
    for k in range(nw):
        w = f[:, 32 * k]
        for b in range(1, min(32, E - 32 * k)):
            w = w | jnp.left_shift(f[:, 32 * k + b], jnp.uint32(b))
        words.append(w)
    words = jnp.stack(words, axis=1)
    pc = lax.population_count(words).astype(jnp.int32)
    starts = [jnp.zeros((G,), jnp.int32)]  # flags before each word
    for k in range(1, nw):
        starts.append(starts[-1] + pc[:, k - 1])
    count = starts[-1] + pc[:, -1]
    j = jnp.arange(capacity, dtype=jnp.int32)[None, :]
    word, before, w_idx = words[:, :1], starts[0][:, None], jnp.zeros((G, capacity), jnp.int32)
    for k in range(1, nw):  # the word holding slot j's entry: the last that starts at or before j
        here = j >= starts[k][:, None]
        word = jnp.where(here, words[:, k:k + 1], word)
        before = jnp.where(here, starts[k][:, None], before)
        w_idx = jnp.where(here, k, w_idx)
    idx = 32 * w_idx + _select_bit(word, j - before)
    return jnp.where(j < count[:, None], idx, E - 1), count


def _faces_camera(n, d, q):
    """Whether rest-frame planes (normals ``n`` (..., 3), offsets ``d``) face the camera,
    ``q`` = ``Projected.eye_rest_neg`` of their segment (``front`` and the silhouette
    slots' facings both come from here, so they agree bit for bit)."""
    n = jnp.asarray(n)
    return (jnp.asarray(d) + n[..., 0] * q[..., 0] + n[..., 1] * q[..., 1] + n[..., 2] * q[..., 2]) < 0.0


def silhouette_slots(p: Projected, structure: RenderStructure) -> Slots:
    """Compact each group's silhouette edges into its slots, then append the triangle edges.

    A candidate edge is on the silhouette where its two faces face differently; the
    facings are the candidates' own plane tests (:func:`_candidate_planes`, the same
    arithmetic as ``Projected.front``), not ``front`` gathered per candidate."""
    st = structure
    n_a, d_a, n_b, d_b, pad = _candidate_planes(st)
    q = jnp.stack([p.eye_rest_neg[s] for s in st.group_segment])[:, None, :]  # (G, 1, 3)
    front_a = _faces_camera(n_a, d_a, q)
    flags = (front_a != _faces_camera(n_b, d_b, q)) & ~jnp.asarray(pad)  # (G, Emax)
    caps = np.array(st.group_capacity)
    C = int(caps.max())  # all groups at once, padded to one capacity
    idx, count = materialize(compact_flags(flags, C))  # fused into its readers, XLA would redo the search in each
    overflow = jnp.any(count > jnp.asarray(caps))
    # slot (g, j)'s candidate, read from static tables (an index into a constant, not a
    # per-pose gather); its face a's facing recomputed there, bitwise the same as front_a
    flat = idx + flags.shape[1] * np.arange(len(caps), dtype=np.int32)[:, None]
    plane = jnp.asarray(np.concatenate([n_a, d_a[..., None]], -1).reshape(-1, 4))[flat]  # (G, C, 4)
    ends = jnp.asarray(np.stack([st.group_v0, st.group_v1], -1).reshape(-1, 2))[flat]  # (G, C, 2)
    slot_front = _faces_camera(plane[..., :3], plane[..., 3], q)
    s_v = jnp.where(slot_front, ends[..., 0], ends[..., 1])  # as the edge runs in face a
    e_v = jnp.where(slot_front, ends[..., 1], ends[..., 0])
    ok = jnp.arange(C)[None, :] < count[:, None]
    keep = np.concatenate([np.arange(c) + g * C for g, c in enumerate(caps)])  # drop the padding
    s_v, e_v, ok = s_v.reshape(-1)[keep], e_v.reshape(-1)[keep], ok.reshape(-1)[keep]
    ab = p.uv[jnp.concatenate([s_v, e_v])]  # one gather for both ends
    a_pts, b_pts = ab[: len(keep)], ab[len(keep):]
    if len(st.tri_edges):
        te = jnp.asarray(st.tri_edges)
        a_pts = jnp.concatenate([a_pts, p.uv[te[:, 0]]])
        b_pts = jnp.concatenate([b_pts, p.uv[te[:, 1]]])
        ok = jnp.concatenate([ok, jnp.ones((len(st.tri_edges),), bool)])
    return Slots(a_pts, b_pts, ok, overflow)


def _masked_means(x, m, member):
    """Per row of the static membership ``member`` (K, F): the mean of ``x`` (F,) over the
    members where ``m`` (F,), over all members where none is.  One reduction for all K
    rows, not a slice and a mean per row (a kernel each to compile; see
    :func:`jaxmocap.render.shade.class_counts`)."""
    member = jnp.asarray(member)
    sel = member & m[None, :]
    n = jnp.sum(sel, axis=1)
    mean_sel = jnp.sum(jnp.where(sel, x[None, :], 0.0), axis=1) / jnp.maximum(n, 1)
    mean_all = jnp.sum(jnp.where(member, x[None, :], 0.0), axis=1) / jnp.maximum(jnp.sum(member, axis=1), 1)
    return jnp.where(n > 0, mean_sel, mean_all)


def _membership(face_sets, n_faces: int) -> np.ndarray:
    member = np.zeros((len(face_sets), n_faces), bool)
    for k, faces in enumerate(face_sets):
        member[k, faces] = True
    return member


def segment_keys(p: Projected, structure: RenderStructure) -> jnp.ndarray:
    """Painter's key of each segment (mm, larger = farther): the mean centroid depth of its
    front-facing triangles (of all of them when none faces the camera)."""
    faces = [np.arange(a, b) for a, b in structure.segment_face_slices]
    return _masked_means(p.face_depth, p.front, _membership(faces, p.face_depth.shape[0]))


def _rank_order(key):
    """Indices sorting ``key`` (K,) ascending (ties by index), by pairwise ranks (no sort op)."""
    K = key.shape[0]
    idx = jnp.arange(K)
    before = (key[None, :] < key[:, None]) | ((key[None, :] == key[:, None]) & (idx[None, :] < idx[:, None]))
    rank = jnp.sum(before.astype(jnp.int32), axis=1)
    return jnp.sum(jnp.where(rank[None, :] == idx[:, None], idx[None, :], 0), axis=1).astype(jnp.int32)


class PaintOrder(NamedTuple):
    """Painting order, far first: segments by :func:`segment_keys`, then inside every
    split segment its pieces (components far to near, then triangles far to near)."""

    segments: jnp.ndarray  # (n_segments,) segment ids, far first
    intra: tuple  # per split segment: (K,) local piece indices, far first
    present: jnp.ndarray  # (P,) bool, static piece order


def paint_order(p: Projected, structure: RenderStructure) -> PaintOrder:
    """The painter's order of the reference, at the level of pieces.

    A component without a front-facing triangle and a back-facing triangle are absent.
    """
    st = structure
    seg_order = _rank_order(-segment_keys(p, st))  # far (large depth) first
    kind, index = np.array(st.piece_kind), np.array(st.piece_index)
    comp = np.where(kind == 1, index - st.n_segments, 0)  # component of a kind-1 piece
    present = jnp.ones(len(kind), bool)
    piece_key = jnp.zeros(len(kind))  # inside a split segment: components first, far first
    if st.n_components:
        member = _membership(st.component_faces, p.face_depth.shape[0])
        comp_key = _masked_means(p.face_depth, p.front, member)
        comp_present = jnp.any(jnp.asarray(member) & p.front[None, :], axis=1)
        present = jnp.where(kind == 1, comp_present[comp], present)
        piece_key = jnp.where(kind == 1, -1e6 - comp_key[comp], piece_key)
    if len(st.tri_faces):
        face = np.asarray(st.tri_faces)[np.where(kind == 2, index, 0)]  # the face of a kind-2 piece
        present = jnp.where(kind == 2, p.front[face], present)
        piece_key = jnp.where(kind == 2, -p.face_depth[face], piece_key)
    intra = [_rank_order(piece_key[np.array(pieces)]) for pieces in st.split_segment_pieces]
    return PaintOrder(seg_order, tuple(intra), present)
