"""Build the development set: real human motion (the allowed contents of the Bandai
Namco Research Motion dataset, :mod:`motion_data`) retargeted onto the H-Anim model
(:mod:`jaxmocap.retarget`) and rendered by the separate avatar (:mod:`jaxmocap.synth`)
with its ground truth, framed like a webcam.

    python experiments/make_devset.py --mirror DIR [--out data/devset] [--clips 36]

``DIR`` is a clone (or a git directory) of BandaiNamcoResearchInc/Bandai-Namco-Research-
Motiondataset. Per clip: one take of an allowed content (up to three takes per content,
every content's first take before any second one; a content with one long take cut into
segments), resampled to 25 fps, at most ``--frames`` frames (at least 100), 320x240 with
a 55 degree field of view, the camera 1.2-2.5 m from the root, up to 25 degrees around
the subject's initial facing, at the height of the middle of head and hips; the avatar's
proportions varied by up to +-10 % per segment, its colours drawn from palettes;
backgrounds cycling through a room, a patterned wallpaper and a warm room in skin-like
hues (shifted every third clip, so that every split has all three); sensor noise of
1.5-3.5 grey levels. Every clip's settings come from its index (``--seed``), so the set
is the same on every machine. One clip in three (indices 1, 4, 7, ...) is in the
``validation`` split, the rest in ``test``: choose settings on the validation clips and
report them on the rest.

Writes ``OUT/clips/NAME.npz`` (:func:`jaxmocap.save_sequence`) and ``OUT/manifest.json``
(every clip's source, settings, split and retargeting report: the retargeted joints'
distance from the BVH's in mm and how often Table 2-1 clipped each angle).  Clips that
exist are kept (a rerun completes an interrupted build).  The reserved contents are
never listed or opened (:data:`motion_data.RESERVED_CONTENTS`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from motion_data import CREDIT, RESERVED_CONTENTS, Mirror, check_allowed  # noqa: E402

FPS = 25.0
SIZE = (320, 240)
DISTANCE_MM = (1200.0, 2500.0)
MAX_YAW_DEG = 25.0
MAX_DEVIATION = 0.10
STYLES = ("room", "texture", "skin")
SHIRTS_BGR = ((168, 96, 42), (40, 40, 170), (60, 140, 60), (130, 130, 130), (45, 45, 50), (210, 210, 215),
              (130, 50, 110), (150, 120, 40))
SKINS_BGR = ((150, 180, 230), (128, 158, 214), (105, 138, 192), (82, 116, 170), (58, 82, 128))
HAIRS_BGR = ((28, 36, 52), (20, 20, 22), (90, 150, 190), (150, 150, 152), (30, 60, 110))


def select_clips(mirror: Mirror, n_clips: int, max_frames: int, seed: int) -> list[dict]:
    """The clips: (file, first BVH frame, frames) per content, the takes drawn with ``seed``."""
    from jaxmocap.io.bvh_read import read_bvh

    files = mirror.allowed_files()
    groups: dict[tuple[int, str], list[str]] = {}
    for f in files:
        info = check_allowed(f)
        groups.setdefault((info["dataset"], info["content"]), []).append(f)
    rng = np.random.default_rng(seed)
    per_group = []
    for (ds, content), names in sorted(groups.items()):
        names = list(names)
        rng.shuffle(names)
        want = 3
        picked = []
        for name in names:
            if len(picked) >= want:
                break
            try:
                m = read_bvh(mirror.read_text(name))
            except FileNotFoundError as e:
                print(f"skipped: {e}", flush=True)
                continue
            n25 = int(math.floor((m.n_frames - 1) / m.fps * FPS)) + 1
            if n25 < 100:
                continue
            starts = [0]
            if n25 >= 2 * max_frames and len(names) == 1:  # one long take: cut it into segments
                starts = [k * max_frames for k in range(min(want, n25 // max_frames))]
            for s in starts:
                if len(picked) < want:
                    picked.append(dict(file=name, dataset=ds, content=content, style=check_allowed(name)["style"],
                                       start_frame_25fps=s, frames=min(max_frames, n25 - s)))
        per_group.append(picked)
    clips = []
    for k in range(max(len(g) for g in per_group)):  # interleave: every content before any second take
        clips += [g[k] for g in per_group if k < len(g)]
    return clips[:n_clips]


def clip_settings(index: int, seed: int) -> dict:
    rng = np.random.default_rng([seed, index, 0xDE75])
    return dict(distance_mm=float(rng.uniform(*DISTANCE_MM)), yaw_deg=float(rng.uniform(-MAX_YAW_DEG, MAX_YAW_DEG)),
                background=STYLES[(index + index // 3) % len(STYLES)], noise_sigma=float(rng.uniform(1.5, 3.5)),
                shirt_bgr=SHIRTS_BGR[rng.integers(len(SHIRTS_BGR))], skin_bgr=SKINS_BGR[rng.integers(len(SKINS_BGR))],
                hair_bgr=HAIRS_BGR[rng.integers(len(HAIRS_BGR))], subject_seed=int(rng.integers(1 << 30)),
                scene_seed=int(rng.integers(1 << 30)))


def clip_name(c: dict, index: int) -> str:
    seg = f"_s{c['start_frame_25fps'] // 25:02d}" if c["start_frame_25fps"] else ""
    return f"{index:02d}_{c['content']}_{c['style']}_ds{c['dataset']}{seg}"


def build_clip(mirror_path: str, c: dict, index: int, seed: int, out: str) -> dict:
    """Retarget and render one clip; returns its manifest entry."""
    import jaxmocap as jm
    from jaxmocap.io.bvh_read import read_bvh
    from jaxmocap.retarget import RetargetConfig, resample_motion, retarget
    from jaxmocap.synth import AvatarSubject, RenderSettings, motion_sequence

    t0 = time.perf_counter()
    s = clip_settings(index, seed)
    name = clip_name(c, index)
    motion = read_bvh(Mirror(mirror_path).read_text(c["file"]))
    r = retarget(motion, RetargetConfig(camera_distance_mm=s["distance_mm"], camera_yaw_deg=s["yaw_deg"]))
    angles, translation = resample_motion(r.angles, r.translation, r.fps, FPS)
    sl = slice(c["start_frame_25fps"], c["start_frame_25fps"] + c["frames"])
    angles, translation = angles[sl], translation[sl]
    subject = AvatarSubject.random(s["subject_seed"], max_deviation=MAX_DEVIATION, shirt_bgr=s["shirt_bgr"],
                                   skin_bgr=s["skin_bgr"], hair_bgr=s["hair_bgr"])
    split = "validation" if index % 3 == 1 else "test"
    report = r.report
    entry = dict(
        name=name, split=split, source=c["file"], dataset=c["dataset"], content=c["content"], style=c["style"],
        start_frame_25fps=c["start_frame_25fps"], frames=len(angles), fps=FPS, width=SIZE[0], height=SIZE[1],
        **{k: s[k] for k in ("distance_mm", "yaw_deg", "background", "noise_sigma", "scene_seed")},
        subject=dict(scales=subject.scales(), shirt_bgr=list(s["shirt_bgr"]), skin_bgr=list(s["skin_bgr"]),
                     hair_bgr=list(s["hair_bgr"])),
        retarget=dict(mean_error_mm=round(report["mean_error_mm"], 1), max_error_mm=round(report["max_error_mm"], 1),
                      joint_error_mm={k: round(v, 1) for k, v in report["joint_error_mm"].items()},
                      frames_with_a_clipped_angle=round(report["frames_with_a_clipped_angle"], 3),
                      clipped_fraction={k: round(v, 3) for k, v in report["clipped_fraction"].items() if v > 0},
                      unit_mm=report["unit_mm"], bvh_frames=report["n_frames"], bvh_fps=round(report["fps"], 3)),
    )
    seq = motion_sequence(angles, translation, fps=FPS, width=SIZE[0], height=SIZE[1], subject=subject,
                          background=s["background"], seed=s["scene_seed"], n_background=25,
                          settings=RenderSettings(noise_sigma=s["noise_sigma"]), name=name,
                          meta=dict(devset=entry, credit=CREDIT))
    jm.save_sequence(Path(out) / "clips" / f"{name}.npz", seq)
    entry["render_seconds"] = round(time.perf_counter() - t0, 1)
    return entry


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mirror", required=True, metavar="DIR", help="a clone or git directory of the motion dataset")
    ap.add_argument("--out", default="data/devset", metavar="DIR")
    ap.add_argument("--clips", type=int, default=36, help="number of clips (default 36)")
    ap.add_argument("--frames", type=int, default=150, help="at most this many frames per clip (default 150, >= 100)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="rendering processes (default 2)")
    args = ap.parse_args(argv)
    if args.frames < 100:
        raise SystemExit("--frames must be at least 100 (the development set's clips are at least 4 s at 25 fps)")
    mirror = Mirror(args.mirror)
    out = Path(args.out)
    (out / "clips").mkdir(parents=True, exist_ok=True)
    clips = select_clips(mirror, args.clips, args.frames, args.seed)
    manifest_path = out / "manifest.json"
    old = {e["name"]: e for e in json.loads(manifest_path.read_text())["clips"]} if manifest_path.exists() else {}
    entries: dict[int, dict] = {}
    todo = []
    for i, c in enumerate(clips):
        name = clip_name(c, i)
        if name in old and (out / "clips" / f"{name}.npz").exists():
            entries[i] = old[name]
        else:
            todo.append((i, c))
    print(f"{len(clips)} clips ({len(clips) - len(todo)} already built) from {mirror.path}", flush=True)

    def write_manifest():
        rows = [entries[i] for i in sorted(entries)]
        manifest_path.write_text(json.dumps(dict(
            credit=CREDIT, reserved_contents=list(RESERVED_CONTENTS), fps=FPS, size=list(SIZE), seed=args.seed,
            splits={sp: [e["name"] for e in rows if e["split"] == sp] for sp in ("validation", "test")},
            clips=rows), indent=1) + "\n")

    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        futures = {pool.submit(build_clip, str(mirror.path), c, i, args.seed, str(out)): i for i, c in todo}
        for fut in futures:
            i = futures[fut]
            entries[i] = fut.result()
            e = entries[i]
            print(f"{e['name']}: {e['frames']} frames, {e['background']}, {e['distance_mm']:.0f} mm, "
                  f"retarget {e['retarget']['mean_error_mm']:.1f} mm, {e['render_seconds']:.0f} s", flush=True)
            write_manifest()
    write_manifest()
    print(f"wrote {manifest_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
