"""Make the shipped depth lifter (:mod:`jaxmocap.lifting`): the training frames of the
arms' depth given their image, from real human motion.

    python experiments/fit_lifter.py --mirror DIR [--devset data/devset] [--out jaxmocap/data/depth_lifter.npz]
                                     [--seed 0] [--fps 5] [--takes-per-group 10]

``DIR`` is a clone (or a git directory) of BandaiNamcoResearchInc/Bandai-Namco-Research-
Motiondataset; only its allowed contents are listed and read (:mod:`motion_data`; the
reserved ones never are). The takes are drawn as ``experiments/fit_prior.py`` draws them:
every take the development set uses left out, at most ``--takes-per-group`` per
(dataset, content, style), with ``--seed``.

Each take is subsampled to ``--fps`` (5: neighbouring frames at 10 fps were measured to
add nothing to the lifted depths) and retargeted onto the model as the development set
is made (:func:`jaxmocap.retarget.retarget`: the camera up to 25 degrees around the
subject's initial facing and 1.2-2.5 m away, drawn per take, the root's travel taken
out), and its frames posed on a body whose upper arms and forearms are each 0.88-1.12
times the default lengths and whose shoulders are 0.9-1.1 times as wide, drawn per take
(the subjects the tracker meets are not the default body, and the calibrated shape is
not theirs exactly). The features and depths of every frame
(:func:`jaxmocap.lifting.lift_features`, :func:`~jaxmocap.lifting.lift_targets`) are
written to ``--out`` with what was done (:func:`jaxmocap.lifting.load_info`).

Before that, a quarter of the takes is held out and lifted from the rest, from their true
image positions: the mean error of the lifted relative depths of the elbows and wrists
(mm on the default body), against predicting every depth as 0 (the shoulders' plane)
and as the training frames' mean; recorded in the file's info. The same held-out frames
give the gate (:func:`jaxmocap.lifting.typicality`): the median and the 90th percentile
of their neighbours' mean distance (170 neighbours, the tracker's default), so that a
frame as typical of real motion as the median unseen take's counts fully and one rarer
than nine in ten of them not at all. About 1.5 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fit_prior import drawn_takes, or_skipped, take_motion  # noqa: E402
from make_devset import DISTANCE_MM, MAX_YAW_DEG  # noqa: E402
from motion_data import CREDIT  # noqa: E402

#: the range of each arm segment's length scale, and of the shoulders' width scale
ARM_LENGTH_SCALE = (0.88, 1.12)
SHOULDER_WIDTH_SCALE = (0.9, 1.1)
#: the shipped file's name inside jaxmocap/data
DEFAULT_FILE = "depth_lifter.npz"
#: the number of neighbours of the held-out check (the tracker's default)
CHECK_NEIGHBOURS = 170


def posed_shapes(rng, n: int) -> np.ndarray:
    """``n`` shapes (n, 8, 3): the arm segments' lengths and the chest's width drawn."""
    from jaxmocap.body import SEGMENT_NAMES

    shape = np.ones((n, len(SEGMENT_NAMES), 3))
    for seg in ("l_upperarm", "l_forearm", "r_upperarm", "r_forearm"):
        shape[:, SEGMENT_NAMES.index(seg), 0] = rng.uniform(*ARM_LENGTH_SCALE, n)
    shape[:, SEGMENT_NAMES.index("chest"), 2] = rng.uniform(*SHOULDER_WIDTH_SCALE, n)
    return shape


def frames_of(angles, translation, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features (T, 12), depths (T, 4), arm length (T,) mm) of one take's poses on one
    body (shape (8, 3))."""
    import jax
    import jax.numpy as jnp

    from jaxmocap.body import joints_cam_mm
    from jaxmocap.lifting import arm_length_mm, lift_features, lift_targets

    fk = jax.vmap(joints_cam_mm, in_axes=(0, 0, None))
    j = fk(jnp.asarray(angles, jnp.float32), jnp.asarray(translation, jnp.float32), jnp.asarray(shape, jnp.float32))
    return (np.asarray(lift_features(j)), np.asarray(lift_targets(j)), np.asarray(arm_length_mm(j)))


def held_out_check(parts, held, neighbours: int) -> dict:
    """The held-out takes lifted from the others: mean |error| of the relative depths, mm
    (scaled back by each frame's arm length), the lifter's and two baselines'; and the
    quantiles of the held-out frames' mean distance to their neighbours (the gate)."""
    from jaxmocap.lifting import DepthLifter, lift_depths

    train = [p for p, h in zip(parts, held) if not h]
    test = [p for p, h in zip(parts, held) if h]
    lifter = DepthLifter(np.concatenate([p[0] for p in train]), np.concatenate([p[1] for p in train]), [0.0, 1.0])
    f, d, L = (np.concatenate([p[k] for p in test]) for k in range(3))
    chunks = [lift_depths(lifter, f[i:i + 2048], neighbours, return_distance=True) for i in range(0, len(f), 2048)]
    lifted = np.concatenate([np.asarray(c[0]) for c in chunks])
    distance = np.concatenate([np.asarray(c[1]) for c in chunks])
    mean_depth = np.asarray(lifter.depths).mean(0)

    def err(pred):
        return float((np.abs(pred - d) * L[:, None]).mean())

    q = {f"q{k}": round(float(np.percentile(distance, k)), 4) for k in (10, 50, 90, 99)}
    return dict(neighbours=neighbours, frames=int(len(f)), takes=len(test), lifted_mm=round(err(lifted), 1),
                shoulder_plane_mm=round(err(np.zeros_like(d)), 1), training_mean_mm=round(err(mean_depth), 1),
                neighbour_distance=q)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mirror", required=True, metavar="DIR", help="a clone or git directory of the motion dataset")
    ap.add_argument("--devset", default="data/devset", metavar="DIR",
                    help="the development set (its manifest.json): its takes are left out (default data/devset)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "jaxmocap" / "data" / DEFAULT_FILE),
                    help="the lifter file to write (default: the package's jaxmocap/data/depth_lifter.npz)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fps", type=float, default=5.0, help="frames per second kept of each take (default 5)")
    ap.add_argument("--takes-per-group", type=int, default=10,
                    help="at most this many takes per (dataset, content, style) (default 10)")
    ap.add_argument("--holdout", type=float, default=0.25, help="share of the takes held out for the check (0.25)")
    args = ap.parse_args(argv)
    if not 0 < args.holdout < 1:
        raise SystemExit("--holdout must be in (0, 1)")
    if not args.fps > 0:
        raise SystemExit("--fps must be positive")

    from jaxmocap.lifting import DEPTH_JOINTS, LIFT_JOINTS, save
    from jaxmocap.retarget import RetargetConfig

    t_start = time.perf_counter()
    mirror, files, excluded, takes = drawn_takes(args.mirror, args.devset, args.takes_per_group, args.seed)

    rng = np.random.default_rng([args.seed, 0x11F7])
    parts, used, skipped = [], [], []
    for i, name in enumerate(takes):
        config = RetargetConfig(camera_distance_mm=float(rng.uniform(*DISTANCE_MM)),
                                camera_yaw_deg=float(rng.uniform(-MAX_YAW_DEG, MAX_YAW_DEG)))
        shape = posed_shapes(rng, 1)[0]
        r = or_skipped(lambda: take_motion(mirror, name, args.fps, config), name, skipped)
        if r is None:
            continue
        parts.append(frames_of(r.angles, r.translation, shape))
        used.append(name)
        if (i + 1) % 100 == 0:
            print(f"  {i + 1}/{len(takes)} takes, {time.perf_counter() - t_start:.0f} s", flush=True)
    for s in skipped:
        print(f"skipped {s}", flush=True)
    if len(used) < 4:
        raise SystemExit(f"only {len(used)} takes could be read from {args.mirror}: too few to make a lifter")

    held = np.zeros(len(used), bool)
    n_held = max(1, round(args.holdout * len(used)))
    held[np.random.default_rng([args.seed, 0x5E2]).permutation(len(used))[:n_held]] = True
    check = held_out_check(parts, held, CHECK_NEIGHBOURS)
    print(f"held-out check ({check['takes']} takes, {check['frames']} frames, true image positions): lifted depths "
          f"{check['lifted_mm']} mm off, the shoulders' plane {check['shoulder_plane_mm']} mm, the training mean "
          f"{check['training_mean_mm']} mm", flush=True)

    features = np.concatenate([p[0] for p in parts])
    depths = np.concatenate([p[1] for p in parts])
    # the gate (jaxmocap.lifting.typicality): full weight up to the median held-out
    # frame's neighbour distance, none beyond the 90th percentile's
    gate = [check["neighbour_distance"]["q50"], check["neighbour_distance"]["q90"]]
    print(f"gate: the lifted depth counts fully up to a neighbour distance of {gate[0]:.3f}, not at all from "
          f"{gate[1]:.3f} (the held-out frames' median and 90th percentile)", flush=True)
    info = dict(takes=len(used), frames=int(len(features)), fps=args.fps, seed=args.seed,
                takes_per_group=args.takes_per_group, takes_allowed=len(files), takes_skipped=skipped,
                takes_excluded_devset=int(sum(f in excluded for f in files)), devset_sources=sorted(excluded),
                camera_yaw_deg=[-MAX_YAW_DEG, MAX_YAW_DEG], camera_distance_mm=list(DISTANCE_MM),
                arm_length_scale=list(ARM_LENGTH_SCALE), shoulder_width_scale=list(SHOULDER_WIDTH_SCALE),
                held_out_check=check, gate=gate, gate_neighbours=CHECK_NEIGHBOURS, lift_joints=list(LIFT_JOINTS),
                depth_joints=list(DEPTH_JOINTS), credit=CREDIT,
                script="experiments/fit_lifter.py")
    save(args.out, features, depths, gate, info)
    print(f"wrote {args.out}: {len(features)} frames of {len(used)} takes "
          f"({Path(args.out).stat().st_size / 1024:.0f} KiB) in {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
