"""The README's results table (issue 4): per GRETA-style sequence, the 3-D error of
elbows and wrists (mm), the 2-D error (px), lost and mistracked frames and frames per
second of three single-hypothesis trackers, measured side by side in one run:

* ``region``: the region step alone (F), ``R + E`` iterations;
* ``region+edge``: the two-step registration at the allocation curve's optimum for the
  time of ``R + E`` region iterations (from ``jaxmocap/data/allocation.json`` if installed, else the defaults);
* ``region+gradient``: the region step (``R`` iterations) then BFGS on the soft costs;
* ``region-long`` (on request): the region step alone with ``--long-region-iters`` iterations
  and no early stop, about the gradient tracker's time per frame (the equal-wall-time
  comparison of the simplex and the gradient refinement; compare the fps columns).

Every run goes through the image front end (background model, face colour models,
segmentation) on the rendered frames and starts from the true first pose (calibration is
measured separately by ``experiments/calibration.py``).  Frames per second is the median
over frames after the first (compilation excluded), front end included.

    python experiments/tracker_table.py                    # 4 sequences x 165 frames
    python experiments/tracker_table.py --frames 40        # quicker

Each (sequence, tracker) pair is a job of :mod:`jaxmocap.studies` (``--workers``,
``--ray ADDRESS``; stored under ``OUT/tracker_table/runs/``, a rerun skips finished
ones).  On the process pool each job has one XLA thread: for frames per second as in the
README's table (one tracker on both cores) run with ``--workers 0``.  Writes
``OUT/tracker_table.json`` and ``OUT/tracker_table.md`` from the stored results.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

import jaxmocap as jm
from jaxmocap.register import GradientConfig, RegistrationConfig
from jaxmocap.synth import make_sequence
from jaxmocap.track import TrackerConfig, track

GESTURES = ("raising_arms", "joy", "exclaiming", "asking")


def configs(total: int, gradient_region: int, long_region: int = 1500):
    base = RegistrationConfig()
    try:
        from jaxmocap.allocation import AllocationCurve

        curve = AllocationCurve.load_default()
        # the same time as ``total`` region iterations, split at the curve's optimum
        budget_ms = total * curve.rho_region_ms
        two_step = curve.config_for_budget(budget_ms, base)
        alloc_note = f"allocation curve at {budget_ms:.0f} ms"
    except (FileNotFoundError, OSError, ValueError) as e:
        print(f"no installed allocation curve ({e}); region+edge uses the default split", file=sys.stderr)
        region = base.region_iters * total // (base.region_iters + base.edge_iters)
        two_step = dataclasses.replace(base, region_iters=region, edge_iters=total - region)
        alloc_note = "defaults"
    return {
        "region": dataclasses.replace(base, region_iters=total, edge_iters=0),
        "region+edge": two_step,
        "region+gradient": dataclasses.replace(base, region_iters=gradient_region, edge_iters=0,
                                               gradient=GradientConfig()),
        # the simplex given about the gradient tracker's time per frame (no early stop)
        "region-long": dataclasses.replace(base, region_iters=long_region, edge_iters=0, rtol=0.0),
    }, alloc_note


def row_job(sequence: str, tracker: str, registration: dict, frames: int, seed: int = 0) -> dict:
    """A study job: one tracker (its RegistrationConfig as JSON) on one GRETA-style sequence."""
    import time

    from jaxmocap.serialize import from_json

    reg = from_json(RegistrationConfig, registration)
    seq = make_sequence(sequence, seed=seed, n_frames=frames)
    cfg = TrackerConfig(registration=reg, progress=False)
    t0 = time.perf_counter()
    tr = track(seq.frames, camera=seq.camera, background=seq.background, config=cfg,
               initial_pose=(seq.angles[0], seq.translation[0]))
    wall = time.perf_counter() - t0
    err = tr.errors(seq)
    fps = float(np.median(1.0 / tr.seconds[1:])) if tr.n_frames > 1 else float("nan")
    return dict(sequence=sequence, tracker=tracker, region_iters=reg.region_iters, edge_iters=reg.edge_iters,
                mean_3d_mm=err.mean_3d_mm, mean_2d_px=err.mean_2d_px, lost_frames=err.lost_frames,
                mistracked_frames=err.mistracked_frames, frames=tr.n_frames, fps=fps, wall_s=wall,
                mean_F=float(np.mean(tr.region_residual)), mean_D_px=float(np.mean(tr.edge_residual)))


def table(rows: list[dict]) -> str:
    lines = ["| sequence | tracker | iterations (R/E) | 3-D error (mm) | 2-D error (px) | lost | mistracked | fps |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        it = f"{r['region_iters']}/{r['edge_iters']}" + (" + BFGS" if r["tracker"] == "region+gradient" else "")
        lines.append(f"| {r['sequence']} | {r['tracker']} | {it} | {r['mean_3d_mm']:.1f} | {r['mean_2d_px']:.2f} | "
                     f"{r['lost_frames']}/{r['frames']} | {r['mistracked_frames']}/{r['frames']} | {r['fps']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    from jaxmocap import studies
    from jaxmocap.serialize import to_json

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=165)
    ap.add_argument("--gestures", default=",".join(GESTURES))
    ap.add_argument("--total-iters", type=int, default=180, help="region + edge iterations per frame")
    ap.add_argument("--gradient-region-iters", type=int, default=120,
                    help="region iterations before the gradient refinement")
    ap.add_argument("--long-region-iters", type=int, default=1500,
                    help="region iterations (no early stop) of the region-long row: the simplex at about the "
                         "gradient tracker's time per frame")
    ap.add_argument("--trackers", default="region,region+edge,region+gradient",
                    help="which rows to run (also: region-long, for the equal-wall-time comparison)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results")
    studies.add_arguments(ap)
    args = ap.parse_args(argv)

    cfgs, alloc_note = configs(args.total_iters, args.gradient_region_iters, args.long_region_iters)
    cfgs = {k: v for k, v in cfgs.items() if k in args.trackers.split(",")}
    print("trackers: " + "; ".join(f"{k}: region {c.region_iters}, edge {c.edge_iters}"
                                   f"{', gradient BFGS ' + str(c.gradient.max_steps) + ' steps' if c.gradient else ''}"
                                   for k, c in cfgs.items()) + f" (region+edge split from the {alloc_note})")
    out = Path(args.out)
    jobs = [studies.Job(f"{g}/{name}", "tracker_table:row_job",
                        dict(sequence=g, tracker=name, registration=to_json(reg), frames=args.frames, seed=args.seed),
                        path=(str(Path(__file__).resolve().parent),))
            for g in args.gestures.split(",") for name, reg in cfgs.items()]
    rows = [r["result"] for r in studies.run_from_args(jobs, out / "tracker_table", args)]
    for r in rows:
        print(f"{r['sequence']:13s} {r['tracker']:16s} 3-D {r['mean_3d_mm']:6.1f} mm  2-D {r['mean_2d_px']:5.2f} px  "
              f"lost {r['lost_frames']:3d}  mistracked {r['mistracked_frames']:3d}/{r['frames']}  "
              f"F {r['mean_F']:.3f}  D {r['mean_D_px']:.2f} px  {r['fps']:5.1f} fps  ({r['wall_s']:.0f} s)")
    (out / "tracker_table.json").write_text(json.dumps(dict(rows=rows, allocation=alloc_note,
                                                            total_iters=args.total_iters), indent=2))
    md = table(rows)
    (out / "tracker_table.md").write_text(md)
    print(md)
    print(f"wrote {out / 'tracker_table.json'} and {out / 'tracker_table.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
