"""The particle filter as a tracker (thesis chapter 4, :mod:`jaxmocap.filter`): all
particles weighed in one batch per frame; between frames the state keeps the particles,
their weights, the random key and the previous frame's labels (partitioned sampling
compares the two frames' segmentations inside the previous estimate's projection)."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..calibrate import CalibrationConfig
from ..camera import Camera
from ..costs import prepare_observation
from ..filter import FilterState, ParticleFilterConfig, filter_step, init_state, motion_measures, moved_parts
from ..mesh import model_of
from ..register import box_around, make_cost_fns, pack, unpack
from ..render.config import RenderConfig
from .base import AbstractTracker, FrameEstimate, frame_estimate, start_pose


class ParticleFilterState(eqx.Module):
    filter: FilterState
    angles: jax.Array  # (20,) the previous estimate
    translation: jax.Array  # (3,)
    shape: jax.Array  # (8, 3)
    camera: Camera
    #: the previous frame's labels (H, W), None before the first frame
    labels: jax.Array | None = None
    calibration: dict | None = eqx.field(static=True, default=None)


@functools.partial(jax.jit, static_argnames=("model_key", "camera_key", "config", "box_mm", "render"))
def _filter_program(state, obs, moved, translation_prev, shape, *, model_key, camera_key,
                    config: ParticleFilterConfig, box_mm: float, render: RenderConfig):
    """One filter step, compiled per (model structure, camera, filter config, the
    translation box, render config).  With ``config.shard_particles`` the renderer
    splits every batch over all of ``jax.devices()`` (in the layout ``filter_step`` lays
    the particles out in, :func:`jaxmocap.sharding.over_batch`)."""
    from ..sharding import batch_mesh

    lower, upper = box_around(translation_prev, box_mm)
    model = model_of(model_key)
    mesh = batch_mesh() if config.shard_particles else None
    camera = Camera(*camera_key)
    _, _, both = make_cost_fns(model, camera, shape, render, mesh=mesh)
    extra = None
    if obs.keypoints is not None and config.keypoint_weight > 0:  # static: without them the program is as before
        from ..keypoints import weighted_keypoint_cost

        def extra(points, o):
            return weighted_keypoint_cost(points, o.keypoints, weight=config.keypoint_weight,
                                          scale_px=config.keypoint_scale_px, camera=camera, shape=shape,
                                          proportions=model.proportions)

    return filter_step(state, prepare_observation(obs), moved, lower, upper, cost_fn=both, cfg=config,
                       body=(shape, model.proportions), extra_cost=extra)


def part_map(angles, translation, model, camera: Camera, shape) -> np.ndarray:
    """(H, W) int of one pose's projection: 0 none, 1 torso, 2 head, 3 left arm, 4 right arm."""
    from ..render.reference import render_reference

    buf, _ = render_reference(angles, translation, model=model, camera=camera, shape=shape)
    seg_part = np.array([1, 2, 3, 3, 3, 4, 4, 4])
    out = np.zeros(buf.shape, np.int32)
    hit = buf >= 0
    out[hit] = seg_part[np.asarray(model.face_segment)[buf[hit]]]
    return out


class ParticleFilterTracker(AbstractTracker):
    """CONDENSATION with the thesis's heuristics (final).  ``box_mm``: the translation's
    search box around the previous estimate (the registration's ``translation_box_mm``)."""

    filter: ParticleFilterConfig = ParticleFilterConfig()
    box_mm: float = 80.0
    calibration: CalibrationConfig = CalibrationConfig()
    render: RenderConfig = RenderConfig()
    calibrate: bool = True

    def init(self, observation, *, camera: Camera, initial_pose=None, shape=None) -> ParticleFilterState:
        a, t, s, report = start_pose(self.model_key, observation, camera=camera, initial_pose=initial_pose,
                                     shape=shape, calibrate=self.calibrate, calibration=self.calibration)
        return ParticleFilterState(init_state(pack(a, t), self.filter), a, t, s, camera, None, report)

    def step(self, state: ParticleFilterState, observation) -> tuple[ParticleFilterState, FrameEstimate]:
        cfg = self.filter
        labels = np.asarray(observation.labels)
        if cfg.partitioned_sampling and state.labels is not None:
            parts = part_map(np.asarray(state.angles), np.asarray(state.translation), self.model, state.camera,
                             state.shape)
            moved = moved_parts(motion_measures(np.asarray(state.labels), labels, parts), cfg.motion_tau)
        else:
            moved = np.ones(4, bool)
        fstate, info = _filter_program(state.filter, observation, jnp.asarray(moved), state.translation, state.shape,
                                       model_key=self.model_key, camera_key=state.camera.cache_key(),
                                       config=cfg.compiled(), box_mm=float(self.box_mm), render=self.render)
        a, t = unpack(info.estimate)
        best = int(jnp.argmax(fstate.log_weights))
        # the residuals are the heaviest particle's (the weighted mean is not rendered)
        est = frame_estimate(self.model_key, a, t, state.shape, info.F[best], info.D[best])
        est = est._replace(joints_cov_mm2=np.asarray(info.joints_cov_mm2, np.float64))
        new = ParticleFilterState(fstate, jnp.asarray(est.angles, jnp.float32), jnp.asarray(est.translation, jnp.float32),
                                  state.shape, state.camera, labels, state.calibration)
        return new, est
