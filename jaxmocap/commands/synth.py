"""``jaxmocap synth``: render the GRETA-style synthetic test sequences (thesis 3.6.2),
or any BVH motion capture (``--bvh FILE``, retargeted onto the model by
:mod:`jaxmocap.retarget`), into ``.npz`` files (:func:`jaxmocap.save_sequence`) with
their ground truth and mp4 and contact-sheet previews."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like WIDTHxHEIGHT, e.g. 160x120, got {text!r}") from None
    if w < 32 or h < 24:
        raise argparse.ArgumentTypeError(f"--size {w}x{h} is too small; use at least 32x24")
    return w, h


def _frames(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--frames must be a whole number, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"--frames must be at least 1, got {n}")
    return n


def register(sub) -> argparse.ArgumentParser:
    from ..synth import GESTURES, REFERENCE_FRAMES

    p = sub.add_parser(
        "synth",
        help="render the four GRETA-style synthetic gesture sequences with ground truth",
        description="Render GRETA-style gesture sequences (thesis 3.6.2) with an avatar in a room, "
        "write DIR/<name>.npz and mp4 / contact-sheet previews.",
    )
    p.add_argument("--out", default="data/greta", help="output folder (default: data/greta)")
    p.add_argument("--size", type=_size, default=(160, 120), metavar="WxH", help="frame size (default 160x120)")
    p.add_argument("--frames", type=_frames, default=None,
                   help=f"frames per sequence (default {REFERENCE_FRAMES}; a --bvh sequence: all of its frames)")
    p.add_argument("--seed", type=int, default=0, help="variation of motion, room and noise (default 0)")
    p.add_argument("--gestures", nargs="+", choices=GESTURES, default=list(GESTURES), metavar="GESTURE",
                   help=f"which gestures (default all: {' '.join(GESTURES)})")
    p.add_argument("--illumination-change", nargs="?", type=int, const=True, default=False, metavar="FRAME",
                   help="switch on window sunlight at FRAME (default: half-way); files are named "
                   "<gesture>_illumination")
    p.add_argument("--distance-mm", type=float, default=None, help="root distance from the camera, 1000-2000 mm")
    p.add_argument("--no-previews", action="store_true", help="write only the .npz files")
    g = p.add_argument_group("motion capture (instead of the gestures)")
    g.add_argument("--bvh", metavar="FILE", default=None,
                   help="render this BVH file's motion (retargeted onto the 20-angle model; Bandai Namco, CMU and "
                   "Mixamo-style skeletons) instead of the gestures, at its frame rate resampled to --fps")
    g.add_argument("--fps", type=float, default=25.0, help="frame rate of a --bvh sequence (default 25)")
    g.add_argument("--background", choices=("room", "texture", "skin"), default="room",
                   help="the scene behind a --bvh sequence (default room)")
    g.add_argument("--yaw-deg", type=float, default=0.0,
                   help="the camera this far around the subject's initial facing (default 0: straight in front)")
    p.set_defaults(func=run)
    return p


def run_bvh(args) -> int:
    """``--bvh FILE``: retarget, report, render."""
    from ..io.bvh_read import read_bvh
    from ..retarget import RetargetConfig, resample_motion, retarget
    from ..sequence import save_sequence
    from ..synth import motion_sequence, write_previews

    if not 1.0 <= args.fps <= 120.0:
        raise ValueError(f"--fps must be between 1 and 120, got {args.fps}")
    t0 = time.perf_counter()
    path = Path(args.bvh)
    motion = read_bvh(path)
    distance = 1800.0 if args.distance_mm is None else float(args.distance_mm)
    r = retarget(motion, RetargetConfig(camera_distance_mm=distance, camera_yaw_deg=args.yaw_deg))
    angles, translation = resample_motion(r.angles, r.translation, r.fps, args.fps)
    if args.frames is not None:
        angles, translation = angles[: args.frames], translation[: args.frames]
    rep = r.report
    clipped = {k: v for k, v in rep["clipped_fraction"].items() if v > 0}
    print(f"{path.name}: {motion.n_frames} frames at {motion.fps:.3g} fps, unit {rep['unit_mm']:g} mm; retargeted "
          f"joints {rep['mean_error_mm']:.1f} mm from the BVH's on average (max {rep['max_error_mm']:.1f}); "
          f"{100 * rep['frames_with_a_clipped_angle']:.0f}% of the frames had an angle clipped into Table 2-1"
          + (" (" + ", ".join(f"{k} {100 * v:.0f}%" for k, v in sorted(clipped.items(), key=lambda x: -x[1])) + ")"
             if clipped else ""), flush=True)
    seq = motion_sequence(angles, translation, fps=args.fps, width=args.size[0], height=args.size[1],
                          background=args.background, seed=args.seed, name=path.stem,
                          meta=dict(bvh=str(path), retarget=rep))
    out = Path(args.out)
    saved = save_sequence(out / f"{path.stem}.npz", seq)
    extra = ""
    if not args.no_previews:
        prev = write_previews(seq, out)
        extra = f"  previews {prev['video'].name}, {prev['sheet'].name}"
    print(f"{saved}  {seq.n_frames} frames + {len(seq.background)} background  {args.size[0]}x{args.size[1]}  "
          f"{time.perf_counter() - t0:.1f} s{extra}")
    return 0


def run(args) -> int:
    from ..sequence import save_sequence
    from ..synth import REFERENCE_FRAMES, make_sequence, write_previews

    if args.bvh is not None:
        return run_bvh(args)

    out = Path(args.out)
    width, height = args.size
    change = args.illumination_change  # False, True (half-way) or a frame index
    total = time.perf_counter()
    for gesture in args.gestures:
        t0 = time.perf_counter()
        seq = make_sequence(gesture, seed=args.seed, width=width, height=height,
                            n_frames=REFERENCE_FRAMES if args.frames is None else args.frames,
                            illumination_change=change, distance_mm=args.distance_mm)
        path = save_sequence(out / f"{seq.name}.npz", seq)
        extra = ""
        if not args.no_previews:
            prev = write_previews(seq, out)
            extra = f"  previews {prev['video'].name}, {prev['sheet'].name}"
        k = seq.meta.get("illumination_change_frame")
        light = f"  illumination change at frame {k}" if k is not None else ""
        print(f"{path}  {seq.n_frames} frames + {len(seq.background)} background  {width}x{height}  "
              f"{time.perf_counter() - t0:.1f} s{light}{extra}", flush=True)
    print(f"synth: {len(args.gestures)} sequence(s) in {time.perf_counter() - total:.1f} s -> {out}")
    return 0
