"""Train the shipped arm keypoint network (:mod:`jaxmocap.armnet`) on the frames of
``experiments/keypoint_set.py``, and measure it on the development set's front end.

    python experiments/fit_armnet.py --set data/keypoint_set [DIR ...] [--out jaxmocap/data/armnet.npz]
                                     [--steps 3000] [--batch 32] [--seed 0] [--positions-only DIR ...]
    python experiments/fit_armnet.py --evaluate [--net jaxmocap/data/armnet.npz]
                                     --devset data/devset [--split validation]

Training: a tenth of the takes (drawn with ``--seed``; every window of a take) is held out; every batch is
augmented (a mirror image with the left and right joints swapped, half the time; a
random similarity transform, up to 10 degrees, +-15 % scale, 12 px shift; one frame in
five with the true class maps in place of the front end's), and the loss is the
negative log-likelihood of a 2-D Laplace error with the network's scale, plus that of
a 1-D Laplace error of each depth (the mirror swaps the sides' depths too; not for the
frames of the sets named by ``--positions-only``, which train the positions alone). Adam
(optax), the learning rate on a cosine schedule. The held-out takes' mean error per
joint (px at 160x120) and per depth (arm lengths) is written into the file's info.
About 0.23 s per step on 2 cores.

Evaluation: the front end started on each clip of ``--split`` as a tracker starts it and
run on every frame; the network's positions against the true projections, px at the
clips' own size (320x240), per joint, and its depths against the true ones, arm lengths.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: the left joint of each keypoint row's mirror image (KEYPOINT_JOINTS: l_* then r_*)
MIRROR = (3, 4, 5, 0, 1, 2)
#: the same for the depth rows (DEPTH_JOINTS: l_elbow, l_wrist, r_elbow, r_wrist)
DEPTH_MIRROR = (2, 3, 0, 1)
TRUE_LABELS_SHARE = 0.2


def load_set(directories, positions_only=()) -> tuple[list[str], list[np.ndarray], list[np.ndarray], list[np.ndarray],
                                                     list[np.ndarray], list[bool]]:
    """Every started take of the sets in ``directories``: (names, labels, true labels,
    keypoints, depths, whether its depths are learned: not for the sets in
    ``positions_only``). ValueError where a take has no depths (a set written before them:
    run keypoint_set.py on it again)."""
    names, labels, truth, kps, depths, depth_on = [], [], [], [], [], []
    only = {Path(d).resolve() for d in positions_only}
    for directory in directories:
        index = json.loads((Path(directory) / "index.json").read_text())
        for e in index["takes"]:
            if not e.get("started"):
                continue
            with np.load(Path(directory) / e["file"]) as d:
                if "depths" not in d.files:
                    raise ValueError(f"{directory}/{e['file']} has no depths: run experiments/keypoint_set.py "
                                     "on the set again (it adds them without rendering)")
                names.append(e["source"])
                labels.append(d["labels"])
                truth.append(d["true_labels"])
                kps.append(d["keypoints"])
                depths.append(d["depths"])
                depth_on.append(Path(directory).resolve() not in only)
    return names, labels, truth, kps, depths, depth_on


def augment(rng, labels: np.ndarray, keypoints: np.ndarray, depths: np.ndarray,
            size=(160, 120)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One label map, its keypoints (6, 2) and depths (4,), mirrored half the time and
    moved by a random similarity transform (nearest-neighbour; the depths, in arm
    lengths, do not change with it)."""
    import cv2

    w, h = size
    kp = keypoints.copy()
    if rng.uniform() < 0.5:
        labels = labels[:, ::-1]
        kp = kp[list(MIRROR)]
        kp[:, 0] = (w - 1) - kp[:, 0]
        depths = depths[list(DEPTH_MIRROR)]
    angle = rng.uniform(-10, 10)
    scale = rng.uniform(0.85, 1.15)
    m = cv2.getRotationMatrix2D((w / 2, h / 2), angle, scale)
    m[:, 2] += rng.uniform(-12, 12, 2)
    out = cv2.warpAffine(np.ascontiguousarray(labels), m, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
    kp = kp @ m[:, :2].T + m[:, 2]
    return out, kp.astype(np.float32), np.asarray(depths, np.float32)


def batches(rng, labels, truth, kps, depths, batch: int, depth_on):
    """Endless augmented batches (labels (B, 120, 160) int32, keypoints (B, 6, 2), weights
    (B, 6), depths (B, 4), whether each depth is learned (B,))."""
    sizes = np.array([len(x) for x in labels])
    p = sizes / sizes.sum()
    while True:
        L, K, D, F = [], [], [], []
        for _ in range(batch):
            i = rng.choice(len(labels), p=p)
            t = rng.integers(sizes[i])
            src = truth[i][t] if rng.uniform() < TRUE_LABELS_SHARE else labels[i][t]
            a, k, d = augment(rng, src, kps[i][t], depths[i][t])
            L.append(a)
            K.append(k)
            D.append(d)
            F.append(float(depth_on[i]))
        K = np.stack(K)
        inside = (K[..., 0] > -8) & (K[..., 0] < 168) & (K[..., 1] > -8) & (K[..., 1] < 128)
        yield np.stack(L).astype(np.int32), K, inside.astype(np.float32), np.stack(D), np.asarray(F, np.float32)


def loss_fn(net, labels, keypoints, weights, depths, depth_on):
    """The negative log-likelihood of the positions (2-D Laplace, px) and of the depths
    (1-D Laplace, arm lengths) under the network's scales; a depth counts where its
    joint is inside the image and its frame's depths are learned (``depth_on``)."""
    import jax
    import jax.numpy as jnp

    from jaxmocap.armnet import DEPTH_ROWS

    out = jax.vmap(net)(labels)
    err = jnp.sqrt(jnp.sum((out.positions - keypoints) ** 2, axis=-1) + 1e-6)
    nll = err / out.scales + 2.0 * jnp.log(out.scales)
    pos_loss = jnp.sum(nll * weights) / jnp.maximum(jnp.sum(weights), 1.0)
    dw = weights[:, jnp.array(DEPTH_ROWS)] * depth_on[:, None]
    dnll = jnp.abs(out.depths - depths) / out.depth_scales + jnp.log(out.depth_scales)
    return pos_loss + jnp.sum(dnll * dw) / jnp.maximum(jnp.sum(dw), 1.0)


def held_out_errors(net, labels, kps, depths, depth_on) -> tuple[np.ndarray, float, np.ndarray, float]:
    """On the held-out frames: the mean error per joint (px at 160x120), the median
    scale, the mean depth error per depth joint (arm lengths; over the windows whose
    depths are learned, ``depth_on``) and the median depth scale."""
    from jaxmocap import armnet

    errs, scales, derrs, dscales = [], [], [], []
    for L, K, D, on in zip(labels, kps, depths, depth_on):
        for s in range(0, len(L), 64):
            out = armnet.predict_batch(net, np.asarray(L[s:s + 64], np.int32))
            errs.append(np.linalg.norm(np.asarray(out.positions) - K[s:s + 64], axis=-1))
            scales.append(np.asarray(out.scales))
            if on:
                derrs.append(np.abs(np.asarray(out.depths) - D[s:s + 64]))
                dscales.append(np.asarray(out.depth_scales))
    if not derrs:  # no held-out window learns its depths
        derrs, dscales = [np.full((1, 4), np.nan)], [np.full((1, 4), np.nan)]
    return (np.concatenate(errs).mean(0), float(np.median(np.concatenate(scales))),
            np.concatenate(derrs).mean(0), float(np.median(np.concatenate(dscales))))


def train(args) -> int:
    import equinox as eqx
    import jax
    import optax

    from jaxmocap import armnet
    from jaxmocap.keypoints import KEYPOINT_JOINTS
    from jaxmocap.lifting import DEPTH_JOINTS

    names, labels, truth, kps, depths, depth_on = load_set(args.set, args.positions_only)
    rng = np.random.default_rng(args.seed)
    sources = sorted(set(names))  # a take's windows stay together
    held_sources = {sources[i] for i in rng.permutation(len(sources))[:max(1, len(sources) // 10)]}
    held = [i for i, n in enumerate(names) if n in held_sources]
    kept = [i for i, n in enumerate(names) if n not in held_sources]
    n_held = len(held_sources)
    print(f"{len(names)} windows of {len(sources)} takes, {sum(len(x) for x in labels)} frames; {n_held} takes "
          "held out", flush=True)
    net = armnet.ArmNet(jax.random.PRNGKey(args.seed), args.width)
    schedule = optax.warmup_cosine_decay_schedule(0.0, args.lr, min(100, args.steps // 10), args.steps, args.lr * 0.02)
    opt = optax.adam(schedule)
    state = opt.init(eqx.filter(net, eqx.is_array))

    @eqx.filter_jit
    def step(net, state, L, K, W, D, F):
        loss, grads = eqx.filter_value_and_grad(loss_fn)(net, L, K, W, D, F)
        updates, state = opt.update(grads, state, eqx.filter(net, eqx.is_array))
        return eqx.apply_updates(net, updates), state, loss

    gen = batches(rng, [labels[i] for i in kept], [truth[i] for i in kept], [kps[i] for i in kept],
                  [depths[i] for i in kept], args.batch, [depth_on[i] for i in kept])
    held_set = ([labels[i] for i in held], [kps[i] for i in held], [depths[i] for i in held],
                [depth_on[i] for i in held])
    t0 = time.perf_counter()
    running = []
    for it in range(args.steps):
        L, K, W, D, F = next(gen)
        net, state, loss = step(net, state, L, K, W, D, F)
        running.append(float(loss))
        if (it + 1) % 250 == 0:
            e, _, de, _ = held_out_errors(net, *held_set)
            print(f"step {it + 1}: loss {np.mean(running):.3f}, held-out {e.mean():.2f} px, depth {de.mean():.3f} "
                  f"arm lengths ({time.perf_counter() - t0:.0f} s)", flush=True)
            running = []
    errors, median_scale, depth_errors, median_depth_scale = held_out_errors(net, *held_set)
    info = dict(steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed, width=args.width,
                positions_only=[str(d) for d in args.positions_only],
                takes=len(sources) - n_held, windows=len(kept), held_out_takes=int(n_held),
                frames=int(sum(len(labels[i]) for i in kept)),
                held_out_error_px={j: round(float(v), 2) for j, v in zip(KEYPOINT_JOINTS, errors)},
                median_scale_px=round(median_scale, 3), input_size=list(armnet.INPUT_SIZE),
                held_out_depth_error={j: round(float(v), 4) for j, v in zip(DEPTH_JOINTS, depth_errors)},
                median_depth_scale=round(median_depth_scale, 4),
                seconds=round(time.perf_counter() - t0, 1),
                credit=json.loads((Path(args.set[0]) / "index.json").read_text())["credit"],
                sources=sources, left_out=sorted({t for d in args.set
                                                 for t in json.loads((Path(d) / "index.json").read_text())
                                                 .get("left_out", [])}))
    armnet.save(args.out, net, info)
    print(json.dumps({k: v for k, v in info.items() if k not in ("sources", "left_out")}, indent=1))
    return 0


def clip_errors(net, seq) -> dict:
    """The network's error per joint (px at the clip's size) and per depth (arm lengths,
    :func:`jaxmocap.lifting.lift_targets`) over the frames from the front end's start,
    on one clip."""
    from keypoint_set import frontend_labels

    from jaxmocap import armnet
    from jaxmocap.keypoints import KEYPOINT_ROWS, scale_keypoints
    from jaxmocap.lifting import lift_targets

    got = frontend_labels(seq)
    if got is None:
        return dict(started=False)
    labels, _, start = got
    out = armnet.predict_batch(net, labels.astype(np.int32))
    pos = scale_keypoints(np.asarray(out.positions), armnet.INPUT_SIZE, seq.camera.size)  # at the clip's size
    joints = np.asarray(seq.joints)[start:]
    true_px, _ = seq.camera.project_np(joints[:, list(KEYPOINT_ROWS)])
    err = np.linalg.norm(pos - true_px, axis=-1)
    depth_err = np.abs(np.asarray(out.depths) - np.asarray(lift_targets(np.asarray(joints, np.float32))))
    return dict(started=True, start=int(start), error_px=err.mean(0).tolist(), mean_px=float(err.mean()),
                depth_error=depth_err.mean(0).tolist(), mean_depth_error=float(depth_err.mean()))


def evaluate(args) -> int:
    import jaxmocap as jm
    from jaxmocap import armnet
    from jaxmocap.keypoints import KEYPOINT_JOINTS
    from jaxmocap.lifting import DEPTH_JOINTS

    net = armnet.load(args.net)
    manifest = json.loads((Path(args.devset) / "manifest.json").read_text())
    rows = []
    for name in manifest["splits"][args.split]:
        r = clip_errors(net, jm.load_sequence(Path(args.devset) / "clips" / f"{name}.npz"))
        rows.append((name, r))
        if r["started"]:
            print(f"{name}: {r['mean_px']:.2f} px  " + " ".join(f"{v:.1f}" for v in r["error_px"])
                  + f"; depth {r['mean_depth_error']:.3f}  " + " ".join(f"{v:.3f}" for v in r["depth_error"]),
                  flush=True)
    done = [r for _, r in rows if r["started"]]
    per_joint = np.mean([r["error_px"] for r in done], axis=0)
    per_depth = np.mean([r["depth_error"] for r in done], axis=0)
    print(f"mean over {len(done)} clips: {np.mean([r['mean_px'] for r in done]):.2f} px; "
          + ", ".join(f"{j} {v:.1f}" for j, v in zip(KEYPOINT_JOINTS, per_joint))
          + f"; depth {np.mean([r['mean_depth_error'] for r in done]):.3f} arm lengths; "
          + ", ".join(f"{j} {v:.3f}" for j, v in zip(DEPTH_JOINTS, per_depth)))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", nargs="+", default=["data/keypoint_set"], metavar="DIR",
                    help="one or more sets of experiments/keypoint_set.py")
    ap.add_argument("--positions-only", nargs="+", default=[], metavar="DIR",
                    help="sets among --set that train the positions only (their depths are not learned)")
    ap.add_argument("--out", default=None, metavar="FILE", help="default: jaxmocap/data/armnet.npz")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--evaluate", action="store_true", help="measure a network on the development set's front end")
    ap.add_argument("--net", default=None, metavar="FILE")
    ap.add_argument("--devset", default="data/devset", metavar="DIR")
    ap.add_argument("--split", default="validation", choices=("validation", "test"))
    args = ap.parse_args(argv)
    from jaxmocap import armnet

    args.out = args.out or str(armnet.DEFAULT_FILE)
    args.net = args.net or str(armnet.DEFAULT_FILE)
    return evaluate(args) if args.evaluate else train(args)


if __name__ == "__main__":
    sys.exit(main())
