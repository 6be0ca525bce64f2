"""How well the depth uncertainty the tracker reports (``Track.depth_sd_mm``, from the
depth lifting's neighbours, :func:`jaxmocap.lifting.lift_distribution`) describes its
actual depth errors, measured on saved tracks.

    python experiments/depth_uncertainty.py --tracks DIR --devset data/devset [--fit] [--out results/depth_uncertainty]

``DIR`` holds the tracks of one tracker as ``accuracy.py --save-tracks`` writes them
(``OUT/tracks/TRACKER/CLIP.npz``; tracked with the depth lifting on, so that each holds
``depth_sd_mm``).  For each elbow and wrist of every tracked frame the error is the
reported depth relative to the shoulders' midpoint (the benchmark's root) less the true
one, mm, and the reported uncertainty the track's ``depth_sd_mm``.  Reported, over all
the joint-frames of the clips and per clip:

* the share of errors within one and within two reported standard deviations (68.3% and
  95.4% for a calibrated Gaussian);
* ``scale``: the factor the reported values would need for 68.3% of the errors to lie
  within one of them (1 where they are calibrated; on tracks made with
  ``DepthLiftingConfig.spread_scale=1`` it is the value to choose);
* Spearman's rank correlation of the reported value with the error's magnitude, and the
  mean error magnitude and the share within one reported value per quintile of it (does
  a larger uncertainty mark a larger error?).

With ``--fit`` the saved values are taken as the neighbours' raw spread (tracks made with
``--variant NAME=registration:depth_lifting.spread_scale=1,depth_lifting.sd_floor_mm=0``)
and the reported model ``sqrt(floor^2 + (scale x spread)^2)``
(:meth:`jaxmocap.lifting.DepthLiftingConfig.depth_sd_mm`) is fitted to the errors by
maximum likelihood (zero-mean Gaussian errors); the same figures are given for the
fitted model, and the shipped ``sd_floor_mm`` and ``spread_scale`` are these, fitted on
the validation clips.

Written to ``OUT/depth_uncertainty.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: the share of a Gaussian within one standard deviation
ONE_SIGMA = 0.6827


def depth_errors(joints, truth, joint_names) -> np.ndarray:
    """(T, 4) mm: the elbows' and wrists' depth relative to the shoulders' midpoint, the
    estimate's less the truth's (``joints``, ``truth`` (T, J, 3) mm camera frame, both
    with ``joint_names``), in :data:`jaxmocap.lifting.DEPTH_JOINTS` order: the
    benchmark's own (:func:`jaxmocap.evaluate.root_relative_dz_mm`)."""
    from jaxmocap.body import EVAL_JOINTS
    from jaxmocap.evaluate import root_relative_dz_mm
    from jaxmocap.lifting import DEPTH_JOINTS

    assert tuple(DEPTH_JOINTS) == tuple(EVAL_JOINTS)  # the lifted joints are the scored ones
    return root_relative_dz_mm(joints, truth, est_names=joint_names, true_names=joint_names)


def calibration(err, sd) -> dict:
    """Coverage, the calibrating scale, the rank correlation and the error by quintile of
    ``sd`` for errors ``err`` and reported standard deviations ``sd`` (same shape, mm)."""
    from scipy.stats import spearmanr

    e, s = np.abs(np.ravel(err)), np.ravel(sd)
    ok = np.isfinite(e) & np.isfinite(s) & (s > 0)
    e, s = e[ok], s[ok]
    if len(e) < 2:
        raise ValueError("fewer than two joint-frames with an error and a reported uncertainty")
    edges = np.quantile(s, np.linspace(0.0, 1.0, 6))
    bins = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, 4)
    return dict(n=int(len(e)), within_1sd=float(np.mean(e <= s)), within_2sd=float(np.mean(e <= 2 * s)),
                scale=float(np.quantile(e / s, ONE_SIGMA)), spearman=float(spearmanr(s, e)[0]),
                mean_sd_mm=float(s.mean()), mean_abs_error_mm=float(e.mean()),
                by_quintile=[dict(sd_mm=float(s[bins == b].mean()), abs_error_mm=float(e[bins == b].mean()),
                                  within_1sd=float(np.mean(e[bins == b] <= s[bins == b])))
                             for b in range(5) if np.any(bins == b)])


def fit_sd_model(err, spread) -> tuple[float, float]:
    """(floor_mm, scale) of ``sd = sqrt(floor^2 + (scale x spread)^2)`` maximising the
    likelihood of the errors ``err`` (mm) as zero-mean Gaussians of that sd."""
    from scipy.optimize import minimize

    e, s = np.ravel(err), np.ravel(spread)
    ok = np.isfinite(e) & np.isfinite(s)
    e, s = e[ok], s[ok]

    def nll(p):
        v = p[0] ** 2 + (p[1] * s) ** 2 + 1e-6
        return float(np.mean(0.5 * np.log(v) + 0.5 * e ** 2 / v))

    start = [float(np.sqrt(np.mean(e ** 2))) / 2, 1.0]
    res = minimize(nll, start, method="Nelder-Mead", options=dict(xatol=1e-4, fatol=1e-9, maxiter=2000))
    return float(abs(res.x[0])), float(abs(res.x[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tracks", required=True, metavar="DIR",
                    help="saved tracks (accuracy.py --save-tracks) of one tracker, tracked with the depth lifting on")
    ap.add_argument("--devset", default="data/devset", metavar="DIR", help="the development set (default data/devset)")
    ap.add_argument("--fit", action="store_true",
                    help="the saved values are the raw spread: fit the floor and the scale to the errors")
    ap.add_argument("--out", default="results/depth_uncertainty", metavar="DIR")
    args = ap.parse_args(argv)
    files = sorted(Path(args.tracks).glob("*.npz"))
    if not files:
        raise SystemExit(f"--tracks: no saved tracks (*.npz) in {args.tracks}; run accuracy.py --save-tracks")

    import jaxmocap as jm
    from jaxmocap.lifting import DEPTH_JOINTS, DepthLiftingConfig

    clips, errs, sds = {}, [], []
    for f in files:
        clip = Path(args.devset) / "clips" / f.name
        if not clip.is_file():
            raise SystemExit(f"{f.name}: no such clip in {args.devset}/clips (the tracks belong to another devset?)")
        tr = np.load(f)
        if "depth_sd_mm" not in tr.files:
            raise SystemExit(f"{f}: no depth_sd_mm (tracked with the depth lifting off, or saved before it was "
                             "recorded); track again with accuracy.py --save-tracks")
        seq = jm.load_sequence(clip)
        names = [str(n) for n in tr["joint_names"]]
        err = depth_errors(tr["joints"], seq.joints[tr["frame_index"]], names)
        sd = np.asarray(tr["depth_sd_mm"], np.float64)[:, [names.index(j) for j in DEPTH_JOINTS]]
        clips[f.stem] = calibration(err, sd)
        errs.append(err.ravel())
        sds.append(sd.ravel())
        c = clips[f.stem]
        print(f"{f.stem}: within 1 sd {c['within_1sd']:.0%}, 2 sd {c['within_2sd']:.0%}, scale {c['scale']:.2f}, "
              f"rho {c['spearman']:.2f}", flush=True)
    err, sd = np.concatenate(errs), np.concatenate(sds)
    report = dict(tracks=str(args.tracks), all=calibration(err, sd), clips=clips)
    rows = [("all, as saved", report["all"])]
    if args.fit:
        floor, scale = fit_sd_model(err, sd)
        fitted = DepthLiftingConfig(spread_scale=scale, sd_floor_mm=floor)
        report["fitted"] = dict(sd_floor_mm=floor, spread_scale=scale, all=calibration(err, fitted.depth_sd_mm(sd)))
        rows.append((f"all, fitted (floor {floor:.1f} mm, scale {scale:.3f})", report["fitted"]["all"]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "depth_uncertainty.json").write_text(json.dumps(report, indent=1))
    head = [f"{len(clips)} clips ({args.tracks}), the elbows' and wrists' depth relative to the shoulders", "",
            "| clips | joint-frames | within 1 sd | within 2 sd | scale for 68.3% | Spearman | mean sd (mm) | "
            "mean abs error (mm) |", "|---|---|---|---|---|---|---|---|"]
    body = [f"| {k} | {c['n']} | {c['within_1sd']:.1%} | {c['within_2sd']:.1%} | {c['scale']:.2f} | "
            f"{c['spearman']:.2f} | {c['mean_sd_mm']:.1f} | {c['mean_abs_error_mm']:.1f} |"
            for k, c in rows + list(clips.items())]
    quint = []
    for k, c in rows:
        quint += ["", f"{k}, by quintile of the reported sd:", "",
                  "| quintile | mean sd (mm) | mean abs error (mm) | within 1 sd |", "|---|---|---|---|"]
        quint += [f"| {i + 1} | {q['sd_mm']:.1f} | {q['abs_error_mm']:.1f} | {q['within_1sd']:.1%} |"
                  for i, q in enumerate(c["by_quintile"])]
    (out / "depth_uncertainty.md").write_text("\n".join(head + body + quint) + "\n")
    print("\n".join(head + body[:len(rows)] + quint))
    return 0


if __name__ == "__main__":
    sys.exit(main())
