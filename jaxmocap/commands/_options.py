"""Option parsing shared by ``jaxmocap track`` and ``jaxmocap eval``: the tracker's
configuration (options and/or a JSON file), sizes, intrinsics, frame counts."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
from pathlib import Path

from ..calibrate import START_POSES, CalibrationConfig
from ..evaluate import MistrackCriteria
from ..register import GradientConfig, RegistrationConfig
from ..track import TrackerConfig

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


def parse_frames_or_seconds(text: str, what: str) -> tuple[str, float] | None:
    """``"40"`` -> ("frames", 40); ``"2s"`` / ``"2.5 s"`` -> ("seconds", 2.5); else None
    (not a count: e.g. a file name)."""
    s = str(text).strip().lower()
    m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)\s*(s|sec|secs|seconds?)", s)
    if m:
        v = float(m.group(1))
        if v <= 0:
            raise ValueError(f"{what}: a duration must be positive, got {text!r}")
        return "seconds", v
    if re.fullmatch(r"\d+", s):
        n = int(s)
        if n <= 0:
            raise ValueError(f"{what}: a frame count must be positive, got {text!r}")
        return "frames", float(n)
    return None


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


# ---------------------------------------------------------------------------
# Tracker configuration
# ---------------------------------------------------------------------------


def add_tracker_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("tracker settings (override --config)")
    g.add_argument("--config", metavar="FILE.json", default=None,
                   help="tracker settings as JSON: fields of TrackerConfig (working_size, time_budget_ms, calibrate, "
                   "mistrack, render) and of RegistrationConfig (region_iters, edge_iters, simplex_factor, ..., "
                   "gradient), flat or under \"registration\"; a track.json written by `jaxmocap track` also works")
    g.add_argument("--region-iters", type=_positive_int("--region-iters"), default=None, metavar="N",
                   help="simplex iterations of the region step per frame (default 120)")
    g.add_argument("--edge-iters", type=_positive_int("--edge-iters"), default=None, metavar="N",
                   help="simplex iterations of the edge step per frame (default 60)")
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
    g.add_argument("--first-pose", choices=("hanging",) + tuple(START_POSES), default=None,
                   help="the pose the subject takes in the first frame, where the calibration's pose search starts: "
                   "hanging (default: arms down, as the gestures start) or cactus (upper arms sideways, forearms up: "
                   "the elbows show, so the arm lengths are measured better)")


def tracker_option_names() -> tuple[str, ...]:
    """The argparse dests that :func:`add_tracker_options` adds (for commands that pass
    them on to ``jaxmocap track``'s machinery)."""
    p = argparse.ArgumentParser(add_help=False)
    add_tracker_options(p)
    return tuple(a.dest for a in p._actions)


def _field_types(cls) -> dict[str, object]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _coerce(value, default, name: str, where: str):
    """Check a JSON value against the type of the field's default."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where}: {name} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: {name} must be a whole number, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}: {name} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ValueError(f"{where}: {name} must be a list of numbers, got {value!r}")
        return tuple(float(v) if isinstance(d, float) else v for v, d in zip(value, default)) + tuple(
            value[len(default):])
    return value


def _build(cls, d: dict, where: str, nested: dict | None = None):
    fields = _field_types(cls)
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown setting(s) {', '.join(unknown)} for {cls.__name__}; known: "
                         f"{', '.join(sorted(fields))}")
    kw = {}
    base = cls()
    for k, v in d.items():
        if nested and k in nested:
            kw[k] = nested[k](v)
            continue
        default = getattr(base, k)
        kw[k] = v if default is None else _coerce(v, default, k, where)
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None


def _gradient(value, where: str):
    if value is None or value is False:
        return None
    if value is True:
        return GradientConfig()
    if isinstance(value, dict):
        return _build(GradientConfig, value, f"{where} gradient")
    raise ValueError(f"{where}: gradient must be true, false, null or an object of GradientConfig fields, got {value!r}")


def _registration(d: dict, where: str) -> RegistrationConfig:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: registration must be an object of RegistrationConfig fields, got {d!r}")
    return _build(RegistrationConfig, d, f"{where} registration", nested={"gradient": lambda v: _gradient(v, where)})


def _calibration(value, where: str) -> CalibrationConfig:
    if not isinstance(value, dict):
        raise ValueError(f"{where}: calibration must be an object of CalibrationConfig fields, got {value!r}")
    return _build(CalibrationConfig, value, f"{where} calibration",
                  nested={"gradient": lambda v: _gradient(v, f"{where} calibration"),
                          "population": lambda v: _population(v, f"{where} calibration")})


def _population(value, where: str):
    from ..optim.population import CrossEntropyConfig

    if not isinstance(value, dict):
        raise ValueError(f"{where}: population must be an object of CrossEntropyConfig fields, got {value!r}")
    return _build(CrossEntropyConfig, value, f"{where} population")


def _render(value, where: str):
    if value is None:
        return None
    from ..render.config import RenderConfig

    if not isinstance(value, dict):
        raise ValueError(f"{where}: render must be an object of RenderConfig fields, got {value!r}")
    return _build(RenderConfig, value, f"{where} render")


def _working_size(value, where: str):
    if value is None:
        return None
    if isinstance(value, str):
        return parse_size(value, f"{where}: working_size")
    if (isinstance(value, (list, tuple)) and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        return parse_size(f"{value[0]}x{value[1]}", f"{where}: working_size")
    raise ValueError(f"{where}: working_size must be [width, height], \"WxH\" or null, got {value!r}")


def _mistrack(value, where: str) -> MistrackCriteria:
    if not isinstance(value, dict):
        raise ValueError(f"{where}: mistrack must be an object of MistrackCriteria fields, got {value!r}")
    return _build(MistrackCriteria, value, f"{where} mistrack")


def config_from_dict(d: dict, where: str = "config") -> TrackerConfig:
    """A TrackerConfig from a JSON object (see ``--config``)."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object of tracker settings, got {type(d).__name__}")
    if d.get("format") == "jaxmocap-track":  # a track.json: its config
        d = d.get("config") or {}
    d = dict(d)
    reg_fields = set(_field_types(RegistrationConfig))
    flat = {k: d.pop(k) for k in list(d) if k in reg_fields}
    reg = d.pop("registration", None) or {}
    if not isinstance(reg, dict):
        raise ValueError(f"{where}: registration must be an object of RegistrationConfig fields, got {reg!r}")
    both = sorted(set(flat) & set(reg))
    if both:
        raise ValueError(f"{where}: {', '.join(both)} given both at the top level and under registration")
    nested = {
        "registration": lambda v: v,
        "working_size": lambda v: _working_size(v, where),
        "render": lambda v: _render(v, where),
        "mistrack": lambda v: _mistrack(v, where),
        "calibration": lambda v: _calibration(v, where),
    }
    d["registration"] = _registration({**reg, **flat}, where)
    if "time_budget_ms" in d and d["time_budget_ms"] is not None:
        d["time_budget_ms"] = _coerce(d["time_budget_ms"], 1.0, "time_budget_ms", where)
        if not d["time_budget_ms"] > 0:
            raise ValueError(f"{where}: time_budget_ms must be positive, got {d['time_budget_ms']}")
    unknown = sorted(set(d) - set(_field_types(TrackerConfig)))
    if unknown:
        raise ValueError(
            f"{where}: unknown setting(s) {', '.join(unknown)}; known: {', '.join(sorted(_field_types(TrackerConfig)))} "
            f"(TrackerConfig) and {', '.join(sorted(reg_fields))} (RegistrationConfig, at the top level or under "
            "\"registration\")")
    return _build(TrackerConfig, d, where, nested=nested)


def load_config_file(path) -> TrackerConfig:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--config: the settings file {p} does not exist")
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"--config: {p} is not valid JSON ({e})") from None
    return config_from_dict(d, where=f"--config {p}")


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
    if changes:
        reg = dataclasses.replace(reg, **changes)
    top = {"registration": reg}
    if args.first_pose is not None:
        top["calibration"] = dataclasses.replace(cfg.calibration, start_pose=args.first_pose)
    if args.working_size is not None:
        top["working_size"] = parse_size(args.working_size)
    if args.time_budget_ms is not None:
        if args.region_iters is not None or args.edge_iters is not None:
            raise ValueError("give either --time-budget-ms or --region-iters/--edge-iters, not both")
        top["time_budget_ms"] = args.time_budget_ms
    return dataclasses.replace(cfg, **top)


def config_to_dict(cfg: TrackerConfig) -> dict:
    """JSON-ready form of a TrackerConfig (read back by :func:`config_from_dict`)."""
    d = dataclasses.asdict(cfg)
    d.pop("progress", None)
    ws = d.get("working_size")
    d["working_size"] = None if ws is None else list(ws)
    d["registration"]["base_step"] = list(d["registration"]["base_step"])
    d["calibration"]["restart_factors"] = list(d["calibration"]["restart_factors"])
    if not isinstance(cfg.calibration.start_pose, str):
        d["calibration"]["start_pose"] = dict(cfg.calibration.start_pose)
    return d
