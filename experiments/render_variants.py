"""Variants of the hard evaluator timed against each other in one process, in alternation
(the real-time issue's leads; "Where a frame's time goes" in experiments/README.md).

    python experiments/render_variants.py            # both tables, about 2 minutes on 2 cores
    python experiments/render_variants.py --stages   # where one evaluation's time goes, about 3 minutes
    python experiments/render_variants.py --kernels  # per-piece loops against one reduction, about 2 minutes
    python experiments/render_variants.py --split    # the sleeves' plane split against band triangles, 2 minutes
    python experiments/render_variants.py --spans    # half-plane spans against the exact rule, 3 minutes

Each variant is traced under its own setting and the variants take turns for
``--rounds`` rounds, so that the drift of the machine's speed (up to 2x over tens of
minutes on the 2-core development machine) reaches them alike; medians and ranges over
the rounds.  Latency: ms per evaluation of one pose inside a ``fori_loop`` (the slope
between 20 and 220 trips, as a simplex trip sees it).  Throughput: evaluations per second
of 1,000 poses (``evaluate_prepared`` under ``jit``).

Variants (of the exact span rule, which the default mesh used until the half-planes):

* ``vmap+map`` / ``one pose``: a batch of one rendered as the evaluator renders every
  batch (``vmap`` inside a one-trip ``lax.map``) or as a lone pose (neither);
* ``spans materialized``: the (edge, row) spans computed once into a buffer
  (:func:`jaxmocap.render.fusion.materialize`) before the per-piece folds, instead of
  fused into each fold;
* ``no x-major run test`` (a bound, wrong pixels): the test that an x-major edge's
  run on a row is not empty dropped, to bound what its dependence of the low bound on
  the high one (and back) costs.

``--kernels`` instead compares the evaluator as shipped with its per-piece loops of
before 2026-12-24 (kept here for timing only): the class counts as one popcount per
visible piece, the segments' and components' painter's keys as one masked mean each, the
pieces' presence and keys gathered one by one, the row spans put back in the pieces'
static order a slice per piece, both on the structure they were measured on (the faces
along the sleeve borders pieces of their own, as before ``--split``'s change).  Both
give the same costs (the costs' largest difference is printed).  For each: the kernels (fusions) XLA compiles for one
pose, the compile time, the latency of one pose a trip and the evaluations per second of
``--poses`` poses.

``--split`` times the structure as shipped, each upper arm its two sides split by the
sleeve border's plane (:func:`jaxmocap.render.structure._plane_split`), beside the one
of before, in which the 28 faces along the two borders were triangle pieces of their own
(the same code otherwise, the exact span rule on both: the half-planes need convex
pieces); the same columns as ``--kernels``, and the costs' largest difference (the pixels
along the borders).

``--spans`` times the row spans as shipped on the default mesh, from half-planes
(:func:`jaxmocap.render.raster.half_planes`), beside the exact rule they replaced there
(:func:`jaxmocap.render.raster.edge_rows`, still the rule for pieces that are not convex),
the same columns, and their exactness on ``--poses`` random gestures: the share of
the pieces' rows whose span differs and by how much, and the label maps' pixels that
differ from the per-triangle reference (its first 200 poses).

``--stages`` instead times the hard evaluator cut after each of its stages (posing and
projection, the silhouette slots, the paint order, the edge coefficients, the row spans,
painting, the class counts and F, the edge samples and D_C), each cut reduced to a
scalar so that nothing is left out, at one pose a trip and per pose in a batch of
``--poses`` (chunks of 25 under ``vmap`` in a ``lax.map``), and a trip of 1 to 8 poses
(what a simplex that evaluated several trial points a trip would pay).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import statistics
import time
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np

import jaxmocap as jm
from jaxmocap.costs import _one, evaluate_prepared, prepare_observation
from jaxmocap.render import RenderConfig, raster, shade
from jaxmocap.render import reference as R
from jaxmocap.render.fusion import materialize

_EDGE_ROWS = raster.edge_rows
_HARD_SPANS = shade.hard_spans
_EXACT = [(shade, "hard_spans", functools.partial(_HARD_SPANS, exact=True))]  # the exact rule on every structure


def _materialized_rows(p, n_rows):
    return materialize(_EDGE_ROWS(p, n_rows))


def _rows_without_run_test(p, n_rows):
    """:func:`jaxmocap.render.raster.edge_rows` less ``l_on & (llo <= lhi)`` (timing only)."""
    r = jnp.arange(n_rows, dtype=jnp.float32)[None, :]
    fx = jnp.floor(p.fa + (r - p.fy0) * p.fb).astype(jnp.int32)
    f_on = (r >= p.fy0) & (r < p.fy1)
    l_on = (r >= p.ly0) & (r <= p.ly1)
    llo = jnp.maximum(raster._bound(r, p.lo_base, p.lo_sgn, p.lo_a, p.lo_b, p.ry), p.clo)
    lhi = jnp.minimum(raster._bound(r, p.hi_base, p.hi_sgn, p.hi_a, p.hi_b, p.ry), p.chi)
    e_on = r == p.ey
    lo = jnp.where(f_on, fx, raster.BIG)
    lo = jnp.where(l_on, jnp.minimum(lo, llo), lo)
    lo = jnp.where(e_on, jnp.minimum(lo, p.ex), lo)
    hi = jnp.where(f_on, fx, -raster.BIG)
    hi = jnp.where(l_on, jnp.maximum(hi, lhi), hi)
    hi = jnp.where(e_on, jnp.maximum(hi, p.ex), hi)
    return lo, hi


SPANS = {"as shipped": _EDGE_ROWS, "spans materialized": _materialized_rows,
         "no x-major run test": _rows_without_run_test}


def _trace_under(build, patches=()):
    """``build()``'s function, traced (and compiled: it is run once) with each
    ``(module, name, value)`` of ``patches`` in place, and restored after."""
    with contextlib.ExitStack() as stack:
        for module, name, value in patches:
            stack.enter_context(mock.patch.object(module, name, value))
        fn = build()
        fn()
        return fn


def _traced(rows_fn, build):
    """``build()``'s function, traced (and compiled) with the exact rule's spans and
    ``rows_fn`` as its (edge, row) kernel."""
    return _trace_under(build, _EXACT + [(shade.raster, "edge_rows", rows_fn)])


def _alternate(fns: dict, rounds: int, measure) -> dict:
    out = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            out[k].append(measure(fn))
    return out


def _slope(pair) -> float:
    """ms a trip: the time of ``pair``'s long run (220 trips) less its short one (20), over 200."""
    short, long = pair
    t0 = time.perf_counter()
    short()
    t1 = time.perf_counter()
    long()
    t2 = time.perf_counter()
    return ((t2 - t1) - (t1 - t0)) / 200 * 1e3


def _stage(k: int, a, t, obs, model, cam, st, rc):
    """The hard evaluator of one pose cut after stage ``k`` (``STAGES``), reduced to a scalar."""
    from jaxmocap.costs import non_overlap_ratio
    from jaxmocap.render import edges, project, renderer

    def total(x):
        return sum(jnp.sum(leaf.astype(jnp.float32)) for leaf in jax.tree_util.tree_leaves(x))

    p = materialize(project.project(a, t, model=model, camera=cam, structure=st, shape=None))
    if k == 0:
        return total(p)
    slots = materialize(project.silhouette_slots(p, st))
    if k == 1:
        return total(slots)
    order = project.paint_order(p, st)
    if k == 2:
        return total(slots) + total(order)
    sel = shade.span_slot_index(st)
    coef = raster.half_planes if st.convex_pieces else raster.edge_params
    prm = materialize(coef(slots.a[sel], slots.b[sel], slots.valid[sel]))
    if k == 3:
        return total(prm) + total(order)
    spans = shade.hard_spans(slots, order.present, st, cam.height)
    if k == 4:
        return total(spans)
    painted = shade.paint(spans, order, st, cam.width)
    if k == 5:
        return total(painted)
    n_b, n_ab = shade.class_counts(painted, obs.class_bits, st)
    F = non_overlap_ratio(n_b, n_ab, obs.class_count)
    if k == 6:
        return F
    es = renderer.edge_samples(renderer.HardFrame(painted, slots, slots.overflow), st, rc.edge_samples_hard)
    s_, c_ = edges.hard_edge_sum(es, shade.segment_visible_bits(painted, st), obs.edge_distance_px, cam.width,
                                 cam.height)
    return F + s_ / jnp.maximum(c_, 1.0)


STAGES = ("posing and projection", "+ silhouette slots", "+ paint order", "+ edge coefficients", "+ row spans",
          "+ painting", "+ class counts (F)", "+ edge samples (D_C)")


def stages(args) -> dict:
    """``--stages``: the evaluator's time by stage, and trips of several poses."""
    from jaxmocap.render.structure import render_structure

    model, cam = jm.default_model(), jm.Camera.default()
    st, rc = render_structure(model), RenderConfig()
    rng = np.random.default_rng(0)
    a, t = R.random_gesture_poses(rng, 1)
    obs = prepare_observation(jm.observation_from_class_map(R.render_labels_reference(a[0], t[0], model=model, camera=cam)))
    n = args.poses - args.poses % 25
    A, T = (jnp.asarray(x, jnp.float32) for x in R.random_gesture_poses(rng, n))

    def loop(f, trips, width):
        run = jax.jit(lambda: jax.lax.fori_loop(0, trips, lambda i, c: c + 1e-9 * jnp.sum(
            f(A[(i * width + jnp.arange(width)) % n] + 0 * c, T[(i * width + jnp.arange(width)) % n])), 0.0))
        run().block_until_ready()
        return lambda: run().block_until_ready()

    def batched(f):
        run = jax.jit(lambda A, T: jax.lax.map(lambda x: f(*x), (A.reshape(-1, 25, 20), T.reshape(-1, 25, 3))))
        jax.block_until_ready(run(A, T))

        def timed():
            t0 = time.perf_counter()
            jax.block_until_ready(run(A, T))
            return (time.perf_counter() - t0) / n * 1e3
        return timed

    cuts = {k: jax.vmap(lambda x, y, k=k: _stage(k, x, y, obs, model, cam, st, rc)) for k in range(len(STAGES))}
    one = {k: (loop(f, 20, 1), loop(f, 220, 1)) for k, f in cuts.items()}
    many = {k: batched(f) for k, f in cuts.items()}
    full = cuts[len(STAGES) - 1]
    widths = {w: (loop(full, 20, w), loop(full, 220, w)) for w in (1, 2, 3, 4, 8)}
    lat = _alternate(one, args.rounds, _slope)
    per_pose = _alternate(many, args.rounds, lambda f: f())
    wid = _alternate(widths, args.rounds, _slope)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; 160x120, default mesh; {args.rounds} rounds, "
          f"alternating; medians\n")
    print(f"  {'the evaluator cut after':<26} {'one pose a trip, ms':>20} {'its stage':>10} "
          f"{f'in {n} poses, ms a pose':>24} {'its stage':>10}")
    prev = (0.0, 0.0)
    for k, name in enumerate(STAGES):
        lo, hi = statistics.median(lat[k]), statistics.median(per_pose[k])
        print(f"  {name:<26} {lo:>20.3f} {lo - prev[0]:>10.3f} {hi:>24.4f} {hi - prev[1]:>10.4f}")
        prev = (lo, hi)
    print("\n  poses a trip: ms a trip (x one pose's, the median of the paired ratios)")
    for w, v in wid.items():
        ratio = statistics.median(np.array(v) / np.array(wid[1]))
        print(f"  {w}: {statistics.median(v):.3f} ({ratio:.2f}x)")
    return dict(one_pose_ms={STAGES[k]: v for k, v in lat.items()},
                batch_ms_per_pose={STAGES[k]: v for k, v in per_pose.items()}, width_ms=wid)


# --- the per-piece loops of before 2026-12-24 (timing only; see --kernels) -----------------

def _loop_class_counts(painted, obs_bits, structure):
    st = structure
    n_b, n_ab = [jnp.int32(0)] * 3, [jnp.int32(0)] * 3
    split_of = {s: i for i, s in enumerate(st.split_segments)}
    for s, pieces in enumerate(st.segment_pieces):
        bits = [painted.split[split_of[s]][j] for j in range(len(pieces))] if s in split_of else [painted.segment[s]]
        for k, v in zip(pieces, bits):
            c = st.piece_class[k] - 1
            n_b[c] = n_b[c] + jnp.sum(shade.popcount(v))
            n_ab[c] = n_ab[c] + jnp.sum(shade.popcount(v & obs_bits[c]))
    return jnp.stack(n_b), jnp.stack(n_ab)


def _loop_mean(x, m):
    n = jnp.sum(m)
    return jnp.where(n > 0, jnp.sum(jnp.where(m, x, 0.0)) / jnp.maximum(n, 1), jnp.mean(x))


def _loop_segment_keys(p, structure):
    return jnp.stack([_loop_mean(p.face_depth[a:b], p.front[a:b]) for a, b in structure.segment_face_slices])


def _loop_paint_order(p, structure):
    from jaxmocap.render import project

    st = structure
    seg_order = project._rank_order(-_loop_segment_keys(p, st))
    comp_key = [_loop_mean(p.face_depth[f], p.front[f]) for f in st.component_faces]
    comp_present = [jnp.any(p.front[f]) for f in st.component_faces]
    tri = jnp.asarray(st.tri_faces)
    tri_depth = p.face_depth[tri] if len(st.tri_faces) else jnp.zeros((0,))
    tri_front = p.front[tri] if len(st.tri_faces) else jnp.zeros((0,), bool)
    intra = [project._rank_order(jnp.stack([-1e6 - comp_key[st.piece_index[k] - st.n_segments]
                                            if st.piece_kind[k] == 1 else -tri_depth[st.piece_index[k]]
                                            for k in pieces])) for pieces in st.split_segment_pieces]
    present = [jnp.bool_(True) if kind == 0 else comp_present[index - st.n_segments] if kind == 1
               else tri_front[index] for kind, index in zip(st.piece_kind, st.piece_index)]
    return project.PaintOrder(seg_order, tuple(intra), jnp.stack(present))


def _loop_hard_spans(slots, present, structure, n_rows):
    """The row spans put back in the pieces' static order, a slice per piece."""
    st = structure
    sel = shade.span_slot_index(st)
    prm = materialize(raster.edge_params(slots.a[sel], slots.b[sel], slots.valid[sel]))
    lo, hi = raster.edge_rows(prm, n_rows)
    span_of, pos = {}, 0
    for gs, c in shade.group_runs(st):
        n = len(gs) * c
        lo_g = shade._fold(jnp.minimum, lo[pos:pos + n].reshape(len(gs), c, n_rows), axis=1)
        hi_g = shade._fold(jnp.maximum, hi[pos:pos + n].reshape(len(gs), c, n_rows), axis=1)
        for i, g in enumerate(gs):
            span_of[g] = (lo_g[i], hi_g[i])
        pos += n
    T = len(st.tri_faces)
    if T:
        t_lo = shade._fold(jnp.minimum, lo[pos:pos + 3 * T].reshape(T, 3, n_rows), axis=1)
        t_hi = shade._fold(jnp.maximum, hi[pos:pos + 3 * T].reshape(T, 3, n_rows), axis=1)
    pairs = [span_of[i] if kind in (0, 1) else (t_lo[i], t_hi[i]) for kind, i in zip(st.piece_kind, st.piece_index)]
    lo = jnp.where(present[:, None], jnp.stack([p[0] for p in pairs]), 1)
    hi = jnp.where(present[:, None], jnp.stack([p[1] for p in pairs]), 0)
    return shade.Spans(*materialize((lo, hi)))


def _loop_paint(spans, order, structure, width):
    """:func:`jaxmocap.render.shade.paint` on spans in the pieces' static order."""
    st = structure
    m = shade.span_bits(spans.lo, spans.hi, width)
    seg_cov = []
    for pieces in st.segment_pieces:
        c = m[pieces[0]]
        for k in pieces[1:]:
            c = c | m[k]
        seg_cov.append(c)
    vis_sorted, cover = shade._scan_paint(jnp.stack(seg_cov)[order.segments])
    seg_vis = shade._unsort(vis_sorted, order.segments)
    split = []
    for s, pieces, intra in zip(st.split_segments, st.split_segment_pieces, order.intra):
        v, _ = shade._scan_paint(m[np.array(pieces)][intra])
        split.append(shade._unsort(v, intra) & seg_vis[s][None])
    return shade.Painted(seg_vis, cover, tuple(split))


def _loop_patches():
    """The per-piece loops in place of the shipped class counts, paint order, spans and painter."""
    from jaxmocap.render import project

    return [(shade, "class_counts", _loop_class_counts), (project, "paint_order", _loop_paint_order),
            (shade, "hard_spans", _loop_hard_spans), (shade, "paint", _loop_paint)]


def _band_triangle_patches():
    """The structure of before the plane split in place of the default model's: the 28
    faces along the sleeve borders pieces of their own."""
    import jaxmocap.costs as costs_module
    from jaxmocap.render.structure import _build

    model = jm.default_model()
    band = _build(model, band_triangles=True)
    shipped = costs_module.render_structure
    return [(costs_module, "render_structure", lambda m: band if m.key == model.key else shipped(m))]


def kernels(args) -> dict:
    """``--kernels``: the evaluator against its per-piece loops, both on the structure they
    were measured on (the sleeve borders' faces as pieces: ``_band_triangle_patches``)."""
    band = _band_triangle_patches()
    return _compare(args, {"as shipped": band, "per-piece loops": band + _loop_patches()},
                    "the structure with the sleeve borders' faces as pieces (both)")


def split(args) -> dict:
    """``--split``: each upper arm as its two sides split by the sleeve's plane (as
    shipped) against the structure of before, the 28 faces along the borders pieces of
    their own (the same code otherwise)."""
    return _compare(args, {"plane split": _EXACT, "band triangles": _EXACT + _band_triangle_patches()},
                    "the exact span rule on both")


def spans(args) -> dict:
    """``--spans``: the half-plane spans (as shipped) against the exact rule, speed and exactness."""
    from jaxmocap.render import project, renderer
    from jaxmocap.render.structure import render_structure

    out = _compare(args, {"half-planes": [], "exact rule": _EXACT}, "as shipped")
    model, cam = jm.default_model(), jm.Camera.default()
    st = render_structure(model)
    A, T = (jnp.asarray(x, jnp.float32) for x in R.random_gesture_poses(np.random.default_rng(1), args.poses))

    def both(a, t):
        p = project.project(a, t, model=model, camera=cam, structure=st)
        slots, order = project.silhouette_slots(p, st), project.paint_order(p, st)
        exact = _HARD_SPANS(slots, order.present, st, cam.height, exact=True)
        half = _HARD_SPANS(slots, order.present, st, cam.height)
        return exact.lo, exact.hi, half.lo, half.hi

    lo_e, hi_e, lo_h, hi_h = (np.asarray(x) for x in jax.jit(jax.vmap(both))(A, T))
    W = cam.width
    lo_e, hi_e, lo_h, hi_h = np.maximum(lo_e, 0), np.minimum(hi_e, W - 1), np.maximum(lo_h, 0), np.minimum(hi_h, W - 1)
    on_e, on_h = lo_e <= hi_e, lo_h <= hi_h
    both_on = on_e & on_h
    d_lo, d_hi = (lo_h - lo_e)[both_on], (hi_h - hi_e)[both_on]
    rows_differ = float(np.mean((d_lo != 0) | (d_hi != 0)))
    narrower = float(np.mean((d_lo > 0) | (d_hi < 0)))
    largest = int(max(np.abs(d_lo).max(), np.abs(d_hi).max()))
    n_ref = min(200, args.poses)
    ref = [R.render_labels_reference(np.asarray(A[i]), np.asarray(T[i]), model=model, camera=cam) for i in range(n_ref)]
    def labels():
        f = jax.jit(jax.vmap(lambda a, t: renderer.hard_label_map(
            renderer.hard_frame(a, t, None, model=model, camera=cam, structure=st), st, W)))
        return lambda: np.asarray(f(A[:n_ref], T[:n_ref]))

    wrong = {}
    for name, patches in (("half-planes", []), ("exact rule", _EXACT)):
        lab = _trace_under(labels, patches)()
        wrong[name] = [int((lab[i] != ref[i]).sum()) for i in range(n_ref)]
    print(f"\n  exactness, {args.poses} random gestures: {both_on.sum()} piece rows covered by both, "
          f"{int((on_e & ~on_h).sum())} by the exact rule only, {int((on_h & ~on_e).sum())} by the half-planes only; "
          f"spans differing on {100 * rows_differ:.2f}% of the rows ({100 * narrower:.2f}% narrower), by at most "
          f"{largest} px")
    for name, w in wrong.items():
        print(f"  {name}: label-map pixels differing from the per-triangle reference, {n_ref} poses: mean "
              f"{np.mean(w):.2f}, median {np.median(w):.0f}, max {max(w)}")
    out.update(rows_differ=rows_differ, rows_narrower=narrower, largest_px=largest, reference_wrong_px=wrong)
    return out


def _compare(args, variants: dict, structure: str) -> dict:
    """Kernels, compile time, latency at one pose and rate at ``--poses`` poses of the
    evaluator traced under each of ``variants`` (name -> patches, see ``_trace_under``),
    in alternation."""
    model, cam = jm.default_model(), jm.Camera.default()
    rng = np.random.default_rng(0)
    a, t = R.random_gesture_poses(rng, 1)
    labels = R.render_labels_reference(a[0], t[0], model=model, camera=cam)
    obs = prepare_observation(jm.observation_from_class_map(labels))
    A, T = (jnp.asarray(x, jnp.float32) for x in R.random_gesture_poses(rng, args.poses))
    info, lat, thr, costs = {}, {}, {}, {}
    for name, patches in variants.items():
        def trace(build, patches=patches):
            return _trace_under(build, patches)

        def compiled():
            f = jax.jit(lambda a, t: evaluate_prepared(a, t, obs, model=model, camera=cam))
            t0 = time.perf_counter()
            c = f.lower(A[:1], T[:1]).compile()
            info[name] = (c.as_text().count(" fusion("), time.perf_counter() - t0)
            return lambda: None
        trace(compiled)

        def trips(n):
            def build():
                run = jax.jit(lambda A, T: jax.lax.fori_loop(0, n, lambda i, acc: acc + sum(
                    jnp.sum(x) for x in evaluate_prepared(A[:1] + 1e-4 * acc, T[:1], obs, model=model, camera=cam)),
                    0.0))
                return lambda: run(A, T).block_until_ready()
            return build
        lat[name] = (trace(trips(20)), trace(trips(220)))

        def batch():
            f = jax.jit(lambda A, T: evaluate_prepared(A, T, obs, model=model, camera=cam))
            costs[name] = f(A, T)
            return lambda: jax.block_until_ready(f(A, T))
        thr[name] = trace(batch)

    def rate(fn):
        t0 = time.perf_counter()
        fn()
        return args.poses / (time.perf_counter() - t0)

    lat_ms = _alternate(lat, args.rounds, _slope)
    rates = _alternate(thr, args.rounds, rate)
    first, second = list(variants)[:2]
    diff = max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(costs[first], costs[second]))
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; 160x120, default mesh, {structure}; "
          f"{args.rounds} rounds, alternating; medians (ranges)\n")
    print(f"  {'':<16} {'kernels':>8} {'compile, s':>11} {'one pose a trip, ms':>26} "
          f"{f'{args.poses} poses, evals/s':>26}")
    for name in variants:
        v, r = lat_ms[name], rates[name]
        print(f"  {name:<16} {info[name][0]:>8d} {info[name][1]:>11.1f} "
              f"{statistics.median(v):>10.3f} ({min(v):.3f}-{max(v):.3f}) {statistics.median(r):>12.0f} "
              f"({min(r):.0f}-{max(r):.0f})")
    ratio = statistics.median(np.array(lat_ms[first]) / np.array(lat_ms[second]))
    rate_ratio = statistics.median(np.array(rates[first]) / np.array(rates[second]))
    print(f"\n  {first} / {second} (medians of the paired ratios): latency {ratio:.2f}, rate {rate_ratio:.2f}")
    print(f"  largest difference of the {args.poses} poses' F and D_C: {diff:.2e}")
    return dict(kernels={k: v[0] for k, v in info.items()}, compile_s={k: v[1] for k, v in info.items()},
                latency_ms=lat_ms, throughput=rates, max_cost_difference=diff)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--stages", action="store_true", help="the evaluator's time by stage (see the docstring)")
    ap.add_argument("--kernels", action="store_true", help="the per-piece loops against one reduction (docstring)")
    ap.add_argument("--split", action="store_true", help="the sleeves split by their plane against band triangles")
    ap.add_argument("--spans", action="store_true", help="half-plane spans against the exact rule (docstring)")
    args = ap.parse_args(argv)
    if args.split:
        return split(args)
    if args.spans:
        return spans(args)
    if args.stages:
        return stages(args)
    if args.kernels:
        return kernels(args)
    model, cam = jm.default_model(), jm.Camera.default()
    rng = np.random.default_rng(0)
    a, t = R.random_gesture_poses(rng, 1)
    obs = prepare_observation(jm.observation_from_class_map(R.render_labels_reference(a[0], t[0], model=model, camera=cam)))
    A, T = (jnp.asarray(x, jnp.float32) for x in R.random_gesture_poses(rng, args.poses))
    rc = RenderConfig()

    def one_pose(a, t):
        F, D = _one(a[0], t[0], None, obs, model=model, camera=cam, config=rc)
        return F[None], D[None]

    def vmap_map(a, t):
        f = jax.vmap(lambda x, y: _one(x, y, None, obs, model=model, camera=cam, config=rc))
        F, D = jax.lax.map(lambda x: f(*x), (a[None], t[None]))
        return F.reshape(-1), D.reshape(-1)

    def trips(evaluate, n):
        def build():
            run = jax.jit(lambda A, T: jax.lax.fori_loop(
                0, n, lambda i, acc: acc + sum(jnp.sum(x) for x in evaluate(A[:1] + 1e-4 * acc, T[:1])), 0.0))
            return lambda: run(A, T).block_until_ready()
        return build

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; 160x120, default mesh; {args.rounds} rounds, alternating")
    latency = {}
    for span_name in ("as shipped", "spans materialized"):
        for batch_name, ev in (("vmap+map", vmap_map), ("one pose", one_pose)):
            latency[f"{batch_name}, {span_name}"] = (_traced(SPANS[span_name], trips(ev, 20)),
                                                    _traced(SPANS[span_name], trips(ev, 220)))
    lat = _alternate(latency, args.rounds, _slope)
    print("\none pose per trip (ms per evaluation)")
    for k, v in lat.items():
        print(f"  {k:>36}: {statistics.median(v):.3f} (range {min(v):.3f}-{max(v):.3f})")

    def batch():
        f = jax.jit(lambda A, T: evaluate_prepared(A, T, obs, model=model, camera=cam, config=rc))
        return lambda: jax.block_until_ready(f(A, T))

    def rate(fn):
        t0 = time.perf_counter()
        fn()
        return args.poses / (time.perf_counter() - t0)

    thr = _alternate({k: _traced(fn, batch) for k, fn in SPANS.items()}, args.rounds, rate)
    print(f"\n{args.poses} poses (evaluations per second)")
    for k, v in thr.items():
        print(f"  {k:>36}: {statistics.median(v):.0f} (range {min(v):.0f}-{max(v):.0f})")
    return dict(latency_ms=lat, throughput=thr)


if __name__ == "__main__":
    main()
