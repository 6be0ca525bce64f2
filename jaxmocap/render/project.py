"""Pose -> projected mesh -> facing -> compacted silhouette slots (one pose; vmap for batches).

Written for XLA on CPU: no per-face gathers of vertices (a triangle's facing is the sign
of its rest-frame plane equation evaluated at the camera centre expressed in the
segment's scaled frame, three multiply-adds per face), no scatter, no sort.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..body import default_shape, forward_kinematics, shape_to_xyz_scale
from ..camera import Camera
from ..mesh import BodyModel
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
    plane = jnp.asarray(st.face_offset) + n[:, 0] * qf[:, 0] + n[:, 1] * qf[:, 1] + n[:, 2] * qf[:, 2]
    front = plane < 0.0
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
    return Projected(uv, front, face_depth, base_front)


def silhouette_slots(p: Projected, structure: RenderStructure) -> Slots:
    """Compact each group's silhouette edges into its slots, then append the triangle edges."""
    st = structure
    fa = jnp.asarray(st.group_face_a)  # (G, Emax)
    fb = jnp.asarray(st.group_face_b)
    pad = jnp.asarray(st.group_edges) < 0
    front_a = p.front[jnp.maximum(fa, 0)]
    if st.n_components:
        fb_base = p.base_front[jnp.clip(-1 - fb, 0, st.n_components - 1)]
        front_b = jnp.where(fb < 0, fb_base, p.front[jnp.maximum(fb, 0)])
    else:
        front_b = p.front[jnp.maximum(fb, 0)]
    flags = (front_a != front_b) & ~pad  # (G, Emax)
    cum = lax.associative_scan(jnp.add, flags.astype(jnp.int32), axis=1)  # XLA's cumsum is quadratic on CPU
    count = cum[:, -1]
    caps = np.array(st.group_capacity)
    overflow = jnp.any(count > jnp.asarray(caps))
    # slot j of a group takes its (j+1)-th flagged candidate: the first index where the
    # running count reaches j+1 (a binary search; all groups at once, padded to one capacity)
    C = int(caps.max())
    j = jnp.arange(C, dtype=jnp.int32)
    idx = jax.vmap(lambda c: jnp.searchsorted(c, j + 1, side="left", method="scan_unrolled"))(cum)  # (G, C)
    idx = jnp.minimum(idx, flags.shape[1] - 1).astype(jnp.int32)
    fa_front = jnp.take_along_axis(front_a, idx, axis=1)
    v0 = jnp.take_along_axis(jnp.asarray(st.group_v0), idx, axis=1)  # as the edge runs in face a
    v1 = jnp.take_along_axis(jnp.asarray(st.group_v1), idx, axis=1)
    s_v = jnp.where(fa_front, v0, v1)
    e_v = jnp.where(fa_front, v1, v0)
    ok = j[None, :] < count[:, None]
    keep = np.concatenate([np.arange(c) + g * C for g, c in enumerate(caps)])  # drop the padding
    s_v, e_v, ok = s_v.reshape(-1)[keep], e_v.reshape(-1)[keep], ok.reshape(-1)[keep]
    a_pts, b_pts = p.uv[s_v], p.uv[e_v]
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
