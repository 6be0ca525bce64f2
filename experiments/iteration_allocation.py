"""Iteration allocation experiment (thesis 3.6): sweep region and edge iteration counts
on the four GRETA-style sequences, fit the quadratic error surface (3.19) and derive the
optimal allocation curve (3.24).

Every (sequence, grid point) is an independent single-hypothesis tracker and a job of
:mod:`jaxmocap.studies` (``--workers``, default one per core; ``--ray ADDRESS``): the
budgets are arguments of one compiled step, so each worker compiles once, and each job
is stored as it finishes (``OUT/runs/SEQUENCE/R<x>_E<y>.json``; a rerun skips finished
ones).  rho_R and rho_E are measured first, alone, in this process
(``OUT/runs/rho.json``).  Writes under ``--out`` (default
``results/allocation``): ``grid.json`` (per sequence and grid point: mean F, D_C,
mistracked frames, 2-D/3-D elbow and wrist errors), ``timing.json`` (rho_R, rho_E),
``allocation.json`` (the fitted curve, also copied to ``jaxmocap/data/`` with
``--install``), ``surfaces.png`` and ``curve.png``.

    python experiments/iteration_allocation.py                # full: 165 frames
    python experiments/iteration_allocation.py --frames 40    # quicker
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxmocap as jm
from jaxmocap.allocation import AllocationCurve, fit_quadratic, quadratic
from jaxmocap.evaluate import joint_errors
from jaxmocap.register import RegistrationConfig, pack
from jaxmocap.render import RenderConfig


def observations_for(seq, frontend_kind: str):
    if frontend_kind == "ideal":
        return [jm.observation.observation_from_class_map(c) for c in seq.class_maps]
    from jaxmocap.frontend import Frontend

    fe = Frontend()
    fe.learn(seq.background, seq.frames[0])
    return [fe.observe(f) for f in seq.frames]


def make_batch_step(model, camera, cfg, rc):
    """One frame of every grid point's tracker: ``register_frame`` (the tracker's own
    step: arm proposals, region simplex, edge simplex from its final simplex) vmapped
    over the previous poses and the per-tracker iteration budgets."""
    from jaxmocap.costs import prepare_observation
    from jaxmocap.register import register_frame

    @jax.jit
    def step(q_prev, obs, xb, yb):
        obs = prepare_observation(obs)

        def one(q, x, y):
            r = register_frame(q[:20], q[20:], obs, model=model, camera=camera, shape=jm.default_shape(), cfg=cfg,
                               render_config=rc, region_budget=x, edge_budget=y)
            return pack(r.angles, r.translation), r.region_residual, r.edge_residual

        return jax.vmap(one)(q_prev, xb, yb)

    return step


def measure_rho(model, camera, obs, q0, rc, lo=30, hi=150, repeats=7):
    """Time of one region and one edge iteration (ms) for one tracker: the slope of the
    frame time between ``lo`` and ``hi`` iterations of that step (no early stop), so
    that the per-frame constants (proposals, initial simplices, the final scoring)
    cancel.  One compiled step serves all four budgets; medians of ``repeats``."""
    cfg = RegistrationConfig(region_iters=hi, edge_iters=hi, rtol=0.0)
    f = make_batch_step(model, camera, cfg, rc)
    q = q0[None]

    def frame_ms(x, y):
        xb, yb = jnp.array([x]), jnp.array([y])
        jax.block_until_ready(f(q, obs, xb, yb))  # compiled / warm
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(f(q, obs, xb, yb))
            ts.append(time.perf_counter() - t)
        return float(np.median(ts)) * 1e3

    rho_r = (frame_ms(hi, 0) - frame_ms(lo, 0)) / (hi - lo)
    rho_e = (frame_ms(1, hi) - frame_ms(1, lo)) / (hi - lo)
    return rho_r, rho_e


_STEPS = {}
#: the joints (T, 9, 3) mm of packed poses (T, 23): compiled once per process, not per job
_joints_of = jax.jit(jax.vmap(lambda q: jm.joints_cam_mm(q[:20], q[20:])))


def _step_for(camera, cfg):
    """One compiled step per (camera, config) in this process: the study's jobs share it."""
    key = (camera.cache_key(), cfg)
    if key not in _STEPS:
        _STEPS[key] = make_batch_step(jm.default_model(), camera, cfg, RenderConfig())
    return _STEPS[key]


def grid_point_job(gesture: str, region_iters: int, edge_iters: int, max_region: int, max_edge: int, frames: int,
                   frontend: str) -> dict:
    """A study job: one grid point's tracker on one sequence (a batch of one of the step
    that takes per-tracker budgets, so every grid point runs the same compiled program)."""
    from jaxmocap.synth import make_sequence

    seq = make_sequence(gesture, seed=0, n_frames=frames)
    obs = observations_for(seq, frontend)
    step = _step_for(seq.camera, RegistrationConfig(region_iters=max_region, edge_iters=max_edge))
    q = pack(jnp.asarray(seq.angles[0], jnp.float32), jnp.asarray(seq.translation[0], jnp.float32))[None]
    xb, yb = jnp.array([region_iters]), jnp.array([edge_iters])
    Q, F, D = [], [], []
    for i in range(seq.n_frames):
        q, f, d = step(q, obs[i], xb, yb)
        Q.append(np.asarray(q[0])); F.append(float(f[0])); D.append(float(d[0]))
    Q, F, D = np.stack(Q), np.array(F), np.array(D)
    joints = np.asarray(_joints_of(jnp.asarray(Q)))
    e = joint_errors(joints, seq.joints, seq.camera, true_names=seq.joint_names, region_residual=F, edge_residual=D)
    return dict(region_iters=region_iters, edge_iters=edge_iters, mean_F=float(F.mean()), mean_D=float(D.mean()),
                mistracked=e.mistracked_frames, lost=e.lost_frames, err_2d_px=e.mean_2d_px, err_3d_mm=e.mean_3d_mm)


def rho_job(gesture: str, frontend: str) -> dict:
    """A study job: rho_R and rho_E (ms per iteration) on the sequence's first frame."""
    from jaxmocap.synth import make_sequence

    seq = make_sequence(gesture, seed=0, n_frames=1)
    obs = observations_for(seq, frontend)
    q0 = pack(jnp.asarray(seq.angles[0], jnp.float32), jnp.asarray(seq.translation[0], jnp.float32))
    rho = measure_rho(jm.default_model(), seq.camera, obs[0], q0, RenderConfig())
    return dict(rho_region_ms=rho[0], rho_edge_ms=rho[1], gesture=gesture, frontend=frontend)


def sweep(args):
    """Track every sequence with every grid point's budgets; returns (results, grid, xs, ys, rho)."""
    from jaxmocap import studies

    xs = [int(v) for v in args.region.split(",")]
    ys = [int(v) for v in args.edge.split(",")]
    grid = [(x, y) for x in xs for y in ys if x + y > 0]
    gestures = args.gestures.split(",")
    cfg = RegistrationConfig(region_iters=max(xs), edge_iters=max(ys))
    here = (str(Path(__file__).resolve().parent),)
    rho_rec = studies.run_from_args([studies.Job("rho", "iteration_allocation:rho_job",
                                                 dict(gesture=gestures[0], frontend=args.frontend), path=here)],
                                    args.out, argparse.Namespace(**{**vars(args), "workers": 0, "ray": None}))
    if not rho_rec:
        raise SystemExit(f"measuring rho failed: see {Path(args.out) / 'runs' / 'rho.json'}")
    rho = (rho_rec[0]["result"]["rho_region_ms"], rho_rec[0]["result"]["rho_edge_ms"])
    print(f"rho_R = {rho[0]:.3f} ms per region iteration, rho_E = {rho[1]:.3f} ms per edge iteration")
    jobs = [studies.Job(f"{g}/R{x}_E{y}", "iteration_allocation:grid_point_job",
                        dict(gesture=g, region_iters=x, edge_iters=y, max_region=max(xs), max_edge=max(ys),
                             frames=args.frames, frontend=args.frontend), path=here)
            for g in gestures for x, y in grid]
    t = time.perf_counter()
    recs = studies.run_from_args(jobs, args.out, args)
    print(f"{len(recs)} of {len(jobs)} grid-point runs stored; this run took {time.perf_counter() - t:.0f} s")
    if len(recs) < len(jobs):
        raise SystemExit("some grid points failed (their errors are stored); rerun to complete the sweep")
    results = {"grid": grid, "config": dataclasses.asdict(cfg), "frames": args.frames, "frontend": args.frontend,
               "sequences": {g: [r["result"] for r in recs if r["name"].startswith(f"{g}/")] for g in gestures},
               "job_seconds": float(sum(r["seconds"] for r in recs))}
    return results, grid, xs, ys, rho


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=165)
    ap.add_argument("--region", default="0,25,50,100,200", help="region iteration counts")
    ap.add_argument("--edge", default="0,25,50,100,200", help="edge iteration counts")
    ap.add_argument("--gestures", default=",".join(("raising_arms", "joy", "exclaiming", "asking")))
    ap.add_argument("--frontend", choices=("frontend", "ideal"), default="frontend",
                    help="observations from the image front end or ideal ones from the true class maps")
    ap.add_argument("--out", default="results/allocation")
    ap.add_argument("--install", action="store_true", help="also write jaxmocap/data/allocation.json")
    ap.add_argument("--from-grid", metavar="GRID_JSON",
                    help="skip the sweep: refit and replot a saved grid.json, re-measuring rho_R and rho_E "
                         "(e.g. on a quiet machine; the per-iteration times are the noisy part)")
    ap.add_argument("--rho", metavar="R,E", help="with --from-grid: use these rho_R, rho_E (ms) instead of measuring")
    from jaxmocap import studies

    studies.add_arguments(ap)
    args = ap.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_grid:
        results = json.loads(Path(args.from_grid).read_text())
        grid = [tuple(g) for g in results["grid"]]
        xs = sorted({g[0] for g in grid})
        ys = sorted({g[1] for g in grid})
        if args.rho:
            rho = tuple(float(v) for v in args.rho.split(","))
        else:  # one frame of the first sequence to time the step on
            r = rho_job(next(iter(results["sequences"])), results.get("frontend", "frontend"))
            rho = (r["rho_region_ms"], r["rho_edge_ms"])
        print(f"rho_R = {rho[0]:.3f} ms per region iteration, rho_E = {rho[1]:.3f} ms per edge iteration "
              f"({'given' if args.rho else 're-measured'}; the sweep had {results.get('rho_region_ms', float('nan')):.3f} and "
              f"{results.get('rho_edge_ms', float('nan')):.3f})")
        args.frames = results["frames"]
        args.frontend = results.get("frontend", "frontend")
    else:
        results, grid, xs, ys, rho = sweep(args)
    results["rho_region_ms"], results["rho_edge_ms"] = rho
    (out / "grid.json").write_text(json.dumps(results, indent=2))

    # Fit z = mean 2-D error over sequences (3.19) and the allocation curve (3.24).
    gx = np.array([g[0] for g in grid], float)
    gy = np.array([g[1] for g in grid], float)
    z = np.mean([[r["err_2d_px"] for r in rows] for rows in results["sequences"].values()], axis=0)
    coef = fit_quadratic(gx, gy, z)
    curve = AllocationCurve(tuple(float(c) for c in coef), float(rho[0]), float(rho[1]),
                            meta=dict(frames=args.frames, grid=grid, frontend=args.frontend,
                                      sequences=list(results["sequences"]), fitted="mean 2-D elbow/wrist error (px)"))
    curve.save(out / "allocation.json")
    if args.install:
        curve.save(Path(jm.__file__).parent / "data" / "allocation.json")

    print("\nper sequence: region, edge -> 3-D mm, 2-D px, mistracked, mean F, mean D_C")
    for gesture, rows in results["sequences"].items():
        print(f"  {gesture}")
        for r in rows:
            print(f"    {r['region_iters']:4d} {r['edge_iters']:4d} -> {r['err_3d_mm']:6.1f} mm {r['err_2d_px']:5.2f} px "
                  f"{r['mistracked']:4d} {r['mean_F']:.3f} {r['mean_D']:.2f}")
    print(f"\nfit z(x, y) = {' + '.join(f'{c:.4g}' for c in coef)} (A, B, C, D, F, G)")
    budgets = np.linspace(5, (max(xs) * rho[0] + max(ys) * rho[1]), 12)
    for b, (x, y) in zip(budgets, curve.curve(budgets)):
        print(f"  budget {b:7.1f} ms -> region {x:6.1f}, edge {y:6.1f} iterations")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 8))
    keys = [("err_3d_mm", "3-D error (mm)"), ("err_2d_px", "2-D error (px)"), ("mistracked", "mistracked frames"),
            ("mean_F", "mean F")]
    for k, (key, label) in enumerate(keys):
        ax = fig.add_subplot(2, 2, k + 1, projection="3d")
        for gesture, rows in results["sequences"].items():
            ax.scatter(gx, gy, [r[key] for r in rows], label=gesture, s=12)
        ax.set_xlabel("region iterations"); ax.set_ylabel("edge iterations"); ax.set_title(label)
    fig.axes[0].legend(fontsize=7)
    fig.tight_layout(); fig.savefig(out / "surfaces.png", dpi=90); plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 5))
    X, Y = np.meshgrid(np.linspace(0, max(xs), 60), np.linspace(0, max(ys), 60))
    cs = ax.contourf(X, Y, quadratic(coef, X, Y), levels=20, cmap="viridis")
    fig.colorbar(cs, label="fitted mean 2-D error (px)")
    c = curve.curve(np.linspace(1, max(xs) * rho[0] + max(ys) * rho[1], 80))
    # markers, not a line: the optimum can jump between the ends of the budget line
    ax.plot(c[:, 0], c[:, 1], "r.", ms=6, label="optimal allocation (3.24)")
    ax.scatter(gx, gy, c="w", s=10, edgecolors="k")
    ax.set_xlim(0, max(xs)); ax.set_ylim(0, max(ys))
    ax.set_xlabel("region iterations x"); ax.set_ylabel("edge iterations y"); ax.legend()
    fig.tight_layout(); fig.savefig(out / "curve.png", dpi=90); plt.close(fig)
    print(f"wrote {out}/grid.json, allocation.json, surfaces.png, curve.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
