"""How much of the lifted depth to mix into the tracker's poses
(:class:`jaxmocap.lifting.DepthLiftingConfig`), measured on saved tracks.

    python experiments/depth_lifting.py --tracks DIR --devset data/devset
                                        [--weights 0.25,0.5,0.75,1] [--neighbours 30,100,170,300,1000]
                                        [--out results/depth_lifting]

``DIR`` holds the tracks of one tracker as ``accuracy.py --save-tracks`` writes them
(``OUT/tracks/TRACKER/CLIP.npz``), tracked with the lifting off
(``--variant NAME=registration:depth_lifting.weight=0``) so that each track is the tracker's
own.  Every saved pose is lifted (:func:`jaxmocap.lifting.lift_pose`) at each weight and
number of neighbours of the grid and scored against the clip's truth
(:func:`jaxmocap.evaluate.motion_errors`): root-relative error of elbows and wrists, its
depth part, the 2-D error and the jitter against the truth's; the mean over clips per
setting, and per clip the tracker's and the best setting's, go to ``OUT/depth_lifting.md``
and ``.json``.  The lifting is applied to the tracks as written, after the offline
smoothing; in the tracker it comes before it (the smoothing of lifted poses), so the
tracker's figures are measured again with ``accuracy.py``.

With ``--net FILE`` (an arm keypoint network, :mod:`jaxmocap.armnet`) the depths the
network reads from each frame's segmentation are tried too (the front end re-run on the
clip as a tracker starts it, its label maps at the saved frames), at each of
``--network-weights`` ``V`` (:func:`network_settings`): ``W/N+net/V`` is the tracker's
mixture (the lifting at ``W`` / ``N``, then the network's depths at ``V``), and the
alternatives measured beside it. ``net/truth-depth-error`` is the network's mean depth
error (arm lengths) against the truth.

Also ``--true-2d``: the bound, what the lifting alone gives from perfect image positions
and the true body: each clip's true elbows and wrists moved along their camera rays to
the lifted depths (:func:`jaxmocap.lifting.lift_depths`, every number of neighbours, no
gate, no weight, no arm refit: the truth's own body is not the model's).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def parse_list(text: str, cast, what: str) -> list:
    try:
        values = [cast(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"{what}: a comma-separated list, e.g. 0.25,0.5; got {text!r}") from None
    if not values:
        raise SystemExit(f"{what}: no values in {text!r}")
    return values


def lifted_joints(lifter, angles, translation, shape, weight: float, neighbours: int, proportions,
                  observed_depths=None, observed_weight: float = 0.0):
    """The joints (T, 9, 3) mm of a track's poses after the tracker's output stage
    (:func:`jaxmocap.lifting.lift_pose_and_spread`; with ``observed_depths`` (T, 4), the
    network's, mixed in at ``observed_weight``)."""
    import jax
    import jax.numpy as jnp

    from jaxmocap.lifting import lift_pose_and_spread

    shape = jnp.asarray(shape, jnp.float32)
    t = jnp.asarray(translation, jnp.float32)

    def one(a, t, d):
        return lift_pose_and_spread(lifter, a, t, shape, weight, proportions=proportions, neighbours=neighbours,
                                    observed_depths=d, observed_weight=observed_weight)[0]

    observed = None if observed_depths is None else jnp.asarray(observed_depths, jnp.float32)
    lifted = jax.vmap(one)(jnp.asarray(angles, jnp.float32), t, observed)
    return joints_of(lifted, t, shape, proportions)


def joints_of(angles, translation, shape, proportions):
    """The joints (T, 9, 3) mm of poses (T, 20) and (T, 3)."""
    import jax

    from jaxmocap.body import joints_cam_mm

    return np.asarray(jax.vmap(lambda a, t: joints_cam_mm(a, t, shape, proportions))(angles, translation), np.float64)


def network_depths(net, seq, frame_index) -> tuple[np.ndarray, np.ndarray]:
    """The network's depths (T, 4) and their Laplace scales (T, 4) (arm lengths) at the
    frames ``frame_index`` of ``seq``, from the front end started as a tracker starts it."""
    from keypoint_set import frontend_labels

    from jaxmocap import armnet

    got = frontend_labels(seq, stop=int(frame_index[-1]) + 1)
    if got is None or got[2] > frame_index[0]:
        raise SystemExit(f"{seq.meta.get('name', 'clip')}: the front end starts at {None if got is None else got[2]}, "
                         f"the track at {frame_index[0]}")
    labels, _, start = got
    out = armnet.predict_batch(net, labels[np.asarray(frame_index) - start].astype(np.int32))
    return np.asarray(out.depths, np.float64), np.asarray(out.depth_scales, np.float64)


def joints_at_depths(angles, translation, shape, relative_depths, proportions):
    """The joints (T, 9, 3) mm of a track's poses with the elbows and wrists moved to
    ``relative_depths`` (T, 4) (:func:`jaxmocap.lifting.pose_with_depths`)."""
    import jax
    import jax.numpy as jnp

    from jaxmocap.lifting import pose_with_depths

    shape = jnp.asarray(shape, jnp.float32)
    t = jnp.asarray(translation, jnp.float32)
    posed = jax.jit(jax.vmap(lambda a, t, d: pose_with_depths(a, t, shape, proportions, d)))(
        jnp.asarray(angles, jnp.float32), t, jnp.asarray(relative_depths, jnp.float32))
    return joints_of(posed, t, shape, proportions)


def network_settings(lifter, joints, net_depths, net_scales, weights, neighbours, network_weights) -> dict:
    """The relative depths (T, 4) of the alternatives to the tracker's mixture measured
    beside it: ``net/V`` (the network's depths in place of the lifted ones),
    ``net-emaA/V`` (smoothed causally first, an exponential moving average) and
    ``fused/W/N`` (the lifted and the network's averaged by their precisions)."""
    from jaxmocap.lifting import lift_distribution, lift_features, lift_targets, typicality

    own = np.asarray(lift_targets(np.asarray(joints, np.float32)), np.float64)
    out = {f"net/{v:g}": (1 - v) * own + v * net_depths for v in network_weights}
    for alpha in (0.5, 0.75):
        ema = net_depths.copy()
        for t in range(1, len(ema)):
            ema[t] = alpha * ema[t - 1] + (1 - alpha) * net_depths[t]
        out.update({f"net-ema{alpha:g}/{v:g}": (1 - v) * own + v * ema for v in network_weights})
    net_var = 2.0 * net_scales ** 2  # a Laplace scale's variance
    for n in neighbours:
        d = lift_distribution(lifter, lift_features(np.asarray(joints, np.float32)), n)
        tau = np.asarray(typicality(lifter, d.distance), np.float64)[:, None]
        prec_k = tau / np.maximum(np.asarray(d.spread, np.float64), 1e-3) ** 2
        fused = (prec_k * np.asarray(d.depths, np.float64) + net_depths / net_var) / (prec_k + 1.0 / net_var)
        out.update({f"fused/{w:g}/{n}": (1 - w) * own + w * fused for w in weights})
    return out


def score(joints, truth, camera) -> dict:
    from jaxmocap.evaluate import motion_errors

    e = motion_errors(joints, truth, camera=camera)
    return dict(root_relative_mm=float(e.root_relative_mm.mean()), depth_mm=float(e.root_relative_depth_mm.mean()),
                image_px=float(np.nanmean(e.image_px)), jitter_ratio=float(e.jitter_mm / max(e.true_jitter_mm, 1e-9)))


def lifted_truth(lifter, truth, neighbours: int) -> np.ndarray:
    """The true joints (T, 9, 3) with the elbows and wrists moved along their rays to the
    lifted depths (relative to the true shoulders, in the true arm lengths)."""
    import jax.numpy as jnp

    from jaxmocap.lifting import lift_depths, lift_features, with_depths

    j = jnp.asarray(truth, jnp.float32)
    return np.asarray(with_depths(j, lift_depths(lifter, lift_features(j), neighbours)), np.float64)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tracks", required=True, metavar="DIR",
                    help="saved tracks (accuracy.py --save-tracks) of one tracker")
    ap.add_argument("--devset", default="data/devset", metavar="DIR", help="the development set (default data/devset)")
    ap.add_argument("--weights", default="0.25,0.5,0.75,1", help="lifting weights to try (default 0.25,0.5,0.75,1)")
    ap.add_argument("--neighbours", default="30,100,170,300,1000",
                    help="numbers of neighbours to try (default 30,100,170,300,1000)")
    ap.add_argument("--true-2d", action="store_true", help="lift the true poses instead (the bound)")
    ap.add_argument("--net", default=None, metavar="FILE", help="an arm keypoint network whose depths to try too")
    ap.add_argument("--network-weights", default="0.5,0.75,0.9",
                    help="with --net, the network's weights to try (default 0.5,0.75,0.9)")
    ap.add_argument("--out", default="results/depth_lifting", metavar="DIR")
    args = ap.parse_args(argv)
    weights = parse_list(args.weights, float, "--weights")
    neighbours = parse_list(args.neighbours, int, "--neighbours")
    network_weights = parse_list(args.network_weights, float, "--network-weights")
    if not all(0 <= w <= 1 for w in weights + network_weights) or not all(n >= 1 for n in neighbours):
        raise SystemExit("--weights and --network-weights must lie in [0, 1] and --neighbours be positive")
    files = sorted(Path(args.tracks).glob("*.npz"))
    if not files:
        raise SystemExit(f"--tracks: no saved tracks (*.npz) in {args.tracks}; run accuracy.py --save-tracks")

    import jaxmocap as jm
    from jaxmocap.lifting import DepthLifter, lift_targets

    lifter = DepthLifter.load_default()
    net = None
    if args.net:
        from jaxmocap import armnet

        net = armnet.load(args.net)
    proportions = jm.default_model().key[0]
    clips, settings = {}, [(w, n) for w in weights for n in neighbours]
    for f in files:
        clip = Path(args.devset) / "clips" / f.name
        if not clip.is_file():
            raise SystemExit(f"{f.name}: no such clip in {args.devset}/clips (the tracks belong to another devset?)")
        seq = jm.load_sequence(clip)
        tr = np.load(f)
        idx = tr["frame_index"]
        truth = seq.joints[idx]
        if args.true_2d:
            row = {"tracker": score(tr["joints"], truth, seq.camera)}
            for n in neighbours:
                row[f"truth/{n}"] = score(lifted_truth(lifter, truth, n), truth, seq.camera)
        else:
            a, t, shape = tr["angles"], tr["translation"], tr["shape"]
            row = {"tracker": score(tr["joints"], truth, seq.camera)}
            for w, n in settings:
                row[f"{w:g}/{n}"] = score(lifted_joints(lifter, a, t, shape, w, n, proportions), truth, seq.camera)
            if net is not None:
                nd, ns = network_depths(net, seq, idx)
                row["net/truth-depth-error"] = dict(root_relative_mm=float("nan"), depth_mm=float(np.mean(np.abs(
                    nd - np.asarray(lift_targets(np.asarray(truth, np.float32)))))), image_px=float("nan"),
                    jitter_ratio=float("nan"))
                for w, n in settings:  # the tracker's mixture: the lifting, then the network's depths
                    for v in network_weights:
                        joints = lifted_joints(lifter, a, t, shape, w, n, proportions, nd, v)
                        row[f"{w:g}/{n}+net/{v:g}"] = score(joints, truth, seq.camera)
                for k, d in network_settings(lifter, tr["joints"], nd, ns, weights, neighbours,
                                             network_weights).items():
                    row[k] = score(joints_at_depths(a, t, shape, d, proportions), truth, seq.camera)
        clips[f.stem] = row
        best = min((k for k in row if np.isfinite(row[k]["root_relative_mm"])),
                   key=lambda k: row[k]["root_relative_mm"])
        print(f"{f.stem}: tracker {row['tracker']['root_relative_mm']:.1f} mm, best {best} "
              f"{row[best]['root_relative_mm']:.1f} mm", flush=True)

    keys = list(clips[next(iter(clips))])
    mean = {k: {m: float(np.mean([c[k][m] for c in clips.values()])) for m in clips[next(iter(clips))][k]}
            for k in keys}
    best = min((k for k in keys[1:] if np.isfinite(mean[k]["root_relative_mm"])),
               key=lambda k: mean[k]["root_relative_mm"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "depth_lifting.json").write_text(json.dumps(dict(tracks=str(args.tracks), true_2d=args.true_2d,
                                                            mean=mean, best=best, clips=clips), indent=1))
    lines = [f"{len(clips)} clips ({args.tracks}{', true poses' if args.true_2d else ''}); weight/neighbours",
             "", "| setting | root-relative (mm) | its depth part (mm) | 2-D (px) | jitter / truth's |",
             "|---|---|---|---|---|"]
    lines += [f"| {k} | {mean[k]['root_relative_mm']:.1f} | {mean[k]['depth_mm']:.1f} | {mean[k]['image_px']:.2f} | "
              f"{mean[k]['jitter_ratio']:.2f} |" for k in keys]
    lines += ["", f"| clip | tracker (mm) | {best} (mm) |", "|---|---|---|"]
    lines += [f"| {c} | {r['tracker']['root_relative_mm']:.1f} | {r[best]['root_relative_mm']:.1f} |"
              for c, r in clips.items()]
    (out / "depth_lifting.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:len(keys) + 4]))
    print(f"best: {best} ({mean[best]['root_relative_mm']:.1f} mm against {mean['tracker']['root_relative_mm']:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
