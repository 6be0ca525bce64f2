"""The tracker interface: ``init(observation, *, camera, ...) -> state`` and
``step(state, observation) -> (state, FrameEstimate)``, after optimistix's solvers and
blackjax's ``(state, info)`` steps.

A tracker is an immutable :class:`equinox.Module` holding only its settings and the
body model's static structure (:attr:`jaxmocap.BodyModel.key`); everything that changes
from frame to frame lives in its state, a pytree it returns from ``init`` and ``step``.
Observations are the front end's (:class:`jaxmocap.Observation` at the working
resolution); the caller owns the loop (:class:`jaxmocap.track.Session` for files, live
cameras and studies alike).  Each tracker's heavy part is one jitted program keyed by
the static values it reads, so equal settings share one compilation per process.

To add a tracker: subclass :class:`AbstractTracker` with a final class, give it a state
Module of its own, implement ``init`` and ``step`` (start from :func:`start_pose` for the
first frame's pose), and return it from :func:`jaxmocap.trackers.make_tracker` for its
config type.
"""

from __future__ import annotations

import abc
import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..body import JOINT_NAMES, default_shape, forward_kinematics, validate_angles
from ..camera import Camera
from ..mesh import model_of


class FrameEstimate(NamedTuple):
    """One frame's result: ``angles`` (20,) rad in Table 2-1 order, ``translation`` (3,)
    mm (HumanoidRoot, camera frame), ``joints_cam_mm`` (len(JOINT_NAMES), 3) mm in the
    camera frame, the residuals ``region_residual`` (F) and ``edge_residual`` (D_C, px
    at the working resolution), ``seconds`` (front end + step; set by the caller's
    loop, 0 from ``step``), and ``joints_cov_mm2`` (len(JOINT_NAMES), 3, 3) mm^2: the
    covariance of each joint centre over the tracker's hypotheses (the particle filter's
    per-joint uncertainty; None from a single-hypothesis tracker), ``depth_sd_mm``
    (len(JOINT_NAMES),) mm: each joint's depth uncertainty relative to the shoulders from
    the depth lifting (:attr:`jaxmocap.TrackerConfig.depth_lifting`; NaN for the joints
    it does not lift, None without it)."""

    angles: np.ndarray
    translation: np.ndarray
    joints_cam_mm: np.ndarray
    region_residual: float
    edge_residual: float
    seconds: float = 0.0
    joints_cov_mm2: np.ndarray | None = None
    depth_sd_mm: np.ndarray | None = None


class AbstractTracker(eqx.Module):
    """A tracker: its settings, no per-frame state.  Subclasses are final."""

    #: the body model's static structure (:attr:`jaxmocap.BodyModel.key`)
    model_key: tuple = eqx.field(static=True)

    @abc.abstractmethod
    def init(self, observation, *, camera: Camera, initial_pose=None, shape=None):
        """The state before the first frame: calibrated on ``observation`` (the first
        frame's) unless ``initial_pose`` (angles (20,) rad, translation (3,) mm) is
        given; ``shape`` (8, 3) known shape scales (skips the shape search)."""

    @abc.abstractmethod
    def step(self, state, observation) -> tuple[object, FrameEstimate]:
        """Track one frame: the new state and the frame's estimate."""

    @property
    def model(self):
        return model_of(self.model_key)


def start_pose(model_key, observation, *, camera: Camera, initial_pose, shape, calibrate: bool, calibration):
    """(angles (20,), translation (3,), shape (8, 3), calibration report or None) of the
    first frame: the given pose, or the calibration of ``observation``."""
    shape_arr = default_shape() if shape is None else jnp.asarray(shape, jnp.float32)
    if initial_pose is None:
        if not calibrate:
            raise ValueError("no initial pose given and calibration is off (TrackerConfig.calibrate=False)")
        from ..calibrate import calibrate  # looked up per call (tests replace it)

        shape_arr, (a0, t0), report = calibrate(
            observation, camera=camera, model=model_of(model_key), shape=None if shape is None else shape_arr,
            config=calibration)
        return jnp.asarray(a0, jnp.float32), jnp.asarray(t0, jnp.float32), jnp.asarray(shape_arr, jnp.float32), report
    a0, t0 = initial_pose
    a0 = validate_angles(a0, "initial pose")
    t0 = np.asarray(t0, np.float64)
    if t0.shape != (3,) or not np.isfinite(t0).all():
        raise ValueError(f"initial translation must be 3 finite numbers (mm), got {t0}")
    return jnp.asarray(a0, jnp.float32), jnp.asarray(t0, jnp.float32), shape_arr, None


@functools.partial(jax.jit, static_argnames="proportions")
def _joints_cam_mm(angles, translation, shape, *, proportions):
    return forward_kinematics(angles, translation, shape, proportions).joints_cam_mm


def frame_estimate(model_key, angles, translation, shape, F, D) -> FrameEstimate:
    """A FrameEstimate (NumPy) of a pose and its residuals, with its joints."""
    a, t = np.asarray(angles, np.float64), np.asarray(translation, np.float64)
    if not (np.isfinite(a).all() and np.isfinite(t).all()):
        raise FloatingPointError("the registration produced NaN")
    joints = np.asarray(_joints_cam_mm(jnp.asarray(angles, jnp.float32), jnp.asarray(translation, jnp.float32),
                                       jnp.asarray(shape, jnp.float32), proportions=model_key[0]), np.float64)
    assert joints.shape == (len(JOINT_NAMES), 3)
    return FrameEstimate(a, t, joints, float(F), float(D))
