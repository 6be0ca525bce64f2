"""The particle filter's ablation (thesis Figures 4-11 to 4-17, extended): CONDENSATION
alone, then each heuristic added in turn (deterministic resampling, partitioned
sampling, local optimisation, kinematic jumps, the end-effector diffusion, the pose
prior), each removed from the full set, the full set at 100, 200, 500 and 1,000
particles, and the offline smoothing: the filter's defaults followed by
``jaxmocap.smooth.refine_sequence`` (``default+smoothing``, scored beside the same run's
unrefined track, ``default``); root-relative error, mistracked frames, jitter and time
per frame on the development set and the GRETA-style four.

    python experiments/ablation.py [--devset data/devset] [--split validation] [--frames N] [--clips N]
                                   [--only NAME,NAME] [--out results/ablation]

Every run is :func:`experiments.accuracy.run_tracker` (``jaxmocap.track`` with the
variant's config, the first frame calibrated, 320x240 frames at 160x120), one job of
:mod:`jaxmocap.studies` per (variant, clip) on a local process pool (``--workers``) or a
Ray cluster (``--ray ADDRESS``); each result is written as it finishes
(``OUT/runs/VARIANT/CLIP.json``) and a rerun skips finished ones, so an interrupted
study loses nothing.  The table (``OUT/ablation.md``) and the
plots (``OUT/ablation.png``: error and time per frame of every variant;
``OUT/particles.png``: against the number of particles) are made from the stored
results alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

#: the heuristics in the order the thesis adds them, each as the fields that turn it on
HEURISTICS = {
    "deterministic": dict(deterministic_resampling=True),
    "partitioned": dict(partitioned_sampling=True),
    "local": dict(local_optimisation=True),
    "jumps": dict(jump_fraction=0.1),
    "effector": dict(effector_fraction=0.3),
    "prior": dict(prior_weight=0.5),
}
#: each heuristic off: its switches False, its shares and weights 0
OFF = {name: {field: (False if isinstance(value, bool) else 0.0) for field, value in on.items()}
       for name, on in HEURISTICS.items()}
PARTICLES = (100, 200, 500, 1000)
#: the filter's defaults (the validation's best variant) followed by the offline sequence
#: refinement (``jaxmocap.smooth.refine_sequence``, its defaults); the same run also
#: scores the filter's track before the refinement as ``default``
SMOOTHED = "default+smoothing"


def variants(n_particles: int = 200) -> dict:
    """name -> ParticleFilterConfig of every run of the study."""
    from jaxmocap.filter import ParticleFilterConfig

    none = ParticleFilterConfig(n_particles=n_particles)
    for off in OFF.values():
        none = dataclasses.replace(none, **off)
    out = {"condensation": none}
    cfg = none
    for name, on in HEURISTICS.items():  # cumulative, as the thesis adds them
        cfg = dataclasses.replace(cfg, **on)
        out[f"+{name}"] = cfg
    full = cfg
    for name, off in OFF.items():
        out[f"full-{name}"] = dataclasses.replace(full, **off)
    for n in PARTICLES:
        out[f"full@{n}"] = dataclasses.replace(full, n_particles=n)
    out[SMOOTHED] = ParticleFilterConfig(n_particles=n_particles)
    return out


def tracker_config(filter_config):
    import jaxmocap as jm

    return jm.TrackerConfig(particle_filter=filter_config, progress=False)


def variant_job(variant: str, filter_config: dict, clip: dict, frames: int | None = None) -> dict:
    """A study job: one variant (its ParticleFilterConfig as JSON) on one clip."""
    import accuracy

    from jaxmocap.filter import ParticleFilterConfig
    from jaxmocap.serialize import from_json

    cfg = from_json(ParticleFilterConfig, filter_config)
    if variant == SMOOTHED:
        row = smoothed_run(variant, tracker_config(cfg), clip, frames)
    else:
        row = accuracy.run_tracker(variant, tracker_config(cfg), clip, frames)
    for r in (row, row.get("before", {})):
        r["particles"] = cfg.n_particles
    row["filter_config"] = dataclasses.asdict(cfg)
    return row


def smoothed_run(name: str, config, clip: dict, frames: int | None) -> dict:
    """The tracker on the clip's first ``frames`` frames (as ``accuracy.run_tracker``
    gives them to ``jaxmocap.track``), then ``refine_sequence`` over the frames it
    tracked against the observations it saw: the row scores the refined track (its
    seconds per frame: the tracker's median plus the refinement's mean share), and
    ``before`` the tracker's own."""
    import time

    import accuracy
    import smoothing

    from jaxmocap.camera import working_camera
    from jaxmocap.smooth import SmoothConfig, refine_sequence

    seq, T, row = accuracy.clip_row(name, clip, frames)
    seq = dataclasses.replace(seq, frames=seq.frames[:T])
    t0 = time.perf_counter()
    try:
        tr, obs = smoothing.track_with_observations(seq, T, config)
    except Exception as e:  # the start failed: no face, the calibration, the background
        return accuracy.start_failed(row, e, t0)
    row["status"] = "complete"
    before = accuracy.score_track(dict(row, tracker="default"), tr, seq)
    if before["status"] == "start_failed":
        return before
    t1 = time.perf_counter()
    refined = refine_sequence(tr, obs, camera=working_camera(seq.camera, config.working_size), config=SmoothConfig())
    refine_s = time.perf_counter() - t1
    row = accuracy.score_track(row, refined, seq)
    row.update(wall_s=time.perf_counter() - t0, refine_seconds=refine_s, before=before,
               seconds_per_frame=row["seconds_per_frame"] + refine_s / tr.n_frames)
    row["fps"] = 1.0 / row["seconds_per_frame"]
    return row


def jobs(names: list[str], todo: list[dict], frames: int | None) -> list:
    from jaxmocap.serialize import to_json
    from jaxmocap.studies import Job

    every = variants()
    return [Job(f"{name}/{clip['name']}", "ablation:variant_job",
                dict(variant=name, filter_config=to_json(every[name]), clip=clip, frames=frames), path=(str(HERE),))
            for name in names for clip in todo]


def with_unrefined(results: list[dict], names: list[str]) -> tuple[list[dict], list[str]]:
    """The smoothed runs' tracks before their refinement added as the rows of
    ``default``, listed before the smoothed variant (same frames, same run)."""
    if SMOOTHED not in names:
        return results, names
    before = [r["before"] for r in results if r["tracker"] == SMOOTHED and "before" in r]
    names = list(names)
    names.insert(names.index(SMOOTHED), "default")
    return results + before, names


def table(results: list[dict], names: list[str]) -> str:
    from jaxmocap.evaluate import summarise_clips

    lines = ["| variant | particles | set | clips | root-relative (mm) | mistracked | jitter / truth's | s per frame |",
             "|---|---|---|---|---|---|---|---|"]
    for name in names:
        for group in ("validation", "test", "greta"):
            rows = [r for r in results if r["tracker"] == name and r["split"] == group and r["status"] != "start_failed"]
            if not rows:
                continue
            s = summarise_clips({r["clip"]: r for r in rows})
            spf = float(np.median([r["seconds_per_frame"] for r in rows]))
            lines.append(f"| {name} | {rows[0].get('particles', '')} | {group} | {len(rows)} | "
                         f"{s['root_relative_mm']:.1f} | {100 * s['mistracked_fraction']:.1f}% | "
                         f"{s['jitter_mm']:.2f} / {s['true_jitter_mm']:.2f} | {spf:.3f} |")
    return "\n".join(lines) + "\n"


def plot(results: list[dict], names: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxmocap.evaluate import summarise_clips

    def summary(name):
        rows = [r for r in results if r["tracker"] == name and r["status"] != "start_failed"]
        if not rows:
            return None
        s = summarise_clips({r["clip"]: r for r in rows})
        return s["root_relative_mm"], float(np.median([r["seconds_per_frame"] for r in rows]))

    have = [(n, summary(n)) for n in names if summary(n) is not None and "@" not in n]
    if have:
        fig, ax = plt.subplots(1, 2, figsize=(11, 4))
        ax[0].barh([n for n, _ in have], [s[0] for _, s in have])
        ax[0].set_xlabel("root-relative error of elbows and wrists (mm)")
        ax[1].barh([n for n, _ in have], [s[1] for _, s in have])
        ax[1].set_xlabel("seconds per frame (median; log scale)")
        ax[1].set_xscale("log")  # the offline smoothing costs 20x a filter step
        ax[1].set_yticks([])
        fig.tight_layout()
        fig.savefig(out / "ablation.png", dpi=100)
        plt.close(fig)
    counts = [(int(n.split("@")[1]), summary(n)) for n in names if "@" in n and summary(n) is not None]
    if counts:
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.plot([c for c, _ in counts], [s[0] for _, s in counts], "o-")
        ax.set_xscale("log")
        ax.set_xlabel("particles")
        ax.set_ylabel("root-relative error (mm)")
        for c, s in counts:
            ax.annotate(f"{s[1]:.2f} s/frame", (c, s[0]), textcoords="offset points", xytext=(4, 4), fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "particles.png", dpi=100)
        plt.close(fig)


def main(argv=None) -> int:
    import accuracy

    from jaxmocap import studies

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devset", default="data/devset")
    ap.add_argument("--split", default="validation", choices=("all", "validation", "test"))
    ap.add_argument("--clips", type=int, default=None, help="only the first N clips of the split")
    ap.add_argument("--no-greta", dest="greta", action="store_false")
    ap.add_argument("--frames", type=int, default=None, help="at most N frames per clip")
    ap.add_argument("--only", default="", help="comma-separated variant names (default: all)")
    ap.add_argument("--out", default="results/ablation")
    studies.add_arguments(ap)
    args = ap.parse_args(argv)
    out = Path(args.out)
    todo = accuracy.clips(args)
    every = variants()
    names = [n for n in args.only.split(",") if n] or list(every)
    unknown = [n for n in names if n not in every]
    if unknown:
        raise SystemExit(f"--only: unknown variants {', '.join(unknown)}; known: {', '.join(every)}")
    results = [r["result"] for r in studies.run_from_args(jobs(names, todo, args.frames), out, args)]
    results, names = with_unrefined(results, names)
    md = table(results, names)
    (out / "ablation.md").write_text(md)
    plot(results, names, out)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
