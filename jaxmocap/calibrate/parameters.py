"""What the calibration's searches move, shared by its steps: the 10 searched shape
scales and the size prior, the pose box, the head centre and the calibration's model.

The depth ("height") extent of each segment cannot be seen in a fronto-parallel frame,
so it follows the width scale, and the left and right arm share their scales (people
are symmetric to a few per cent, and tying them halves the noise): 10 of the 24 shape
parameters are searched (length and width of chest, head, upper arm, forearm, hand).

The size prior: the scales the calibration returns have a geometric-mean length scale
of 1 over all eight segments (:func:`size_scale`), so the absolute size is the default
adult's (depth and size are ambiguous from one view).  A prior over the bones only
(chest, upper arms, forearms) was measured worse and retired (experiments/README.md, Calibration).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..body import ANGLE_INDEX, forward_kinematics, shape_to_xyz_scale
from ..mesh import BodyModel, body_model
from ..register import RegistrationConfig, search_box

#: which of the five searched (length, width) pairs each of the eight segments takes:
#: chest, head, upper arm, forearm, hand (the right arm shares the left's)
SHAPE_GROUP = np.array([0, 1, 2, 3, 4, 2, 3, 4])
N_SHAPE_PARAMS = 2 * 5
#: the trunk's angles (Table 2-1) that PoseAlignConfig.upright_trunk_deg bounds
TRUNK_ANGLES = ("vl5_torsion", "vl5_roll", "vl5_tilt")
TRUNK_INDEX = np.array([ANGLE_INDEX[n] for n in TRUNK_ANGLES])
#: the pose searches' box and simplex steps: Table 2-1, the translation within 150 mm of
#: the depth search's, the registration's base steps
REGISTRATION = RegistrationConfig(translation_box_mm=150.0)


def size_scale(shape):
    """The overall size of an (8, 3) shape over the default's: the geometric mean of
    the eight length scales (column 0); 1 for every shape the calibration returns (the
    size comes from the prior)."""
    xp = np if isinstance(shape, np.ndarray) else jnp  # NumPy in float64, traced arrays in JAX
    return xp.exp(xp.mean(xp.log(shape[:, 0])))


def free_shape(lw: jnp.ndarray) -> jnp.ndarray:
    """(10,) searched (length, width) scales -> (8, 3) shape, not normalised."""
    lw = jnp.asarray(lw).reshape(5, 2)[SHAPE_GROUP]
    return jnp.stack([lw[:, 0], lw[:, 1], lw[:, 1]], axis=-1)


def normalise_shape(lw: jnp.ndarray) -> jnp.ndarray:
    """(10,) searched (length, width) scales -> (8, 3) shape of size_scale 1 (the
    lengths divided by the overall size, the widths kept)."""
    shape = free_shape(lw)
    return shape.at[:, 0].divide(size_scale(shape))


def head_centre_cam(model: BodyModel, angles, translation, shape):
    """(3,) camera-frame centre (mm) of the head's vertices at a pose."""
    kin = forward_kinematics(angles, translation, shape, model.proportions)
    v0, v1 = model.segment_vertex_slices[1]
    local = model.vertices_local_mm[v0:v1].mean(0) * shape_to_xyz_scale(shape)[1]
    return kin.R_cam_segment[1] @ local + kin.t_cam_segment_mm[1]


def calibration_pose_box(translation, reg: RegistrationConfig, upright_trunk_deg: float | None):
    """Bounds (lower, upper) of [20 angles, 3 translation] around ``translation``: the
    registration's box (Table 2-1), with the trunk's angles (TRUNK_ANGLES) within
    +- ``upright_trunk_deg`` of 0 (None: their Table 2-1 ranges)."""
    lower, upper = search_box(translation, reg)
    if upright_trunk_deg is not None:
        trunk, u = TRUNK_INDEX, float(np.radians(upright_trunk_deg))
        lower = lower.at[trunk].set(jnp.maximum(lower[trunk], -u))
        upper = upper.at[trunk].set(jnp.minimum(upper[trunk], u))
    return lower, upper


def trunk_model(model: BodyModel, below_vl5_mm: float | None) -> BodyModel:
    """``model`` with its trunk reaching ``below_vl5_mm`` below vl5 (the joints and
    every other surface unchanged): ``body_model`` of the changed proportions, built once
    per process; ``model`` itself for None or its own length."""
    if below_vl5_mm is None or float(below_vl5_mm) == float(model.proportions.chest_below_vl5):
        return model
    return body_model(dataclasses.replace(model.proportions, chest_below_vl5=float(below_vl5_mm)), model.config)
