"""Row spans of convex pieces: for every image row, the first and last pixel covered.

Hard path (``sigma == 0``): OpenCV's ``fillConvexPoly`` of each piece's outline, the
reference renderer's rule (``modules/imgproc/src/drawing.cpp``), two ways.

**Half-planes** (:func:`half_planes`, :func:`edge_bounds`; pieces that are convex, as the
default mesh's are).  A convex outline's pixels on row r lie between its edges: ``x >=
line(r)`` for the edges that run down the image (its left side, as the silhouette slots
run their front faces), ``x <= line(r)`` for those that run up, so a row's span is one
``max`` over the left edges and one ``min`` over the right ones, each edge bounding the
rows between its vertices' rows (rounded): a few float operations per (edge, row), and
one rounding per (piece, row).  Each edge bounds by the more generous of two lines:

* the fill walk: OpenCV walks each edge between its vertex rows rounded and fills
  ``[round(x_left), round(x_right)]``: the line through the two rounded-row vertices,
  half a pixel out;
* the outline, which ``fillConvexPoly`` also draws with ``Line2``: a y-major edge puts
  ``round(x)`` on each row from its upper end's rounded row, an x-major one a run of
  columns from its left end's rounded column as wide as its slope (``|dx/dy|`` pixels):
  the edge's line from that anchor, ``max(|dx/dy|, 1) / 2`` pixels out;

and the span is kept inside the box of the piece's vertices (rounded), which also cuts
the corner where two moved-out lines meet beyond a sharp vertex.  What it leaves out:
where two edges share a vertex row the stricter of the two bounds, not OpenCV's walk's
choice, and ``Line2``'s explicit end pixel: spans differ from the exact rule's by one
pixel on about 1% of the rows (``tests/test_render.py``; ``experiments/README.md``,
"Row spans from half-planes").

**The exact rule** (:func:`edge_params`, :func:`edge_rows`; any outline, and the row-wise
hull of one that is not convex, as the pieces of a sleeve border that zigzags are), in
int32 fixed point:

* ``fillConvexPoly`` walks each polygon edge down from its upper vertex, with vertex rows
  rounded and one 16-bit fixed-point step ``dx`` per row, and fills ``[round(x_left),
  round(x_right)]`` on every row but the polygon's last one;
* it also draws every edge with ``Line2`` (8-connected, 16-bit fixed point, starting half a
  pixel in, one pixel per row or column along the major axis).

The coverage of a piece on a row is the interval from its leftmost to its rightmost
filled or outline pixel, i.e. the min / max over its outline edges of what each edge puts
on that row.  Each (edge, row) is a few dozen int32 operations with rows on the fast axis
-- XLA on CPU vectorizes those well (it does not vectorize float min/max with NaN
semantics, nor int<->float conversions, so there are none per row here but the x-major
run ends, found in float32 relative to the edge's start row).  Known residual
differences from OpenCV (measured in ``tests/test_render.py``): OpenCV fills the union
of the mesh's triangles, whose rounded interior vertices can poke a pixel out of the
outline, and lines crossing the image border are not re-clipped as ``clipLine`` does.

Soft path (``sigma > 0``): the same outlines in floating point (:func:`soft_edge_x`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from .project import SUBPIXEL

BIG = 1 << 30
_ONE = 1 << 16  # OpenCV's XY_ONE (16-bit fixed point)
_HALF = 1 << 15
_FAR = 1e9  # a bound that binds nothing
_MAX_SLOPE = 1e4  # px per row, the steepest slope kept: a horizontal edge bounds nothing on its row


def to_fixed(uv: jnp.ndarray) -> jnp.ndarray:
    """Pixels -> OpenCV fixed point with 8 sub-pixel bits (int32), as ``np.round(uv * 256)``."""
    return jnp.round(uv * SUBPIXEL).astype(jnp.int32)


def _line_step(num, den):
    """OpenCV's ``(d << XY_SHIFT) / (a | 1)`` for 16-bit fixed-point ``num`` and ``den``
    with |num| <= den: trunc(num * 2^16 / (den | 1)), by restoring long division in int32."""
    d = den | 1
    r = jnp.abs(num)
    whole = r >= d
    r = jnp.where(whole, r - d, r)
    q = whole.astype(jnp.int32)
    for _ in range(16):
        r = r * 2
        bit = r >= d
        r = jnp.where(bit, r - d, r)
        q = q * 2 + bit.astype(jnp.int32)
    return jnp.where(num < 0, -q, q)


class EdgeParams(NamedTuple):
    """Per-edge coefficients (each (S, 1)) of what an edge draws on each row r:

    * fill walk on rows ``fy0 <= r < fy1``: ``floor(fa + (r - fy0) * fb)``;
    * Line2 pixels, as two bounds ``lo, hi`` on rows ``ly0 <= r <= ly1`` (empty where
      lo > hi): ``base + sgn * floor(sgn * (a + (r - ry) * b))`` clipped to
      as below (sgn = -1 turns floor into ceil).  A y-major edge has one pixel per
      row, lo == hi; an x-major edge a run of columns, the same form in each bound, cut
      to the edge's columns (lo >= clo, hi <= chi);
    * the end pixel ``(ex, ey)`` Line2 draws explicitly.

    Coefficients are float32 relative to the edge's own start row, so that the products
    stay small and the floors exact but for ties within 2^-15 pixel of a pixel boundary.
    """

    fa: jnp.ndarray
    fb: jnp.ndarray
    fy0: jnp.ndarray
    fy1: jnp.ndarray
    lo_base: jnp.ndarray
    lo_sgn: jnp.ndarray
    lo_a: jnp.ndarray
    lo_b: jnp.ndarray
    hi_base: jnp.ndarray
    hi_sgn: jnp.ndarray
    hi_a: jnp.ndarray
    hi_b: jnp.ndarray
    ry: jnp.ndarray
    clo: jnp.ndarray
    chi: jnp.ndarray
    ly0: jnp.ndarray
    ly1: jnp.ndarray
    ex: jnp.ndarray
    ey: jnp.ndarray


def edge_params(a_px, b_px, valid) -> EdgeParams:
    """Coefficients of the fill walk and the Line2 pixels of edges (S, 2) -> (S, 2) (px)."""
    f32 = jnp.float32
    a8, b8 = to_fixed(a_px), to_fixed(b_px)
    col = lambda x: x[:, None]  # noqa: E731
    far = 1e9  # rows of an invalid edge
    # fillConvexPoly: from the upper vertex, vertex rows rounded, 16-bit dx per row
    ya = (a8[:, 1] + 128) >> 8
    yb = (b8[:, 1] + 128) >> 8
    a_top = ya < yb
    xs = jnp.where(a_top, a8[:, 0], b8[:, 0]) << 8
    xe = jnp.where(a_top, b8[:, 0], a8[:, 0]) << 8
    ys = jnp.minimum(ya, yb)
    n = jnp.abs(yb - ya)
    dx = lax.div((xe - xs) * 2 + n, 2 * jnp.maximum(n, 1))
    fy0 = jnp.where(valid, ys.astype(f32), far)
    fy1 = jnp.where(valid, (ys + n).astype(f32), far)
    fa = (xs + _HALF).astype(f32) / _ONE
    fb = dx.astype(f32) / _ONE
    # Line2: 16-bit endpoints, from the left (x-major) or the top (y-major) end
    A, B = a8 << 8, b8 << 8
    ddx, ddy = B[:, 0] - A[:, 0], B[:, 1] - A[:, 1]
    ax, ay = jnp.abs(ddx), jnp.abs(ddy)
    xmaj = ax > ay
    swap = jnp.where(xmaj, ddx < 0, ddy < 0)
    p1 = jnp.where(swap[:, None], B, A)
    p2 = jnp.where(swap[:, None], A, B)
    step = _line_step(jnp.where(xmaj, p2[:, 1] - p1[:, 1], p2[:, 0] - p1[:, 0]), jnp.where(xmaj, ax, ay))
    ecount = jnp.where(xmaj, p2[:, 0] - p1[:, 0], p2[:, 1] - p1[:, 1]) >> 16
    # y-major: row y0 + k holds column (p1.x + 1/2 + k step) >> 16
    y0 = (p1[:, 1] + _HALF) >> 16
    ym_a = (p1[:, 0] + _HALF).astype(f32) / _ONE
    ym_b = step.astype(f32) / _ONE
    # x-major: column x0 + k on row (yb + k s) >> 16; on row r the run is
    # s > 0: [ceil(u), ceil(u + c1) - 1], s < 0: [floor(u + c1) + 1, floor(u)],
    # u = (r * 2^16 - yb) / s = (r - r0) c1 + c0 with r0 = yb >> 16 (a horizontal edge,
    # s = 0, stays on its row: as s = 1 from the row start)
    yb_ = p1[:, 1] + _HALF
    s_ = jnp.where(step != 0, step, 1)
    yb_ = jnp.where(step == 0, (yb_ >> 16) << 16, yb_)
    r0 = yb_ >> 16
    c1 = _ONE / s_.astype(f32)
    c0 = -(yb_ - (r0 << 16)).astype(f32) / s_.astype(f32)
    neg = s_ < 0
    x0 = (p1[:, 0] + _HALF) >> 16
    one, mone = jnp.float32(1.0), jnp.float32(-1.0)
    xm_lo_base = jnp.where(neg, x0 + 1, x0)
    xm_lo_sgn = jnp.where(neg, one, mone)
    xm_lo_a = jnp.where(neg, c0 + c1, c0)
    xm_hi_base = jnp.where(neg, x0, x0 - 1)
    xm_hi_sgn = jnp.where(neg, one, mone)
    xm_hi_a = jnp.where(neg, c0, c0 + c1)
    big = 1 << 30
    return EdgeParams(
        fa=col(fa), fb=col(fb), fy0=col(fy0), fy1=col(fy1),
        lo_base=col(jnp.where(xmaj, xm_lo_base, 0)), lo_sgn=col(jnp.where(xmaj, xm_lo_sgn, one)),
        lo_a=col(jnp.where(xmaj, xm_lo_a, ym_a)), lo_b=col(jnp.where(xmaj, c1, ym_b)),
        hi_base=col(jnp.where(xmaj, xm_hi_base, 0)), hi_sgn=col(jnp.where(xmaj, xm_hi_sgn, one)),
        hi_a=col(jnp.where(xmaj, xm_hi_a, ym_a)), hi_b=col(jnp.where(xmaj, c1, ym_b)),
        ry=col(jnp.where(xmaj, r0, y0).astype(f32)),
        clo=col(jnp.where(xmaj, x0, -big)), chi=col(jnp.where(xmaj, x0 + ecount, big)),
        ly0=col(jnp.where(valid, jnp.where(xmaj, -far, y0.astype(f32)), far)),
        ly1=col(jnp.where(valid, jnp.where(xmaj, far, (y0 + ecount).astype(f32)), -far)),
        ex=col((p2[:, 0] + _HALF) >> 16), ey=col(jnp.where(valid, ((p2[:, 1] + _HALF) >> 16).astype(f32), far)),
    )


def _bound(r, base, sgn, a, b, ry):
    return base + (sgn * jnp.floor(sgn * (a + (r - ry) * b))).astype(jnp.int32)


def edge_rows(p: EdgeParams, n_rows: int):
    """(lo, hi) (S, H) int32: first and last pixel each edge puts on each row (fill walk,
    Line2 pixels and end pixel); rows it does not touch get lo = BIG, hi = -BIG."""
    r = jnp.arange(n_rows, dtype=jnp.float32)[None, :]
    fx = jnp.floor(p.fa + (r - p.fy0) * p.fb).astype(jnp.int32)
    f_on = (r >= p.fy0) & (r < p.fy1)
    l_on = (r >= p.ly0) & (r <= p.ly1)
    # an x-major run is cut to the edge's columns: lo from below, hi from above only
    llo = jnp.maximum(_bound(r, p.lo_base, p.lo_sgn, p.lo_a, p.lo_b, p.ry), p.clo)
    lhi = jnp.minimum(_bound(r, p.hi_base, p.hi_sgn, p.hi_a, p.hi_b, p.ry), p.chi)
    l_on = l_on & (llo <= lhi)
    e_on = r == p.ey
    lo = jnp.where(f_on, fx, BIG)
    lo = jnp.where(l_on, jnp.minimum(lo, llo), lo)
    lo = jnp.where(e_on, jnp.minimum(lo, p.ex), lo)
    hi = jnp.where(f_on, fx, -BIG)
    hi = jnp.where(l_on, jnp.maximum(hi, lhi), hi)
    hi = jnp.where(e_on, jnp.maximum(hi, p.ex), hi)
    return lo, hi


# --- convex pieces: half-planes ---------------------------------------------------------

def _round_half_up(x):
    return jnp.floor(x + 0.5)


class HalfPlanes(NamedTuple):
    """Per edge (each (S,)): its two lines ``x = x_k + (r - y_k) * s_k`` (k = fill walk,
    outline), already moved out by their half-widths (left of a left edge, right of a right
    one; ``x_k = -/+_FAR``, ``s_k = 0`` where the edge bounds nothing), whether it is a
    left edge, the rows it bounds (``top`` to ``bottom``: its vertices' rows, rounded;
    ``_FAR`` / ``-_FAR`` for an empty slot) and the column of its start vertex (rounded;
    ``+/-_FAR`` in the ``_lo`` / ``_hi`` copies for an empty slot).  Over a piece's closed
    outline these give its box, which also cuts the corner where two moved-out lines
    meet beyond a sharp vertex."""

    fill_x: jnp.ndarray
    fill_y: jnp.ndarray
    fill_s: jnp.ndarray
    line_x: jnp.ndarray
    line_y: jnp.ndarray
    line_s: jnp.ndarray
    left: jnp.ndarray
    top: jnp.ndarray
    bottom: jnp.ndarray
    col_lo: jnp.ndarray
    col_hi: jnp.ndarray


def _line(x, y, dx, dy, half_width, left, use):
    # a horizontal edge (dy == 0) is the limit dy -> -0: a right edge, its run its whole row
    slope = jnp.clip(dx / jnp.where(dy == 0, 1.0, dy), -_MAX_SLOPE, _MAX_SLOPE)
    s = jnp.where(dy == 0, -jnp.sign(dx) * _MAX_SLOPE, slope)
    on = use & ((dx != 0) | (dy != 0))  # a point bounds nothing
    w = half_width(s)
    out = jnp.where(on, jnp.where(left, x - w, x + w), jnp.where(left, -_FAR, _FAR))
    return out, y, jnp.where(on, s, 0.0)


def half_planes(a_px, b_px, valid) -> HalfPlanes:
    """The lines bounding each directed edge's piece (edges (S, 2) -> (S, 2), px)."""
    ya, yb = _round_half_up(a_px[:, 1]), _round_half_up(b_px[:, 1])
    d = b_px - a_px
    left = d[:, 1] > 0
    # the fill walk: between the vertices' rounded rows; a horizontal one bounds nothing
    fill = _line(a_px[:, 0], ya, d[:, 0], yb - ya, lambda s: jnp.full_like(s, 0.5), left, valid & (ya != yb))
    # Line2: from the upper end's rounded row (y-major) or the left end's rounded column
    xmaj = jnp.abs(d[:, 0]) > jnp.abs(d[:, 1])
    top = jnp.where((a_px[:, 1] <= b_px[:, 1])[:, None], a_px, b_px)
    lft = jnp.where((a_px[:, 0] <= b_px[:, 0])[:, None], a_px, b_px)
    ax = jnp.where(xmaj, _round_half_up(lft[:, 0]), top[:, 0])
    ay = jnp.where(xmaj, lft[:, 1], _round_half_up(top[:, 1]))
    line = _line(ax, ay, d[:, 0], d[:, 1], lambda s: 0.5 * jnp.maximum(jnp.abs(s), 1.0), left, valid)
    xa = _round_half_up(a_px[:, 0])
    return HalfPlanes(*fill, *line, left, jnp.where(valid, jnp.minimum(ya, yb), _FAR),
                      jnp.where(valid, jnp.maximum(ya, yb), -_FAR), jnp.where(valid, xa, _FAR),
                      jnp.where(valid, xa, -_FAR))


def edge_bounds(h: HalfPlanes, n_rows: int):
    """(lo, hi) (S, H) float32: each edge's bound on each of its rows (``-_FAR`` / ``_FAR``
    on the others and where it bounds nothing); a piece's span is the ``max`` of its
    ``lo`` and the ``min`` of its ``hi`` on the rows of its box, then ``ceil`` / ``floor``."""
    r = jnp.arange(n_rows, dtype=jnp.float32)[None, :]
    col = lambda x: x[:, None]  # noqa: E731
    v_fill = col(h.fill_x) + (r - col(h.fill_y)) * col(h.fill_s)
    v_line = col(h.line_x) + (r - col(h.line_y)) * col(h.line_s)
    left = col(h.left)
    near = (r >= col(h.top)) & (r <= col(h.bottom))
    lo = jnp.where(left & near, jnp.where(v_fill < v_line, v_fill, v_line), -_FAR)
    hi = jnp.where(left | ~near, _FAR, jnp.where(v_fill > v_line, v_fill, v_line))
    return lo, hi


def soft_edge_x(a_px, b_px, row_y):
    """Abscissa where the line through each edge (S, 2) crosses the rows ``row_y`` (S, H)
    (extended beyond the edge), and whether the edge is horizontal."""
    ya, yb = a_px[:, 1:2], b_px[:, 1:2]
    xa, xb = a_px[:, 0:1], b_px[:, 0:1]
    dy = yb - ya
    flat = jnp.abs(dy) < 1e-4
    slope = (xb - xa) / jnp.where(flat, 1.0, dy)
    return xa + (row_y - ya) * slope, flat
