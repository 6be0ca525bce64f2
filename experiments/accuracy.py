"""The accuracy benchmark on real human motion: the trackers (and MediaPipe Pose beside
them) on the development set (``experiments/make_devset.py``) and on the GRETA-style
four, scored by :func:`jaxmocap.evaluate.motion_errors` (root-relative, absolute and 2-D
errors of elbows and wrists, mistracked frames, jitter against the truth's, bone-length
constancy), with the time per frame, and where a track reports a depth uncertainty
(``Track.depth_sd_mm``) the share of its depth errors within one and two of it.

    python experiments/accuracy.py [--devset data/devset] [--split test] [--trackers registration,particle]
                                   [--peer mediapipe] [--frames N] [--out results/accuracy]

Every tracker runs as a user would call it: ``jaxmocap.track(frames, camera=...,
background=...)`` with its default settings, the first frame calibrated (no true pose
given), the frames at their own size (320x240) and the working size 160x120.  A clip
whose start fails (no face, the calibration) counts as a start failure.  Each run's
(tracker, clip) pair is a job of :mod:`jaxmocap.studies`: run on a local process pool
(``--workers``, default one per core) or a Ray cluster (``--ray ADDRESS``), each result
written as it finishes (``OUT/runs/TRACKER/CLIP.json``) and a rerun skips the finished
ones (``--force`` redoes them); the table (``OUT/accuracy.md``, ``.json``) and the plots
of the error over time (``OUT/error_over_time.png``) are made from the stored results
alone.

``--peer mediapipe`` installs ``mediapipe==0.10.21`` into a virtual environment of its
own (``--peer-venv``, default ``~/.cache/jaxmocap/mediapipe-0.10.21``; never a
dependency of the package) and scores its 3-D world landmarks the same way (shoulder
midpoints aligned; MediaPipe gives no camera-frame position, so no absolute error).

``--keypoints mediapipe`` runs the trackers with MediaPipe's 2-D landmarks of each clip
as keypoints (:mod:`jaxmocap.keypoints`, the term measured with and without): each
tracker ``NAME`` runs as ``NAME+mp``; the landmarks are computed once per clip and kept
under ``OUT/mediapipe/CLIP.npz`` (the peer's scores read the same files).

``--oracle observation,keypoints,pose,shape`` (any of them) hands the trackers parts of
the truth, to measure where the error comes from: ``observation``, the true class maps
at the working size as the observation (bypassing the front end; edges at the class
boundaries); ``keypoints``, the true joints' projections as 2-D keypoints (confidence
1), or only some of them: ``elbows``, ``wrists`` (both: the elbows and the wrists, not
the shoulders; the other keypoints get confidence 0); ``pose``, the true first pose in
place of the calibrated one; ``shape``, the avatar's own bone lengths and limb radii as
the model's shape scales
(``calibration.subject_shape``; the calibration then finds only the depth and the pose).
Each tracker ``NAME`` then runs as ``NAME+oracle-...``.

``--save-tracks`` also writes each run's track as ``OUT/tracks/TRACKER/CLIP.npz``
(``angles``, ``translation``, ``joints`` and ``joint_names``, ``shape``, ``frame_index``;
the truth stays in the clip's file) for analyses of the tracks themselves
(``experiments/error_anatomy.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GRETA = ("raising_arms", "joy", "exclaiming", "asking")
MEDIAPIPE = "mediapipe==0.10.21"
#: MediaPipe Pose landmark indices of the joints scored (the person's left and right)
MP_JOINTS = {"l_shoulder": 11, "r_shoulder": 12, "l_elbow": 13, "r_elbow": 14, "l_wrist": 15, "r_wrist": 16}


def tracker_configs(particles: int) -> dict:
    import jaxmocap as jm
    from jaxmocap.filter import ParticleFilterConfig

    return {"registration": jm.TrackerConfig(progress=False),
            "particle": jm.TrackerConfig(particle_filter=ParticleFilterConfig(n_particles=particles), progress=False)}


def replaced(config, path: str, value: str):
    """``config`` with the field at dotted ``path`` (e.g. ``particle_filter.jump_fraction``)
    set to ``value``, cast to the type of the value it replaces."""
    import dataclasses

    head, _, rest = path.partition(".")
    if not dataclasses.is_dataclass(config) or head not in {f.name for f in dataclasses.fields(config)}:
        raise SystemExit(f"--variant: {type(config).__name__} has no field {head!r}")
    old = getattr(config, head)
    if rest:
        return dataclasses.replace(config, **{head: replaced(old, rest, value)})
    annotation = str(next(f.type for f in dataclasses.fields(config) if f.name == head))
    cast = type(old) if old is not None else (str if annotation.startswith("str") else float)
    new = (value.lower() in ("1", "true", "yes")) if cast is bool else cast(value)
    return dataclasses.replace(config, **{head: new})


def add_variants(configs: dict, specs) -> dict:
    """Trackers defined on the command line: ``NAME=BASE:path=value,path=value`` (BASE one
    of ``configs``), e.g. ``pf_jumps=particle:particle_filter.jump_fraction=0.2``."""
    out = dict(configs)
    for spec in specs:
        name, _, rest = spec.partition("=")
        base, _, sets = rest.partition(":")
        if not name or base not in out:
            raise SystemExit(f"--variant {spec!r}: write NAME=BASE:path=value,... with BASE one of {', '.join(out)}")
        cfg = out[base]
        for item in filter(None, sets.split(",")):
            path, _, value = item.partition("=")
            cfg = replaced(cfg, path, value)
        out[name] = cfg
    return out


def clips(args) -> list[dict]:
    """The clips to run: the development set's (split, ``--clips``) and the GRETA four."""
    out = []
    if args.devset:
        manifest = json.loads((Path(args.devset) / "manifest.json").read_text())
        for e in manifest["clips"]:
            if args.split in ("all", e["split"]):
                out.append(dict(name=e["name"], path=str(Path(args.devset) / "clips" / f"{e['name']}.npz"),
                                split=e["split"], content=e["content"], set="devset",
                                subject_scales=e["subject"]["scales"]))
        if args.clips:
            out = out[: args.clips]
    if args.greta:
        gdir = Path(args.out) / "greta"
        gdir.mkdir(parents=True, exist_ok=True)
        for g in GRETA:
            p = gdir / f"{g}_320x240.npz"
            if not p.exists():
                import jaxmocap as jm
                from jaxmocap.synth import make_sequence

                jm.save_sequence(p, make_sequence(g, seed=0, width=320, height=240))
            out.append(dict(name=f"greta_{g}", path=str(p), split="greta", content=g, set="greta"))
    return out


def run_start(config, clip: dict) -> dict:
    """Only the start of a clip: the frames pushed until the first estimate (the face
    search, the calibration and one step), or the error that ended it."""
    import jaxmocap as jm

    seq = jm.load_sequence(clip["path"])
    session = jm.Session(camera=seq.camera, background=seq.background, config=config)
    row = dict(clip=clip["name"], split=clip["split"], content=clip["content"])
    t0 = time.perf_counter()
    try:
        for frame in seq.frames:
            if session.push(frame) is not None:
                break
    except Exception as e:
        row.update(status="start_failed", error=f"{type(e).__name__}: {e}")
    else:
        k = session.frame_index[0] if session.frame_index else None
        row.update(status="started" if k is not None else "start_failed", start_frame=k,
                   face_source=session.frontend.face_source if session.frontend is not None else None)
        if k is not None and session.calibration is not None:
            row["depth_error"] = float(session.calibration["depth_mm"] / seq.translation[k, 2] - 1.0)
            row["residual_final"] = session.calibration["residual_final"]
    row["seconds"] = time.perf_counter() - t0
    return row


def clip_row(name: str, clip: dict, frames: int | None):
    """(sequence, frames tracked T, the result row's header) of a tracker run on a clip:
    its first ``frames`` frames (all when None)."""
    import jaxmocap as jm

    seq = jm.load_sequence(clip["path"])
    T = seq.n_frames if frames is None else min(frames, seq.n_frames)
    return seq, T, dict(tracker=name, clip=clip["name"], split=clip["split"], content=clip["content"], frames=T)


def start_failed(row: dict, error: Exception, t0: float) -> dict:
    """``row`` of a run whose start failed (no face, the calibration, the background)."""
    row.update(status="start_failed", error=f"{type(error).__name__}: {error}", wall_s=time.perf_counter() - t0)
    return row


ORACLES = ("observation", "keypoints", "elbows", "wrists", "pose", "shape")
#: the keypoint oracles that hand over only some joints (:data:`jaxmocap.keypoints.KEYPOINT_JOINTS`)
ORACLE_KEYPOINT_JOINTS = {"elbows": ("l_elbow", "r_elbow"), "wrists": ("l_wrist", "r_wrist")}


def true_keypoints(seq, T: int, joints=None) -> np.ndarray:
    """(T, K, 3) the true joints' projections at the frames' size, confidence 1 (0 for
    the keypoint joints not in ``joints`` when it is given)."""
    from jaxmocap.keypoints import KEYPOINT_JOINTS

    rows = [list(seq.joint_names).index(j) for j in KEYPOINT_JOINTS]
    uv, _ = seq.camera.project_np(seq.joints[:T, rows])
    conf = np.array([1.0 if joints is None or j in joints else 0.0 for j in KEYPOINT_JOINTS])
    return np.concatenate([uv, np.broadcast_to(conf[None, :, None], (T, len(rows), 1))], -1).astype(np.float32)


def oracle_keypoint_joints(oracle: tuple):
    """The keypoint joints ``oracle`` hands over: None (none), or a tuple of names."""
    from jaxmocap.keypoints import KEYPOINT_JOINTS

    if "keypoints" in oracle:
        return tuple(KEYPOINT_JOINTS)
    joints = tuple(j for o in oracle for j in ORACLE_KEYPOINT_JOINTS.get(o, ()))
    return joints or None


def true_shape(clip: dict) -> np.ndarray:
    """The model's (8, 3) shape scales nearest the clip's avatar (its scale factors)."""
    from calibration import subject_shape

    from jaxmocap.synth import AvatarSubject

    return subject_shape(AvatarSubject(**clip.get("subject_scales", {})))


def true_observations(seq, T: int, config, keypoints: np.ndarray | None = None) -> list:
    """The true class maps of the first ``T`` frames as observations at the working size
    (nearest-neighbour resized; ``keypoints`` at the frames' size moved with them)."""
    import cv2

    from jaxmocap.keypoints import scale_keypoints
    from jaxmocap.observation import observation_from_class_map
    from jaxmocap.track import working_camera

    if seq.class_maps is None:
        raise ValueError(f"{seq.meta.get('name', 'this clip')} has no class maps: --oracle observation needs them")
    wc = working_camera(seq.camera, config.working_size)
    out = []
    for t in range(T):
        c = cv2.resize(np.asarray(seq.class_maps[t], np.uint8), wc.size, interpolation=cv2.INTER_NEAREST)
        o = observation_from_class_map(c)
        if keypoints is not None:
            o = o.with_keypoints(scale_keypoints(keypoints[t], seq.camera.size, wc.size))
        out.append(o)
    return out


def run_tracker(name: str, config, clip: dict, frames: int | None, landmarks: str | None = None,
                oracle: tuple = (), tracks: str | None = None) -> dict:
    """One tracker on one clip, scored; ``landmarks``: a MediaPipe landmark file of the
    clip (:func:`mediapipe_landmarks`) whose 2-D landmarks go in as keypoints;
    ``oracle``: the parts of the truth handed to the tracker (:data:`ORACLES`);
    ``tracks``: a folder to save the track in (:func:`save_track`)."""
    import jaxmocap as jm

    seq, T, row = clip_row(name, clip, frames)
    keypoints = None
    if landmarks is not None:
        from jaxmocap.keypoints import from_mediapipe

        lm = np.load(landmarks)
        keypoints = from_mediapipe(lm["image"][:T], lm["visibility"][:T], lm["detected"][:T])
    kp_joints = oracle_keypoint_joints(oracle)
    if kp_joints is not None:
        keypoints = true_keypoints(seq, T, kp_joints)
    observations = None
    if "observation" in oracle:
        observations, keypoints = true_observations(seq, T, config, keypoints), None
    initial_pose = (seq.angles[0], seq.translation[0]) if "pose" in oracle else None
    shape = true_shape(clip) if "shape" in oracle else None
    t0 = time.perf_counter()
    try:
        tr = jm.track(seq.frames[:T], camera=seq.camera, background=seq.background, config=config,
                      keypoints=keypoints, observations=observations, initial_pose=initial_pose, shape=shape)
        row["status"] = "complete"
    except jm.TrackingError as e:
        tr = e.partial
        row["status"], row["error"] = "failed", str(e)
    except Exception as e:  # the start failed: no face, the calibration, the background
        return start_failed(row, e, t0)
    row["wall_s"] = time.perf_counter() - t0
    if tracks is not None and tr is not None and tr.n_frames:
        save_track(Path(tracks) / name / f"{clip['name']}.npz", tr)
    return score_track(row, tr, seq)


def save_track(path: Path, tr) -> None:
    """A track's poses, joints and residuals (F, D_C) as ``.npz`` (``--save-tracks``), the
    calibrated root depth (``calibration_depth_mm``) where the first frame was calibrated,
    and the depth lifting's uncertainty (``depth_sd_mm``) where it ran."""
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = {} if tr.calibration is None else dict(calibration_depth_mm=float(tr.calibration["depth_mm"]))
    if tr.depth_sd_mm is not None:
        extra["depth_sd_mm"] = tr.depth_sd_mm
    np.savez_compressed(path, angles=tr.angles, translation=tr.translation, joints=tr.joints,
                        joint_names=np.array(tr.joint_names), shape=tr.shape, frame_index=tr.frame_index,
                        region_residual=tr.region_residual, edge_residual=tr.edge_residual, **extra)


def score_track(row: dict, tr, seq) -> dict:
    """``row`` with ``tr``'s errors against the clip's truth, its frames and seconds per
    frame (``status`` start_failed where nothing was tracked)."""
    from jaxmocap.evaluate import motion_errors

    if tr is None or tr.n_frames == 0:
        row["status"] = "start_failed"
        return row
    err = motion_errors(tr.joints, seq.joints[tr.frame_index], true_names=seq.joint_names, camera=seq.camera)
    secs = tr.seconds[1:] if tr.n_frames > 1 else tr.seconds
    row.update(err.summary_dict(), start_frame=int(tr.frame_index[0]), tracked_frames=tr.n_frames,
               seconds_per_frame=float(np.median(secs)), fps=float(1.0 / np.median(secs)),
               frame_index=tr.frame_index.tolist(), root_relative_per_frame=err.root_relative_mm.round(1).tolist(),
               calibration_depth_error=None if tr.calibration is None else
               float(tr.calibration["depth_mm"] / seq.translation[tr.frame_index[0], 2] - 1.0))
    if tr.depth_sd_mm is not None:
        row["depth_uncertainty"] = depth_uncertainty_counts(err, tr)
    return row


def depth_uncertainty_counts(err, tr) -> dict:
    """How many of the elbows' and wrists' depth errors (relative to the shoulders; the
    :class:`jaxmocap.evaluate.MotionErrors` ``err`` of track ``tr``) lie within one and
    two of the track's reported standard deviations (``Track.depth_sd_mm``), of how many
    (``experiments/depth_uncertainty.py`` measures it in full)."""
    from jaxmocap.body import EVAL_JOINTS

    names = list(tr.joint_names)
    err = np.abs(err.root_relative_dz_mm)
    sd = np.asarray(tr.depth_sd_mm)[:, [names.index(j) for j in EVAL_JOINTS]]
    ok = np.isfinite(err) & np.isfinite(sd)
    return dict(n=int(ok.sum()), within_1sd=int((err <= sd)[ok].sum()), within_2sd=int((err <= 2 * sd)[ok].sum()))


def tracker_job(tracker: str, config: dict, clip: dict, frames: int | None = None, landmarks: str | None = None,
                oracle: tuple = (), tracks: str | None = None) -> dict:
    """A study job: :func:`run_tracker` with the config as JSON (``serialize.to_json``)."""
    import jaxmocap as jm
    from jaxmocap.serialize import from_json

    return run_tracker(tracker, from_json(jm.TrackerConfig, config), clip, frames, landmarks, tuple(oracle), tracks)


def start_job(config: dict, clip: dict) -> dict:
    """A study job: :func:`run_start` with the config as JSON."""
    import warnings

    import jaxmocap as jm
    from jaxmocap.serialize import from_json

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return run_start(from_json(jm.TrackerConfig, config), clip)


def tracker_jobs(configs: dict, todo: list[dict], frames: int | None, prefix: str = "",
                 landmarks: dict | None = None, oracle: tuple = (), tracks: str | None = None) -> list:
    """One job per (tracker, clip): its result under ``runs/PREFIX/TRACKER/CLIP.json``;
    with ``landmarks`` (clip name -> MediaPipe landmark file) the trackers run as
    ``TRACKER+mp`` with them as keypoints, with ``oracle`` as ``TRACKER+oracle-...``;
    with ``tracks`` (a folder) each job also saves its track there."""
    from jaxmocap.serialize import to_json
    from jaxmocap.studies import Job

    suffix = ("" if landmarks is None else "+mp") + (("+oracle-" + "-".join(oracle)) if oracle else "")
    return [Job(f"{prefix}{t}{suffix}/{clip['name']}", "accuracy:tracker_job",
                dict(tracker=t + suffix, config=to_json(cfg), clip=clip, frames=frames,
                     landmarks=None if landmarks is None else landmarks[clip["name"]], oracle=list(oracle),
                     tracks=tracks),
                path=(str(HERE),))
            for t, cfg in configs.items() for clip in todo]


# --- MediaPipe --------------------------------------------------------------------------

def mediapipe_python(venv: Path) -> Path:
    """The Python of a venv with mediapipe 0.10.21 (made on first use)."""
    py = venv / "bin" / "python"
    if not py.exists():
        print(f"installing {MEDIAPIPE} into {venv} (its own venv, not a dependency of jaxmocap)", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", MEDIAPIPE], check=True)
    return py


def mediapipe_landmarks(venv: str, clip: dict, out: str) -> str:
    """MediaPipe Pose's landmarks of a clip (``world``, ``image``, ``visibility``,
    ``detected``, ``seconds``, as ``peers/mediapipe_pose.py`` writes them), computed once
    and kept as ``OUT/mediapipe/CLIP.npz``; returns that path."""
    path = Path(out) / "mediapipe" / f"{clip['name']}.npz"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".part.npz")
        py = mediapipe_python(Path(venv))
        subprocess.run([str(py), str(HERE / "peers" / "mediapipe_pose.py"), str(tmp), clip["path"]], check=True)
        with np.load(tmp) as lm:
            np.savez_compressed(path, **{k.partition("_")[2]: lm[k] for k in lm.files})
        tmp.unlink()
    return str(path)


def landmarks_job(venv: str, clip: dict, out: str) -> dict:
    """A study job: :func:`mediapipe_landmarks` of one clip."""
    return dict(clip=clip["name"], path=mediapipe_landmarks(venv, clip, out))


def mediapipe_job(venv: str, clip: dict, frames: int | None = None, out: str = "results/accuracy") -> dict:
    """A study job: MediaPipe Pose (its own venv, a subprocess) on one clip, scored as the
    trackers are (shoulder midpoints aligned; no absolute error)."""
    import jaxmocap as jm
    from jaxmocap.body import EVAL_JOINTS
    from jaxmocap.evaluate import motion_errors

    lm = dict(np.load(mediapipe_landmarks(venv, clip, out)))
    names = tuple(MP_JOINTS)
    seq = jm.load_sequence(clip["path"])
    T = seq.n_frames if frames is None else min(frames, seq.n_frames)
    det = lm["detected"][:T]
    row = dict(tracker="mediapipe", clip=clip["name"], split=clip["split"], content=clip["content"], frames=T)
    if not det.any():
        row.update(status="start_failed", error="MediaPipe found no pose in any frame")
        return row
    world = lm["world"][:T, list(MP_JOINTS.values())] * 1000.0
    uv = lm["image"][:T][:, [{"l_elbow": 13, "l_wrist": 15, "r_elbow": 14, "r_wrist": 16}[j] for j in EVAL_JOINTS]]
    first = int(np.argmax(det))
    for t in range(T):  # frames without a detection hold the last one (the first before it)
        if not det[t]:
            src = first if t < first else t - 1
            world[t], uv[t] = world[src], uv[src]
    err = motion_errors(world, seq.joints[:T], est_names=names, true_names=seq.joint_names, camera=seq.camera,
                        est_uv_px=uv, absolute=False)
    err.mistracked |= ~det
    secs = lm["seconds"][:T]
    row.update(status="complete", **err.summary_dict(), start_frame=first, tracked_frames=int(det.sum()),
               undetected_frames=int((~det).sum()), seconds_per_frame=float(np.median(secs[1:])),
               fps=float(1.0 / np.median(secs[1:])), frame_index=list(range(T)),
               root_relative_per_frame=err.root_relative_mm.round(1).tolist())
    return row


# --- table and plots -----------------------------------------------------------------------

def _fmt(v, nd=1):
    return "-" if v is None else f"{v:.{nd}f}"


def table(results: list[dict]) -> tuple[str, dict]:
    from jaxmocap.evaluate import summarise_clips

    trackers = sorted({r["tracker"] for r in results}, key=lambda t: ("registration", "particle", "mediapipe").index(t)
                      if t in ("registration", "particle", "mediapipe") else 9)
    overall = {}
    lines = ["| set | tracker | clips | start failures | root-relative (mm) | its depth part (mm) | absolute (mm) | "
             "2-D (px) | mistracked | jitter / truth's (mm/frame^2) | arm bones' length off | fps |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for group in ("test", "validation", "greta"):
        for t in trackers:
            rows = [r for r in results if r["tracker"] == t and r["split"] == group]
            if not rows:
                continue
            ok = {r["clip"]: r for r in rows if r["status"] != "start_failed"}
            s = summarise_clips(ok)
            s["start_failures"] = len(rows) - len(ok)
            s["fps"] = float(np.median([r["fps"] for r in ok.values()])) if ok else None
            overall[f"{group}/{t}"] = s
            bones = "-" if s.get("bone_length_error") is None else f"{100 * s['bone_length_error']:.1f}%"
            lines.append(f"| {group} | {t} | {len(rows)} | {s['start_failures']} | {_fmt(s.get('root_relative_mm'))} | "
                         f"{_fmt(s.get('root_relative_depth_mm'))} | {_fmt(s.get('absolute_mm'))} | "
                         f"{_fmt(s.get('image_px'), 2)} | "
                         f"{100 * s.get('mistracked_fraction', 0):.1f}% | {_fmt(s.get('jitter_mm'), 2)} / "
                         f"{_fmt(s.get('true_jitter_mm'), 2)} | "
                         f"{bones} | "
                         f"{_fmt(s['fps'])} |")
    lines += depth_uncertainty_lines(results, trackers)
    lines += ["", "| clip | split | tracker | start | root-relative (mm) | absolute (mm) | 2-D (px) | mistracked | "
              "jitter / truth's | bone std (mm) | fps |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(results, key=lambda r: (r["split"], r["clip"], trackers.index(r["tracker"]))):
        if r["status"] == "start_failed":
            lines.append(f"| {r['clip']} | {r['split']} | {r['tracker']} | failed: {r.get('error', '')[:60]} "
                         "| | | | | | | |")
            continue
        bone = np.mean(list(r["bone_std_mm"].values()))
        lines.append(f"| {r['clip']} | {r['split']} | {r['tracker']} | {r['start_frame']} | "
                     f"{_fmt(r['root_relative_mm'])} | {_fmt(r['absolute_mm'])} | {_fmt(r['image_px'], 2)} | "
                     f"{r['mistracked_frames']}/{r['frames']} | {_fmt(r['jitter_mm'], 2)} / {_fmt(r['true_jitter_mm'], 2)} "
                     f"| {bone:.1f} | {_fmt(r['fps'])} |")
    return "\n".join(lines) + "\n", overall


def depth_uncertainty_lines(results: list[dict], trackers: list[str]) -> list[str]:
    """The reported depth uncertainty's coverage, pooled over each set's clips, as lines
    below the summary table (none when no track reported one)."""
    out = []
    for group in ("test", "validation", "greta"):
        for t in trackers:
            c = [r["depth_uncertainty"] for r in results if r["tracker"] == t and r["split"] == group
                 and r.get("depth_uncertainty")]
            n = sum(x["n"] for x in c)
            if n:
                out.append(f"{group} / {t}: {100 * sum(x['within_1sd'] for x in c) / n:.1f}% within one reported "
                           f"sd, {100 * sum(x['within_2sd'] for x in c) / n:.1f}% within two ({n} joint-frames)")
    if not out:
        return []
    return ["", "The elbows' and wrists' depth errors (relative to the shoulders) against the reported depth "
                "uncertainty (`Track.depth_sd_mm`; 68.3% and 95.4% for a calibrated Gaussian):", ""] + \
        [f"- {x}" for x in out]


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({r["clip"] for r in results})
    n = len(names)
    cols = min(6, n)
    rows_ = -(-n // cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(3.2 * cols, 2.2 * rows_), squeeze=False, sharey=True)
    colours = {"registration": "tab:blue", "particle": "tab:orange", "mediapipe": "tab:green"}
    for ax, name in zip(axes.ravel(), names):
        for r in results:
            if r["clip"] == name and r["status"] != "start_failed":
                ax.plot(r["frame_index"], r["root_relative_per_frame"], lw=0.8, color=colours.get(r["tracker"]),
                        label=r["tracker"])
        ax.axhline(150, color="grey", lw=0.5, ls="--")
        ax.set_title(name, fontsize=7)
        ax.set_ylim(0, 400)
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6)
    fig.supxlabel("frame")
    fig.supylabel("root-relative elbow/wrist error (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def main(argv=None) -> int:
    from jaxmocap import studies
    from jaxmocap.serialize import to_json

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devset", default="data/devset", help="the development set (make_devset.py); '' for none")
    ap.add_argument("--split", default="all", choices=("all", "validation", "test"))
    ap.add_argument("--clips", type=int, default=None, help="only the first N clips of the split")
    ap.add_argument("--no-greta", dest="greta", action="store_false", help="leave out the GRETA-style four")
    ap.add_argument("--trackers", default="registration,particle")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=BASE:path=value,...",
                    help="a tracker more: BASE's config with fields replaced, e.g. "
                    "pf_jumps=particle:particle_filter.jump_fraction=0.2 (repeatable)")
    ap.add_argument("--peer", default=None, choices=(None, "mediapipe"))
    ap.add_argument("--peer-venv", default=os.path.expanduser("~/.cache/jaxmocap/mediapipe-0.10.21"))
    ap.add_argument("--keypoints", default=None, choices=(None, "mediapipe"),
                    help="run the trackers with MediaPipe's 2-D landmarks as keypoints (as TRACKER+mp)")
    ap.add_argument("--oracle", default="", metavar="observation,keypoints,pose,shape",
                    help="hand the trackers parts of the truth (where the error comes from): the true class maps as "
                    "the observation, the true joints' projections as keypoints (or only the elbows', the wrists'), "
                    "the true first pose, the avatar's shape; any of " + ", ".join(ORACLES))
    ap.add_argument("--frames", type=int, default=None, help="at most N frames per clip")
    ap.add_argument("--out", default="results/accuracy")
    ap.add_argument("--save-tracks", action="store_true",
                    help="also write each run's track as OUT/tracks/TRACKER/CLIP.npz")
    ap.add_argument("--start-only", action="store_true",
                    help="only start each clip (face search, calibration, one step) with the default tracker; "
                    "writes OUT/starts.json")
    studies.add_arguments(ap)
    args = ap.parse_args(argv)
    out = Path(args.out)
    todo = clips(args)
    configs = add_variants(tracker_configs(args.particles), args.variant)
    if args.start_only:
        jobs = [studies.Job(f"start/{clip['name']}", "accuracy:start_job",
                            dict(config=to_json(configs["registration"]), clip=clip), path=(str(HERE),))
                for clip in todo]
        rows = [r["result"] for r in studies.run_from_args(jobs, out, args)]
        for r in rows:
            print(f"{r['clip']:40s} {r['status']:12s} frame {r.get('start_frame')} {r.get('face_source')}  depth "
                  f"{_fmt(100 * r['depth_error'] if 'depth_error' in r else None)}%  {r.get('error', '')}", flush=True)
        (out / "starts.json").write_text(json.dumps(rows, indent=1) + "\n")
        failed = [r["clip"] for r in rows if r["status"] != "started"]
        print(f"{len(rows) - len(failed)} of {len(rows)} clips started; failed: {', '.join(failed) or 'none'}")
        return 0
    oracle = tuple(o for o in ORACLES if o in args.oracle.split(","))
    unknown = set(filter(None, args.oracle.split(","))) - set(ORACLES)
    if unknown:
        raise SystemExit(f"--oracle: unknown {', '.join(sorted(unknown))}; choose from {', '.join(ORACLES)}")
    if oracle and args.keypoints:
        raise SystemExit("--oracle and --keypoints mediapipe do not go together: give the true keypoints with "
                         "--oracle keypoints, or MediaPipe's with --keypoints mediapipe and no --oracle")
    wanted = [t for t in args.trackers.split(",") if t]
    for t in wanted:
        if t not in configs:
            raise SystemExit(f"--trackers: unknown tracker {t!r}; choose from {', '.join(configs)}")
    landmarks = None
    if args.peer == "mediapipe" or args.keypoints == "mediapipe":
        venv = Path(args.peer_venv)
        mediapipe_python(venv)  # made here, once, before the jobs use it
        if args.keypoints == "mediapipe":  # the landmarks first: the trackers' jobs read them
            lm_jobs = [studies.Job(f"landmarks/{clip['name']}", "accuracy:landmarks_job",
                                   dict(venv=str(venv), clip=clip, out=str(out)), path=(str(HERE),)) for clip in todo]
            landmarks = {r["result"]["clip"]: r["result"]["path"] for r in studies.run_from_args(lm_jobs, out, args)}
            missing = [c["name"] for c in todo if c["name"] not in landmarks]
            if missing:
                raise SystemExit(f"MediaPipe failed on {', '.join(missing)} (see {out / 'runs' / 'landmarks'}); "
                                 "rerun to try again")
    jobs = tracker_jobs({t: configs[t] for t in wanted}, todo, args.frames, landmarks=landmarks, oracle=oracle,
                        tracks=str(out / "tracks") if args.save_tracks else None)
    if args.peer == "mediapipe":
        jobs += [studies.Job(f"mediapipe/{clip['name']}", "accuracy:mediapipe_job",
                             dict(venv=str(venv), clip=clip, frames=args.frames, out=str(out)), path=(str(HERE),))
                 for clip in todo]
    results = [r["result"] for r in studies.run_from_args(jobs, out, args)]
    md, overall = table(results)
    (out / "accuracy.md").write_text(md)
    (out / "accuracy.json").write_text(json.dumps(dict(overall=overall, runs=[
        {k: v for k, v in r.items() if k not in ("frame_index", "root_relative_per_frame")} for r in results]),
        indent=1) + "\n")
    plot(results, out / "error_over_time.png")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
