"""Offline refinement of a whole tracked clip (an extension of the thesis): the poses of
all frames are moved together, from the tracker's estimates, to minimise

    sum_t [F_soft(q_t) + edge_weight D_soft(q_t)]
      + accel_weight sum_t |(q_{t+1} - 2 q_t + q_{t-1}) / base_step|^2
      - prior_weight sum_t log_ratio_to_box(prior, angles_t)

with ``q_t = [angles (20) rad, translation (3) mm]``, F and D_C the soft rasterizer's
costs against frame t's observation (:func:`jaxmocap.costs.soft_costs`), ``base_step``
the registration's per-parameter step (about the largest change per frame at 25 fps,
:class:`jaxmocap.register.RegistrationConfig`), so that the acceleration is counted in
those steps per frame squared, and the learned pose prior (:mod:`jaxmocap.prior`).
Each pose stays inside Table 2-1 and its frame's translation box (the tracker's
translation +- ``translation_box_mm``).

How (the choices and why):

* **Fixed-lag windows.**  The clip is swept once, front to back, in windows of
  ``window_frames`` frames that start ``stride_frames`` apart (the last one ends on the
  last frame); each window is one optimisation over its frames' poses together, with
  the two frames on either side held fixed as context for the acceleration term (those
  before already refined, those after still the tracker's).  Every window has the same
  shape, so one compiled program serves every window of every clip of the same frame
  size, and memory and compile time do not grow with the clip's length, as they would
  with the whole clip as one problem.  Windows overlap (stride smaller than the window)
  so that each frame is refined again with refined neighbours on both sides; a window's
  last frames, pulled towards the unrefined context after them, are redone by the next
  window.  The frames of a window are rendered together under ``vmap``.
* **Optimiser.**  L-BFGS (``optimistix.LBFGS``, its backtracking line search) for
  ``max_steps`` steps per window: the problem has 23 W parameters and a gradient from
  the soft rasterizer, and L-BFGS needs only a few vectors of history where BFGS keeps a
  dense (23 W)^2 inverse Hessian.  Only the result's finiteness is checked (the line
  search only takes steps that lower the objective), so the objective appears once in
  the compiled program (the renderer's compile time is most of the program's).
* **Parameterisation.**  ``x = (q - q_start) / base_step`` (every coordinate in units
  of its step, so that one scale suits L-BFGS's first step) and
  ``q = clip(q_start + base_step x, lower, upper)``, with ``|(q_free - q) / base_step|^2``
  added for what lies outside the box (so that a coordinate pushed past a limit is
  pulled back rather than left where its gradient is zero).  Not the sigmoid of
  :func:`jaxmocap.register.minimise_in_box`: there a start on a limit must first be
  moved off it, and a coordinate near a limit barely moves (the sigmoid's derivative
  vanishes there, so its steps shrink with it); with the clip the start is the
  tracker's pose exactly, nothing moves where nothing pulls, and a coordinate on a
  limit leaves it at the cost's own rate (``tests/test_smooth.py`` checks both).

:func:`smooth_poses` is the temporal part with any per-frame data term (none, a
quadratic pull towards noisy poses in the tests, or the soft costs);
:func:`refine_sequence` applies it to a :class:`jaxmocap.track.Track` with its
observations and returns a new Track.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .body import ANGLE_MAX_RAD, ANGLE_MIN_RAD, N_ANGLES, forward_kinematics
from .camera import Camera
from .mesh import BodyModel, default_model, model_of
from .register import N_PARAMS, RegistrationConfig, box_around

__all__ = ["SmoothConfig", "smooth_poses", "refine_sequence", "sequence_objective", "acceleration_cost",
           "soft_data_fn", "window_starts", "local_linear", "smooth_track_offline"]

#: frames of fixed context on each side of a window (what a second difference reaches)
CONTEXT_FRAMES = 2


@dataclasses.dataclass(frozen=True)
class SmoothConfig:
    """Settings of the sequence refinement.

    ``accel_weight``: F units per (base step / frame^2)^2, summed over the 23
    coordinates and the frames; 0.3 was chosen on three validation clips of the
    development set from 0.1, 0.3 and 1 (``experiments/smoothing.py``: the lowest mean
    root-relative error; jitter falls 3-8 fold with each, towards or below the truth's).  ``prior_weight``: F units per nat of the pose prior's
    log ratio to the uniform box (``prior_mix`` its uniform share; 0 = off).
    ``edge_weight``: D_C (px) against F in the data term; ``sigma_px`` the soft
    rasterizer's smoothness.  ``window_frames`` / ``stride_frames``: the windows (see
    the module's docstring); ``max_steps``, ``rtol``, ``atol``: L-BFGS per window (its
    tolerances in base steps and F units).  ``translation_box_mm``: how far each
    frame's translation may move from the tracker's.  ``base_step``: the scale of each
    of the 23 parameters (rad, mm), the registration's by default.
    """

    accel_weight: float = 0.3
    prior_weight: float = 0.0
    prior_mix: float = 0.1
    edge_weight: float = 0.02
    sigma_px: float = 0.7
    window_frames: int = 8
    stride_frames: int = 4
    max_steps: int = 20
    rtol: float = 1e-4
    atol: float = 1e-4
    translation_box_mm: float = 40.0
    base_step: tuple[float, ...] = dataclasses.field(default_factory=lambda: RegistrationConfig().base_step)

    def __post_init__(self):
        for name in ("accel_weight", "prior_weight", "edge_weight", "translation_box_mm", "rtol", "atol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"SmoothConfig.{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.sigma_px, (int, float)) and math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise ValueError(f"SmoothConfig.sigma_px must be > 0 pixels (the soft rasterizer), got {self.sigma_px!r}")
        if not 0.0 < self.prior_mix < 1.0:
            raise ValueError(f"SmoothConfig.prior_mix must lie in (0, 1), got {self.prior_mix!r}")
        for name in ("window_frames", "stride_frames", "max_steps"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise ValueError(f"SmoothConfig.{name} must be an integer >= 1, got {v!r}")
        if self.stride_frames > self.window_frames:
            raise ValueError(f"SmoothConfig.stride_frames ({self.stride_frames}) must not exceed window_frames "
                             f"({self.window_frames}): frames between windows would not be refined")
        if len(self.base_step) != N_PARAMS or not all(math.isfinite(b) and b > 0 for b in self.base_step):
            raise ValueError(f"SmoothConfig.base_step needs {N_PARAMS} positive entries (20 angles rad, "
                             f"3 translations mm), got {self.base_step!r}")

    def compiled(self) -> "SmoothConfig":
        """The part of this config a compiled window program is keyed by: L-BFGS's
        settings, the prior's mix and whether the prior is on.  The weights and the base
        step are passed as traced arrays, the data term's settings live in its function
        and the window's length in the arrays' shapes, so configs that differ only in
        those (a sweep over the weights) share one program."""
        return SmoothConfig(accel_weight=0.0, prior_weight=1.0 if self.prior_weight else 0.0, prior_mix=self.prior_mix,
                            max_steps=self.max_steps, rtol=self.rtol, atol=self.atol, base_step=(1.0,) * N_PARAMS)


def acceleration_cost(q, valid, base_step) -> jnp.ndarray:
    """``sum_t |(q_{t+1} - 2 q_t + q_{t-1}) / base_step|^2`` of poses ``q`` (N, 23) over
    the triples of consecutive frames that are all ``valid`` (N,) bool (padding frames
    are not)."""
    q = jnp.asarray(q)
    assert q.ndim == 2 and q.shape[-1] == N_PARAMS, q.shape
    if q.shape[0] < 3:
        return jnp.zeros((), q.dtype)
    acc = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / jnp.asarray(base_step, q.dtype)
    both = valid[2:] & valid[1:-1] & valid[:-2]
    return jnp.sum(jnp.where(both, jnp.sum(acc * acc, axis=-1), 0.0))


def _prior(config: SmoothConfig):
    """The shipped pose prior where the config uses it, else None."""
    if not config.prior_weight:
        return None
    from .prior import PosePrior

    return PosePrior.load_default()


def _prior_cost(angles, prior, weight, mix: float):
    """``- weight sum_t log_ratio_to_box`` of angles (N, 20); 0 when ``prior`` is None."""
    if prior is None:
        return jnp.zeros((), angles.dtype)
    from .prior import log_ratio_to_box

    return -weight * jnp.sum(log_ratio_to_box(prior, angles, mix))


def _data_cost(q, data_fn, data_args):
    if data_fn is None:
        return jnp.zeros((), q.dtype)
    return jnp.sum(jax.vmap(data_fn)(q, data_args))


def sequence_objective(q, *, config: SmoothConfig = SmoothConfig(), data_fn: Callable | None = None,
                       data_args=None) -> float:
    """The objective that :func:`smooth_poses` lowers, of a whole sequence of poses
    ``q`` (T, 23): the data term ``data_fn(q_t, args_t)`` summed over frames, plus the
    acceleration and prior terms.  For checks and studies (not jitted)."""
    q = jnp.asarray(q, jnp.float32)
    valid = jnp.ones(q.shape[0], bool)
    total = (_data_cost(q, data_fn, data_args) + config.accel_weight * acceleration_cost(q, valid, config.base_step)
             + _prior_cost(q[:, :N_ANGLES], _prior(config), config.prior_weight, config.prior_mix))
    return float(total)


@functools.partial(jax.jit, static_argnames=("key", "data_fn"))
def _refine_window(q_start, lower, upper, context, context_valid, data_args, prior, weights, base, *,
                   key: SmoothConfig, data_fn):
    """One window's L-BFGS from ``q_start`` (W, 23) inside [lower, upper] (W, 23), with
    ``context`` (4, 23) the two fixed frames before and the two after (``context_valid``
    (4,) bool where they exist), ``prior`` the pose prior (None: off), ``weights`` (2,)
    the acceleration and prior weights and ``base`` (23,) the base step; ``key`` is
    :meth:`SmoothConfig.compiled`.  Returns (q (W, 23), L-BFGS steps)."""
    W = q_start.shape[0]
    c = CONTEXT_FRAMES
    valid = jnp.concatenate([context_valid[:c], jnp.ones(W, bool), context_valid[c:]])

    def to_q(x):
        q_free = q_start + base * x
        return jnp.clip(q_free, lower, upper), q_free

    def objective(x, args):
        q, q_free = to_q(x)
        seq = jnp.concatenate([context[:c], q, context[c:]])
        outside = jnp.sum(((q_free - q) / base) ** 2)
        return (_data_cost(q, data_fn, args) + weights[0] * acceleration_cost(seq, valid, base)
                + _prior_cost(q[:, :N_ANGLES], prior, weights[1], key.prior_mix) + outside)

    x0 = jnp.zeros_like(q_start)
    solver = optx.LBFGS(rtol=key.rtol, atol=key.atol)
    sol = optx.minimise(objective, solver, x0, data_args, max_steps=key.max_steps, throw=False)
    x = jnp.where(jnp.isfinite(sol.value).all(), sol.value, x0)
    return to_q(x)[0], sol.stats["num_steps"]


def window_starts(n_frames: int, window_frames: int, stride_frames: int) -> list[int]:
    """The first frame of each window: every ``stride_frames`` from 0, the last window
    ending on the last frame (one window of all frames when there are fewer than
    ``window_frames``)."""
    if n_frames <= window_frames:
        return [0]
    last = n_frames - window_frames
    starts = list(range(0, last + 1, stride_frames))
    if starts[-1] != last:
        starts.append(last)
    return starts


def _check_poses(q, what: str = "poses") -> np.ndarray:
    q = np.asarray(q, np.float64)
    if q.ndim != 2 or q.shape[1] != N_PARAMS:
        raise ValueError(f"{what} must be (T, {N_PARAMS}): 20 angles (rad, Table 2-1 order) and 3 translations (mm) "
                         f"per frame, got shape {q.shape}")
    if q.shape[0] == 0:
        raise ValueError(f"{what}: zero frames")
    bad = ~np.isfinite(q)
    if bad.any():
        t, k = map(int, np.argwhere(bad)[0])
        raise ValueError(f"{what} contain NaN or inf ({int(bad.sum())} values; the first at frame {t}, "
                         f"parameter {k})")
    return q


def smooth_poses(q, *, config: SmoothConfig = SmoothConfig(), data_fn: Callable | None = None,
                 data_args=None) -> np.ndarray:
    """Refine a sequence of poses ``q`` (T, 23) [angles rad, translation mm] jointly.

    ``data_fn(q_t (23,), args_t) -> ()``: the per-frame data term (one frame; it is
    vmapped over a window's frames), with ``data_args`` a pytree whose leaves have a
    leading axis of T frames (sliced per window); None: no data term.  The function is
    a static argument of the compiled program: pass the same function object for every
    call (:func:`soft_data_fn` caches its own).  The angles are clipped into Table 2-1
    first; each frame's translation may move ``config.translation_box_mm`` from its
    own.  Returns the refined poses (T, 23), float64.  Raises ValueError for poses of
    the wrong shape, NaN or inf, or data arguments of another length.
    """
    q = _check_poses(q)
    T = q.shape[0]
    if data_fn is not None:
        for leaf in jax.tree.leaves(data_args):
            if np.ndim(leaf) == 0 or np.shape(leaf)[0] != T:
                raise ValueError(f"data_args: every leaf needs a leading axis of {T} frames (one per pose), "
                                 f"got a leaf of shape {np.shape(leaf)}")
    q = np.concatenate([np.clip(q[:, :N_ANGLES], ANGLE_MIN_RAD, ANGLE_MAX_RAD), q[:, N_ANGLES:]], axis=1)
    lower, upper = jax.vmap(lambda t: box_around(t, config.translation_box_mm))(jnp.asarray(q[:, N_ANGLES:],
                                                                                            jnp.float32))
    lower, upper = np.asarray(lower), np.asarray(upper)
    W = min(config.window_frames, T)
    c = CONTEXT_FRAMES
    cur = q.astype(np.float32)
    prior = _prior(config)
    weights = jnp.asarray([config.accel_weight, config.prior_weight], jnp.float32)
    base = jnp.asarray(config.base_step, jnp.float32)
    key = config.compiled()
    for s in window_starts(T, config.window_frames, config.stride_frames):
        e = s + W
        idx = np.r_[s - c:s, e:e + c]
        ok = (idx >= 0) & (idx < T)
        context = np.where(ok[:, None], cur[np.clip(idx, 0, T - 1)], 0.0).astype(np.float32)
        args = None if data_fn is None else jax.tree.map(lambda x: x[s:e], data_args)
        q_w, _ = _refine_window(jnp.asarray(cur[s:e]), jnp.asarray(lower[s:e]), jnp.asarray(upper[s:e]),
                                jnp.asarray(context), jnp.asarray(ok), args, prior, weights, base, key=key,
                                data_fn=data_fn)
        cur[s:e] = np.asarray(q_w)
    return cur.astype(np.float64)


@functools.lru_cache(maxsize=16)
def soft_data_fn(model_key, camera_key: tuple, sigma_px: float, edge_weight: float) -> Callable:
    """The soft costs as a per-frame data term ``fn(q (23,), (prepared, shape)) ->
    F + edge_weight D_C`` for :func:`smooth_poses` (``prepared`` a
    :class:`jaxmocap.costs.PreparedObservation`, ``shape`` (8, 3)): one function object
    per model structure (:attr:`jaxmocap.BodyModel.key`), camera
    (:meth:`jaxmocap.Camera.cache_key`) and setting, so that its compiled windows are
    shared."""
    from .costs import soft_costs
    from .render import RenderConfig

    rc = RenderConfig(sigma=sigma_px)

    def data(q, frame_args):
        prepared, shape = frame_args
        F, D = soft_costs(q[:N_ANGLES], q[N_ANGLES:], prepared, model=model_of(model_key),
                          camera=Camera(*camera_key), shape=shape, config=rc)
        return F + edge_weight * D

    return data


@functools.partial(jax.jit, static_argnames="proportions")
def _joints_batch(angles, translation, shape, *, proportions):
    return jax.vmap(lambda a, t: forward_kinematics(a, t, shape, proportions).joints_cam_mm)(angles, translation)


def refine_sequence(track, observations, *, model: BodyModel | None = None, camera: Camera, shape=None,
                    config: SmoothConfig = SmoothConfig()):
    """A new :class:`jaxmocap.track.Track`: ``track``'s poses refined jointly against
    ``observations`` (one :class:`jaxmocap.Observation` per track frame, at the working
    resolution of ``camera``, the camera they were made with) by :func:`smooth_poses`
    with the soft costs as the data term.

    ``model``: the tracker's body model (default :func:`jaxmocap.default_model`);
    ``shape`` (8, 3): the shape scales (default the track's).  The angles,
    translations and joints (forward kinematics, camera frame, mm) are the refined
    ones; the residuals are the hard costs of the refined poses
    (:func:`jaxmocap.costs.evaluate_poses` with the track's render settings); every
    other field (``seconds``, ``frame_index``, the calibration, the particle filter's
    joint covariances) is the tracker's, kept as it was.  Raises ValueError when the
    observations are not one per frame or not at the camera's size, or the track holds
    NaN.
    """
    import dataclasses as dc

    from .costs import evaluate_poses, prepare_observation
    from .render import RenderConfig

    model = model or default_model()
    T = track.n_frames
    observations = list(observations)
    if len(observations) != T:
        raise ValueError(f"{len(observations)} observations for a track of {T} frames; give one observation per "
                         "track frame (the frames of track.frame_index)")
    for i, o in enumerate(observations):
        if tuple(np.shape(o.labels)) != (camera.height, camera.width):
            raise ValueError(f"observation {i} is {np.shape(o.labels)[1]}x{np.shape(o.labels)[0]} but the camera is "
                             f"{camera.width}x{camera.height}; give the working camera the observations were made "
                             "with")
    angles = np.asarray(track.angles, np.float64)
    translation = np.asarray(track.translation, np.float64)
    if angles.shape != (T, N_ANGLES) or translation.shape != (T, 3):
        raise ValueError(f"track: angles {angles.shape} and translation {translation.shape} must be (T, 20), (T, 3)")
    q0 = _check_poses(np.concatenate([angles, translation], axis=1), "track poses")
    shape = np.asarray(track.shape if shape is None else shape, np.float32)
    if shape.shape != (8, 3) or not np.isfinite(shape).all():
        raise ValueError(f"shape must be (8, 3) finite scales, got {shape.shape}")

    prepared = [prepare_observation(o) for o in observations]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *prepared)
    data_args = (stacked, jnp.broadcast_to(jnp.asarray(shape), (T, 8, 3)))
    data_fn = soft_data_fn(model.key, camera.cache_key(), float(config.sigma_px), float(config.edge_weight))
    q = smooth_poses(q0, config=config, data_fn=data_fn, data_args=data_args)

    a32, t32 = jnp.asarray(q[:, :N_ANGLES], jnp.float32), jnp.asarray(q[:, N_ANGLES:], jnp.float32)
    joints = np.asarray(_joints_batch(a32, t32, jnp.asarray(shape), proportions=model.proportions), np.float64)
    render = track.config.render if track.config is not None else RenderConfig()
    F = np.empty(T)
    D = np.empty(T)
    for t in range(T):
        f, d = evaluate_poses(a32[t:t + 1], t32[t:t + 1], prepared[t], model=model, camera=camera, shape=shape,
                              config=render)
        F[t], D[t] = float(f[0]), float(d[0])
    return dc.replace(track, angles=q[:, :N_ANGLES], translation=q[:, N_ANGLES:], joints=joints, region_residual=F,
                      edge_residual=D)


def local_linear(values, frame_index, sigma_frames: float) -> np.ndarray:
    """Zero-phase smoothing of a track's rows: each row of ``values`` (T, D) replaced by
    the value at its frame of the line fitted, by least squares, to the rows within
    3 ``sigma_frames`` frames of it, weighted by a Gaussian of their distance in frames
    (``frame_index`` (T,), increasing; gaps are kept as distances).

    Where the neighbours lie on both sides evenly this is the Gaussian-weighted mean (a
    Gaussian filter); at the ends and beside gaps the fitted line keeps a steady motion
    where a one-sided mean would pull it back (no lag, no bias on a straight run).  A row
    with no neighbour stays as it is.  NumPy, O(T x sigma): written here because the
    ends and gaps need the local line, which SciPy's Gaussian filter does not fit.
    """
    y = np.asarray(values, np.float64)
    f = np.asarray(frame_index, np.float64)
    if y.ndim != 2 or f.shape != (y.shape[0],):
        raise ValueError(f"values (T, D) and frame_index (T,) needed, got {y.shape} and {f.shape}")
    if not (math.isfinite(sigma_frames) and sigma_frames >= 0):
        raise ValueError(f"sigma_frames must be a finite number >= 0, got {sigma_frames!r}")
    if len(f) > 1 and not np.all(np.diff(f) > 0):
        raise ValueError("frame_index must increase")
    T = y.shape[0]
    if sigma_frames == 0 or T < 2:
        return y.copy()
    reach = 3.0 * sigma_frames
    K = int(min(T - 1, math.ceil(reach)))  # rows at most K apart can be within reach (frames increase)
    s0 = np.zeros(T)
    s1 = np.zeros(T)
    s2 = np.zeros(T)
    t0 = np.zeros_like(y)
    t1 = np.zeros_like(y)
    for k in range(-K, K + 1):
        i = np.arange(max(0, -k), min(T, T - k))  # rows i and i + k
        d = f[i + k] - f[i]
        w = np.where(np.abs(d) <= reach, np.exp(-0.5 * (d / sigma_frames) ** 2), 0.0)
        s0[i] += w
        s1[i] += w * d
        s2[i] += w * d * d
        t0[i] += w[:, None] * y[i + k]
        t1[i] += (w * d)[:, None] * y[i + k]
    det = s0 * s2 - s1 * s1
    line = det > 1e-9 * np.maximum(s0 * s2, 1e-300)
    safe = np.where(line, det, 1.0)
    fitted = (s2[:, None] * t0 - s1[:, None] * t1) / safe[:, None]
    return np.where(line[:, None], fitted, t0 / s0[:, None])


def smooth_track_offline(track, sigma_frames: float, *, model: BodyModel | None = None):
    """A new :class:`jaxmocap.track.Track`: ``track``'s angles and translations smoothed
    by :func:`local_linear` over its frames (``frame_index``), the angles kept inside
    Table 2-1, the joints by forward kinematics with the track's shape.  The residuals,
    the seconds, the calibration and the particle filter's covariances are the
    tracker's, kept as they were (they describe its own estimates).  ``sigma_frames``
    0 returns the track unchanged."""
    import dataclasses as dc

    if sigma_frames == 0 or track.n_frames < 2:
        return track
    model = model or default_model()
    a = np.clip(local_linear(track.angles, track.frame_index, sigma_frames), ANGLE_MIN_RAD, ANGLE_MAX_RAD)
    t = local_linear(track.translation, track.frame_index, sigma_frames)
    return dc.replace(track, angles=a, translation=t, joints=joints_of_poses(a, t, track.shape, model=model))


def joints_of_poses(angles, translation, shape, *, model: BodyModel | None = None) -> np.ndarray:
    """(T, J, 3) mm: the joints (camera frame) of poses ``angles`` (T, 20) and
    ``translation`` (T, 3) with ``shape`` (8, 3), by one batched forward kinematics.  The
    batch is padded to a power of two (the last pose repeated), so that tracks of
    different lengths share its compiled program."""
    model = model or default_model()
    a, t = np.asarray(angles), np.asarray(translation)
    T = len(a)
    pad = max(64, 1 << (T - 1).bit_length()) - T
    a_pad = np.concatenate([a, np.repeat(a[-1:], pad, 0)])
    t_pad = np.concatenate([t, np.repeat(t[-1:], pad, 0)])
    return np.asarray(_joints_batch(jnp.asarray(a_pad, jnp.float32), jnp.asarray(t_pad, jnp.float32),
                                    jnp.asarray(shape, jnp.float32), proportions=model.proportions), np.float64)[:T]
