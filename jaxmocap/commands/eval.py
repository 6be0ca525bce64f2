"""``jaxmocap eval SEQUENCE.npz``: the errors of a track against a synthetic
sequence's ground truth (thesis 3.6, eqs. 3.16-3.18).

``--track DIR`` (or ``DIR/track.json``) evaluates a track written by ``jaxmocap track
SEQUENCE.npz --out DIR``; without it the sequence is tracked first (with the tracker
settings given here).  Prints the mean 3-D (mm) and 2-D (px) errors of the elbows and
wrists, each joint's errors, the lost frames (3-D error above ``lost_mm``) and the
mistracked frames (residual peaks, :class:`jaxmocap.MistrackCriteria`).  Frames are
matched by their frame number in the sequence.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..body import EVAL_JOINTS, JOINT_NAMES
from ..evaluate import MistrackCriteria, joint_errors
from ..serialize import from_json
from ._options import add_tracker_options, load_initial_pose, tracker_config
from .track import help_text


def register(sub):
    p = sub.add_parser(
        "eval",
        help="print a track's errors against a synthetic sequence's ground truth (tracks it first if needed)",
        description=help_text(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sequence", metavar="SEQUENCE.npz", help="a sequence with ground truth (from `jaxmocap synth`)")
    p.add_argument("--track", metavar="DIR|track.json", default=None,
                   help="the track to evaluate (default: track the sequence now)")
    p.add_argument("--json", metavar="FILE", default=None, help="also write the errors to FILE as JSON")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="when tracking here: also write the outputs of `jaxmocap track --out DIR`")
    p.add_argument("--max-frames", type=int, default=None, metavar="N", help="when tracking here: at most N frames")
    p.add_argument("--initial-pose", default=None, metavar="FILE",
                   help="when tracking here: start from this pose instead of calibrating (a sequence .npz with "
                   "ground truth, e.g. SEQUENCE.npz itself, or a track.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_tracker_options(p)
    p.set_defaults(func=run)
    return p


def per_joint_2d_px(joints_est, joints_true, camera, est_names=JOINT_NAMES, true_names=JOINT_NAMES) -> dict:
    """Mean image-plane error (px) of each evaluated joint."""
    e = np.asarray(joints_est)[:, [tuple(est_names).index(j) for j in EVAL_JOINTS]]
    t = np.asarray(joints_true)[:, [tuple(true_names).index(j) for j in EVAL_JOINTS]]
    d = np.linalg.norm(camera.project_np(e)[0] - camera.project_np(t)[0], axis=-1)
    return {j: float(d[:, k].mean()) for k, j in enumerate(EVAL_JOINTS)}


def evaluate_track(seq, frame, joints, joint_names, F=None, D=None, criteria: MistrackCriteria = MistrackCriteria()):
    """(Errors, per-joint 2-D px) of tracked joints (T, J, 3) at sequence frames ``frame`` (T,)."""
    if seq.joints is None:
        raise ValueError("the sequence has no ground-truth joints: eval needs a synthetic sequence "
                         "(`jaxmocap synth`)")
    frame = np.asarray(frame, np.int64)
    T = len(seq.joints)
    if len(frame) == 0:
        raise ValueError("the track holds zero frames")
    if frame.min() < 0 or frame.max() >= T:
        raise ValueError(f"the track has frame numbers {frame.min()}..{frame.max()} but the sequence has {T} frames "
                         "(0..{}); is it the track of this sequence?".format(T - 1))
    true_names = seq.joint_names or JOINT_NAMES
    err = joint_errors(joints, seq.joints[frame], seq.camera, est_names=joint_names, true_names=true_names,
                       region_residual=F, edge_residual=D, criteria=criteria)
    return err, per_joint_2d_px(joints, seq.joints[frame], seq.camera, joint_names, true_names)


def format_errors(err, per_2d: dict) -> str:
    lines = [err.summary(), f"{'joint':10s} {'3-D mm':>8s} {'2-D px':>8s}"]
    for j in EVAL_JOINTS:
        lines.append(f"{j:10s} {err.per_joint_3d_mm[j]:8.1f} {per_2d[j]:8.2f}")
    return "\n".join(lines)


def _note(msg: str) -> None:
    print(f"jaxmocap eval: {msg}", file=sys.stderr, flush=True)


def run(args) -> int:
    from ..io.sinks import Status, output_sinks
    from ..io.sources import SourceOptions, open_source
    from ..io.trackfile import read_track_json
    from ..sequence import load_sequence
    from .track import run_tracking

    if args.track is not None and (args.out is not None or args.max_frames is not None or args.initial_pose):
        raise ValueError("--out, --max-frames and --initial-pose are for tracking here; they do not go with --track")
    options = SourceOptions(max_frames=args.max_frames)
    seq_path = Path(args.sequence)
    seq = load_sequence(seq_path)
    if seq.joints is None:
        raise ValueError(f"{seq_path} has no ground-truth joints: eval needs a synthetic sequence (`jaxmocap synth`)")
    criteria = MistrackCriteria()
    if args.track is not None:
        d = read_track_json(args.track)
        cam = d.get("camera") or {}
        if (cam.get("width"), cam.get("height")) != (seq.camera.width, seq.camera.height):
            raise ValueError(f"the track {d['path']} was made from {cam.get('width')}x{cam.get('height')} frames but "
                             f"{seq_path} is {seq.camera.width}x{seq.camera.height}; is it the track of this sequence?")
        if isinstance(d.get("config"), dict):  # only its mistrack criteria: older settings layouts still evaluate
            criteria = from_json(MistrackCriteria, d["config"].get("mistrack", {}), f"{d['path']}: config.mistrack")
        frame, joints, names, F, D = d["frame"], d["joints"], tuple(d["joint_names"]), d["F"], d["D_C"]
        source = d["path"]
        if d.get("status") not in (None, "complete"):
            _note(f"note: the track is {d['status']} ({d.get('error')}); evaluating its {len(frame)} frames")
    else:
        config = tracker_config(args)
        init = load_initial_pose(args.initial_pose) if args.initial_pose else None
        sinks = output_sinks(args.out, input=str(seq_path)) if args.out is not None else []
        with open_source(seq_path, options=options, note=_note) as src:
            res = run_tracking(src, sinks, config=config, initial_pose=init, progress=not args.no_progress,
                               note=_note)
        if res.status is not Status.COMPLETE:
            _note(f"note: tracking {res.status.value} ({res.error}); evaluating the {res.n_frames} frames tracked")
        t = res.track
        criteria = config.mistrack
        frame, joints, names, F, D = res.indices, t.joints, t.joint_names, t.region_residual, t.edge_residual
        source = f"tracked now ({res.wall_s:.1f} s)"
    err, per_2d = evaluate_track(seq, frame, joints, names, F, D, criteria)
    print(f"{seq_path.name}: {len(frame)} frames, {source}")
    print(format_errors(err, per_2d))
    if args.json:
        out = {**err.to_dict(), "per_joint_2d_px": per_2d, "n_frames": int(len(frame)),
               "per_frame_3d_mm": err.per_frame_3d_mm.tolist(), "per_frame_2d_px": err.per_frame_2d_px.tolist(),
               "sequence": str(seq_path), "track": source}
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0
