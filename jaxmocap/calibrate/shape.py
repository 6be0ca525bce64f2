"""Step 3 of the calibration: the shape search, then the pose is aligned again.

Two searches, each a config type (``CalibrationConfig.shape``; ``None``: no search,
the default shape):

* :class:`SimplexShapeSearch` (the thesis, the default): the 10 shape scales
  (:mod:`.parameters`) by a restarted downhill simplex at the aligned pose, minimising
  F over the three classes.  The arms' angles were aligned to the default shoulders and
  lengths, so holding them holds the shape near the default.
* :class:`PopulationShapeSearch` (not in the thesis): the 10 shape scales and the 23
  pose parameters together by the cross-entropy method (:mod:`jaxmocap.optim.population`),
  thousands of candidates per second through the batched renderer: F is piecewise
  constant, and a 33-vertex simplex stalls on its plateaus.  The scales are searched
  free at the first depth and the result is scaled about the camera's centre to the size
  prior (exact for a pinhole camera), and the translation is searched as the head
  centre's place, so that neither the depth nor the hidden root has to move together
  with every scale.

Each search's program is compiled once per (model, camera, its config, render config,
and for the population search the alignment's trunk bound, whose box it searches the
pose in).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from ..body import JOINT_INDEX, joints_cam_mm
from ..camera import Camera
from ..costs import PreparedObservation, evaluate_prepared
from ..mesh import BodyModel, model_of
from ..optim.population import CrossEntropyConfig, cross_entropy_minimise
from ..register import pack, unpack
from ..render.config import RenderConfig
from .align import restarted_simplex, validate_iters, validate_restart_factors
from .parameters import (N_SHAPE_PARAMS, REGISTRATION, calibration_pose_box, free_shape, head_centre_cam,
                         normalise_shape, size_scale)

#: the simplex's initial step of each shape scale
SIMPLEX_SHAPE_STEP = 0.06
#: the population search's starting standard deviation of the shape scales (the subjects'
#: proportions differ from the default by up to +-15 %)
POPULATION_SHAPE_STD = 0.08
#: the population search's box of the scales before the size prior is applied: the
#: proportions' +-15 % times the first depth's error (found with the default shape)
POPULATION_SCALE_BOX = (0.6, 1.6)
#: (parent, child) joint indices of the upper arms and forearms
_ARM_BONES = np.array([(JOINT_INDEX[f"{s}_{a}"], JOINT_INDEX[f"{s}_{b}"]) for s in "lr"
                       for a, b in (("shoulder", "elbow"), ("elbow", "wrist"))])


@dataclasses.dataclass(frozen=True)
class SimplexShapeSearch:
    """The thesis's shape search: the 10 scales, each in [``shape_min``, ``shape_max``],
    by downhill simplex at the aligned pose, ``iters`` iterations per restart, one
    restart per factor of ``restart_factors`` (times a step of 0.06)."""

    kind: Literal["simplex"] = "simplex"
    iters: int = 200
    restart_factors: tuple[float, ...] = (2.0, 1.0, 0.5)
    shape_min: float = 0.75
    shape_max: float = 1.30

    def __post_init__(self):
        if self.kind != "simplex":
            raise ValueError(f"SimplexShapeSearch.kind must be 'simplex', got {self.kind!r}")
        validate_iters("SimplexShapeSearch", self.iters)
        object.__setattr__(self, "restart_factors",
                           validate_restart_factors("SimplexShapeSearch", self.restart_factors))
        lo, hi = self.shape_min, self.shape_max
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (lo, hi))
        if not numbers or not 0.0 < lo < 1.0 < hi:
            raise ValueError(f"SimplexShapeSearch needs 0 < shape_min < 1 < shape_max, got {lo!r} and {hi!r}")


@dataclasses.dataclass(frozen=True)
class PopulationShapeSearch:
    """The cross-entropy search over the 10 scales and the pose together
    (``population``: its generations, population and restarts).  ``planar_arms_weight``
    adds a fronto-parallel prior on the arms to its cost: the mean squared depth
    (camera z) component of the unit upper-arm and forearm directions (0: off), for
    first frames whose arms lie in the image plane (the cactus pose), where the
    silhouette barely changes with a limb's small tilt in depth."""

    kind: Literal["population"] = "population"
    population: CrossEntropyConfig = CrossEntropyConfig()
    planar_arms_weight: float = 0.0

    def __post_init__(self):
        if self.kind != "population":
            raise ValueError(f"PopulationShapeSearch.kind must be 'population', got {self.kind!r}")
        if not isinstance(self.population, CrossEntropyConfig):
            raise ValueError(f"PopulationShapeSearch.population must be a CrossEntropyConfig, got {self.population!r}")
        w = self.planar_arms_weight
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w < float("inf"):
            raise ValueError(f"PopulationShapeSearch.planar_arms_weight must be a number >= 0, got {w!r}")


ShapeSearch = SimplexShapeSearch | PopulationShapeSearch


@functools.partial(jax.jit, static_argnames=("model_key", "camera_key", "config", "render_config"))
def simplex_shape_program(angles, translation, prepared: PreparedObservation, *, model_key, camera_key,
                          config: SimplexShapeSearch, render_config: RenderConfig):
    """(10,) searched scales of least F at the pose (``angles``, ``translation``), from 1."""
    model, camera = model_of(model_key), Camera(*camera_key)
    lower = jnp.full(N_SHAPE_PARAMS, config.shape_min, jnp.float32)
    upper = jnp.full(N_SHAPE_PARAMS, config.shape_max, jnp.float32)
    step = jnp.full(N_SHAPE_PARAMS, SIMPLEX_SHAPE_STEP, jnp.float32)

    def cost(points, o):
        def one(lw):
            return evaluate_prepared(angles[None], translation[None], o, model=model, camera=camera,
                                     shape=normalise_shape(lw), config=render_config)[0][0]
        return jax.vmap(one)(points)

    lw, _ = restarted_simplex(cost, jnp.ones(N_SHAPE_PARAMS, jnp.float32), step, lower, upper, config.iters,
                              config.restart_factors, prepared)
    return lw


def _arms_out_of_plane(angles, translation, shape, proportions):
    """The fronto-parallel prior on the arms: the mean squared depth (camera z) component
    of the unit upper-arm and forearm directions (0 with every bone in the image plane)."""
    j = joints_cam_mm(angles, translation, shape, proportions)
    bones = j[_ARM_BONES[:, 1]] - j[_ARM_BONES[:, 0]]
    return jnp.mean((bones[:, 2] / jnp.linalg.norm(bones, axis=-1)) ** 2)


@functools.partial(jax.jit, static_argnames=("model_key", "camera_key", "config", "upright_trunk_deg",
                                             "render_config"))
def population_shape_program(angles, translation, prepared: PreparedObservation, *, model_key, camera_key,
                             config: PopulationShapeSearch, upright_trunk_deg: float | None,
                             render_config: RenderConfig):
    """(lw (10,), angles (20,), translation (3,)): the scales and the pose together by
    the cross-entropy method, from the default shape and the aligned pose.

    The scales are searched without the size prior (lengths and widths free, in
    ``POPULATION_SCALE_BOX``) at the translation's depth, and the result is then brought
    to the prior's size by scaling the whole scene about the camera's centre: shape / s
    and translation / s project exactly as shape and translation do (a pinhole camera),
    so F is unchanged.  Searched with the size held, a depth found with the default shape
    (step 1, 11 % off for a subject of other proportions) could only be left by moving
    the depth and every scale together, which the search did not do (F 0.065 where the
    truth has 0).

    The translation is searched as the head centre's place (the root follows from the
    pose and shape): the head is seen, the root (vl5) is not, and with the root as the
    parameter a longer chest had to move with it to keep the head in place, a correlated
    valley that a diagonal Gaussian does not follow (a subject's chest 11 % too long, F
    0.10 where the truth has 0)."""
    model, camera = model_of(model_key), Camera(*camera_key)

    def root_from_head(head, a, shape_):
        return head - head_centre_cam(model, a, jnp.zeros(3), shape_)

    head0 = head_centre_cam(model, angles, translation, jnp.ones((8, 3), jnp.float32))
    p_lo, p_hi = calibration_pose_box(head0, REGISTRATION, upright_trunk_deg)
    lower = jnp.concatenate([jnp.full(N_SHAPE_PARAMS, POPULATION_SCALE_BOX[0], jnp.float32), p_lo])
    upper = jnp.concatenate([jnp.full(N_SHAPE_PARAMS, POPULATION_SCALE_BOX[1], jnp.float32), p_hi])
    x0 = jnp.clip(jnp.concatenate([jnp.ones(N_SHAPE_PARAMS, jnp.float32), pack(angles, head0)]), lower, upper)
    std0 = jnp.concatenate([jnp.full(N_SHAPE_PARAMS, POPULATION_SHAPE_STD, jnp.float32),
                            jnp.asarray(REGISTRATION.base_step, jnp.float32)])

    def decode(x):
        lw = x[:N_SHAPE_PARAMS]
        a, head = unpack(x[N_SHAPE_PARAMS:])
        shape_ = free_shape(lw)
        return lw, shape_, a, root_from_head(head, a, shape_)

    def cost(points, o):
        _, shapes, a, t = jax.vmap(decode)(points)
        F = evaluate_prepared(a, t, o, model=model, camera=camera, shape=shapes, config=render_config)[0]
        if not config.planar_arms_weight:
            return F
        return F + config.planar_arms_weight * jax.vmap(
            lambda *x: _arms_out_of_plane(*x, model.proportions))(a, t, shapes)

    sol = cross_entropy_minimise(cost, x0, std0, lower, upper, prepared, config=config.population)
    lw, shape_, a, t = decode(sol.x)
    s = size_scale(shape_)
    return lw / s, a, t / s


def search_shape(config: ShapeSearch, angles, translation, prepared: PreparedObservation, *, model: BodyModel,
                 camera: Camera, upright_trunk_deg: float | None, render_config: RenderConfig = RenderConfig()):
    """(lw (10,), angles (20,), translation (3,)) of the search ``config`` from the
    aligned pose (the simplex keeps the pose)."""
    keys = dict(model_key=model.key, camera_key=camera.cache_key(), config=config, render_config=render_config)
    if isinstance(config, SimplexShapeSearch):
        return simplex_shape_program(angles, translation, prepared, **keys), angles, translation
    if isinstance(config, PopulationShapeSearch):
        return population_shape_program(angles, translation, prepared, upright_trunk_deg=upright_trunk_deg, **keys)
    raise TypeError(f"not a shape search: {config!r}")
