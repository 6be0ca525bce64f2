"""The single-hypothesis tracker (thesis 3.2): each frame registered from the previous
frame's pose by the two-step region -> edge simplex (:func:`jaxmocap.register.register_frame`),
with the optional gradient refinement, kinematic jumps and arm proposals of its config."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..calibrate import CalibrationConfig
from ..camera import Camera
from ..mesh import model_of
from ..register import RegistrationConfig, register_frame
from ..render.config import RenderConfig
from .base import AbstractTracker, FrameEstimate, frame_estimate, start_pose


class RegistrationState(eqx.Module):
    """The previous frame's pose, the shape and the working camera."""

    angles: jax.Array  # (20,) rad
    translation: jax.Array  # (3,) mm
    shape: jax.Array  # (8, 3)
    camera: Camera
    calibration: dict | None = eqx.field(static=True, default=None)


@functools.partial(jax.jit, static_argnames=("model_key", "camera_key", "config", "render"))
def _register_program(angles, translation, obs, shape, region_budget, edge_budget, *, model_key, camera_key,
                      config: RegistrationConfig, render: RenderConfig):
    """One frame's registration, compiled per (model structure, camera, the config's
    compiled part, render config); the iteration counts are traced budgets."""
    return register_frame(angles, translation, obs, model=model_of(model_key), camera=Camera(*camera_key), shape=shape,
                          cfg=config, render_config=render, region_budget=region_budget, edge_budget=edge_budget)


class RegistrationTracker(AbstractTracker):
    """The thesis's single-hypothesis tracker (final)."""

    registration: RegistrationConfig = RegistrationConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    render: RenderConfig = RenderConfig()
    calibrate: bool = True

    def init(self, observation, *, camera: Camera, initial_pose=None, shape=None) -> RegistrationState:
        a, t, s, report = start_pose(self.model_key, observation, camera=camera, initial_pose=initial_pose,
                                     shape=shape, calibrate=self.calibrate, calibration=self.calibration)
        return RegistrationState(a, t, s, camera, report)

    def step(self, state: RegistrationState, observation) -> tuple[RegistrationState, FrameEstimate]:
        cfg = self.registration
        res = _register_program(state.angles, state.translation, observation, state.shape,
                                np.int32(cfg.region_iters), np.int32(cfg.edge_iters), model_key=self.model_key,
                                camera_key=state.camera.cache_key(), config=cfg.compiled(), render=self.render)
        est = frame_estimate(self.model_key, res.angles, res.translation, state.shape, res.region_residual,
                             res.edge_residual)
        new = RegistrationState(jnp.asarray(est.angles, jnp.float32), jnp.asarray(est.translation, jnp.float32),
                                state.shape, state.camera, state.calibration)
        return new, est
