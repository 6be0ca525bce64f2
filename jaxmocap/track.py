"""``jaxmocap.track``: frames in, a 3-D pose per frame out.

Pipeline per frame (thesis 3.2): image front end (background subtraction, three-class
segmentation, edge distance map) -> registration starting from the previous frame's
pose (region simplex, edge simplex, optional gradient refinement).  The first frame
is calibrated (:mod:`jaxmocap.calibrate`) unless an initial pose is given.

Frames larger than the working resolution are downsampled for the front end and the
rasterizer (``TrackerConfig.working_size``); joints always come back in the given
camera's frame, in mm (the camera frame does not depend on the resolution).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Sequence as Seq

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from .body import JOINT_NAMES, N_ANGLES, default_shape, forward_kinematics, validate_angles
from .calibrate import CalibrationConfig
from .camera import Camera
from .evaluate import Errors, MistrackCriteria, joint_errors
from .filter import ParticleFilterConfig, filter_step, init_state, motion_measures, moved_parts
from .mesh import BodyModel, default_model
from .observation import Observation
from .register import RegistrationConfig, make_cost_fns, pack, register_frame, search_box, unpack


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Which tracker and its settings (thesis defaults).

    ``registration``: the single-hypothesis two-step registration (used when
    ``particle_filter`` is None).  ``particle_filter``: track with the particle filter
    of thesis chapter 4 and its heuristics instead.  ``working_size``:
    (width, height) the front end and rasterizer work at; larger frames are
    downsampled (None: the frames' own size).  ``time_budget_ms``: if set, the region
    and edge iteration counts come from the iteration-allocation curve
    (:mod:`jaxmocap.allocation`) for this per-frame budget.  ``calibrate``: fit the
    translation, pose and shape to the first frame when no initial pose is given, with
    the settings of ``calibration`` (:class:`~jaxmocap.calibrate.CalibrationConfig`).
    """

    registration: RegistrationConfig = dataclasses.field(default_factory=RegistrationConfig)
    particle_filter: ParticleFilterConfig | None = None
    working_size: tuple[int, int] | None = (160, 120)
    time_budget_ms: float | None = None
    calibrate: bool = True
    calibration: CalibrationConfig = dataclasses.field(default_factory=CalibrationConfig)
    render: object | None = None  # jaxmocap.render.RenderConfig; None = its defaults
    mistrack: MistrackCriteria = dataclasses.field(default_factory=MistrackCriteria)
    progress: bool = True


@dataclasses.dataclass
class Track:
    """The tracked motion.  ``angles`` (T, 20) rad in Table 2-1 order,
    ``translation`` (T, 3) mm, ``joints`` (T, 9, 3) mm camera frame
    (``joint_names``), per-frame residuals ``region_residual`` (F) and
    ``edge_residual`` (D_C, px at the working resolution), ``seconds`` per frame."""

    angles: np.ndarray
    translation: np.ndarray
    joints: np.ndarray
    region_residual: np.ndarray
    edge_residual: np.ndarray
    seconds: np.ndarray
    shape: np.ndarray
    camera: Camera
    joint_names: tuple[str, ...] = JOINT_NAMES
    config: TrackerConfig | None = None
    calibration: dict | None = None

    @property
    def n_frames(self) -> int:
        return int(self.angles.shape[0])

    @property
    def fps(self) -> float:
        s = np.asarray(self.seconds)
        return float(len(s) / s.sum()) if len(s) and s.sum() > 0 else float("nan")

    def errors(self, sequence) -> Errors:
        """Errors against a synthetic sequence's ground truth (thesis 3.16-3.18)."""
        if sequence.joints is None:
            raise ValueError("the sequence has no ground-truth joints")
        T = self.n_frames
        crit = self.config.mistrack if self.config else MistrackCriteria()
        return joint_errors(
            self.joints, sequence.joints[:T], sequence.camera, est_names=self.joint_names,
            true_names=sequence.joint_names or JOINT_NAMES, region_residual=self.region_residual,
            edge_residual=self.edge_residual, criteria=crit,
        )


class TrackingError(RuntimeError):
    """Tracking stopped at frame ``frame``; ``partial`` holds the Track of the frames
    before it; ``interrupted`` is True for Ctrl-C."""

    def __init__(self, message: str, partial: Track | None, frame: int | None = None, interrupted: bool = False):
        super().__init__(message)
        self.partial = partial
        self.frame = frame
        self.interrupted = interrupted


def check_frames(frames, camera: Camera | None = None, what: str = "frames") -> np.ndarray:
    """Frames as (T, H, W, 3) uint8 BGR, with clear errors for what is not."""
    if frames is None:
        raise ValueError(f"no {what} given")
    if isinstance(frames, np.ndarray) and frames.ndim == 3 and frames.shape[-1] == 3:
        frames = frames[None]
    arr = [np.asarray(f) for f in frames] if not isinstance(frames, np.ndarray) else frames
    if len(arr) == 0:
        raise ValueError(f"{what}: zero frames")
    shapes = {np.asarray(f).shape for f in arr}
    if len(shapes) != 1:
        raise ValueError(f"{what}: frames of different sizes {sorted(shapes)}; resize them to one size")
    (shp,) = shapes
    if len(shp) == 2 or (len(shp) == 3 and shp[-1] == 1):
        raise ValueError(f"{what}: grey frames of shape {shp}; the colour models need BGR colour frames")
    if len(shp) != 3 or shp[-1] != 3:
        raise ValueError(f"{what}: expected BGR frames (H, W, 3), got {shp}")
    out = np.asarray(arr)
    if out.dtype != np.uint8:
        if np.issubdtype(out.dtype, np.floating) and not np.isfinite(out).all():
            raise ValueError(f"{what}: frames contain NaN or inf")
        raise ValueError(f"{what}: expected uint8 frames as OpenCV reads them, got {out.dtype}")
    if camera is not None and (shp[1], shp[0]) != (camera.width, camera.height):
        raise ValueError(
            f"{what}: frames are {shp[1]}x{shp[0]} but the camera is {camera.width}x{camera.height}; "
            "pass the camera of these frames (Camera.scaled can resample one)"
        )
    return out


def _resize(frames: np.ndarray, size) -> np.ndarray:
    if frames.shape[2] == size[0] and frames.shape[1] == size[1]:
        return frames
    return np.stack([cv2.resize(f, tuple(size), interpolation=cv2.INTER_AREA) for f in frames])


def working_camera(camera: Camera, size) -> Camera:
    """The camera the tracker works with for frames of ``camera`` and a working size
    (width, height): downsampled keeping the aspect ratio, never upsampled."""
    if size is None:
        return camera
    w, h = size
    if camera.width * h != camera.height * w:
        # keep the aspect ratio: scale the width and height by the same factor
        s = w / camera.width
        w, h = int(round(camera.width * s)), int(round(camera.height * s))
    if w >= camera.width:
        return camera
    return camera.scaled(w, h)


# Compiled per-frame steps, cached by (model, camera, configs): the body model fixes the
# renderer's static structure, so it is closed over rather than traced.
_STEPS: dict = {}


# Iteration counts are traced, not compiled in: configs that differ only in them share
# one program (a cap far above any budget; only "step on / off" is structural).
_ITER_CAP = 1 << 20


def _register_step(model, camera, reg_cfg, render_config):
    canonical = dataclasses.replace(reg_cfg, region_iters=_ITER_CAP if reg_cfg.region_iters > 0 else 0,
                                    edge_iters=_ITER_CAP if reg_cfg.edge_iters > 0 else 0)
    key = ("register", id(model), camera.cache_key(), canonical, render_config)
    if key not in _STEPS:
        def step(angles, translation, obs, shape, region_budget, edge_budget):
            return register_frame(angles, translation, obs, model=model, camera=camera, shape=shape, cfg=canonical,
                                  render_config=render_config, region_budget=region_budget, edge_budget=edge_budget)

        _STEPS[key] = (model, jax.jit(step))
    fn = _STEPS[key][1]
    budgets = (np.int32(reg_cfg.region_iters), np.int32(reg_cfg.edge_iters))
    return lambda angles, translation, obs, shape: fn(angles, translation, obs, shape, *budgets)


def _filter_step(model, camera, pf_cfg, reg_cfg, render_config):
    key = ("filter", id(model), camera.cache_key(), pf_cfg, reg_cfg, render_config)
    if key not in _STEPS:
        from .costs import prepare_observation

        def step(state, obs, moved, translation_prev, shape):
            lower, upper = search_box(translation_prev, reg_cfg)
            _, _, both = make_cost_fns(model, camera, shape, render_config)
            return filter_step(state, prepare_observation(obs), moved, lower, upper, cost_fn=both, cfg=pf_cfg,
                               reg=reg_cfg)

        _STEPS[key] = (model, jax.jit(step))
    return _STEPS[key][1]


def _part_map(angles, translation, model, camera, shape) -> np.ndarray:
    """(H, W) int: 0 none, 1 torso, 2 head, 3 left arm, 4 right arm, of one pose."""
    from .render.reference import render_reference

    buf, _ = render_reference(angles, translation, model=model, camera=camera, shape=shape)
    seg_part = np.array([1, 2, 3, 3, 3, 4, 4, 4])
    out = np.zeros(buf.shape, np.int32)
    hit = buf >= 0
    out[hit] = seg_part[np.asarray(model.face_segment)[buf[hit]]]
    return out


def track(
    frames,
    *,
    camera: Camera,
    background=None,
    config: TrackerConfig | None = None,
    initial_pose: tuple | None = None,
    shape=None,
    model: BodyModel | None = None,
    observations: Seq[Observation] | None = None,
    frontend=None,
) -> Track:
    """Track an upper body through ``frames`` (BGR uint8, as OpenCV reads them).

    ``background``: frames of the empty scene (for background subtraction).
    ``initial_pose``: (angles (20,) rad, translation (3,) mm) of the first frame; when
    None the first frame is calibrated (needs the subject facing the camera, nothing
    occluded).  ``shape``: known (8, 3) shape scales (skips shape calibration).
    ``observations``: precomputed per-frame observations at the working resolution
    (bypasses the front end, e.g. ideal ones from true class maps).
    """
    config = config or TrackerConfig()
    frames = check_frames(frames, camera)
    T = len(frames)
    model = model or default_model()
    wcam = working_camera(camera, config.working_size)
    wframes = _resize(frames, (wcam.width, wcam.height))
    reg_cfg = config.registration
    if config.time_budget_ms is not None:
        from .allocation import AllocationCurve

        reg_cfg = AllocationCurve.load_default().config_for_budget(config.time_budget_ms, reg_cfg)
        config = dataclasses.replace(config, registration=reg_cfg)  # Track.config shows the counts used
    render_config = config.render
    if render_config is None:
        from .render import RenderConfig

        render_config = RenderConfig()

    if observations is None:
        if frontend is None:
            from .frontend import Frontend

            frontend = Frontend()
            bg = None if background is None else _resize(check_frames(background, camera, "background"),
                                                         (wcam.width, wcam.height))
            frontend.learn(bg, wframes[0])

        def observe(i):
            return frontend.observe(wframes[i])
    else:
        if len(observations) < T:
            raise ValueError(f"{len(observations)} observations for {T} frames")

        def observe(i):
            return observations[i]

    calib = None
    shape_arr = default_shape() if shape is None else jnp.asarray(shape, jnp.float32)
    if initial_pose is None:
        if not config.calibrate:
            raise ValueError("no initial pose given and calibration is off (TrackerConfig.calibrate=False)")
        from .calibrate import calibrate

        obs0 = observe(0)
        shape_arr, (a0, t0), calib = calibrate(obs0, camera=wcam, model=model, shape=None if shape is None else shape_arr,
                                               config=config.calibration)
    else:
        a0, t0 = initial_pose
        a0 = validate_angles(a0, "initial pose")
        t0 = np.asarray(t0, np.float64)
        if t0.shape != (3,) or not np.isfinite(t0).all():
            raise ValueError(f"initial translation must be 3 finite numbers (mm), got {t0}")

    angles = np.zeros((T, N_ANGLES))
    trans = np.zeros((T, 3))
    F = np.zeros(T)
    D = np.zeros(T)
    secs = np.zeros(T)
    a_prev, t_prev = jnp.asarray(a0, jnp.float32), jnp.asarray(t0, jnp.float32)

    def partial(n):
        return _make_track(angles[:n], trans[:n], F[:n], D[:n], secs[:n], shape_arr, camera, model, config, calib)

    it = range(T)
    if config.progress and T > 1:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="tracking", unit="frame", leave=False)
    pf = config.particle_filter
    if pf is None:
        reg_step = _register_step(model, wcam, reg_cfg, render_config)
    else:
        pf_step = _filter_step(model, wcam, pf, reg_cfg, render_config)
    pf_state = init_state(pack(a_prev, t_prev), pf) if pf is not None else None
    labels_prev = None
    for i in it:
        t_start = time.perf_counter()
        try:
            obs = observe(i)
            if pf is None:
                res = reg_step(a_prev, t_prev, obs, shape_arr)
                a_i, t_i = np.asarray(res.angles), np.asarray(res.translation)
                f_i, d_i = float(res.region_residual), float(res.edge_residual)
            else:
                labels_now = np.asarray(obs.labels)
                if pf.partitioned_sampling and labels_prev is not None:
                    parts = _part_map(np.asarray(a_prev), np.asarray(t_prev), model, wcam, shape_arr)
                    moved = moved_parts(motion_measures(labels_prev, labels_now, parts), pf.motion_tau)
                else:
                    moved = np.ones(4, bool)
                labels_prev = labels_now
                pf_state, info = pf_step(pf_state, obs, jnp.asarray(moved), t_prev, shape_arr)
                a_i, t_i = (np.asarray(v) for v in unpack(info.estimate))
                best = int(jnp.argmax(pf_state.log_weights))
                f_i, d_i = float(info.F[best]), float(info.D[best])
        except KeyboardInterrupt:
            raise TrackingError(f"interrupted at frame {i}; {i} frames tracked", partial(i), i, True) from None
        except Exception as e:  # keep what was tracked
            raise TrackingError(f"tracking failed at frame {i} ({type(e).__name__}: {e}); "
                                f"{i} frames tracked are in .partial", partial(i), i) from e
        if not (np.isfinite(a_i).all() and np.isfinite(t_i).all()):
            raise TrackingError(f"registration of frame {i} produced NaN; {i} frames tracked are in .partial",
                                partial(i), i)
        angles[i], trans[i] = a_i, t_i
        F[i], D[i] = f_i, d_i
        secs[i] = time.perf_counter() - t_start
        a_prev, t_prev = jnp.asarray(a_i, jnp.float32), jnp.asarray(t_i, jnp.float32)
    return partial(T)


def _make_track(angles, trans, F, D, secs, shape, camera, model, config, calib) -> Track:
    fk = jax.vmap(lambda a, t: forward_kinematics(a, t, shape, model.proportions).joints_cam_mm)
    joints = np.asarray(fk(jnp.asarray(angles, jnp.float32), jnp.asarray(trans, jnp.float32))) if len(angles) else \
        np.zeros((0, len(JOINT_NAMES), 3))
    return Track(angles=angles.copy(), translation=trans.copy(), joints=joints, region_residual=F.copy(),
                 edge_residual=D.copy(), seconds=secs.copy(), shape=np.asarray(shape), camera=camera,
                 config=config, calibration=calib)
