"""Automatic model calibration and pose initialisation from the first frame (thesis 3.3).

A pipeline of steps on the first observation (subject facing the camera, nothing
occluded), each its own module with its own config:

1. :mod:`.depth` (``CalibrationConfig.depth``): the model's head centre on the camera
   ray through the centroid of the observed head pixels (eqs. 3.1-3.2), the depth along
   that ray of least non-overlapping ratio F (3.3), from the start pose (:mod:`.start`).
2. :mod:`.align` (``CalibrationConfig.align``): the 20 angles and the translation
   minimise F (restarted downhill simplex).
3. :mod:`.shape` (``CalibrationConfig.shape``): the segment scales minimise F, then the
   pose is aligned again with the new shape.  ``None`` (or a known ``shape``) skips it.
4. :mod:`.checks`: the report's checks (joints outside the frame, parts at the frame's
   border, the trunk at its upright bound, a high F) and their warnings.

The default shape search is the thesis's simplex (:class:`SimplexShapeSearch`), chosen
from the measurements (``experiments/README.md``, Calibration; 6 subjects x 5 distances, 160x120, the
avatar's frames of subjects of the size prior's overall size): the default first frame
has the arms hanging, as the gestures start, and from hanging arms the population search
was worse than the simplex (segment lengths 10.7 % off against 6.9 %, elbows and wrists
relative to the shoulders 79.3 mm against 54.7 mm).  :class:`PopulationShapeSearch` is
the option for a subject in the cactus pose (``start_pose="cactus"``,
``shape=PopulationShapeSearch(planar_arms_weight=1.0)``): there it was better than the
cactus simplex (lengths 6.0 % against 6.8 %, elbows and wrists 28.0 against 37.7 mm, the
depth within 5 % in 25 of 30 against 19; its run with ``trunk_below_vl5_mm=550``), and
on the model's own label maps (no model mismatch) all 30 calibrations met the issue's
three targets (lengths within 5 %, elbows and wrists within 30 mm, depth within 5 %).

Depth and size are ambiguous from one view (a person s times larger at s times the
distance projects the same).  The depth of step 1 is found with the *default adult
body* (all scales 1): that is the prior on adult size, and it averages over all eight
segments rather than trusting one.  The shape search then only changes proportions:
the scales are normalised so that their geometric mean length stays 1
(:func:`size_scale`), so the absolute size always comes from the prior.  A subject whose
overall size differs from the default by a factor s is placed at distance/s with every
bone scaled by 1/s; image-plane quantities and proportions are unaffected.

``trunk_below_vl5_mm`` gives every step a model whose trunk reaches further below vl5
(:func:`trunk_model`), so that a trunk showing below the model's does not stretch the
chest; the shape returned is the same 24 scales for the tracking model.

Each step's program is a module-level ``jax.jit`` whose static arguments are what it
reads (the model's key, the camera's, its own config, the render config) and whose
traced arguments are the observation and the start pose or shape: one compiled program
per distinct program per process, shared by configs that agree on it.  Options measured
worse (a gradient refinement, a size prior over the bones, head/body silhouettes,
pose and shape together by the simplex, arm proposals, several shape rounds) were
retired; their figures are in ``experiments/README.md`` (Calibration).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..body import default_shape
from ..camera import Camera
from ..mesh import BodyModel
from ..observation import Observation
from ..render.config import RenderConfig
from .align import PoseAlignConfig, align_pose, align_program
from .checks import (CalibrationError, head_centroid_px, joints_outside_frame, parts_at_frame_border, trunk_angles_deg,
                     trunk_at_bound, warn_about)
from .depth import DepthSearchConfig, search_depth
from .parameters import (N_SHAPE_PARAMS, TRUNK_ANGLES, calibration_pose_box, free_shape, normalise_shape, size_scale,
                         trunk_model)
from .shape import (PopulationShapeSearch, ShapeSearch, SimplexShapeSearch, population_shape_program, search_shape,
                    simplex_shape_program)
from .start import MIRRORED_ARM_ANGLES, START_POSES, arm_pose_angles, normalise_start_pose, start_angles

__all__ = [
    "CalibrationConfig", "CalibrationError", "calibrate",
    "DepthSearchConfig", "PoseAlignConfig", "SimplexShapeSearch", "PopulationShapeSearch", "ShapeSearch",
    "START_POSES", "MIRRORED_ARM_ANGLES", "TRUNK_ANGLES", "N_SHAPE_PARAMS",
    "arm_pose_angles", "start_angles", "calibration_pose_box", "size_scale", "free_shape", "normalise_shape",
    "trunk_model", "joints_outside_frame", "parts_at_frame_border", "trunk_at_bound",
    "search_depth", "align_pose", "search_shape", "align_program", "simplex_shape_program", "population_shape_program",
]


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    """The calibration's settings: where the pose search starts, one config per step,
    the calibration's model and the warning threshold.

    ``start_pose``: the pose the subject was asked to take in the first frame, where the
    pose alignment starts: ``"hanging"`` (the arms slightly abducted by
    ``start_abduct_deg``, the elbows flexed by ``start_elbow_deg``, as the gestures
    start), ``"cactus"`` (:data:`START_POSES`: upper arms sideways, elbows bent 90
    degrees, forearms up, everything in the image plane, so that the elbow's place along
    the arm shows) or the left arm's angles as a dict {Table 2-1 name without "l_":
    degrees} (the right arm mirrored, the rest 0; kept as sorted pairs).  On the avatar's
    frames the cactus pose cut the elbow and wrist error relative to the shoulders from
    55 to 39 mm and kept every wrist in the frame at 1 m, the lengths no better.

    ``depth``, ``align``, ``shape``: the steps' configs (:class:`DepthSearchConfig`,
    :class:`PoseAlignConfig`, :class:`SimplexShapeSearch` (the default, see the module's
    docstring for the figures), :class:`PopulationShapeSearch` or None: no shape search).

    ``trunk_below_vl5_mm``: the calibration's model has a trunk reaching this far below
    vl5 (mm; None: the tracking model's own, ``Proportions.chest_below_vl5``, 320).  The
    trunk's lower end is no joint and rarely a silhouette edge (trousers, a desk, the
    frame's bottom): where the subject's trunk shows below the model's, the shape search
    stretches the chest (vl5 to skullbase) to cover it.

    ``warn_residual``: warn above this final F (the first frame is probably not
    fronto-parallel, or an arm crosses the body)."""

    start_pose: str | tuple[tuple[str, float], ...] = "hanging"
    start_abduct_deg: float = 15.0
    start_elbow_deg: float = -10.0
    depth: DepthSearchConfig = DepthSearchConfig()
    align: PoseAlignConfig = PoseAlignConfig()
    shape: SimplexShapeSearch | PopulationShapeSearch | None = SimplexShapeSearch()
    trunk_below_vl5_mm: float | None = None
    warn_residual: float = 0.35

    def __post_init__(self):
        for name, kind in (("depth", DepthSearchConfig), ("align", PoseAlignConfig)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"CalibrationConfig.{name} must be a {kind.__name__}, got {getattr(self, name)!r}")
        if self.shape is not None and not isinstance(self.shape, (SimplexShapeSearch, PopulationShapeSearch)):
            raise ValueError(f"CalibrationConfig.shape must be a SimplexShapeSearch, a PopulationShapeSearch or None, "
                             f"got {self.shape!r}")
        v = self.trunk_below_vl5_mm
        if v is not None:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v <= 2000.0:
                raise ValueError(f"CalibrationConfig.trunk_below_vl5_mm must be None or a length in (0, 2000] mm, "
                                 f"got {v!r}")
            object.__setattr__(self, "trunk_below_vl5_mm", float(v))
        w = self.warn_residual
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w < float("inf"):
            raise ValueError(f"CalibrationConfig.warn_residual must be a number >= 0, got {w!r}")
        for name in ("start_abduct_deg", "start_elbow_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"CalibrationConfig.{name} must be a number of degrees, got {v!r}")
        object.__setattr__(self, "start_pose", normalise_start_pose(self.start_pose))
        # names and Table 2-1 limits checked now, not at the first frame
        start_angles(self.start_pose, self.start_abduct_deg, self.start_elbow_deg)


def calibrate(
    observation: Observation,
    *,
    camera: Camera,
    model: BodyModel,
    shape=None,
    config: CalibrationConfig = CalibrationConfig(),
    render_config: RenderConfig | None = None,
):
    """Fit translation, pose and (unless ``shape`` is given or ``config.shape`` is None)
    shape to the first frame.

    Returns ``(shape (8, 3), (angles (20,), translation (3,)), report dict)``; the report
    has ``head_centroid_px``, ``coarse_depth_mm`` and ``residual_after_translation``
    (step 1), ``residual_after_pose`` (step 2), ``depth_mm``, ``residual_final``,
    ``shape``, ``joints_outside_frame``, ``parts_at_frame_border`` and
    ``trunk_angles_deg``.  Raises :class:`CalibrationError` for a frame with nobody or
    no head in it."""
    from ..costs import prepare_observation

    rc = render_config or RenderConfig()
    labels = np.asarray(observation.labels)
    uv_head = head_centroid_px(labels)
    prepared = prepare_observation(observation)
    model = trunk_model(model, config.trunk_below_vl5_mm)
    searched = shape is None and config.shape is not None
    shp = default_shape() if shape is None else jnp.asarray(shape, jnp.float32)
    a0 = jnp.asarray(start_angles(config.start_pose, config.start_abduct_deg, config.start_elbow_deg), jnp.float32)

    depth = search_depth(prepared, uv_head, a0, shp, model=model, camera=camera, config=config.depth, render_config=rc)
    (a1, t1), F1 = align_pose(a0, depth.translation, shp, prepared, model=model, camera=camera, config=config.align,
                              render_config=rc)
    F1 = F2 = float(F1)
    if searched:
        lw, a1, t1 = search_shape(config.shape, a1, t1, prepared, model=model, camera=camera,
                                  upright_trunk_deg=config.align.upright_trunk_deg, render_config=rc)
        shp = normalise_shape(lw)
        (a1, t1), F2 = align_pose(a1, t1, shp, prepared, model=model, camera=camera, config=config.align,
                                  render_config=rc)
        F2 = float(F2)

    report = dict(head_centroid_px=uv_head.tolist(), depth_mm=float(t1[2]), coarse_depth_mm=depth.coarse_depth_mm,
                  residual_after_translation=depth.residual, residual_after_pose=F1, residual_final=F2,
                  shape=np.asarray(shp).tolist(), joints_outside_frame=joints_outside_frame(a1, t1, shp, camera),
                  parts_at_frame_border=parts_at_frame_border(labels), trunk_angles_deg=trunk_angles_deg(a1))
    warn_about(report, shape_searched=searched, upright_trunk_deg=config.align.upright_trunk_deg,
               warn_residual=config.warn_residual)
    return np.asarray(shp), (np.asarray(a1), np.asarray(t1)), report
