"""Step 2 of the calibration: the pose alignment (thesis 3.3).

The 20 angles and the translation minimise F by a bounded downhill simplex, restarted
around its best vertex with each of ``restart_factors`` times the registration's base
steps (a restarted simplex escapes the stagnation of Nelder-Mead in 16-23 dimensions).
The box is Table 2-1 and the translation within 150 mm of the start's, the trunk's
three vl5 angles optionally within +- ``upright_trunk_deg``.  It runs after the depth
search and again after the shape search, with the new shape.

:func:`align_program` is compiled once per (model, camera, :class:`PoseAlignConfig`,
render config): the start pose, the shape and the observation are its arguments.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ..camera import Camera
from ..costs import PreparedObservation, evaluate_prepared
from ..mesh import BodyModel, model_of
from ..optim.simplex import BoundedNelderMead, initial_simplex, minimise
from ..register import pack, unpack
from ..render.config import RenderConfig
from .parameters import REGISTRATION, calibration_pose_box


def validate_restart_factors(owner: str, factors) -> tuple[float, ...]:
    """``factors`` as a tuple of floats, at least one, all > 0 (ValueError naming ``owner``)."""
    try:
        out = tuple(float(f) for f in factors)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.restart_factors must be a sequence of numbers, got {factors!r}") from None
    if not out or not all(0.0 < f < float("inf") for f in out):
        raise ValueError(f"{owner}.restart_factors needs at least one factor, all > 0, got {factors!r}")
    return out


def validate_iters(owner: str, iters) -> int:
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
        raise ValueError(f"{owner}.iters must be an integer >= 1, got {iters!r}")
    return iters


@dataclasses.dataclass(frozen=True)
class PoseAlignConfig:
    """``iters`` simplex iterations per restart, one restart per factor of
    ``restart_factors``; ``upright_trunk_deg``: the first frame is fronto-parallel
    (thesis 3.3), so the trunk's three vl5 angles (torsion, roll, tilt) are searched
    within +- this many degrees of 0 (None: their Table 2-1 ranges).  Free, the
    searches leaned one avatar subject's trunk 30 and 22 degrees forwards (at 1 and 1.5
    m) to take up the model's mismatch with its neck and shoulders, which swung the
    hidden vl5 (the root, whose depth is the model's translation) 19 and 11 % of the
    distance backwards while the shoulders stayed within 1.3 %; bounded to 10 degrees,
    24 of 30 depths were within 5 % (20 free), the lengths a little worse (experiments/README.md,
    Calibration).  A trunk angle within 0.5 degrees of the bound warns.  For a camera
    pitched against the subject, widen it or pass None.  The population shape search
    searches the pose within the same box."""

    iters: int = 200
    restart_factors: tuple[float, ...] = (2.0, 1.0, 0.5)
    upright_trunk_deg: float | None = None

    def __post_init__(self):
        validate_iters("PoseAlignConfig", self.iters)
        object.__setattr__(self, "restart_factors", validate_restart_factors("PoseAlignConfig", self.restart_factors))
        u = self.upright_trunk_deg
        if u is not None:
            if isinstance(u, bool) or not isinstance(u, (int, float)) or not 0.0 < u <= 180.0:
                raise ValueError(f"PoseAlignConfig.upright_trunk_deg must be None or an angle in (0, 180] degrees, "
                                 f"got {u!r}")
            object.__setattr__(self, "upright_trunk_deg", float(u))


def restarted_simplex(fn, x0, base_step, lower, upper, iters: int, factors, args):
    """Bounded Nelder-Mead from ``x0`` restarted around its best vertex with each of the
    step ``factors`` (a lax.scan: ``fn`` is traced once).  Returns (x, F at x)."""
    def one(x, factor):
        verts = initial_simplex(x[None], factor * base_step, lower, upper)
        sol = minimise(fn, verts, lower, upper, args, max_iters=iters, solver=BoundedNelderMead(rtol=1e-6))
        return sol.x[0], sol.value[0]

    x, values = jax.lax.scan(one, x0, jnp.asarray(factors, jnp.float32))
    return x, values[-1]


@functools.partial(jax.jit, static_argnames=("model_key", "camera_key", "config", "render_config"))
def align_program(angles, translation, shape, prepared: PreparedObservation, *, model_key, camera_key,
                  config: PoseAlignConfig, render_config: RenderConfig):
    """((angles (20,), translation (3,)), F) of least F from ``angles``, ``translation``
    at ``shape`` (8, 3), within the box around ``translation``."""
    model, camera = model_of(model_key), Camera(*camera_key)
    lower, upper = calibration_pose_box(translation, REGISTRATION, config.upright_trunk_deg)
    q0 = jnp.clip(pack(angles, translation), lower, upper)

    def fn(points, o):
        a, t = unpack(points)
        return evaluate_prepared(a, t, o, model=model, camera=camera, shape=shape, config=render_config)[0]

    q, value = restarted_simplex(fn, q0, jnp.asarray(REGISTRATION.base_step, jnp.float32), lower, upper, config.iters,
                                 config.restart_factors, prepared)
    return unpack(q), value


def align_pose(angles, translation, shape, prepared: PreparedObservation, *, model: BodyModel, camera: Camera,
               config: PoseAlignConfig = PoseAlignConfig(), render_config: RenderConfig = RenderConfig()):
    """:func:`align_program` for a model and a camera."""
    return align_program(angles, translation, shape, prepared, model_key=model.key, camera_key=camera.cache_key(),
                         config=config, render_config=render_config)
