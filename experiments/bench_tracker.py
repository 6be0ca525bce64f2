"""Frames per second of each tracker on 320x240 frames at the 160x120 working size, front
end included, beside the machine's yardstick (the hull loop's evaluations per second,
:func:`jaxmocap.render.reference.costs_hull_batch`) and the simplex's per-iteration
latency, measured in one run.

    python experiments/bench_tracker.py                      # GRETA-style joy, 60 frames, both trackers
    python experiments/bench_tracker.py --sequence clip.npz  # any sequence file (a development-set clip)

Each tracker runs as a live user's would: a :class:`jaxmocap.Session` fed one frame at
a time (``push``: the front end's segmentation, edges and distance map, then the
tracker's step), started from the sequence's true first pose when it has one (so the
calibration, a one-off, is not timed; without a true pose the first frame is calibrated
and left out of the rates).  The rate is the median over the frames after the first two
(the first compiles) of the wall time of ``push``; p90 beside it.  The simplex's latency
is the slope of the registration's frame time between 30 and 150 region (and edge)
iterations without early stop (``iteration_allocation.measure_rho``), so the per-frame
constants cancel.  Writes ``results/bench_tracker.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxmocap as jm
from jaxmocap.render import reference as R

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import tracker_configs  # noqa: E402  (the trackers as the accuracy benchmark runs them)
from iteration_allocation import measure_rho  # noqa: E402


def load(args):
    if args.sequence:
        seq = jm.load_sequence(args.sequence)
        name = Path(args.sequence).stem
    else:
        from jaxmocap.synth import make_sequence

        seq = make_sequence("joy", seed=0, width=320, height=240)
        name = "joy (synthesized, 320x240)"
    n = min(args.frames, len(seq.frames))
    return seq, name, n


def hull_rate(n_poses: int = 300) -> float:
    """The hull loop's evaluations per second at 160x120 (the machine's yardstick)."""
    rng = np.random.default_rng(0)
    model, cam = jm.default_model(), jm.Camera.default()
    a, t = R.random_gesture_poses(rng, 1)
    obs = R.observation_np(jm.observation_from_class_map(R.render_labels_reference(a[0], t[0], model=model, camera=cam)))
    a, t = R.random_gesture_poses(rng, n_poses)
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        R.costs_hull_batch(a, t, obs, model=model, camera=cam)
        ts.append(time.perf_counter() - t0)
    return n_poses / statistics.median(ts)


def time_tracker(seq, n: int, config) -> dict:
    """Wall seconds of each ``Session.push`` over the first ``n`` frames."""
    initial = None if seq.angles is None else (seq.angles[0], seq.translation[0])
    session = jm.Session(camera=seq.camera, background=seq.background, config=config, initial_pose=initial)
    seconds = []
    for frame in seq.frames[:n]:
        t0 = time.perf_counter()
        session.push(frame)
        seconds.append(time.perf_counter() - t0)
    steady = seconds[2:] if initial is not None else seconds[3:]
    if not steady:
        raise SystemExit(f"--frames {n}: too few frames to time (at least 4 are needed)")
    ms = 1e3 * np.asarray(steady)
    tr = session.track()
    out = dict(frames_timed=len(steady), median_ms=float(np.median(ms)), p90_ms=float(np.percentile(ms, 90)),
               fps=1e3 / float(np.median(ms)), first_frame_s=seconds[0])
    if seq.joints is not None:  # how well it tracked while timed (root-relative elbows and wrists)
        from jaxmocap.evaluate import motion_errors

        truth = np.asarray(seq.joints)[np.asarray(tr.frame_index)]
        names = tuple(seq.joint_names) if seq.joint_names is not None else jm.JOINT_NAMES
        out["root_relative_mm"] = motion_errors(tr.joints, truth, true_names=names,
                                                camera=seq.camera).summary_dict()["root_relative_mm"]
    return out


def simplex_latency(seq) -> dict:
    """ms per region and per edge iteration of the default registration (slope, no early stop)."""
    import jax.numpy as jnp

    from jaxmocap.register import pack
    from jaxmocap.track import resize_to

    # the first frame's observation at the working size, as the session's front end makes it
    session = jm.Session(camera=seq.camera, background=seq.background, config=jm.TrackerConfig(progress=False),
                         initial_pose=None if seq.angles is None else (seq.angles[0], seq.translation[0]))
    for i, frame in enumerate(seq.frames):
        est = session.push(frame)
        if est is not None:
            break
    else:
        raise SystemExit("the sequence never starts (no face found)")
    cam = session.working_camera
    obs = session.frontend.observe(resize_to(seq.frames[i], cam))
    q0 = pack(jnp.asarray(est.angles, jnp.float32), jnp.asarray(est.translation, jnp.float32))
    rho_r, rho_e = measure_rho(jm.default_model(), cam, obs, q0, session.config.render)
    return dict(region_ms=rho_r, edge_ms=rho_e)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequence", default=None, help="a sequence file (.npz); default: GRETA-style joy at 320x240")
    ap.add_argument("--frames", type=int, default=60, help="frames tracked per tracker (default 60)")
    ap.add_argument("--trackers", default="registration,particle")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--no-latency", dest="latency", action="store_false", help="skip the simplex latency")
    ap.add_argument("--out", default="results/bench_tracker.json")
    args = ap.parse_args(argv)
    configs = tracker_configs(args.particles)
    wanted = [t for t in args.trackers.split(",") if t]
    for t in wanted:
        if t not in configs:
            raise SystemExit(f"--trackers: unknown tracker {t!r}; choose from {', '.join(configs)}")
    seq, name, n = load(args)
    h, w = seq.frames.shape[1:3]
    print(f"jax {jax.__version__} on {jax.devices()[0].platform} ({os.cpu_count()} cpus, "
          f"{platform.processor() or platform.machine()}); {name}: {n} frames at {w}x{h}, working size 160x120")
    result = dict(machine=dict(cpus=os.cpu_count(), platform=jax.devices()[0].platform, jax=jax.__version__),
                  sequence=name, frame_size=[int(w), int(h)], frames=n, trackers={})
    result["hull_loop_eval_per_s"] = hull_rate()
    print(f"yardstick: the hull loop at 160x120, {result['hull_loop_eval_per_s']:.0f} evaluations/s (median of 3)")
    if args.latency:
        lat = simplex_latency(seq)
        result["simplex_latency_ms"] = lat
        print(f"simplex: {lat['region_ms']:.3f} ms per region iteration, {lat['edge_ms']:.3f} ms per edge "
              f"iteration (slope 30 -> 150 iterations, median of 7)")
    print(f"\n{'tracker':>14} {'fps':>6} {'ms/frame':>9} {'p90 ms':>7} {'first frame s':>14} {'root-rel. mm':>12}")
    for t in wanted:
        r = time_tracker(seq, n, configs[t])
        result["trackers"][t] = r
        err = r.get("root_relative_mm")
        print(f"{t:>14} {r['fps']:>6.2f} {r['median_ms']:>9.1f} {r['p90_ms']:>7.1f} {r['first_frame_s']:>14.1f} "
              f"{'-' if err is None else f'{err:.1f}':>12}", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {out}")
    return result


if __name__ == "__main__":
    main()
    sys.exit(0)
