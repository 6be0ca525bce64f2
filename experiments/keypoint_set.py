"""Make the training frames of the arm keypoint network (:mod:`jaxmocap.armnet`): the
front end's segmentation of rendered real human motion, beside the true image
positions of the shoulders, elbows and wrists.

    python experiments/keypoint_set.py --mirror DIR [--devset data/devset] [--out data/keypoint_set]
                                       [--takes 200] [--frames 80] [--seed 0] [--workers 2] [--arm-poses]

``DIR`` is a clone (or a git directory) of BandaiNamcoResearchInc/Bandai-Namco-Research-
Motiondataset; only its allowed contents are listed and read (:mod:`motion_data`; the
reserved ones never are). The takes are those ``experiments/fit_prior.py`` lists (every
take the development set uses left out), drawn every (dataset, content) in turn. Each take gives one window of
``--frames`` frames at 25 fps (its start drawn), staged as the development set stages a
clip (:mod:`make_devset`: the camera 1.2-2.5 m away and up to 25 degrees around the
subject's initial facing, the avatar's proportions and colours drawn, one of the
scene styles with a scene seed of its own, sensor noise) and rendered by the separate
avatar (:mod:`jaxmocap.synth`). The front end is started on it as a tracker starts it
(``segmentation_devset.start_frontend``) and run on every frame from there.

``--arm-poses`` makes a set of arm poses the takes lack (their walks, runs and bows
hold the arms low): each arm's angles are moved, every 6-20 frames, part of the way
(a share drawn uniformly in [0, 1]) towards a pose drawn uniformly inside Table 2-1,
smoothly in between (:func:`drawn_arm_poses`); the trunk, the head and the root keep
the take's motion. Its stagings are drawn apart from the plain set's.

Writes ``OUT/NAME.npz`` per take: ``labels`` (T, 120, 160) uint8 (the front end's
classes, 4 where it is silhouette but unlabelled), ``keypoints`` (T, 6, 2) float32 px
at 160x120 in :data:`jaxmocap.keypoints.KEYPOINT_JOINTS` order, ``depths`` (T, 4)
float32 (the elbows' and wrists' depths relative to the shoulders, in arm lengths, as
:func:`jaxmocap.lifting.lift_targets` gives them), ``true_labels`` (the true class maps
at 160x120); ``OUT/index.json`` lists the takes and the development
set's takes left out. A rerun keeps the takes
written (and gives those written before the depths were their depths, without rendering
them again). About 1 s per frame on one core.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fit_prior import drawn_takes  # noqa: E402
from make_devset import (DISTANCE_MM, FPS, HAIRS_BGR, MAX_DEVIATION, MAX_YAW_DEG, SHIRTS_BGR, SIZE,  # noqa: E402
                         SKINS_BGR, STYLES)
from motion_data import CREDIT, Mirror  # noqa: E402

WORKING_SIZE = (160, 120)


#: the angles of each arm that --arm-poses moves (Table 2-1 rows: shoulder, elbow, wrist)
ARM_ANGLE_ROWS = ((6, 7, 8, 12, 14, 15, 16), (9, 10, 11, 13, 17, 18, 19))
#: frames between two of --arm-poses' drawn poses (25 fps: a quarter of a second to 0.8 s)
ARM_POSE_GAP_FRAMES = (6, 20)


def take_settings(index: int, seed: int, arm_poses: bool = False) -> dict:
    """The staging of take ``index``: drawn from (seed, index), apart from the development
    set's draws (and, with ``arm_poses``, apart from the plain set's)."""
    rng = np.random.default_rng([seed, index, 0x4B5E7] + ([0xA2E] if arm_poses else []))
    return dict(distance_mm=float(rng.uniform(*DISTANCE_MM)), yaw_deg=float(rng.uniform(-MAX_YAW_DEG, MAX_YAW_DEG)),
                background=STYLES[int(rng.integers(len(STYLES)))], noise_sigma=float(rng.uniform(1.5, 3.5)),
                shirt_bgr=SHIRTS_BGR[rng.integers(len(SHIRTS_BGR))], skin_bgr=SKINS_BGR[rng.integers(len(SKINS_BGR))],
                hair_bgr=HAIRS_BGR[rng.integers(len(HAIRS_BGR))], subject_seed=int(rng.integers(1 << 30)),
                scene_seed=int(rng.integers(1 << 30)) ^ 0x5A5A5A, start=float(rng.uniform()))


def smoothstep_path(times: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Values (K, D) at increasing keyframe ``times`` (K,), the first 0 and the last at
    least ``n - 1``, joined by smoothstep curves (zero velocity at each keyframe): (n, D)."""
    t = np.arange(n, dtype=np.float64)
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    u = (t - times[k]) / (times[k + 1] - times[k])
    w = (u * u * (3.0 - 2.0 * u))[:, None]
    return (1.0 - w) * values[k] + w * values[k + 1]


def drawn_arm_poses(angles_rad: np.ndarray, rng) -> np.ndarray:
    """``angles_rad`` (T, 20) with each arm moved towards drawn poses: at keyframes 6-20
    frames apart, the arm's angles go a share ``a`` (uniform in [0, 1]) of the way to a
    pose drawn uniformly inside Table 2-1, and the offsets are joined smoothly
    (:func:`smoothstep_path`); inside Table 2-1 (clipped). The other angles are the take's."""
    from jaxmocap.body import ANGLE_MAX_RAD, ANGLE_MIN_RAD

    angles = np.array(angles_rad, np.float64)
    n = len(angles)
    for rows in ARM_ANGLE_ROWS:
        rows = list(rows)
        times = [0]
        while times[-1] < n - 1:
            times.append(times[-1] + int(rng.integers(ARM_POSE_GAP_FRAMES[0], ARM_POSE_GAP_FRAMES[1] + 1)))
        times = np.asarray(times)
        lo, hi = ANGLE_MIN_RAD[rows], ANGLE_MAX_RAD[rows]
        targets = rng.uniform(lo, hi, (len(times), len(rows)))
        share = rng.uniform(0.0, 1.0, (len(times), 1))
        at_keys = angles[np.minimum(times, n - 1)][:, rows]
        offsets = smoothstep_path(times.astype(np.float64), share * (targets - at_keys), n)
        angles[:, rows] = np.clip(angles[:, rows] + offsets, lo, hi)
    return angles


def balanced(takes: list[str], n: int, seed: int, max_windows: int = 8) -> list[str]:
    """``n`` of ``takes``, every (dataset, content) in turn (shuffled within each with
    ``seed``), so that contents with few takes (a dance, a response) count about as
    much as those with many (the second dataset's walks and runs): a content whose takes
    run out gives its takes again (another window, another staging), up to
    ``max_windows`` times each."""
    from motion_data import check_allowed

    rng = np.random.default_rng([seed, 0x7A4E])
    groups: dict[tuple, list[str]] = {}
    for t in takes:
        info = check_allowed(t)
        groups.setdefault((info["dataset"], info["content"]), []).append(t)
    queues = [[g[i] for i in rng.permutation(len(g))] for _, g in sorted(groups.items())]
    out = []
    for k in range(max(len(q) for q in queues) * max_windows):
        out += [q[k % len(q)] for q in queues if k < len(q) * max_windows]
        if len(out) >= n:
            break
    return out[:n]


def frontend_labels(seq, stop: int | None = None) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The front end's labels (T', 120, 160) (the arm keypoint network's input,
    :func:`jaxmocap.armnet.input_labels`) from its start frame on, up to ``stop``
    (default: the clip's end), the true class maps beside them and the start frame; None
    where the front end does not start."""
    import cv2

    import jaxmocap as jm
    from segmentation_devset import start_frontend
    from jaxmocap.armnet import input_labels
    from jaxmocap.track import resize_to

    fe, start, wc = start_frontend(seq, jm.FrontendConfig(), WORKING_SIZE)
    if fe is None:
        return None
    labels, truth = [], []
    for t in range(start, seq.n_frames if stop is None else min(stop, seq.n_frames)):
        r = fe.process(resize_to(seq.frames[t], wc))
        labels.append(input_labels(r.labels, r.foreground).astype(np.uint8))
        truth.append(cv2.resize(np.asarray(seq.class_maps[t], np.uint8), (wc.width, wc.height),
                                interpolation=cv2.INTER_NEAREST))
    return np.stack(labels), np.stack(truth), start


def stage_take(mirror_path: str, name: str, index: int, seed: int, frames: int, arm_poses: bool = False):
    """Take ``name``'s window and staging: (settings, first frame at 25 fps, angles (T, 20),
    translation (T, 3) camera mm, the avatar); with ``arm_poses`` the arms moved towards
    drawn poses (:func:`drawn_arm_poses`)."""
    from jaxmocap.io.bvh_read import read_bvh
    from jaxmocap.retarget import RetargetConfig, resample_motion, retarget
    from jaxmocap.synth import AvatarSubject

    s = take_settings(index, seed, arm_poses)
    motion = read_bvh(Mirror(mirror_path).read_text(name))
    r = retarget(motion, RetargetConfig(camera_distance_mm=s["distance_mm"], camera_yaw_deg=s["yaw_deg"]))
    angles, translation = resample_motion(r.angles, r.translation, r.fps, FPS)
    first = int(s["start"] * max(0, len(angles) - frames))
    angles, translation = angles[first:first + frames], translation[first:first + frames]
    if arm_poses:
        angles = drawn_arm_poses(angles, np.random.default_rng([seed, index, 0xA2E, 1]))
    subject = AvatarSubject.random(s["subject_seed"], max_deviation=MAX_DEVIATION, shirt_bgr=s["shirt_bgr"],
                                   skin_bgr=s["skin_bgr"], hair_bgr=s["hair_bgr"])
    return s, first, angles, translation, subject


def true_targets(joints_cam_mm: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """The network's targets of joint centres (T, 9, 3) camera mm: the keypoints (T, 6, 2)
    px at :data:`WORKING_SIZE` and the elbows' and wrists' depths relative to the
    shoulders (T, 4), in arm lengths (:func:`jaxmocap.lifting.lift_targets`)."""
    from jaxmocap.camera import working_camera
    from jaxmocap.keypoints import KEYPOINT_ROWS
    from jaxmocap.lifting import lift_targets

    px, _ = working_camera(camera, WORKING_SIZE).project_np(np.asarray(joints_cam_mm)[:, list(KEYPOINT_ROWS)])
    return px.astype(np.float32), np.asarray(lift_targets(np.asarray(joints_cam_mm, np.float32)), np.float32)


def build_take(mirror_path: str, name: str, index: int, seed: int, frames: int, out: str,
               arm_poses: bool = False) -> dict:
    """Render one take's window, run the front end on it and write its arrays."""
    from jaxmocap.synth import RenderSettings, motion_sequence

    t0 = time.perf_counter()
    s, first, angles, translation, subject = stage_take(mirror_path, name, index, seed, frames, arm_poses)
    seq = motion_sequence(angles, translation, fps=FPS, width=SIZE[0], height=SIZE[1], subject=subject,
                          background=s["background"], seed=s["scene_seed"], n_background=25,
                          settings=RenderSettings(noise_sigma=s["noise_sigma"]), name=Path(name).stem)
    got = frontend_labels(seq)
    entry = dict(source=name, index=index, background=s["background"], distance_mm=round(s["distance_mm"]),
                 first_frame_25fps=first, frames=len(angles))
    if got is None:
        entry.update(started=False, seconds=round(time.perf_counter() - t0, 1))
        return entry
    labels, truth, start = got
    px, depths = true_targets(np.asarray(seq.joints)[start:], seq.camera)
    stem = f"{index:03d}_{Path(name).stem}"
    np.savez_compressed(Path(out) / f"{stem}.npz", labels=labels, true_labels=truth, keypoints=px, depths=depths)
    entry.update(started=True, file=f"{stem}.npz", start_frame=int(start), seconds=round(time.perf_counter() - t0, 1))
    return entry


def add_depths(mirror_path: str, out: str, entry: dict, seed: int, frames: int, arm_poses: bool = False) -> bool:
    """Give a take written before the depths were (no ``depths`` array) its depths, from
    its staging re-made without rendering; the staging is checked against the file's
    keypoints (ValueError where they differ). True where the file was changed."""
    from jaxmocap.synth import Camera, HFOV_DEG, _kinematics_batch, validate_angles

    path = Path(out) / entry["file"]
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    if "depths" in arrays:
        return False
    s, first, angles, translation, subject = stage_take(mirror_path, entry["source"], entry["index"], seed, frames,
                                                        arm_poses)
    if first != entry["first_frame_25fps"]:
        raise ValueError(f"{entry['file']}: its window starts at {entry['first_frame_25fps']}, the staging's "
                         f"at {first}")
    angles = validate_angles(angles, entry["source"])
    joints = np.asarray(_kinematics_batch(np.asarray(angles, np.float32), np.asarray(translation, np.float32),
                                          subject.proportions_mm()).joints_cam_mm, np.float64)
    px, depths = true_targets(joints[entry["start_frame"]:], Camera.from_fov(SIZE[0], SIZE[1], HFOV_DEG))
    if px.shape != arrays["keypoints"].shape or np.abs(px - arrays["keypoints"]).max() > 1e-3:
        raise ValueError(f"{entry['file']}: the re-made staging's keypoints differ from the file's; "
                         "build the set again")
    np.savez_compressed(path, **arrays, depths=depths)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mirror", required=True, metavar="DIR", help="a clone or git directory of the motion dataset")
    ap.add_argument("--devset", default="data/devset", metavar="DIR", help="its takes are left out")
    ap.add_argument("--out", default="data/keypoint_set", metavar="DIR")
    ap.add_argument("--takes", type=int, default=200, help="number of takes (default 200)")
    ap.add_argument("--frames", type=int, default=80, help="frames per take at 25 fps (default 80)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--arm-poses", action="store_true",
                    help="move each arm towards poses drawn inside Table 2-1 (a set of its own: give it another --out)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mirror, _, left_out, takes = drawn_takes(args.mirror, args.devset, per_group=100, seed=args.seed)
    takes = balanced(takes, args.takes, args.seed)
    index_path = out / "index.json"
    old_index = json.loads(index_path.read_text()) if index_path.exists() else {}
    if old_index and bool(old_index.get("arm_poses", False)) != args.arm_poses:
        raise SystemExit(f"{out} holds a set {'with' if old_index.get('arm_poses') else 'without'} --arm-poses; "
                         "give the other kind another --out")
    old = {(e["index"], e["source"]): e for e in old_index.get("takes", [])}
    entries = {i: old[i, t] for i, t in enumerate(takes) if (i, t) in old}
    todo = [(i, t) for i, t in enumerate(takes) if (i, t) not in old]
    print(f"{len(takes)} takes ({len(entries)} already built)", flush=True)

    def write_index():
        index_path.write_text(json.dumps(dict(credit=CREDIT, seed=args.seed, frames=args.frames,
                                              arm_poses=args.arm_poses, working_size=list(WORKING_SIZE),
                                              left_out=sorted(left_out),
                                              takes=[entries[i] for i in sorted(entries)]), indent=1) + "\n")

    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        futures = {pool.submit(build_take, str(mirror.path), t, i, args.seed, args.frames, str(out), args.arm_poses): i
                   for i, t in todo}
        for fut in futures:
            i = futures[fut]
            try:
                entries[i] = fut.result()
            except (ValueError, FileNotFoundError) as e:
                print(f"{takes[i]}: skipped ({e})", flush=True)
                continue
            e = entries[i]
            print(f"{i:03d} {Path(e['source']).name}: {'started' if e['started'] else 'did not start'}, "
                  f"{e['seconds']:.0f} s", flush=True)
            write_index()
    write_index()
    added = sum(add_depths(str(mirror.path), str(out), e, args.seed, args.frames, args.arm_poses)
                for e in entries.values() if e.get("started"))
    if added:
        print(f"gave {added} takes written before the depths their depths", flush=True)
    n = sum(e.get("started", False) for e in entries.values())
    print(f"wrote {index_path}: {n} of {len(entries)} takes started")
    return 0


if __name__ == "__main__":
    sys.exit(main())
