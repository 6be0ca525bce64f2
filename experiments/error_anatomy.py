"""Where the registration's error lies, read from its tracks (the accuracy issue's "why"):
how much of the arms' motion it follows, what a constant pose would score, and what any
choice among the monocular depth sides of each arm could gain.

    python experiments/accuracy.py --split validation --frames 60 --trackers registration \\
        --no-greta --save-tracks --out results/accuracy
    python experiments/error_anatomy.py --devset data/devset --tracks results/accuracy/tracks/registration

Per clip, the root-relative error of the elbows and wrists (mm; the shoulders' midpoint
aligned, as :func:`jaxmocap.evaluate.motion_errors`) of:

* ``tracker``: the track as it is;
* ``hold first``: the truth's first tracked frame held for every frame (what the
  tracking adds over standing still);
* ``true mean``: the truth's clip mean held (the best constant pose);
* ``less bias``: the track with its clip-mean offset from the truth taken away (what is
  left is the motion it gets wrong);
* ``corr x / y / z``: the correlation of the track's and the truth's deviations from
  their clip means, per camera axis (1: the motion followed; z is the depth);
* ``sides oracle``: per frame and arm, the best of the arm's four depth sides (the arm
  as tracked; its elbow, its wrist or both reflected along their camera rays with the
  bones' lengths kept, :func:`jaxmocap.jumps.kinematic_jumps`): a bound on what any
  choice among them gains;
* ``sides resolved``: per arm, the sequence of sides that minimises
  ``sum_t -w log p(side_t) + |x_t - x_{t-1}|^2 / sigma^2`` (Viterbi; ``p`` the pose
  prior, :mod:`jaxmocap.prior`, ``x`` the arm's elbow and wrist), the best (w, sigma)
  of a small grid on the clips given (``--grid``), and ``sides by prior`` (sigma
  infinite: each frame's most probable side);
* ``prior picks truth``: at the true poses, the share of arm-frames where the prior
  puts the truth above all three of its arm's jumps (and ``prior flat``: where all four
  get the same, the pose outside the mixture's support), i.e. whether the prior could
  tell the sides apart if the image positions were right;
* the arms in the image and the size (a second table): ``forearm 2-D``, the median over
  arm-frames of the forearm's image length over the truth's; ``wrist along forearm``,
  the median of the wrist's image error along the true forearm's image direction
  (pixels at the clip's own size; negative: the wrist falls short, towards the elbow);
  ``depth``, the calibrated root depth's error (tracks saved with their
  ``calibration_depth_mm``); ``by size``, the part of it that the size prior implies by
  itself (``1/s - 1``, ``s`` the avatar's overall size over the default adult's); and
  ``size floor``, what that depth error alone costs a tracker perfect in every other
  respect (``|depth error|`` times the mean distance of the true elbows and wrists from
  the shoulders' midpoint: the scene scaled about the camera by the depth error
  projects the same);
* with ``--costs``, the cost or the search: F (the hard non-overlapping ratio) against
  the true class maps at the working size, every ``--costs-every``-th frame, of the
  track's poses (``F track``), of the true poses with the track's shape (``F truth``)
  and with the avatar's own (``F truth, its shape``), and the share of frames where the
  track scores below the truth with the track's shape (``track < truth``: the cost
  prefers the track's pose; above, the search fell short of the truth).  The track's
  poses are its reported ones, so save tracks made with ``output_smoothing=0``,
  ``offline_smoothing_frames=0`` and ``depth_lifting.weight=0`` for this.

Writes ``--out`` (markdown, and the same as JSON beside it).  The tracks are read as
``accuracy.py --save-tracks`` writes them (``TRACKS/CLIP.npz``); the truth from the
development set's clip files.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ARM_JOINTS = ("elbow", "wrist")


def viterbi(unary: np.ndarray, pair: np.ndarray) -> np.ndarray:
    """The state path (T,) minimising ``sum_t unary[t, s_t] + sum_t pair[t, s_t, s_t+1]``
    for ``unary`` (T, K) and ``pair`` (T - 1, K, K)."""
    T, K = unary.shape
    cost = unary[0].astype(np.float64)
    back = np.zeros((T, K), np.int64)
    for t in range(1, T):
        m = cost[:, None] + pair[t - 1]
        back[t] = m.argmin(0)
        cost = m.min(0) + unary[t]
    path = np.zeros(T, np.int64)
    path[-1] = int(cost.argmin())
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


@functools.cache
def _sides_fn():
    """The compiled :func:`depth_sides` (one program for every clip and shape; a new
    one only for a new number of frames)."""
    import jax
    import jax.numpy as jnp

    import jaxmocap as jm
    from jaxmocap.jumps import kinematic_jumps
    from jaxmocap.prior import PosePrior, log_ratio_to_box

    prior = PosePrior.load_default()
    proportions = jm.default_model().proportions

    def one(a, t, shape):
        poses = jnp.concatenate([a[None], kinematic_jumps(a, t, shape, proportions)])
        joints = jax.vmap(lambda x: jm.forward_kinematics(x, t, shape, proportions).joints_cam_mm)(poses)
        return joints, log_ratio_to_box(prior, poses, 0.1)

    return jax.jit(jax.vmap(one, in_axes=(0, 0, None)))


def depth_sides(angles, translation, shape):
    """(joints (T, 7, J, 3) mm, log prior ratio (T, 7)) of each frame's pose and its six
    kinematic jumps (left elbow / wrist / both, then the right's)."""
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    j, lp = _sides_fn()(f32(angles), f32(translation), f32(shape))
    return np.asarray(j, np.float64), np.asarray(lp, np.float64)


def _rel(joints, names, side):
    """(T, 6): the elbow and wrist of ``side`` less the shoulders' midpoint."""
    ix = {n: i for i, n in enumerate(names)}
    mid = (joints[..., ix["l_shoulder"], :] + joints[..., ix["r_shoulder"], :]) / 2
    return np.concatenate([joints[..., ix[f"{side}_{j}"], :] - mid for j in ARM_JOINTS], -1)


def _err(est6, true6):
    """(...,) mean of the elbow's and the wrist's distances (mm)."""
    return (np.linalg.norm(est6[..., :3] - true6[..., :3], axis=-1) + np.linalg.norm(est6[..., 3:] - true6[..., 3:], axis=-1)) / 2


def side_states(side: str) -> list[int]:
    """The rows of :func:`depth_sides` that move ``side``'s arm: as tracked, then its three jumps."""
    first = 1 if side == "l" else 4
    return [0, first, first + 1, first + 2]


def prior_at_truth(true_angles, true_translation, shape) -> tuple[float, float]:
    """(share of arm-frames whose true pose the prior ranks above its arm's three jumps,
    share where all four are equal)."""
    _, lp = depth_sides(true_angles, true_translation, shape)
    picks, flat = [], []
    for s in "lr":
        x = lp[:, side_states(s)]
        picks.append(x[:, 0] > x[:, 1:].max(1) + 1e-6)
        flat.append(np.abs(x - x[:, :1]).max(1) < 1e-6)
    return float(np.mean(picks)), float(np.mean(flat))


def cost_or_search(track: dict, seq, subject_shape, every: int = 4, working_size=(160, 120)) -> dict:
    """F against the true class maps of the track's poses and of the true ones (with the
    track's shape and with ``subject_shape``), every ``every``-th tracked frame."""
    import cv2

    import jaxmocap as jm
    from jaxmocap.costs import evaluate_poses, prepare_observation

    model, cam = jm.default_model(), seq.camera.scaled(*working_size)
    rows = np.arange(0, len(track["frame_index"]), every)
    f = {"F track": [], "F truth": [], "F truth, its shape": []}
    for k in rows:
        t = int(track["frame_index"][k])
        labels = cv2.resize(np.asarray(seq.class_maps[t], np.uint8), working_size, interpolation=cv2.INTER_NEAREST)
        obs = prepare_observation(jm.observation_from_class_map(labels))
        # the three poses of the keys' order, one shape each, in one batch
        angles = np.stack([track["angles"][k], seq.angles[t], seq.angles[t]]).astype(np.float32)
        translation = np.stack([track["translation"][k], seq.translation[t], seq.translation[t]]).astype(np.float32)
        shapes = np.stack([track["shape"], track["shape"], subject_shape]).astype(np.float32)
        F, _ = evaluate_poses(angles, translation, obs, model=model, camera=cam, shape=shapes)
        for key, v in zip(f, np.asarray(F)):
            f[key].append(float(v))
    out = {k: float(np.mean(v)) for k, v in f.items()}
    out["track < truth"] = float(np.mean(np.array(f["F track"]) < np.array(f["F truth"])))
    return out


def clip_anatomy(track: dict, true_joints, true_names, grid, true_angles=None, true_translation=None) -> dict:
    """The figures of one clip (see the module docstring); ``grid``: (w, sigma) pairs;
    with the true angles and translations, the prior's choice at the truth too."""
    import jaxmocap as jm

    est_names = list(track.get("joint_names", jm.JOINT_NAMES))
    names = list(true_names)
    sides_j, sides_lp = depth_sides(track["angles"], track["translation"], track["shape"])
    out = {}
    est = np.stack([_rel(track["joints"], est_names, s) for s in "lr"], 1)  # (T, 2, 6)
    true = np.stack([_rel(true_joints, names, s) for s in "lr"], 1)
    out["tracker"] = float(_err(est, true).mean())
    out["hold first"] = float(_err(true[:1], true).mean())
    out["true mean"] = float(_err(true.mean(0, keepdims=True), true).mean())
    out["less bias"] = float(_err(est - (est - true).mean(0, keepdims=True), true).mean())
    de, dt = est - est.mean(0), true - true.mean(0)
    for k, axis in enumerate("xyz"):
        a = de[..., [k, 3 + k]].ravel()
        b = dt[..., [k, 3 + k]].ravel()
        out[f"corr {axis}"] = float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else None
    cand = {s: np.stack([_rel(sides_j[:, k], est_names, s) for k in side_states(s)], 1) for s in "lr"}  # (T, 4, 6)
    errs = {s: _err(cand[s], true[:, i, None]) for i, s in enumerate("lr")}  # (T, 4)
    out["sides oracle"] = float(np.mean([errs[s].min(1).mean() for s in "lr"]))
    resolved = {}
    for w, sigma in list(grid) + [(1.0, float("inf"))]:
        e = []
        for s in "lr":
            x = cand[s]
            unary = -w * sides_lp[:, side_states(s)]
            step = ((x[1:, None] - x[:-1, :, None]) ** 2).sum(-1)  # (T-1, from, to)
            path = viterbi(unary, step / sigma ** 2 if np.isfinite(sigma) else 0 * step)
            e.append(errs[s][np.arange(len(x)), path].mean())
        resolved[f"{w:g},{sigma:g}"] = float(np.mean(e))
    out["resolved"] = resolved
    out["prior picks truth"], out["prior flat"] = (None, None) if true_angles is None else \
        prior_at_truth(true_angles, true_translation, track["shape"])
    return out


def image_and_size(track: dict, camera, true_joints, true_names, true_depth_mm: float | None = None,
                   subject_size: float | None = None) -> dict:
    """The arms in the image and the calibrated size of one clip (see the module
    docstring): ``forearm 2-D``, ``wrist along forearm`` (px), and with the true root
    depth of the first tracked frame (and the avatar's overall size ``subject_size``),
    ``depth``, ``by size`` and ``size floor`` (mm)."""
    import jaxmocap as jm

    est_names, names = list(track.get("joint_names", jm.JOINT_NAMES)), list(true_names)
    uv = lambda joints, n, j: camera.project_np(joints[:, n.index(j)])[0]  # noqa: E731
    ratio, along = [], []
    for s in "lr":
        e_el, e_wr = uv(track["joints"], est_names, f"{s}_elbow"), uv(track["joints"], est_names, f"{s}_wrist")
        t_el, t_wr = uv(true_joints, names, f"{s}_elbow"), uv(true_joints, names, f"{s}_wrist")
        t_len = np.linalg.norm(t_wr - t_el, axis=-1)
        seen = t_len > 1.0  # a forearm pointing at the camera has no image direction
        ratio.append(np.linalg.norm(e_wr - e_el, axis=-1)[seen] / t_len[seen])
        along.append((((e_wr - t_wr) * (t_wr - t_el)).sum(-1) / np.maximum(t_len, 1e-9))[seen])
    ratio, along = np.concatenate(ratio), np.concatenate(along)
    out = {"forearm 2-D": float(np.median(ratio)) if len(ratio) else None,
           "wrist along forearm": float(np.median(along)) if len(along) else None,
           "depth": None, "by size": None, "size floor": None}
    if true_depth_mm is not None and "calibration_depth_mm" in track:
        err = float(track["calibration_depth_mm"]) / float(true_depth_mm) - 1.0
        true = np.stack([_rel(true_joints, names, s) for s in "lr"], 1).reshape(len(true_joints), 4, 3)
        out.update({"depth": err, "size floor": abs(err) * float(np.linalg.norm(true, axis=-1).mean())})
        if subject_size is not None:
            out["by size"] = 1.0 / float(subject_size) - 1.0
    return out


def image_table(rows: dict) -> str:
    keys = ["forearm 2-D", "wrist along forearm", "depth", "by size", "size floor"]
    fmt = {"forearm 2-D": "{:.2f}", "wrist along forearm": "{:+.1f}", "depth": "{:+.1%}", "by size": "{:+.1%}",
           "size floor": "{:.1f}"}

    def mean(k, absolute=False):
        v = [r["image"][k] for r in rows.values() if r["image"].get(k) is not None]
        return float(np.mean(np.abs(v) if absolute else v)) if v else None

    lines = ["", "| clip | forearm 2-D / truth's | wrist along forearm (px) | calibrated depth | of it by the size "
             "prior | size floor (mm) |", "|---" * 6 + "|"]
    magnitudes = ("depth", "by size")  # their means are of the magnitudes: no sign
    means = {k: mean(k, absolute=k in magnitudes) for k in keys}
    mean_fmt = {k: f.replace("+", "") if k in magnitudes else f for k, f in fmt.items()}
    table_rows = [(n, r["image"], fmt) for n, r in rows.items()]
    table_rows.append(("mean (depths: of the magnitudes)", means, mean_fmt))
    for name, r, f in table_rows:
        lines.append(f"| {name} | " + " | ".join("-" if r.get(k) is None else f[k].format(r[k]) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def table(rows: dict, grid) -> tuple[str, dict]:
    keys = ["tracker", "hold first", "true mean", "less bias", "corr x", "corr y", "corr z", "sides oracle"]
    tail = ["prior picks truth", "prior flat"]

    def mean_of(k):
        v = [r[k] for r in rows.values() if r.get(k) is not None]
        return float(np.mean(v)) if v else None

    mean = {k: mean_of(k) for k in keys + tail}
    settings = [f"{w:g},{s:g}" for w, s in grid]
    mean_res = {k: float(np.mean([r["resolved"][k] for r in rows.values()])) for k in settings + ["1,inf"]}
    best = min(settings, key=mean_res.get)
    head = keys + [f"sides resolved (w,sigma = {best})", "sides by prior"] + tail
    lines = ["| clip | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]

    def fmt(v, k):
        if v is None:
            return "-"
        return f"{v:.2f}" if k.startswith("corr") else f"{100 * v:.0f}%" if k.startswith("prior") else f"{v:.1f}"

    for name, r in list(rows.items()) + [("mean", dict(mean, resolved=mean_res))]:
        vals = ([fmt(r[k], k) for k in keys] + [fmt(r["resolved"][best], ""), fmt(r["resolved"]["1,inf"], "")]
                + [fmt(r.get(k), k) for k in tail])
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    lines.append("")
    lines.append("sides resolved, mean over clips per (w, sigma): " +
                 ", ".join(f"{k}: {v:.1f}" for k, v in mean_res.items()))
    return "\n".join(lines) + "\n", dict(mean=mean, resolved=mean_res, best=best)


def avatar_shapes(devset: Path) -> dict:
    """Each clip's model shape nearest its avatar (``accuracy.true_shape``), by clip name."""
    sys.path.insert(0, str(HERE))
    from accuracy import true_shape

    manifest = json.loads((devset / "manifest.json").read_text())
    return {e["name"]: true_shape(dict(subject_scales=e["subject"]["scales"])) for e in manifest["clips"]}


def costs_table(rows: dict) -> str:
    keys = ["F track", "F truth", "F truth, its shape", "track < truth"]
    lines = ["", "| clip | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    means = {k: float(np.mean([r["costs"][k] for r in rows.values()])) for k in keys}
    for name, c in list((n, r["costs"]) for n, r in rows.items()) + [("mean", means)]:
        lines.append(f"| {name} | " + " | ".join(f"{100 * c[k]:.0f}%" if k == "track < truth" else f"{c[k]:.3f}"
                                                  for k in keys) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devset", default="data/devset", help="the development set (its clips' truth)")
    ap.add_argument("--tracks", required=True, help="a folder of CLIP.npz tracks (accuracy.py --save-tracks)")
    ap.add_argument("--grid", default="0.1:50,0.3:50,1:50,0.3:100,1:100,1:200", metavar="W:SIGMA,...",
                    help="the (prior weight, sigma mm) pairs tried for the resolved sides")
    ap.add_argument("--out", default="results/error_anatomy.md")
    ap.add_argument("--costs", action="store_true",
                    help="also F of the track and of the truth against the true class maps (the cost or the search)")
    ap.add_argument("--costs-every", type=int, default=4, metavar="K", help="with --costs: every K-th frame")
    args = ap.parse_args(argv)
    import jaxmocap as jm
    from jaxmocap.calibrate.parameters import size_scale

    grid = [tuple(float(v) for v in p.split(":")) for p in args.grid.split(",") if p]
    files = sorted(Path(args.tracks).glob("*.npz"))
    if not files:
        raise SystemExit(f"no tracks in {args.tracks}: run accuracy.py with --save-tracks first")
    shapes = avatar_shapes(Path(args.devset))
    rows = {}
    for f in files:
        clip = Path(args.devset) / "clips" / f.name
        if not clip.exists():
            raise SystemExit(f"{f.name}: no such clip in {args.devset}/clips (the tracks must come from this set)")
        seq = jm.load_sequence(clip)
        tr = dict(np.load(f))
        fi = tr["frame_index"]
        truth = (None, None) if seq.angles is None else (seq.angles[fi], seq.translation[fi])
        rows[f.stem] = clip_anatomy(tr, seq.joints[fi], seq.joint_names, grid, *truth)
        rows[f.stem]["image"] = image_and_size(
            tr, seq.camera, seq.joints[fi], seq.joint_names, None if seq.translation is None else
            seq.translation[fi[0], 2], size_scale(np.asarray(shapes[f.stem], np.float64)))
        if args.costs:
            rows[f.stem]["costs"] = cost_or_search(tr, seq, shapes[f.stem], args.costs_every)
        print(f"{f.stem}: {rows[f.stem]['tracker']:.1f} mm, sides oracle {rows[f.stem]['sides oracle']:.1f}", flush=True)
    md, summary = table(rows, grid)
    md += image_table(rows)
    if args.costs:
        md += costs_table(rows)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(md)
    out.with_suffix(".json").write_text(json.dumps(dict(clips=rows, **summary), indent=1) + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
