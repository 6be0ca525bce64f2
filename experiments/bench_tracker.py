"""Frames per second of each tracker on 320x240 frames at the 160x120 working size, front
end included, beside the machine's yardstick (the hull loop's evaluations per second,
:func:`jaxmocap.render.reference.costs_hull_batch`) and the simplex's per-iteration
latency, measured in one run.

    python experiments/bench_tracker.py                      # GRETA-style joy, 60 frames, both trackers
    python experiments/bench_tracker.py --sequence clip.npz  # any sequence file (a development-set clip)
    python experiments/bench_tracker.py --no-latency --trackers registration,reg1,noprop \
        --variant reg1=registration:registration.region_iters=1,registration.edge_iters=1 \
        --variant noprop=registration:registration.arm_proposals=0   # where a frame goes

Each tracker runs as a live user's would: a :class:`jaxmocap.Session` fed one frame at
a time (``push``: the front end's segmentation, edges and distance map, then the
tracker's step), started from the sequence's true first pose when it has one (so the
calibration, a one-off, is not timed; without a true pose the first frame is calibrated
and left out of the rates).  The trackers take turns frame by frame and the hull loop
(40 poses) is timed after every round, so the rates and their yardstick come from the
same minutes: this machine's speed drifts by up to 2x over tens of minutes.  A
tracker's rate is the median over the frames after the first two (the first compiles)
of the wall time of ``push``; p90 beside it.  The simplex's latency is the slope of the
registration's frame time between 30 and 150 region (and edge) iterations without early
stop (``iteration_allocation.measure_rho``), so the per-frame constants cancel, with the
hull loop timed just before and after it.  Writes ``results/bench_tracker.json``.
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
from accuracy import add_variants, tracker_configs  # noqa: E402  (the trackers as the accuracy benchmark runs them)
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


class HullYardstick:
    """The hull loop at 160x120 on a fixed set of poses (the machine's yardstick): each
    call times one pass and returns its evaluations per second."""

    def __init__(self, n_poses: int = 40):
        rng = np.random.default_rng(0)
        self.model, self.camera = jm.default_model(), jm.Camera.default()
        a, t = R.random_gesture_poses(rng, 1)
        self.obs = R.observation_np(jm.observation_from_class_map(
            R.render_labels_reference(a[0], t[0], model=self.model, camera=self.camera)))
        self.a, self.t = R.random_gesture_poses(rng, n_poses)

    def __call__(self) -> float:
        t0 = time.perf_counter()
        R.costs_hull_batch(self.a, self.t, self.obs, model=self.model, camera=self.camera)
        return len(self.a) / (time.perf_counter() - t0)


def time_trackers(seq, n: int, configs: dict, yardstick: HullYardstick) -> tuple[dict, list]:
    """Wall seconds of each tracker's ``Session.push`` over the first ``n`` frames, the
    trackers taking turns frame by frame and the hull yardstick timed after every round,
    so that every figure comes from the same minutes of a machine whose speed drifts
    (by up to 2x over tens of minutes on the 2-core development machine).  Returns
    ({tracker: rates and errors}, yardstick rates, one per round)."""
    initial = None if seq.angles is None else (seq.angles[0], seq.translation[0])
    sessions = {k: jm.Session(camera=seq.camera, background=seq.background, config=c, initial_pose=initial)
                for k, c in configs.items()}
    seconds = {k: [] for k in sessions}
    hull = []
    for frame in seq.frames[:n]:
        for k, session in sessions.items():
            t0 = time.perf_counter()
            session.push(frame)
            seconds[k].append(time.perf_counter() - t0)
        hull.append(yardstick())
    skip = 2 if initial is not None else 3  # the first frames compile (and calibrate)
    if n <= skip:
        raise SystemExit(f"--frames {n}: too few frames to time (at least {skip + 1} are needed)")
    out = {}
    for k, session in sessions.items():
        ms = 1e3 * np.asarray(seconds[k][skip:])
        tr = session.track()
        r = dict(frames_timed=len(ms), median_ms=float(np.median(ms)), p90_ms=float(np.percentile(ms, 90)),
                 fps=1e3 / float(np.median(ms)), first_frame_s=seconds[k][0])
        if seq.joints is not None:  # how well it tracked while timed (root-relative elbows and wrists)
            from jaxmocap.evaluate import motion_errors

            truth = np.asarray(seq.joints)[np.asarray(tr.frame_index)]
            names = tuple(seq.joint_names) if seq.joint_names is not None else jm.JOINT_NAMES
            r["root_relative_mm"] = motion_errors(tr.joints, truth, true_names=names,
                                                  camera=seq.camera).summary_dict()["root_relative_mm"]
        out[k] = r
    return out, hull[skip:]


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
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=BASE:path=value,...",
                    help="a tracker made from another by config fields (as accuracy.py's), e.g. "
                         "reg1=registration:registration.region_iters=1,registration.edge_iters=1; "
                         "add NAME to --trackers")
    ap.add_argument("--no-latency", dest="latency", action="store_false", help="skip the simplex latency")
    ap.add_argument("--out", default="results/bench_tracker.json")
    args = ap.parse_args(argv)
    configs = add_variants(tracker_configs(args.particles), args.variant)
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
    yardstick = HullYardstick()
    if args.latency:
        before = statistics.median(yardstick() for _ in range(3))
        lat = simplex_latency(seq)
        after = statistics.median(yardstick() for _ in range(3))
        result["simplex_latency_ms"] = dict(lat, hull_eval_per_s_before=before, hull_eval_per_s_after=after)
        print(f"simplex: {lat['region_ms']:.3f} ms per region iteration, {lat['edge_ms']:.3f} ms per edge "
              f"iteration (slope 30 -> 150 iterations, median of 7); the hull loop "
              f"{before:.0f} eval/s before, {after:.0f} after")
    rates, hull = time_trackers(seq, n, {t: configs[t] for t in wanted}, yardstick)
    result["trackers"] = rates
    result["hull_loop_eval_per_s"] = statistics.median(hull)
    result["hull_loop_eval_per_s_range"] = [min(hull), max(hull)]
    print(f"\nthe trackers taking turns frame by frame, the hull loop timed after every round: "
          f"{result['hull_loop_eval_per_s']:.0f} eval/s median ({min(hull):.0f}-{max(hull):.0f})")
    print(f"{'tracker':>14} {'fps':>6} {'ms/frame':>9} {'p90 ms':>7} {'first frame s':>14} {'root-rel. mm':>12}")
    for t in wanted:
        r = rates[t]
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
