"""Step 1 of the calibration: the model's translation (thesis 3.3, eqs. 3.1-3.2).

The model's head centre is put on the camera ray through the centroid of the observed
head pixels, and the depth along that ray is the one of least non-overlapping ratio F
over ``[depth_min_mm, depth_max_mm]`` (``depth_steps`` depths), then over 21 depths
within one step of the best.  It runs with the start pose and the default adult's
shape (all scales 1): that is the prior on adult size, averaged over all eight segments.

Its program is :func:`jaxmocap.costs.evaluate_poses` (compiled per model, camera,
render config and batch size): the fine search is padded to the coarse one's batch so
that both run one program.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..body import N_ANGLES
from ..camera import Camera
from ..costs import PreparedObservation, evaluate_poses
from ..mesh import BodyModel
from ..render.config import RenderConfig
from .parameters import head_centre_cam

#: depths of the fine search, within one coarse step either side of the best
FINE_STEPS = 21


@dataclasses.dataclass(frozen=True)
class DepthSearchConfig:
    """The coarse depth grid of step 1: ``depth_steps`` depths (mm, of the head centre)
    from ``depth_min_mm`` to ``depth_max_mm``."""

    depth_min_mm: float = 800.0
    depth_max_mm: float = 3000.0
    depth_steps: int = 45

    def __post_init__(self):
        for name in ("depth_min_mm", "depth_max_mm"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v < float("inf"):
                raise ValueError(f"DepthSearchConfig.{name} must be a positive distance in mm, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not self.depth_min_mm < self.depth_max_mm:
            raise ValueError(f"DepthSearchConfig needs depth_min_mm < depth_max_mm, got {self.depth_min_mm!r} "
                             f"and {self.depth_max_mm!r}")
        if isinstance(self.depth_steps, bool) or not isinstance(self.depth_steps, int) or self.depth_steps < 2:
            raise ValueError(f"DepthSearchConfig.depth_steps must be an integer >= 2, got {self.depth_steps!r}")


class DepthResult(NamedTuple):
    translation: jnp.ndarray  # (3,) float32, mm: the root's, at the best fine depth
    residual: float  # F there
    coarse_depth_mm: float  # the root's depth there, before the pose alignment


def search_depth(prepared: PreparedObservation, uv_head, angles, shape, *, model: BodyModel, camera: Camera,
                 config: DepthSearchConfig = DepthSearchConfig(),
                 render_config: RenderConfig = RenderConfig()) -> DepthResult:
    """The translation of least F with the head centre on the ray through ``uv_head``
    (pixels), the pose ``angles`` (20,) and ``shape`` (8, 3) held."""
    ray = camera.backproject(np.asarray(uv_head, np.float64), 1.0)  # the point at depth 1 mm on the ray
    offset = np.asarray(head_centre_cam(model, angles, jnp.zeros(3), shape))  # head centre relative to the root

    def F_at(head_z):
        """F at each head-centre depth, padded to the coarse batch (one program)."""
        trans = ray[None, :] * head_z[:, None] - offset[None, :]
        n_pad = max(config.depth_steps - len(head_z), 0)
        padded = np.concatenate([trans, np.repeat(trans[-1:], n_pad, axis=0)])
        F, _ = evaluate_poses(jnp.broadcast_to(angles, (len(padded), N_ANGLES)), jnp.asarray(padded, jnp.float32),
                              prepared, model=model, camera=camera, shape=shape, config=render_config)
        return trans, np.asarray(F)[: len(head_z)]

    depths = np.linspace(config.depth_min_mm, config.depth_max_mm, config.depth_steps)
    _, F = F_at(depths)
    k = int(np.argmin(F))
    step = depths[1] - depths[0]
    trans_f, Ff = F_at(np.linspace(depths[k] - step, depths[k] + step, FINE_STEPS))
    kf = int(np.argmin(Ff))
    return DepthResult(jnp.asarray(trans_f[kf], jnp.float32), float(Ff[kf]), float(trans_f[kf][2]))
