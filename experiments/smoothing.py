"""Sequence refinement (:mod:`jaxmocap.smooth`) on the development set: the first
``--frames`` tracked frames of each clip (from the frame the tracker starts on, the
first that shows a face) tracked by the registration with its defaults (as a user calls
``jaxmocap.track``), then refined jointly with each setting of the sweep, scored before
and after by :func:`jaxmocap.evaluate.motion_errors` (root-relative error and jitter of
elbows and wrists, beside the truth's jitter).

    python experiments/smoothing.py [--devset data/devset] [--split validation] [--clips 3] [--names A,B]
                                    [--frames 40] [--accel-weights 0.3] [--prior-weights 0] [--window 8]
                                    [--stride 4] [--max-steps 20] [--out results/smoothing]

Choose the weights on the validation clips (``--split validation``, the default) and
report on the test clips.  The observations refined against are the ones the tracker
saw (the front end's head tracking makes them depend on the order of the frames), kept
from one loop over the frames; each clip's track and observations are stored
(``OUT/tracks/``) so that a further sweep skips the tracking (``--force`` redoes it).
Results: ``OUT/smoothing_SPLIT.json`` with the settings, one row per clip and setting.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np


def track_with_observations(seq, frames: int, config=None):
    """(Track, observations): ``frames`` frames of ``seq`` tracked by ``config`` (default
    the default registration) from the first frame it starts on (fewer where the clip
    ends first), and the observation of each tracked frame as the tracker saw it."""
    import jaxmocap as jm
    from jaxmocap.camera import working_camera
    from jaxmocap.frontend import Frontend
    from jaxmocap.track import check_frames, resize_to

    config = config or jm.TrackerConfig(progress=False)
    wc = working_camera(seq.camera, config.working_size)
    bg = np.stack([resize_to(b, wc) for b in check_frames(seq.background, seq.camera, "background")])
    frontend = Frontend(config.frontend).learn_background(bg)  # as Session learns it
    seen = []
    observe = frontend.observe

    def recording(frame):
        obs = observe(frame)
        seen.append(obs)
        return obs

    frontend.observe = recording
    session = jm.Session(camera=seq.camera, config=config, frontend=frontend)
    observations = []
    for frame in seq.frames:
        if session.push(frame) is not None:
            observations.append(seen[-1])
            if len(observations) == frames:
                break
    return session.track(), observations


def save_track(path: Path, track, observations) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, angles=track.angles, translation=track.translation, joints=track.joints,
                        region_residual=track.region_residual, edge_residual=track.edge_residual,
                        seconds=track.seconds, shape=track.shape, frame_index=track.frame_index,
                        labels=np.stack([np.asarray(o.labels) for o in observations]),
                        edge_distance_px=np.stack([np.asarray(o.edge_distance_px) for o in observations]),
                        foreground=np.stack([np.asarray(o.foreground) for o in observations]))


def load_track(path: Path, camera):
    import jax.numpy as jnp

    import jaxmocap as jm

    z = np.load(path)
    track = jm.Track(angles=z["angles"], translation=z["translation"], joints=z["joints"],
                     region_residual=z["region_residual"], edge_residual=z["edge_residual"], seconds=z["seconds"],
                     shape=z["shape"], camera=camera, config=jm.TrackerConfig(progress=False),
                     frame_index=z["frame_index"])
    obs = [jm.Observation(labels=jnp.asarray(a), edge_distance_px=jnp.asarray(b), foreground=jnp.asarray(c))
           for a, b, c in zip(z["labels"], z["edge_distance_px"], z["foreground"])]
    return track, obs


def scores(track, seq) -> dict:
    from jaxmocap.evaluate import motion_errors

    s = motion_errors(track.joints, seq.joints[track.frame_index], true_names=seq.joint_names,
                      camera=seq.camera).summary_dict()
    return {k: s[k] for k in ("root_relative_mm", "absolute_mm", "image_px", "mistracked_frames", "jitter_mm",
                              "true_jitter_mm", "jitter_ratio")} | dict(
        region_residual=float(np.mean(track.region_residual)), edge_residual_px=float(np.mean(track.edge_residual)))


def on_limit_fraction(angles) -> float:
    """The share of a track's angles that lie on a Table 2-1 limit."""
    import jaxmocap as jm

    a = np.asarray(angles)
    return float(np.mean(np.isclose(a, jm.ANGLE_MIN_RAD, atol=1e-5) | np.isclose(a, jm.ANGLE_MAX_RAD, atol=1e-5)))


def floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devset", default="data/devset")
    ap.add_argument("--split", default="validation", choices=("validation", "test"))
    ap.add_argument("--clips", type=int, default=3, help="the first N clips of the split")
    ap.add_argument("--names", default="", help="these clips of the split instead (comma-separated)")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--accel-weights", default="0.3")
    ap.add_argument("--prior-weights", default="0")
    ap.add_argument("--window", type=int, default=8)
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--max-steps", type=int, default=20)
    ap.add_argument("--out", default="results/smoothing")
    ap.add_argument("--force", action="store_true", help="track again even where a stored track exists")
    args = ap.parse_args(argv)

    import jaxmocap as jm
    from jaxmocap.camera import working_camera
    from jaxmocap.cli import enable_compile_cache
    from jaxmocap.smooth import SmoothConfig, refine_sequence

    enable_compile_cache()
    out = Path(args.out)
    manifest = json.loads((Path(args.devset) / "manifest.json").read_text())
    clips = [e["name"] for e in manifest["clips"] if e["split"] == args.split]
    if args.names:
        wanted = args.names.split(",")
        unknown = sorted(set(wanted) - set(clips))
        if unknown:
            raise SystemExit(f"--names: not clips of the {args.split} split: {', '.join(unknown)}")
        clips = [c for c in clips if c in wanted]
    else:
        clips = clips[: args.clips]
    base = SmoothConfig(window_frames=args.window, stride_frames=args.stride, max_steps=args.max_steps)
    settings = [dataclasses.replace(base, accel_weight=a, prior_weight=p)
                for a, p in itertools.product(floats(args.accel_weights), floats(args.prior_weights))]
    rows = []
    print("clip | accel_weight | prior_weight | root-relative mm before -> after | jitter mm/frame^2 before -> "
          "after (truth) | F before -> after | refine s", flush=True)
    for name in clips:
        seq = jm.load_sequence(Path(args.devset) / "clips" / f"{name}.npz")
        stored = out / "tracks" / f"{name}_{args.frames}.npz"
        if stored.exists() and not args.force:
            track, obs = load_track(stored, seq.camera)
            track_s = None
        else:
            t0 = time.perf_counter()
            track, obs = track_with_observations(seq, args.frames)
            track_s = time.perf_counter() - t0
            save_track(stored, track, obs)
        before = scores(track, seq)
        wc = working_camera(seq.camera, jm.TrackerConfig().working_size)
        for cfg in settings:
            t0 = time.perf_counter()
            refined = refine_sequence(track, obs, camera=wc, config=cfg)
            refine_s = time.perf_counter() - t0
            after = scores(refined, seq)
            row = dict(clip=name, split=args.split, frames=track.n_frames, start_frame=int(track.frame_index[0]),
                       accel_weight=cfg.accel_weight, prior_weight=cfg.prior_weight, before=before, after=after,
                       track_seconds=track_s, refine_seconds=refine_s,
                       angles_on_a_limit=on_limit_fraction(track.angles),
                       mean_change_base_steps=float(np.mean(np.abs(
                           np.concatenate([refined.angles - track.angles, refined.translation - track.translation],
                                          axis=1) / np.asarray(cfg.base_step)))))
            rows.append(row)
            print(f"{name} | {cfg.accel_weight:g} | {cfg.prior_weight:g} | {before['root_relative_mm']:.1f} -> "
                  f"{after['root_relative_mm']:.1f} | {before['jitter_mm']:.2f} -> {after['jitter_mm']:.2f} "
                  f"({before['true_jitter_mm']:.2f}) | {before['region_residual']:.3f} -> "
                  f"{after['region_residual']:.3f} | {refine_s:.0f}", flush=True)
            out.mkdir(parents=True, exist_ok=True)
            (out / f"smoothing_{args.split}.json").write_text(json.dumps(dict(
                settings=dict(vars(args)) | dict(smooth_config=dataclasses.asdict(base)), rows=rows), indent=1) + "\n")
    for cfg in settings:
        mine = [r for r in rows if r["accel_weight"] == cfg.accel_weight and r["prior_weight"] == cfg.prior_weight]
        mean = lambda side, key: float(np.mean([r[side][key] for r in mine]))  # noqa: E731
        print(f"mean of {len(mine)} clips, accel_weight {cfg.accel_weight:g}, prior_weight {cfg.prior_weight:g}: "
              f"root-relative {mean('before', 'root_relative_mm'):.1f} -> {mean('after', 'root_relative_mm'):.1f} mm, "
              f"jitter {mean('before', 'jitter_mm'):.2f} -> {mean('after', 'jitter_mm'):.2f} "
              f"(truth {mean('before', 'true_jitter_mm'):.2f}) mm/frame^2", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
