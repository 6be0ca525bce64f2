"""Option parsing shared by ``jaxmocap track`` and ``jaxmocap eval``: the tracker's
configuration (options and/or a JSON file, :mod:`jaxmocap.serialize`), sizes,
intrinsics, frame counts, the initial pose."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np

from ..calibrate import START_POSES
from ..lifting import DepthLiftingConfig, check_lifting_weight
from ..io.sources import parse_frames_or_seconds
from ..io.trackfile import TRACK_FORMAT, read_track_json
from ..io.trackfile import config_to_json as config_to_dict
from ..register import GradientConfig, RegistrationConfig
from ..serialize import from_json
from ..track import TrackerConfig, check_offline_smoothing, check_output_smoothing

__all__ = ["parse_size", "parse_intrinsics", "parse_frames_or_seconds", "add_tracker_options", "config_from_dict",
           "config_to_dict", "load_config_file", "tracker_config", "load_initial_pose"]

# ---------------------------------------------------------------------------
# Small value parsers (argparse ``type=`` functions raise ArgumentTypeError)
# ---------------------------------------------------------------------------


def parse_size(text: str, what: str = "--working-size") -> tuple[int, int] | None:
    """``"160x120"`` -> (160, 120); ``"native"`` / ``"none"`` -> None (the frames' own size)."""
    s = str(text).strip().lower()
    if s in ("native", "none", "full"):
        return None
    m = re.fullmatch(r"(\d+)\s*[x,]\s*(\d+)", s)
    if not m:
        raise ValueError(f"{what} must look like WIDTHxHEIGHT, e.g. 160x120 (or 'native'), got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if w < 32 or h < 24:
        raise ValueError(f"{what} {w}x{h} is too small; use at least 32x24 (the thesis works at 160x120)")
    return w, h


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` in pixels of the input frames."""
    parts = [p for p in re.split(r"[,\s]+", str(text).strip()) if p]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"--intrinsics must be four numbers fx,fy,cx,cy (pixels), e.g. 580,580,319.5,239.5; "
                         f"got {text!r}")
    if vals[0] <= 0 or vals[1] <= 0:
        raise ValueError(f"--intrinsics: the focal lengths fx, fy must be positive, got {text!r}")
    return vals


def _positive_int(name):
    def f(text):
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if n < 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {n}")
        return n

    return f


def _positive_float(name):
    def f(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a positive number, got {text!r}")
        return v

    return f


def _checked_number(name, what, check):
    """An option's parser: a number (``what`` in the message) in the range ``check`` (the
    one TrackerConfig applies to its field) accepts."""
    def f(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}") from None
        try:
            check(v, name)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        return v

    return f


_smoothing = _checked_number("--output-smoothing", "a number", check_output_smoothing)
_offline_smoothing = _checked_number("--offline-smoothing", "a number of frames", check_offline_smoothing)
_lifting = _checked_number("--depth-lifting", "a number", check_lifting_weight)


# ---------------------------------------------------------------------------
# Tracker configuration
# ---------------------------------------------------------------------------


def add_tracker_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("tracker settings (override --config)")
    g.add_argument("--config", metavar="FILE.json", default=None,
                   help="tracker settings as JSON: fields of TrackerConfig (working_size, time_budget_ms, calibrate, "
                   "calibration, particle_filter, frontend, render, mistrack) and of RegistrationConfig (region_iters, "
                   "edge_iters, simplex_factor, ..., gradient), flat or under \"registration\"; a track.json "
                   "written by `jaxmocap track` also works")
    g.add_argument("--region-iters", type=_positive_int("--region-iters"), default=None, metavar="N",
                   help=f"simplex iterations of the region step per frame (default {RegistrationConfig.region_iters})")
    g.add_argument("--edge-iters", type=_positive_int("--edge-iters"), default=None, metavar="N",
                   help=f"simplex iterations of the edge step per frame (default {RegistrationConfig.edge_iters})")
    g.add_argument("--simplex-factor", type=_positive_float("--simplex-factor"), default=None, metavar="X",
                   help="initial simplex size ratio (default 1.5; the thesis finds 1.5-2.0 best)")
    g.add_argument("--gradient", action="store_true", default=None,
                   help="refine each frame with BFGS through the soft rasterizer (GradientConfig defaults)")
    g.add_argument("--working-size", default=None, metavar="WxH",
                   help="resolution the front end and the rasterizer work at (default 160x120; 'native' = the "
                   "frames' own size); larger frames are downsampled")
    g.add_argument("--time-budget-ms", type=_positive_float("--time-budget-ms"), default=None, metavar="MS",
                   help="choose the region/edge iteration counts for this per-frame time budget from the "
                   "iteration-allocation curve (instead of --region-iters/--edge-iters)")
    g.add_argument("--depth-lifting", type=_lifting, default=None, metavar="W",
                   help="the share of the arms' depth learned from motion capture for their image positions in each "
                   f"frame's reported pose (default {DepthLiftingConfig.weight}; the arm keypoint network's depths "
                   f"are mixed in after it at {DepthLiftingConfig.network_weight}; 0 = the tracker's depths, without "
                   "either; tracking is unchanged)")
    g.add_argument("--output-smoothing", type=_smoothing, default=None, metavar="S",
                   help="causal smoothing of the reported pose: each frame's output is (1 - S) x the estimate + S x "
                   f"the previous output (default {TrackerConfig.output_smoothing}; 0 = the estimates as they are; "
                   "tracking is unchanged)")
    g.add_argument("--offline-smoothing", type=_offline_smoothing, default=None, metavar="SIGMA",
                   help="zero-phase smoothing of the files written from a video, images or a sequence (BVH, BAP, "
                   "track.json/csv): the estimates smoothed over the whole run by a local line with Gaussian weights "
                   f"of SIGMA frames (default {TrackerConfig.offline_smoothing_frames}; 0 = the causal "
                   "--output-smoothing, which the overlay, the stream and a camera's files always get)")
    g.add_argument("--first-pose", choices=("hanging",) + tuple(START_POSES), default=None,
                   help="the pose the subject takes in the first frame, where the calibration's pose search starts: "
                   "hanging (default: arms down, as the gestures start) or cactus (upper arms sideways, forearms up: "
                   "the elbows show, so the arm lengths are measured better)")



def _field_names(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def config_from_dict(d: dict, where: str = "config") -> TrackerConfig:
    """A TrackerConfig from a JSON object (see ``--config``): :func:`jaxmocap.serialize.from_json`
    after three conveniences: a track.json stands for its ``config``, RegistrationConfig
    fields may be given at the top level, ``working_size`` may be ``"WxH"`` / ``"native"``."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object of tracker settings, got {type(d).__name__}")
    if d.get("format") == TRACK_FORMAT:  # a track.json: its config
        d = d.get("config") or {}
    d = dict(d)
    reg_fields, top_fields = _field_names(RegistrationConfig), _field_names(TrackerConfig)
    unknown = sorted(set(d) - top_fields - reg_fields)
    if unknown:
        raise ValueError(
            f"{where}: unknown setting(s) {', '.join(unknown)}; known: {', '.join(sorted(top_fields))} "
            f"(TrackerConfig) and {', '.join(sorted(reg_fields))} (RegistrationConfig, at the top level or under "
            "\"registration\")")
    flat = {k: d.pop(k) for k in list(d) if k in reg_fields and k not in top_fields}
    if flat:
        reg = d.get("registration", {})
        if not isinstance(reg, dict):
            raise ValueError(f"{where}.registration must be an object of RegistrationConfig fields, got {reg!r}")
        both = sorted(set(flat) & set(reg))
        if both:
            raise ValueError(f"{where}: {', '.join(both)} given both at the top level and under registration")
        d["registration"] = {**reg, **flat}
    ws = d.get("working_size")
    if isinstance(ws, str):
        d["working_size"] = parse_size(ws, f"{where}.working_size")
    elif isinstance(ws, (list, tuple)) and len(ws) == 2 and all(type(v) is int for v in ws):
        d["working_size"] = parse_size(f"{ws[0]}x{ws[1]}", f"{where}.working_size")
    cfg = from_json(TrackerConfig, d, where)
    if cfg.time_budget_ms is not None and not cfg.time_budget_ms > 0:
        raise ValueError(f"{where}.time_budget_ms must be positive, got {cfg.time_budget_ms}")
    return cfg


def load_config_file(path) -> TrackerConfig:
    """``--config FILE``: a TrackerConfig from a JSON file (or a track.json)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--config: the settings file {p} does not exist")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"--config: {p} is not valid JSON ({e})") from None
    try:
        return config_from_dict(d)
    except ValueError as e:
        raise ValueError(f"--config {p}: {e}") from None


def tracker_config(args) -> TrackerConfig:
    """The TrackerConfig of ``--config`` (or the defaults) with the command-line options applied."""
    cfg = load_config_file(args.config) if args.config else TrackerConfig()
    reg = cfg.registration
    changes = {}
    if args.region_iters is not None:
        changes["region_iters"] = args.region_iters
    if args.edge_iters is not None:
        changes["edge_iters"] = args.edge_iters
    if args.simplex_factor is not None:
        changes["simplex_factor"] = args.simplex_factor
    if args.gradient:
        changes["gradient"] = reg.gradient or GradientConfig()
    top = {"registration": dataclasses.replace(reg, **changes)}
    if args.first_pose is not None:
        top["calibration"] = dataclasses.replace(cfg.calibration, start_pose=args.first_pose)
    if args.working_size is not None:
        top["working_size"] = parse_size(args.working_size)
    if args.depth_lifting is not None:
        lifting = cfg.depth_lifting or DepthLiftingConfig()
        top["depth_lifting"] = dataclasses.replace(lifting, weight=args.depth_lifting) if args.depth_lifting else None
    if args.output_smoothing is not None:
        top["output_smoothing"] = args.output_smoothing
    if args.offline_smoothing is not None:
        top["offline_smoothing_frames"] = args.offline_smoothing
    if args.time_budget_ms is not None:
        if args.region_iters is not None or args.edge_iters is not None:
            raise ValueError("give either --time-budget-ms or --region-iters/--edge-iters, not both")
        top["time_budget_ms"] = args.time_budget_ms
    return dataclasses.replace(cfg, **top)


def load_initial_pose(path) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray | None]:
    """``--initial-pose FILE`` -> ((angles (20,) rad, translation (3,) mm), shape (8, 3) or None):
    a sequence .npz's first true pose, or a track.json's first pose and calibrated shape."""
    from ..body import validate_angles

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--initial-pose: {p} does not exist")
    if p.suffix.lower() == ".npz":
        from ..sequence import load_sequence

        seq = load_sequence(p)
        if seq.angles is None or seq.translation is None or len(seq.angles) == 0:
            raise ValueError(f"--initial-pose: {p} has no ground-truth pose (angles and translation); give a "
                             "synthetic sequence or a track.json")
        a, t, shape = np.asarray(seq.angles[0], float), np.asarray(seq.translation[0], float), None
    elif p.suffix.lower() == ".json":
        d = read_track_json(p)
        a, t = d["angles"][0], d["translation"][0]
        shape = np.asarray(d["shape"], float) if d.get("shape") is not None else None
        if shape is not None and shape.shape != (8, 3):
            raise ValueError(f"--initial-pose: {p} has a shape of {shape.shape}, not (8, 3)")
    else:
        raise ValueError(f"--initial-pose: {p} is neither a sequence .npz nor a track.json")
    validate_angles(a, f"--initial-pose {p}")
    if t.shape != (3,) or not np.isfinite(t).all():
        raise ValueError(f"--initial-pose: {p} has no valid translation ({t})")
    return (a, t), shape
