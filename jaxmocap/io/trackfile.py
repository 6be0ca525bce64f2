"""The per-frame track files of ``jaxmocap track --out DIR``: ``track.json`` (format
``jaxmocap-track``: the run's settings, camera, shape and per-frame records) and
``track.csv`` (one row per frame), written atomically (to ``NAME.part``, then moved
into place, so an earlier file is replaced only by a complete new one).

Per frame: the frame number in the input, its time (s), the 20 angles in degrees
(Table 2-1 order), the HumanoidRoot translation and the 9 joints in camera mm, the
residuals F and D_C (px at the working resolution) and the tracking time (s); from the
particle filter also each joint's covariance over the particles (mm^2, camera frame),
the per-joint uncertainty, and with the depth lifting each elbow's and wrist's depth
uncertainty relative to the shoulders (mm; track.json only).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from ..body import ANGLE_NAMES, JOINT_NAMES

__all__ = ["TRACK_FORMAT", "config_to_json", "csv_header", "track_records", "write_track_csv", "write_track_json",
           "read_track_json", "atomic_write_text"]

TRACK_FORMAT = "jaxmocap-track"


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` through ``path.part`` (nothing half-written is left)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def config_to_json(config) -> dict:
    """A :class:`jaxmocap.TrackerConfig` as JSON (:func:`jaxmocap.serialize.to_json`),
    without ``progress`` (how a run shows itself, not how it tracks)."""
    from ..serialize import to_json

    d = to_json(config)
    d.pop("progress", None)
    return d


def _r(x, nd=4):
    return float(round(float(x), nd))


def track_records(track, indices, times) -> list[dict]:
    """Per-frame records of a :class:`jaxmocap.Track` (the ``frames`` of track.json)."""
    deg = np.degrees(track.angles)
    cov = track.joints_cov_mm2
    records = [{
        "frame": int(indices[t]),
        "time_s": _r(times[t], 6),
        "angles_deg": {n: _r(deg[t, k]) for k, n in enumerate(ANGLE_NAMES)},
        "translation_mm": [_r(v, 3) for v in track.translation[t]],
        "joints_mm": {n: [_r(v, 3) for v in track.joints[t, k]] for k, n in enumerate(track.joint_names)},
        "F": _r(track.region_residual[t], 6),
        "D_C": _r(track.edge_residual[t], 5),
        "seconds": _r(track.seconds[t], 6),
    } for t in range(track.n_frames)]
    if cov is not None:
        for t, rec in enumerate(records):
            rec["joints_cov_mm2"] = {n: [[_r(v, 2) for v in row] for row in cov[t, k]]
                                     for k, n in enumerate(track.joint_names)}
    sd = track.depth_sd_mm
    if sd is not None:
        for t, rec in enumerate(records):
            rec["depth_sd_mm"] = {n: _r(sd[t, k], 2) for k, n in enumerate(track.joint_names) if np.isfinite(sd[t, k])}
    return records


def csv_header(joint_names=JOINT_NAMES) -> list[str]:
    """The columns of track.csv."""
    cols = ["frame", "time_s"] + [f"{n}_deg" for n in ANGLE_NAMES] + ["tx_mm", "ty_mm", "tz_mm"]
    cols += [f"{j}_{a}_mm" for j in joint_names for a in "xyz"]
    return cols + ["F", "D_C", "seconds"]


def write_track_csv(path, track, indices, times) -> Path:
    """Write track.csv of ``track`` whose frames have input numbers ``indices`` and times ``times`` (s)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(csv_header(track.joint_names))
    deg = np.degrees(track.angles)
    for t in range(track.n_frames):
        w.writerow([int(indices[t]), f"{times[t]:.6f}"] + [f"{v:.4f}" for v in deg[t]]
                   + [f"{v:.3f}" for v in track.translation[t]] + [f"{v:.3f}" for v in track.joints[t].ravel()]
                   + [f"{track.region_residual[t]:.6f}", f"{track.edge_residual[t]:.5f}", f"{track.seconds[t]:.6f}"])
    return atomic_write_text(path, buf.getvalue())


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_track_json(path, track, indices, times, *, meta: dict) -> Path:
    """Write track.json: ``meta`` (the run: name, input, status, fps, ...) and the track."""
    d = {"format": TRACK_FORMAT, "version": 1, **meta,
         "n_frames": track.n_frames,
         "camera": track.camera.to_dict(),
         "angle_names": list(ANGLE_NAMES), "joint_names": list(track.joint_names),
         "units": {"angles": "degrees", "translation": "mm, camera frame (x right, y down, z forward)",
                   "joints": "mm, camera frame", "F": "non-overlapping ratio (eq. 2.5)",
                   "D_C": "mean edge distance, px at the working resolution (eq. 3.13)",
                   "seconds": "tracking time of the frame",
                   "joints_cov_mm2": "covariance of each joint over the particles, mm^2, camera frame",
                   "depth_sd_mm": "depth uncertainty of the lifted joints relative to the shoulders (about one "
                                  "standard deviation), mm"},
         "shape": np.asarray(track.shape).tolist(),
         "calibration": track.calibration,
         "config": config_to_json(track.config) if track.config is not None else None,
         "frames": track_records(track, indices, times)}
    return atomic_write_text(path, json.dumps(_jsonable(d), indent=1) + "\n")


def _or_nan(v) -> float:
    return float("nan") if v is None else float(v)


def read_track_json(path) -> dict:
    """A track.json (or the one in folder ``path``) as a dict with NumPy arrays
    ``frame``, ``angles`` (T, 20) rad, ``translation`` (T, 3), ``joints`` (T, J, 3),
    ``F``, ``D_C``, ``seconds`` (and, from the particle filter, ``joints_cov_mm2``
    (T, J, 3, 3); with the depth lifting, ``depth_sd_mm`` (T, J), NaN for the joints it
    does not lift) beside its own keys."""
    p = Path(path)
    if p.is_dir():
        p = p / "track.json"
    if not p.is_file():
        raise FileNotFoundError(f"no track at {p} (write one with `jaxmocap track ... --out DIR`)")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p} is not a readable track.json ({e}); it may be truncated") from None
    if not isinstance(d, dict) or d.get("format") != TRACK_FORMAT:
        raise ValueError(f"{p} is not a track.json written by `jaxmocap track`")
    frames = d.get("frames") or []
    if not frames:
        raise ValueError(f"{p} holds zero frames")
    try:
        names = tuple(d["joint_names"])
        d["path"] = str(p)
        d["frame"] = np.array([f["frame"] for f in frames], np.int64)
        d["angles"] = np.radians(np.array([[f["angles_deg"][n] for n in ANGLE_NAMES] for f in frames], float))
        d["translation"] = np.array([f["translation_mm"] for f in frames], float)
        d["joints"] = np.array([[f["joints_mm"][n] for n in names] for f in frames], float)
        d["F"] = np.array([f["F"] for f in frames], float)
        d["D_C"] = np.array([f["D_C"] for f in frames], float)
        d["seconds"] = np.array([f["seconds"] for f in frames], float)
        if all("joints_cov_mm2" in f for f in frames):
            d["joints_cov_mm2"] = np.array([[f["joints_cov_mm2"][n] for n in names] for f in frames], float)
        if all("depth_sd_mm" in f for f in frames):
            d["depth_sd_mm"] = np.array([[_or_nan(f["depth_sd_mm"].get(n)) for n in names] for f in frames], float)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{p}: malformed frame records ({type(e).__name__}: {e})") from None
    return d
