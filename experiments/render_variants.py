"""Variants of the hard evaluator timed against each other in one process, in alternation
(the real-time issue's leads; "Where a frame's time goes" in experiments/README.md).

    python experiments/render_variants.py            # both tables, about 2 minutes on 2 cores

Each variant is traced under its own setting and the variants take turns for
``--rounds`` rounds, so that the drift of the machine's speed (up to 2x over tens of
minutes on the 2-core development machine) reaches them alike; medians and ranges over
the rounds.  Latency: ms per evaluation of one pose inside a ``fori_loop`` (the slope
between 20 and 220 trips, as a simplex trip sees it).  Throughput: evaluations per second
of 1,000 poses (``evaluate_prepared`` under ``jit``).

Variants:

* ``vmap+map`` / ``one pose``: a batch of one rendered as the evaluator renders every
  batch (``vmap`` inside a one-trip ``lax.map``) or as a lone pose (neither);
* ``spans materialized``: the (edge, row) spans computed once into a buffer
  (:func:`jaxmocap.render.fusion.materialize`) before the per-piece folds, instead of
  fused into each fold;
* ``no x-major run test`` (a bound, wrong pixels): the test that an x-major edge's
  run on a row is not empty dropped, to bound what its dependence of the low bound on
  the high one (and back) costs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxmocap as jm
from jaxmocap.costs import _one, evaluate_prepared, prepare_observation
from jaxmocap.render import RenderConfig, raster, shade
from jaxmocap.render import reference as R
from jaxmocap.render.fusion import materialize

_EDGE_ROWS = raster.edge_rows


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


def _traced(rows_fn, build):
    """``build()``'s function, traced (and compiled) with ``rows_fn`` as the span kernel."""
    shade.raster.edge_rows = rows_fn
    try:
        fn = build()
        fn()
        return fn
    finally:
        shade.raster.edge_rows = _EDGE_ROWS


def _alternate(fns: dict, rounds: int, measure) -> dict:
    out = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            out[k].append(measure(fn))
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--poses", type=int, default=1000)
    args = ap.parse_args(argv)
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

    def slope(pair):
        short, long = pair
        t0 = time.perf_counter()
        short()
        t1 = time.perf_counter()
        long()
        t2 = time.perf_counter()
        return ((t2 - t1) - (t1 - t0)) / 200 * 1e3

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; 160x120, default mesh; {args.rounds} rounds, alternating")
    latency = {}
    for span_name in ("as shipped", "spans materialized"):
        for batch_name, ev in (("vmap+map", vmap_map), ("one pose", one_pose)):
            latency[f"{batch_name}, {span_name}"] = (_traced(SPANS[span_name], trips(ev, 20)),
                                                    _traced(SPANS[span_name], trips(ev, 220)))
    lat = _alternate(latency, args.rounds, slope)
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
