"""Evaluations per second of F and D_C: the batched JAX rasterizer against a per-pose
OpenCV loop written as an OpenCV user would write it, measured side by side in one run.

    python experiments/bench_render.py                   # the full run (about 10 minutes on 2 cores)
    python experiments/bench_render.py --quick           # 160x120, 1,000 poses only

What it measures (medians of ``--repeats`` timed runs after a warm-up call that compiles;
the JAX path and the hull loop are timed in alternation and their ratio is the median of
the paired ratios, its range printed beside it):

1. 160x120, the default mesh: evaluations per second of the JAX path
   (:func:`jaxmocap.costs.evaluate_poses`, F and D_C together) and of the baseline, the
   hull loop (:func:`jaxmocap.render.reference.costs_hull_batch`: NumPy posing, one
   ``cv2.convexHull`` + ``cv2.fillConvexPoly`` per convex piece far to near, the hull
   outlines as occluding edges, the same F and D_C counting), for batches of 100, 1,000
   and 10,000 poses, and their ratio.  The per-triangle reference
   (:func:`jaxmocap.render.reference.costs_reference_batch`, exact, the tests' ground
   truth) is timed beside them for the record.  The loops' rates do not depend on the
   batch size; they are timed on ``--ref-poses`` poses of each batch.
2. Agreement on the timed poses: the share of poses whose F and D_C are within 1% of the
   exact reference (JAX) and within 2% (the hull loop), and the label-map pixel
   agreement of a sample.
3. Peak memory for 10,000 poses: XLA's temporary buffers of the compiled evaluator
   (``memory_analysis``) and the growth of the process's peak resident set.
4. Scaling: 320x240 and 640x480 (1,000 poses), and the triangle count (triangles per
   segment 32 ... 256) at 160x120.

Poses: random in a sub-box of Table 2-1 around upper-body gestures, the subject 1.3 to
1.5 m away, scored against the reference rendering of another such pose (an
observation as the tracker sees it: three classes and its edge distance map).  Writes
``results/bench_render.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxmocap as jm
from jaxmocap import costs
from jaxmocap.mesh import BodyModel, MeshConfig
from jaxmocap.observation import observation_from_class_map
from jaxmocap.render import RenderConfig
from jaxmocap.render import reference as R


def sample_poses(rng, n):
    a, t = R.random_gesture_poses(rng, n)
    return a.astype(np.float32), t.astype(np.float32)


def observation_for(model, camera, rng):
    a, t = sample_poses(rng, 1)
    return observation_from_class_map(R.render_labels_reference(a[0], t[0], model=model, camera=camera))


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def jax_runner(model, camera, obs, a, t, config):
    """A timed call of the JAX path on (a, t) after a compiling first call: (run, compile
    seconds, F, D)."""
    prepared = costs.prepare_observation(obs)
    run = lambda: jax.block_until_ready(costs.evaluate_poses(a, t, prepared, model=model, camera=camera, config=config))  # noqa: E731
    t0 = time.perf_counter()
    F, D = run()  # compiles
    compile_s = time.perf_counter() - t0
    return run, compile_s, np.asarray(F), np.asarray(D)


def seconds_of(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def time_side_by_side(model, camera, obs, a, t, m, repeats, config):
    """The JAX path on all of (a, t) and the hull loop on the first ``m`` poses, timed in
    alternation ``repeats`` times, so that a drift of the machine's speed (10-40% between
    minutes on the 2-core development machine) reaches both sides of each ratio alike.
    Returns (JAX eval/s, hull eval/s, median ratio, (min, max) ratio, compile s, F, D,
    hull F, hull D); the rates are the medians of the repeats, the ratio the median of the
    paired ratios."""
    run, compile_s, F, D = jax_runner(model, camera, obs, a, t, config)
    obs_np = R.observation_np(obs)
    hull_out = []
    hull = lambda: hull_out.append(R.costs_hull_batch(a[:m], t[:m], obs_np, model=model, camera=camera))  # noqa: E731
    jax_rates, hull_rates = [], []
    for _ in range(repeats):
        jax_rates.append(len(a) / seconds_of(run))
        hull_rates.append(m / seconds_of(hull))
    ratios = [j / h for j, h in zip(jax_rates, hull_rates)]
    Fh, Dh = (np.asarray(x) for x in hull_out[-1])
    return (statistics.median(jax_rates), statistics.median(hull_rates), statistics.median(ratios),
            (min(ratios), max(ratios)), compile_s, F, D, Fh, Dh)


def time_loop(batch_fn, model, camera, obs, a, t, repeats):
    """Evaluations per second of a per-pose loop (``costs_hull_batch`` or ``costs_reference_batch``)."""
    obs_np = R.observation_np(obs)
    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = batch_fn(a, t, obs_np, model=model, camera=camera)
        ts.append(time.perf_counter() - t0)
    F, D = (np.asarray(x) for x in out)
    return len(a) / statistics.median(ts), F, D


def agreement(F, D, Fr, Dr, tol=0.01):
    def within(x, r):
        return np.abs(x - r) <= tol * np.maximum(np.abs(r), 1e-9)

    return dict(F_within=float(np.mean(within(F, Fr))), D_within=float(np.mean(within(D, Dr))),
                F_mean_rel_err=float(np.mean(np.abs(F - Fr) / np.maximum(Fr, 1e-9))),
                D_mean_rel_err=float(np.mean(np.abs(D - Dr) / np.maximum(Dr, 1e-9))),
                F_median_rel_err=float(np.median(np.abs(F - Fr) / np.maximum(Fr, 1e-9))),
                D_median_rel_err=float(np.median(np.abs(D - Dr) / np.maximum(Dr, 1e-9))))


def loops_beside(model, camera, obs, a, t, m, repeats, config):
    """JAX and the hull loop timed side by side (:func:`time_side_by_side`), the exact
    reference's rate on the first ``m`` poses, the ratios and the agreements (JAX within
    1% of the exact reference, the hull loop within 2%)."""
    jax_rate, hull_rate, ratio, ratio_range, compile_s, F, D, Fh, Dh = time_side_by_side(
        model, camera, obs, a, t, m, repeats, config)
    ref_rate, Fr, Dr = time_loop(R.costs_reference_batch, model, camera, obs, a[:m], t[:m], 1)
    return dict(jax_eval_per_s=jax_rate, hull_eval_per_s=hull_rate, reference_eval_per_s=ref_rate,
                ratio_to_hull=ratio, ratio_to_hull_range=list(ratio_range), ratio_to_reference=jax_rate / ref_rate,
                timed_on=m, repeats=repeats, compile_s=compile_s,
                jax=agreement(F[:m], D[:m], Fr, Dr, 0.01), hull=agreement(Fh, Dh, Fr, Dr, 0.02))


def label_agreement(model, camera, a, t, n):
    lab = jax.jit(lambda a, t: jm.render.render_labels(a, t, model=model, camera=camera))
    agree = [float((np.asarray(lab(a[i], t[i])) == R.render_labels_reference(a[i], t[i], model=model, camera=camera)).mean())
             for i in range(n)]
    return dict(min=min(agree), median=statistics.median(agree))


def memory_10k(model, camera, obs, config):
    prepared = costs.prepare_observation(obs)
    a = jnp.zeros((10_000, 20), jnp.float32)
    t = jnp.broadcast_to(jnp.asarray([0.0, 170.0, 1400.0], jnp.float32), (10_000, 3))
    fn = jax.jit(lambda a, t, p: costs.evaluate_prepared(a, t, p, model=model, camera=camera, config=config))
    m = fn.lower(a, t, prepared).compile().memory_analysis()
    if m is None:
        return None
    return dict(temp_mb=m.temp_size_in_bytes / 2**20, argument_mb=m.argument_size_in_bytes / 2**20,
                output_mb=m.output_size_in_bytes / 2**20)


def side_by_side(model, camera, rng, args, config, n=1000):
    """JAX and loop rates and agreement for ``n`` poses of ``model`` seen by ``camera``."""
    o = observation_for(model, camera, rng)
    a, t = sample_poses(rng, n)
    return loops_beside(model, camera, o, a, t, min(n, args.ref_poses), args.repeats, config)


HEADER = (f"{'JAX eval/s':>11} {'hull eval/s':>12} {'ratio':>6} {'(range)':>11} {'per-tri eval/s':>15} "
          f"{'JAX F/D in 1%':>14} {'hull F/D in 2%':>15}")


def row_text(r) -> str:
    lo, hi = r["ratio_to_hull_range"]
    return (f"{r['jax_eval_per_s']:>11.0f} {r['hull_eval_per_s']:>12.0f} {r['ratio_to_hull']:>6.1f} "
            f"{f'{lo:.1f}-{hi:.1f}':>11} "
            f"{r['reference_eval_per_s']:>15.0f} {r['jax']['F_within']:>7.3f}/{r['jax']['D_within']:.3f} "
            f"{r['hull']['F_within']:>8.3f}/{r['hull']['D_within']:.3f}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batches", default="100,1000,10000")
    p.add_argument("--sizes", default="320x240,640x480", help="extra image sizes (1,000 poses)")
    p.add_argument("--triangles", default="32,128,256", help="extra triangles-per-segment counts (160x120, 1,000 poses)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--ref-poses", type=int, default=1000, help="poses the reference loop is timed on, per batch")
    p.add_argument("--quick", action="store_true", help="160x120 and 1,000 poses only")
    p.add_argument("--chunk-size", type=int, default=None,
                   help="RenderConfig.chunk_size (default: the package's, 32; a GPU wants more)")
    p.add_argument("--out", default="results/bench_render.json")
    args = p.parse_args(argv)
    if args.quick:
        args.batches, args.sizes, args.triangles = "1000", "", ""

    rng = np.random.default_rng(0)
    model = jm.default_model()
    cam = jm.Camera.default()
    config = RenderConfig() if args.chunk_size is None else RenderConfig(chunk_size=args.chunk_size)
    obs = observation_for(model, cam, rng)
    n_tri = model.n_faces
    print(f"jax {jax.__version__} on {jax.devices()[0].platform} ({os.cpu_count()} cpus, {platform.processor() or platform.machine()}); "
          f"default mesh {n_tri} triangles, chunk_size {config.chunk_size}; medians of {args.repeats} runs")
    result = dict(machine=dict(cpus=os.cpu_count(), platform=jax.devices()[0].platform, jax=jax.__version__),
                  chunk_size=config.chunk_size, triangles=n_tri, batches=[], sizes=[], triangle_counts=[])

    print("\n160x120, default mesh (ratio: JAX over the hull loop, the OpenCV user's baseline)")
    print(f"{'poses':>7} {HEADER} {'compile s':>10}")
    for n in [int(x) for x in args.batches.split(",") if x]:
        a, t = sample_poses(rng, n)
        row = dict(poses=n, **loops_beside(model, cam, obs, a, t, min(n, args.ref_poses), args.repeats, config))
        result["batches"].append(row)
        print(f"{n:>7} {row_text(row)} {row['compile_s']:>10.1f}", flush=True)
    print("(JAX F/D in 1%: share of poses within 1% of the exact per-triangle reference; hull F/D in 2%: the "
          "hull loop's share within 2% of it)")
    a, t = sample_poses(rng, 20)
    result["label_agreement_160x120"] = label_agreement(model, cam, a, t, 20)
    print(f"label maps vs reference (20 poses): min {result['label_agreement_160x120']['min']:.4f}, "
          f"median {result['label_agreement_160x120']['median']:.4f} of pixels")

    rss0 = peak_rss_mb()
    mem = memory_10k(model, cam, obs, config)
    a, t = sample_poses(rng, 10_000)
    costs.evaluate_poses(a, t, obs, model=model, camera=cam, config=config)[0].block_until_ready()
    result["memory_10k"] = dict(xla=mem, peak_rss_growth_mb=peak_rss_mb() - rss0, peak_rss_mb=peak_rss_mb())
    if mem:
        print(f"10,000 poses: XLA temporaries {mem['temp_mb']:.1f} MiB (chunks of {config.chunk_size}), "
              f"peak RSS {peak_rss_mb():.0f} MiB (grew {result['memory_10k']['peak_rss_growth_mb']:.0f} MiB)")

    if args.sizes:
        print("\nimage size (1,000 poses, default mesh)")
        print(f"{'size':>8} {HEADER}")
    for size in [s for s in args.sizes.split(",") if s]:
        w, h = (int(x) for x in size.split("x"))
        row = side_by_side(model, cam.scaled(w, h), rng, args, config)
        result["sizes"].append(dict(size=size, **row))
        print(f"{size:>8} {row_text(row)}", flush=True)

    if args.triangles:
        print("\ntriangle count (160x120, 1,000 poses)")
        print(f"{'tri/seg':>8} {'triangles':>9} {HEADER}")
    for tps in [int(x) for x in args.triangles.split(",") if x]:
        mdl = BodyModel.build(config=MeshConfig(triangles_per_segment=tps))
        row = side_by_side(mdl, cam, rng, args, config)
        result["triangle_counts"].append(dict(triangles_per_segment=tps, triangles=mdl.n_faces, **row))
        print(f"{tps:>8} {mdl.n_faces:>9} {row_text(row)}", flush=True)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {out}")
    return result


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
