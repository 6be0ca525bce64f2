"""Trackers: ``init(observation, *, camera, ...) -> state``, ``step(state, observation)
-> (state, FrameEstimate)`` (:mod:`jaxmocap.trackers.base`).  Two final trackers: the
single-hypothesis registration and the particle filter."""

from __future__ import annotations

from .base import AbstractTracker, FrameEstimate, start_pose
from .particle import ParticleFilterState, ParticleFilterTracker
from .registration import RegistrationState, RegistrationTracker

__all__ = ["AbstractTracker", "FrameEstimate", "start_pose", "RegistrationTracker", "RegistrationState",
           "ParticleFilterTracker", "ParticleFilterState", "make_tracker"]


def make_tracker(config, model=None) -> AbstractTracker:
    """The tracker of a :class:`jaxmocap.TrackerConfig` (its time budget resolved into
    iteration counts) for ``model`` (default: the default body model)."""
    from ..mesh import default_model

    model = default_model() if model is None else model
    reg = config.resolved_registration()
    common = dict(model_key=model.key, calibration=config.calibration, render=config.render,
                  calibrate=config.calibrate)
    if config.particle_filter is None:
        return RegistrationTracker(registration=reg, **common)
    box = reg.translation_box_mm if reg.optimise_translation else 0.0
    return ParticleFilterTracker(filter=config.particle_filter, box_mm=float(box), **common)
