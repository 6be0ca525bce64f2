"""From slots to piece spans, painted visibility bits, counts and maps (hard path).

Every row of a piece's coverage and of each observed class is a row of 32-bit words,
one bit per pixel, laid out (word, row) so that rows are the fast axis.  Painting near
to far, ``visible = span & ~covered; covered |= span`` resolves occlusion for 32 pixels
per operation and ``popcount`` counts pixels: F needs no per-pixel loop.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax

from . import raster
from .project import Slots
from .fusion import materialize
from .structure import RenderStructure

BIG = raster.BIG


def n_words(width: int) -> int:
    return (int(width) + 31) // 32


def span_bits(lo, hi, width: int):
    """Bits (..., nw, H) uint32 of the pixel intervals [lo, hi] (..., H), clipped to the image."""
    nw = n_words(width)
    hi = jnp.minimum(hi, width - 1)
    w0 = (32 * jnp.arange(nw, dtype=jnp.int32))[:, None]
    a = jnp.clip(lo[..., None, :] - w0, 0, 32).astype(jnp.uint32)
    b = jnp.clip(hi[..., None, :] + 1 - w0, 0, 32).astype(jnp.uint32)
    one = jnp.uint32(1)
    return (jnp.left_shift(one, b) - one) & ~(jnp.left_shift(one, a) - one)


def bits_of_mask(mask) -> jnp.ndarray:
    """Boolean (..., H, W) -> bits (..., nw, H) uint32."""
    W = mask.shape[-1]
    nw = n_words(W)
    m = jnp.pad(mask.astype(jnp.uint32), [(0, 0)] * (mask.ndim - 1) + [(0, nw * 32 - W)])
    m = m.reshape(mask.shape[:-1] + (nw, 32))
    words = jnp.sum(jnp.left_shift(m, jnp.arange(32, dtype=jnp.uint32)), axis=-1, dtype=jnp.uint32)  # (..., H, nw)
    return jnp.swapaxes(words, -1, -2)


def unpack_bits(bits, width: int) -> jnp.ndarray:
    """Bits (..., nw, H) -> boolean (..., H, W)."""
    b = jnp.swapaxes(bits, -1, -2)  # (..., H, nw)
    b = jnp.right_shift(b[..., None], jnp.arange(32, dtype=jnp.uint32)) & jnp.uint32(1)
    return b.reshape(b.shape[:-2] + (b.shape[-2] * 32,))[..., :width].astype(bool)


def popcount(bits) -> jnp.ndarray:
    return lax.population_count(bits).astype(jnp.int32)


def _fold(op, x, axis: int):
    """Reduce ``x`` along a short ``axis`` by an unrolled chain of elementwise ``op``:
    XLA on CPU vectorizes that, but not an integer reduce over a middle axis."""
    acc = lax.index_in_dim(x, 0, axis, keepdims=False)
    for k in range(1, x.shape[axis]):
        acc = op(acc, lax.index_in_dim(x, k, axis, keepdims=False))
    return acc


class Spans(NamedTuple):
    """Row spans of every piece, the pieces in the span order (:func:`span_order`)."""

    lo: jnp.ndarray  # (P, H) int32, empty rows have lo > hi
    hi: jnp.ndarray


def span_order(structure: RenderStructure) -> np.ndarray:
    """(P,) the row of each piece (static order) in :class:`Spans`: the groups that are
    pieces in group order, then the triangles, as :func:`hard_spans` folds them.  Spans
    kept in that order are one concatenation of the folds; put back in the pieces' order,
    a slice per piece, the evaluator of one pose had 77 more kernels (383 against 306),
    compiled in 3.8 s against 2.6 s and took 0.21 against 0.18 ms a call, the costs
    bitwise the same (experiments/README.md, "Fewer kernels to compile")."""
    groups = sorted(structure.piece_groups)
    row_of = {g: r for r, g in enumerate(groups)}
    return np.array([row_of[i] if kind in (0, 1) else len(groups) + i
                     for kind, i in zip(structure.piece_kind, structure.piece_index)], np.int32)


def span_slot_index(structure: RenderStructure) -> np.ndarray:
    """Slots whose rows the spans need: the groups that are pieces, then the triangle edges."""
    ranges = structure.group_slot_ranges()
    idx = [np.arange(*ranges[g]) for g in sorted(structure.piece_groups)]
    idx.append(structure.n_group_slots + np.arange(len(structure.tri_edges)))
    return np.concatenate(idx).astype(np.int32)


def group_runs(structure: RenderStructure) -> list[tuple[list[int], int]]:
    """The groups that are pieces as runs of consecutive groups of one capacity (group
    ids, capacity): each run's slots reduce with one reshape."""
    runs = []
    for g in sorted(structure.piece_groups):
        c = structure.group_capacity[g]
        if runs and runs[-1][1] == c and runs[-1][0][-1] == g - 1:
            runs[-1][0].append(g)
        else:
            runs.append(([g], c))
    return runs


def _max(p, q):
    return jnp.where(p > q, p, q)  # a select: XLA on CPU vectorizes it, not a float max


def _min(p, q):
    return jnp.where(p < q, p, q)


def hard_spans(slots: Slots, present, structure: RenderStructure, n_rows: int, *, exact: bool = False) -> Spans:
    """Row spans of every piece, in the span order (:func:`span_order`); ``present`` (P,)
    in the pieces' static order.  Convex pieces (``structure.convex_pieces``) by
    half-planes: the span is the ``max`` of the left edges' bounds and the ``min`` of the
    right ones', inside the box of the piece's vertices; otherwise, or with ``exact``, by
    the exact rule, the ``min`` / ``max`` of what each edge puts on each row
    (:mod:`jaxmocap.render.raster`)."""
    st = structure
    sel = span_slot_index(st)
    convex = st.convex_pieces and not exact
    # materialize the per-edge coefficients: fused into the (edge, row) loop XLA would
    # recompute them (the exact rule's 16-step long division among them) on every row
    if convex:
        h = materialize(raster.half_planes(slots.a[sel], slots.b[sel], slots.valid[sel]))
        lo, hi = raster.edge_bounds(h, n_rows)  # (S', H) float32
    else:
        lo, hi = raster.edge_rows(materialize(raster.edge_params(slots.a[sel], slots.b[sel], slots.valid[sel])),
                                  n_rows)  # (S', H) int32
    runs = [(len(gs), c) for gs, c in group_runs(st)]
    if len(st.tri_faces):
        runs.append((len(st.tri_faces), 3))
    r = jnp.arange(n_rows, dtype=jnp.float32)
    los, his, pos = [], [], 0
    for n, c in runs:
        part = slice(pos, pos + n * c)
        if convex:
            lo_p = _fold(_max, lo[part].reshape(n, c, n_rows), axis=1)
            hi_p = _fold(_min, hi[part].reshape(n, c, n_rows), axis=1)
            fold = lambda op, x: _fold(op, x[part].reshape(n, c), axis=1)[:, None]  # noqa: E731
            top, bottom = fold(_min, h.top), fold(_max, h.bottom)
            first, last = fold(_min, h.col_lo), fold(_max, h.col_hi)
            rows = (r[None, :] >= top) & (r[None, :] <= bottom)
            lo_p, hi_p = jnp.where(rows, _max(lo_p, first), raster._FAR), _min(hi_p, last)
        else:
            lo_p = _fold(jnp.minimum, lo[part].reshape(n, c, n_rows), axis=1)
            hi_p = _fold(jnp.maximum, hi[part].reshape(n, c, n_rows), axis=1)
        los.append(lo_p)
        his.append(hi_p)
        pos += n * c
    lo, hi = jnp.concatenate(los), jnp.concatenate(his)
    if convex:  # clipped so that the integers stay inside int32 and empty rows stay empty
        lo = jnp.ceil(jnp.clip(lo, -4096.0, 8192.0)).astype(jnp.int32)
        hi = jnp.floor(jnp.clip(hi, -8192.0, 4096.0)).astype(jnp.int32)
    row = span_order(st)
    present_rows = present[np.argsort(row)]
    lo = jnp.where(present_rows[:, None], lo, 1)
    hi = jnp.where(present_rows[:, None], hi, 0)
    return Spans(*materialize((lo, hi)))


class Painted(NamedTuple):
    """Visibility bits (static orders): per segment and per piece of a split segment."""

    segment: jnp.ndarray  # (n_segments, nw, H) visible bits of each segment
    cover: jnp.ndarray  # (nw, H) union of all pieces
    split: tuple  # per split segment: (K, nw, H) visible bits of its pieces


def _scan_paint(m_far_first):
    """Painter's algorithm on bit rows (K, nw, H) given far first: visible bits (K, nw, H), union."""
    def body(cov, mk):
        return cov | mk, mk & ~cov

    cov, vis = lax.scan(body, jnp.zeros(m_far_first.shape[1:], jnp.uint32), m_far_first[::-1], unroll=True)
    return vis[::-1], cov


def _unsort(x_sorted, order):
    inverse = jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0], dtype=order.dtype))
    return x_sorted[inverse]


def paint(spans: Spans, order, structure: RenderStructure, width: int) -> Painted:
    """Painter's algorithm in two levels: segments (each the union of its pieces) by the
    segment order, then the pieces inside each split segment by their own order."""
    st = structure
    row = span_order(st)
    # (P, nw, H), the span order; materialized: fused into its readers (the unions, the
    # sort's gather) XLA recomputed the shifts of every word there (with D_C's bits in
    # segment_visible_bits: 1.07x the rate, 0.94x the latency of one pose;
    # experiments/README.md, "Silhouette slots by bit select")
    m = materialize(span_bits(spans.lo, spans.hi, width))
    seg_cov = []
    for pieces in st.segment_pieces:
        c = m[row[pieces[0]]]
        for k in pieces[1:]:
            c = c | m[row[k]]
        seg_cov.append(c)
    seg_cov = jnp.stack(seg_cov)  # (S, nw, H)
    vis_sorted, cover = _scan_paint(seg_cov[order.segments])
    seg_vis = _unsort(vis_sorted, order.segments)
    split = []
    for s, pieces, intra in zip(st.split_segments, st.split_segment_pieces, order.intra):
        mk = m[row[np.array(pieces)]]
        v, _ = _scan_paint(mk[intra])
        split.append(_unsort(v, intra) & seg_vis[s][None])
    return Painted(seg_vis, cover, tuple(split))


def _count(bits) -> jnp.ndarray:
    """(K,) set bits of each of K bit maps (K, nw, H): the words folded elementwise, then
    one sum over the rows (a sum over both axes, a reduce-window on XLA's CPU, made the
    evaluator's rate 0.94x)."""
    return jnp.sum(_fold(jnp.add, popcount(bits), axis=1), axis=1)


def class_counts(painted: Painted, obs_bits, structure: RenderStructure):
    """(|B_c| (3,), |A_c n B_c| (3,)) for classes 1..3 (head, arms, clothes).

    One popcount over the whole segments' bits and one per split segment's pieces, summed
    into the classes by a static one-hot, not a popcount per piece: with the paint order's
    keys (:func:`jaxmocap.render.project.paint_order`) that is 300 fewer kernels for XLA
    to compile, the evaluator compiled about 1 s (17%) sooner, the same speed and the
    same costs up to rounding (``experiments/render_variants.py --kernels``).  Not the
    pieces' bits stacked first: that copy made a batch slower."""
    st = structure
    seg_class = np.array([st.piece_class[pieces[0]] - 1 for pieces in st.segment_pieces])
    whole = ~np.isin(np.arange(len(st.segment_pieces)), st.split_segments)  # its pieces count instead
    n_b = [_count(painted.segment)]
    n_ab = [_count(painted.segment & obs_bits[seg_class])]
    owner = [np.where(whole, seg_class, -1)]  # the class each count goes to (-1: none)
    for s, bits in zip(st.split_segments, painted.split):
        piece_class = np.array([st.piece_class[k] - 1 for k in st.segment_pieces[s]])
        n_b.append(_count(bits))
        n_ab.append(_count(bits & obs_bits[piece_class]))
        owner.append(piece_class)
    onehot = jnp.asarray(np.concatenate(owner)[:, None] == np.arange(3)[None, :])  # (counts, 3)
    per_class = lambda n: jnp.sum(jnp.where(onehot, jnp.concatenate(n)[:, None], 0), axis=0)  # noqa: E731
    return per_class(n_b), per_class(n_ab)


def segment_visible_bits(painted: Painted, structure: RenderStructure):
    """(n_segments, nw, H): pixels where the painted segment is s, or nothing is painted
    (materialized: D_C's lookups would each recompute the union of all segments)."""
    return materialize(painted.segment | ~painted.cover[None])


def _piece_bits_static(painted: Painted, structure: RenderStructure):
    """Visible bits of every piece in the static piece order (for maps)."""
    st = structure
    split_of = {s: i for i, s in enumerate(st.split_segments)}
    out = [None] * st.n_pieces
    for s, pieces in enumerate(st.segment_pieces):
        if s in split_of:
            for j, k in enumerate(pieces):
                out[k] = painted.split[split_of[s]][j]
        else:
            out[pieces[0]] = painted.segment[s]
    return jnp.stack(out)


def label_map(painted: Painted, structure: RenderStructure, width: int) -> jnp.ndarray:
    cls = jnp.asarray(np.array(structure.piece_class, np.int32))
    px = unpack_bits(_piece_bits_static(painted, structure), width)  # (P, H, W)
    return jnp.sum(jnp.where(px, cls[:, None, None], 0), axis=0).astype(jnp.int32)


def segment_map(painted: Painted, structure: RenderStructure, width: int) -> jnp.ndarray:
    seg = jnp.asarray(np.array(structure.piece_segment, np.int32))
    px = unpack_bits(_piece_bits_static(painted, structure), width)
    return jnp.sum(jnp.where(px, seg[:, None, None] + 1, 0), axis=0).astype(jnp.int32) - 1
