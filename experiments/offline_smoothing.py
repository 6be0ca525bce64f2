"""Zero-phase smoothing of whole tracks (``TrackerConfig.offline_smoothing_frames``,
:func:`jaxmocap.smooth.local_linear`) against the causal output smoothing
(``TrackerConfig.output_smoothing``), on a tracker's own estimates.

The tracks are those ``accuracy.py --save-tracks`` keeps, run with both smoothings
off, so that they are the tracker's estimates as it went on from them (the tracking is
the same with any output smoothing):

    python experiments/accuracy.py --devset data/devset --split validation --frames 60 \\
        --trackers r0 --variant r0=registration:output_smoothing=0,offline_smoothing_frames=0 \\
        --no-greta --save-tracks --out results/raw
    python experiments/offline_smoothing.py --devset data/devset --tracks results/raw/tracks/r0 \\
        [--sigmas 0.5,1,1.5,2,3,4] [--causal 0.5] [--out results/offline_smoothing.json]

Each setting's tracks are scored by :func:`jaxmocap.evaluate.motion_errors` against
the clips' truth (root-relative, its depth part, 2-D error, mistracked frames, jitter
beside the truth's), the mean over the clips printed as a table.  Choose on the
validation clips, report on the test clips.  A few seconds per setting.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def causal(values: np.ndarray, s: float) -> np.ndarray:
    """The exponential smoothing ``Session`` reports: ``(1 - s) x`` each row ``+ s x`` the
    previous output."""
    out = np.array(values, np.float64)
    for i in range(1, len(out)):
        out[i] = (1.0 - s) * out[i] + s * out[i - 1]
    return out


def smoothed_joints(track: dict, setting: tuple[str, float]) -> np.ndarray:
    """(T, J, 3) mm: the joints of ``track`` (a saved track's arrays) with its angles and
    translations smoothed by ``setting``: ("none", 0), ("causal", s) or ("offline", sigma),
    the last as :func:`jaxmocap.track` reports it (:func:`jaxmocap.smooth.smooth_track_offline`)."""
    import jaxmocap as jm
    from jaxmocap.smooth import joints_of_poses, smooth_track_offline

    kind, v = setting
    a, t = track["angles"], track["translation"]
    if kind == "causal":
        a, t = causal(a, v), causal(t, v)
    joints = joints_of_poses(a, t, track["shape"])
    if kind != "offline":
        return joints
    T = len(a)
    tr = jm.Track(angles=a, translation=t, joints=joints, region_residual=np.zeros(T), edge_residual=np.zeros(T),
                  seconds=np.zeros(T), shape=track["shape"], camera=jm.Camera.default(),
                  frame_index=track["frame_index"])
    return smooth_track_offline(tr, v).joints  # sigma 0 keeps the track's own joints


def score(track: dict, seq, setting) -> dict:
    from jaxmocap.evaluate import motion_errors

    joints = smoothed_joints(track, setting)
    err = motion_errors(joints, seq.joints[track["frame_index"]], true_names=seq.joint_names, camera=seq.camera)
    return err.summary_dict()


def main(argv=None) -> int:
    import jaxmocap as jm

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devset", default="data/devset")
    ap.add_argument("--tracks", required=True, help="a folder of accuracy.py --save-tracks tracks (CLIP.npz)")
    ap.add_argument("--sigmas", default="0.5,1,1.5,2,3,4", help="offline smoothing, Gaussian sigma in frames")
    ap.add_argument("--causal", default="0.5", help="causal output smoothing settings s to score beside them")
    ap.add_argument("--greta", default=None, metavar="DIR",
                    help="the GRETA-style sequences of the accuracy run (its OUT/greta), for tracks greta_NAME")
    ap.add_argument("--out", default="results/offline_smoothing.json")
    args = ap.parse_args(argv)

    def clip_path(stem: str) -> Path:
        if stem.startswith("greta_"):
            if args.greta is None:
                raise SystemExit(f"track {stem}: give --greta DIR (the accuracy run's OUT/greta)")
            return Path(args.greta) / f"{stem[len('greta_'):]}_320x240.npz"
        return Path(args.devset) / "clips" / f"{stem}.npz"

    files = sorted(Path(args.tracks).glob("*.npz"))
    if not files:
        raise SystemExit(f"no tracks (*.npz) in {args.tracks}: run accuracy.py --save-tracks first")
    settings = [("none", 0.0)] + [("causal", float(s)) for s in filter(None, args.causal.split(","))] + \
        [("offline", float(s)) for s in filter(None, args.sigmas.split(","))]
    rows = []
    for path in files:
        seq = jm.load_sequence(clip_path(path.stem))
        track = dict(np.load(path))
        for setting in settings:
            rows.append(dict(clip=path.stem, kind=setting[0], value=setting[1], **score(track, seq, setting)))
    keys = [("root_relative_mm", "root-relative (mm)", 1), ("root_relative_depth_mm", "depth part (mm)", 1),
            ("image_px", "2-D (px)", 2), ("mistracked_fraction", "mistracked", 3), ("jitter_mm", "jitter", 2),
            ("true_jitter_mm", "truth's jitter", 2)]
    for group in ("devset", "greta"):
        names = sorted({r["clip"] for r in rows if r["clip"].startswith("greta_") == (group == "greta")})
        if not names:
            continue
        print(f"{len(names)} {'GRETA-style sequences' if group == 'greta' else 'development-set clips'} "
              f"from {args.tracks}")
        print("| setting | " + " | ".join(k[1] for k in keys) + " | jitter / truth's |")
        print("|---" * (len(keys) + 2) + "|")
        for kind, value in settings:
            sel = [r for r in rows if r["kind"] == kind and r["value"] == value and r["clip"] in names]
            means = {k: float(np.mean([r[k] for r in sel])) for k, _, _ in keys}
            name = {"none": "none", "causal": f"causal s = {value:g}",
                    "offline": f"offline sigma = {value:g} frames"}[kind]
            cells = [f"{means[k]:.{d}f}" for k, _, d in keys]
            print(f"| {name} | " + " | ".join(cells) + f" | {means['jitter_mm'] / means['true_jitter_mm']:.2f}x |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(tracks=str(args.tracks), rows=rows), indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
