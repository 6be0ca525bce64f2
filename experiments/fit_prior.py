"""Fit the shipped pose prior (:mod:`jaxmocap.prior`): a Gaussian mixture over the 20
Table 2-1 angles of real human motion.

    python experiments/fit_prior.py --mirror DIR [--devset data/devset] [--out jaxmocap/data/pose_prior.npz]
                                    [--seed 0] [--components 1,2,4,8,16,32]

``DIR`` is a clone (or a git directory) of BandaiNamcoResearchInc/Bandai-Namco-Research-
Motiondataset; only its allowed contents are listed and read (:mod:`motion_data`; the
reserved ones never are). Every take that the development set uses (the ``source`` of
each clip in ``DEVSET/manifest.json``, test and validation) is left out, so that the
prior has not seen the motion it is evaluated on. Of the rest, at most
``--takes-per-group`` takes per (dataset, content, style) are drawn with ``--seed``
(dataset 2 has about 35 takes of each of its 28 walks and runs, dataset 1 one or two of
each of its 13 contents and 15 styles: the cap keeps the walks from outweighing the
rest, and the run short).

Each take is subsampled to ``--fps`` (10) before it is retargeted (:func:`jaxmocap.
retarget.retarget`; the per-frame angles are the same as those of the full-rate take to
a fraction of a degree), its length cut to a multiple of 8 frames (the retargeter's
report runs a JAX program per clip length; shared lengths share its compilation), the
camera placed as the development set places it: up to 25 degrees around the subject's
initial facing, drawn per take, which is all that moves the angles (vl5 torsion).

A share of the takes (``--holdout``, 25 %) is held out; a mixture of each size in
``--components`` is fitted to the frames of the others and scored by the mean
log-likelihood of the held-out frames (nats per pose, radians); the size of the best
score is refitted to all frames and written to ``--out`` with what the fit recorded
(:func:`jaxmocap.prior.load_info`).  About 2-3 minutes on 2 cores (104-189 s measured).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from make_devset import MAX_YAW_DEG  # noqa: E402
from motion_data import CREDIT, Mirror, check_allowed  # noqa: E402

LENGTH_MULTIPLE = 8


def mass_inside_limits(prior, n: int, seed: int) -> float:
    """The share of the mixture's mass inside the Table 2-1 box (``n`` samples)."""
    from jaxmocap.body import within_limits

    rng = np.random.default_rng([seed, 0xB0C])
    w = np.asarray(prior.weights, np.float64)
    L = np.asarray(prior.precision_cholesky_per_rad, np.float64)
    counts = rng.multinomial(n, w / w.sum())
    inside = 0
    for mu, L_k, m in zip(np.asarray(prior.means_rad, np.float64), L, counts):
        z = rng.normal(size=(L_k.shape[0], m))
        inside += int(within_limits(mu + np.linalg.solve(L_k.T, z).T).sum())  # covariance (L L^T)^-1
    return inside / n


def devset_sources(devset) -> set[str]:
    """The ``source`` of every clip of the development set (a folder or its manifest)."""
    p = Path(devset)
    manifest = p / "manifest.json" if p.is_dir() else p
    if not manifest.is_file():
        raise SystemExit(f"--devset: no development-set manifest at {manifest}; the takes it uses must be left out "
                         "(build it with experiments/make_devset.py or point --devset at it)")
    clips = json.loads(manifest.read_text())["clips"]
    return {c["source"] for c in clips}


def select_takes(files: list[str], excluded: set[str], per_group: int, seed: int) -> list[str]:
    """Up to ``per_group`` of the files of each (dataset, content, style), drawn with
    ``seed``, none of ``excluded``; sorted."""
    groups: dict[tuple, list[str]] = {}
    for f in files:
        if f not in excluded:
            info = check_allowed(f)
            groups.setdefault((info["dataset"], info["content"], info["style"]), []).append(f)
    rng = np.random.default_rng([seed, 0x9A1])
    picked = []
    for key in sorted(groups):
        names = sorted(groups[key])
        picked += [names[i] for i in rng.permutation(len(names))[:per_group]]
    return sorted(picked)


def drawn_takes(mirror_dir, devset, per_group: int, seed: int) -> tuple[Mirror, list[str], set[str], list[str]]:
    """(the mirror, its allowed files, the development set's takes among them, the takes
    drawn: at most ``per_group`` per (dataset, content, style), none of the development
    set's); says what it drew."""
    mirror = Mirror(mirror_dir)
    files = mirror.allowed_files()
    excluded = devset_sources(devset)
    takes = select_takes(files, excluded, per_group, seed)
    print(f"{len(files)} allowed takes, {sum(f in excluded for f in files)} used by the development set left out "
          f"({len(excluded)} sources), {len(takes)} drawn (at most {per_group} per group)", flush=True)
    return mirror, files, excluded, takes


def or_skipped(load, name: str, skipped: list[str]):
    """``load()``, or None with the reason appended to ``skipped`` when the take is not in
    the mirror (a partial snapshot) or cannot be used (too short)."""
    try:
        return load()
    except FileNotFoundError:
        skipped.append(f"{Path(name).name}: its content is not in the mirror (a partial snapshot)")
    except ValueError as e:
        skipped.append(f"{Path(name).name}: {str(e).removeprefix(name + ': ')}")
    return None


def take_motion(mirror: Mirror, name: str, fps: float, config):
    """The take at about ``fps``, its length cut to a multiple of LENGTH_MULTIPLE frames,
    retargeted onto the model with ``config`` (:class:`jaxmocap.retarget.RetargetConfig`):
    a :class:`jaxmocap.retarget.Retargeted`."""
    from jaxmocap.io.bvh_read import read_bvh
    from jaxmocap.retarget import retarget

    motion = read_bvh(mirror.read_text(name))
    step = max(1, int(round(motion.fps / fps)))
    n = (len(motion.motion[::step]) // LENGTH_MULTIPLE) * LENGTH_MULTIPLE
    if n < LENGTH_MULTIPLE:
        raise ValueError(f"{name}: too short ({motion.n_frames} frames)")
    motion = dataclasses.replace(motion, motion=motion.motion[::step][:n], frame_time=motion.frame_time * step)
    return retarget(motion, config)


def take_angles(mirror: Mirror, name: str, fps: float, yaw_deg: float) -> tuple[np.ndarray, dict]:
    """The take's Table 2-1 angles (T, 20) rad at about ``fps``, and its retarget report."""
    from jaxmocap.retarget import RetargetConfig

    # the root's travel moves no angle
    r = take_motion(mirror, name, fps, RetargetConfig(camera_yaw_deg=yaw_deg, remove_travel=False))
    return r.angles, r.report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mirror", required=True, metavar="DIR", help="a clone or git directory of the motion dataset")
    ap.add_argument("--devset", default="data/devset", metavar="DIR",
                    help="the development set (its manifest.json): its takes are left out (default data/devset)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "jaxmocap" / "data" / "pose_prior.npz"),
                    help="the prior file to write (default: the package's jaxmocap/data/pose_prior.npz)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--components", default="1,2,4,8,16,32", help="mixture sizes to compare (default 1,2,4,8,16,32)")
    ap.add_argument("--fps", type=float, default=10.0, help="frames per second kept of each take (default 10)")
    ap.add_argument("--holdout", type=float, default=0.25,
                    help="share of the takes held out to choose K (default 0.25)")
    ap.add_argument("--takes-per-group", type=int, default=10,
                    help="at most this many takes per (dataset, content, style) (default 10)")
    args = ap.parse_args(argv)
    components = sorted({int(k) for k in args.components.split(",")})
    if not components or components[0] < 1:
        raise SystemExit("--components: positive integers, e.g. 1,2,4,8")
    if not 0 < args.holdout < 1:
        raise SystemExit("--holdout must be in (0, 1)")

    import jax

    from jaxmocap.prior import VARIANCE_FLOOR_RAD2, fit_prior, log_density, save

    t_start = time.perf_counter()
    mirror, files, excluded, takes = drawn_takes(args.mirror, args.devset, args.takes_per_group, args.seed)
    n_excluded = sum(f in excluded for f in files)

    rng = np.random.default_rng([args.seed, 0x7A3])
    yaws_deg = rng.uniform(-MAX_YAW_DEG, MAX_YAW_DEG, size=len(takes))
    angles, used, skipped, errors_mm = [], [], [], []
    for i, (name, yaw) in enumerate(zip(takes, yaws_deg)):
        got = or_skipped(lambda: take_angles(mirror, name, args.fps, float(yaw)), name, skipped)
        if got is None:
            continue
        a, report = got
        angles.append(a)
        used.append(name)
        errors_mm.append(report["mean_error_mm"])
        if (i + 1) % 50 == 0:
            print(f"  {i + 1}/{len(takes)} takes retargeted, {time.perf_counter() - t_start:.0f} s", flush=True)
    for s in skipped:
        print(f"skipped {s}", flush=True)
    t_retarget = time.perf_counter() - t_start

    order = np.random.default_rng([args.seed, 0x5E1]).permutation(len(used))
    n_held = max(1, int(round(args.holdout * len(used))))
    held = np.zeros(len(used), bool)
    held[order[:n_held]] = True
    x_train = np.concatenate([a for a, h in zip(angles, held) if not h])
    x_held = np.concatenate([a for a, h in zip(angles, held) if h])
    x_all = np.concatenate(angles)
    print(f"{len(used)} takes, {len(x_all)} frames at {args.fps:g} fps ({t_retarget:.0f} s); "
          f"training {len(used) - n_held} takes / {len(x_train)} frames, held out {n_held} takes / {len(x_held)} "
          f"frames; retargeted joints {np.median(errors_mm):.1f} mm from the BVH's (median over takes)", flush=True)

    mean_log_density = jax.jit(lambda prior, x: log_density(prior, x).mean())
    table = []
    print(f"\n{'K':>4} {'train':>9} {'held out':>9} {'fit s':>6}   (mean log-likelihood, nats per pose, rad)")
    for k in components:
        t0 = time.perf_counter()
        prior = fit_prior(x_train, k, args.seed)
        dt = time.perf_counter() - t0
        row = dict(k=k, train_mean_loglik=float(mean_log_density(prior, x_train)),
                   heldout_mean_loglik=float(mean_log_density(prior, x_held)), fit_s=round(dt, 1))
        table.append(row)
        print(f"{k:>4} {row['train_mean_loglik']:>9.2f} {row['heldout_mean_loglik']:>9.2f} {dt:>6.1f}", flush=True)
    best = max(table, key=lambda r: r["heldout_mean_loglik"])
    k = best["k"]

    prior = fit_prior(x_all, k, args.seed)
    info = dict(
        n_components=k, seed=args.seed, variance_floor_rad2=VARIANCE_FLOOR_RAD2,
        heldout_mean_loglik=best["heldout_mean_loglik"],
        heldout_note="mean log density (nats per pose, rad) of the held-out takes' frames under the K-component "
                     "mixture fitted to the training takes; the shipped mixture is that K refitted to all takes",
        selection=table, all_takes_mean_loglik=float(mean_log_density(prior, x_all)),
        mass_inside_table_2_1=mass_inside_limits(prior, 100_000, args.seed),
        takes=len(used), frames=int(len(x_all)), fps=args.fps, takes_heldout=int(n_held),
        frames_heldout=int(len(x_held)), takes_per_group=args.takes_per_group, takes_allowed=len(files),
        takes_excluded_devset=int(n_excluded), devset_sources=sorted(excluded), takes_skipped=skipped,
        camera_yaw_deg=[-MAX_YAW_DEG, MAX_YAW_DEG], retarget_median_error_mm=float(np.median(errors_mm)),
        angles_rad="Table 2-1 order (jaxmocap.body.ANGLE_NAMES)", credit=CREDIT,
        script="experiments/fit_prior.py",
    )
    save(args.out, prior, info)
    print(f"\nK = {k} (held-out {best['heldout_mean_loglik']:.2f}); refitted to all {len(x_all)} frames "
          f"(mean {info['all_takes_mean_loglik']:.2f}, {100 * info['mass_inside_table_2_1']:.0f} % of its mass inside "
          f"Table 2-1); wrote {args.out} ({Path(args.out).stat().st_size / 1024:.0f} KiB) "
          f"in {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
