"""Automatic model calibration and pose initialisation from the first frame (thesis 3.3).

Three steps on the first observation (subject facing the camera, nothing occluded):

1. Model translation: the model's head centre is put on the camera ray through the
   centroid of the observed head pixels (eqs. 3.1-3.2), and the depth along that ray is
   the one of least non-overlapping ratio F over [depth_min_mm, depth_max_mm] (3.3).
2. Pose alignment: the 20 angles and the translation minimise F (downhill simplex).
3. Shape adjustment: the segment scales minimise F (downhill simplex), then the pose
   is aligned again with the new shape.
   With ``CalibrationConfig(shape_search="population")`` the shape step is instead a
   cross-entropy search over the 10 shape scales and the pose together, thousands of
   candidates per second through the batched renderer (``optim.population``; not in the
   thesis): the scales are searched free at the first depth and the result is scaled
   about the camera's centre to the size prior (exact for a pinhole camera), and the
   translation is searched as the head centre's place, so that neither the depth nor
   the hidden root has to move together with every scale.  It is the option measured
   best for a subject in the cactus pose (README, Calibration).
4. Optionally (``CalibrationConfig.gradient``) pose and shape are refined together by
   BFGS through the soft rasterizer (not in the thesis).  Where the model can take the
   subject's shape (the model's own label maps at the subject's proportions) the
   simplex steps alone leave the proportions 5.3 % off and the refinement 2.8 %; on the
   avatar's frames, whose surfaces differ from the model's, it drives the lengths
   further off (10.6 % against 6.2 %), so it is off by default.

Depth and size are ambiguous from one view (a person s times larger at s times the
distance projects the same).  The depth of step 1 is found with the *default adult
body* (all scales 1): that is the prior on adult size, and it averages over all eight
segments rather than trusting one (the head alone varies about as much).  Shape
adjustment then only changes proportions: the scales are normalised so that their
geometric mean length stays 1, so the absolute size always comes from the prior.  The
residual cost is that a subject whose overall size differs from the default by a
factor s is placed at distance/s (a depth error of (1 - 1/s) of the distance) with every
bone scaled by 1/s; image-plane quantities and proportions are unaffected.

The depth ("height") extent of each segment cannot be seen in a fronto-parallel frame,
so it follows the width scale, and the left and right arm share their scales (people are
symmetric to a few per cent, and tying them halves the noise): 10 of the 24 shape
parameters are searched (length and width of chest, head, upper arm, forearm, hand).

Where pose alignment starts is ``CalibrationConfig.start_pose``: the gestures' first pose
(arms hanging, the default) or a calibration pose the subject is asked to take,
``"cactus"`` (upper arms sideways, elbows bent 90 degrees, forearms up), whose elbows
show in the silhouette (a hanging arm does not show where along it the elbow lies).  On
the avatar's frames it cut the elbow and wrist error relative to the shoulders from 55 to
39 mm and kept every wrist in the frame at 1 m, with the lengths no better (7.7 %) and the
depth worse (README, Calibration).  The gradient refinement fits the image plane and lets
the arms drift in depth (a small tilt barely changes the silhouette);
``planar_arms_weight`` adds the fronto-parallel assumption to its cost for such first
frames (with the model's own label maps: elbows and wrists 20 mm off instead of 35).
``trunk_below_vl5_mm`` gives the calibration's searches a model with a longer trunk, so
that a trunk showing below the model's does not stretch the chest.  On the avatar's
frames of subjects scaled to the prior's overall size, the cactus pose with the
refinement, the planar prior and a 550 mm trunk gave lengths 4.4 % off on average,
elbows and wrists 25 mm (README, Calibration: single segments and some depths stay
outside the issue's tolerances).  ``upright_trunk_deg`` bounds the trunk's angles (the
first frame is upright and faces the camera): free, the searches leaned it up to 30
degrees to take up the model's mismatch, which moved the hidden root (the depth) up to
19 % while the shoulders stayed within 1.3 %; bounded to 10 degrees, 24 of 30 depths
were within 5 % (20 free), with the lengths a little worse (4.8 % against 4.4 %).

Shape adjustment compares the three classes, as pose alignment does
(``shape_classes="labels"``).  ``"silhouette"`` merges arms and clothes, so that the
sleeve border (which differs between garments; the model's is fixed) cannot pull the
elbow (a shape search at the true pose put the upper arms -5 to +32 % off with three
classes, -7 % with silhouettes), but over the whole calibration it was no better
(``experiments/calibration.py``: 6.6 % mean length error against 6.2 %), so it is an
option.  What F cannot tell: where the elbow
lies along a nearly straight arm, where the wrist lies between forearm and hand (one
skin blob), the trunk's length to the hidden vl5, any segment whose far end is
outside the frame (reported in ``joints_outside_frame``, with a warning), and how long
a hand is that the frame's edge cuts off, and with it the forearm
(``parts_at_frame_border``, with a warning).
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .body import (ANGLE_INDEX, ARMS, CLOTHES, HEAD, JOINT_INDEX, N_ANGLES, default_shape,
                   forward_kinematics, joints_cam_mm, shape_to_xyz_scale, validate_angles)
from .camera import Camera
from .mesh import BodyModel
from .observation import Observation
from .optim.population import CrossEntropyConfig, cross_entropy_minimise
from .optim.simplex import BoundedNelderMead, initial_simplex, minimise
from .register import GradientConfig, RegistrationConfig, arm_proposals, minimise_in_box, pack, search_box, unpack


class CalibrationError(ValueError):
    """The first frame cannot be calibrated (nobody in it, no head found)."""


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    depth_min_mm: float = 800.0
    depth_max_mm: float = 3000.0
    depth_steps: int = 45
    pose_iters: int = 200  # per restart
    shape_iters: int = 200  # per restart
    #: the simplex is restarted around its best vertex with these step factors (a
    #: restarted simplex escapes the stagnation of Nelder-Mead in 16-23 dimensions)
    restart_factors: tuple[float, ...] = (2.0, 1.0, 0.5)
    shape_min: float = 0.75
    shape_max: float = 1.30
    adjust_shape: bool = True
    #: shape search then pose alignment, this many times
    shape_rounds: int = 1
    #: search the pose together with the shape (33 parameters) in the shape step
    joint_pose: bool = False
    #: what the shape step compares: "silhouette" (head / rest of the body) or
    #: "labels" (head / arms / clothes, as pose alignment)
    shape_classes: str = "labels"
    #: poses per arm tried before the pose simplex (a low-discrepancy set over the arm's
    #: four Table 2-1 angles; 0: start from the initial arm pose only).  Off by default:
    #: on first frames with the elbows bent, 256 proposals cut the elbow and wrist error
    #: (relative to the shoulders) from 160-196 to 117-172 mm, but on the gestures' first
    #: frames (arms hanging) they chose arms bent in depth, 99-164 mm off (in a run that
    #: also had the neck and a longer trunk in the model)
    arm_proposals: int = 0
    #: the pose the subject was asked to take in the first frame, where pose alignment
    #: starts: "hanging" (arms slightly abducted by ``start_abduct_deg``, elbows flexed by
    #: ``start_elbow_deg``, as the gestures start), "cactus" (upper arms sideways, elbows
    #: bent 90 degrees, forearms up: everything in the image plane, so that the elbow's
    #: place along the arm shows; START_POSES) or the left arm's angles as a dict
    #: {Table 2-1 name without "l_": degrees} (the right arm mirrored, the rest 0)
    start_pose: str | tuple[tuple[str, float], ...] = "hanging"
    start_abduct_deg: float = 15.0
    start_elbow_deg: float = -10.0
    #: refine pose and shape together after the simplex steps by BFGS through the soft
    #: rasterizer (F + edge_weight * D_C, kept only where the hard F + edge_weight * D_C
    #: does not rise; only when the shape is searched), None: off.  Off by default: where
    #: the model can take the subject's shape (its own label maps at the subject's
    #: proportions) it brings the proportions from 5.3 to 2.8 % of the truth, but on the
    #: avatar's frames, whose surfaces differ from the model's, it pulls the lengths
    #: further off (README, Calibration)
    gradient: GradientConfig | None = None
    #: weight of a fronto-parallel prior on the arms in the gradient refinement: the mean
    #: squared depth (camera z) component of the unit upper-arm and forearm directions is
    #: added to its cost (0: off).  For first frames whose arms lie in the image plane
    #: (the cactus pose): the silhouette barely changes with a limb's small tilt in depth
    planar_arms_weight: float = 0.0
    #: the calibration's model has a trunk reaching this far below vl5 (mm; None: the
    #: tracking model's own, Proportions.chest_below_vl5, 320).  The trunk's lower end
    #: is no joint and rarely a silhouette edge (trousers, a desk, the frame's bottom):
    #: where the subject's trunk shows below the model's, the shape search stretches the
    #: chest (vl5 to skullbase) to cover it.  Only the calibration's searches use it;
    #: the shape it returns is the same 24 scales for the tracking model
    trunk_below_vl5_mm: float | None = None
    #: the first frame is fronto-parallel (thesis 3.3): the trunk's three vl5 angles
    #: (torsion, roll, tilt) are searched within +- this many degrees of 0, the trunk
    #: upright and facing the camera (None: their Table 2-1 ranges).  Free, the searches
    #: leaned one avatar subject's trunk 30 and 22 degrees forwards (at 1 and 1.5 m) to
    #: take up the model's mismatch with its neck and shoulders, which swung the hidden
    #: vl5 (the root, whose depth is the model's translation) 19 and 11 % of the distance
    #: backwards while the shoulders stayed within 1.3 %.  A trunk angle within 0.5
    #: degrees of the bound warns.  For a camera pitched against the subject, widen it or
    #: pass None
    upright_trunk_deg: float | None = None
    #: which segments' lengths set the overall size, kept at the default adult's (the
    #: depth/size ambiguity): "all" (the eight segments) or "bones" (the chest, upper
    #: arms and forearms: the skeleton's lengths, so that an error in the head's or
    #: hands' scales, whose outlines are the least like the model's, does not rescale
    #: the skeleton and the depth).  Measured on the avatar's cactus frames (README,
    #: Calibration): "bones" was worse (lengths 5.8 against 5.1 % off), so "all" stays
    size_prior: str = "all"
    #: how the shape step searches: "simplex" (the thesis: the 10 shape scales by downhill
    #: simplex at the aligned pose, or with ``joint_pose`` the pose too) or "population"
    #: (the 10 shape scales and the 23 pose parameters together by the cross-entropy
    #: method, ``population`` generations of batched evaluations: F is piecewise
    #: constant, and a 33-vertex simplex stalls on its plateaus)
    shape_search: str = "simplex"
    population: CrossEntropyConfig = CrossEntropyConfig()
    #: warn above this final F (the first frame is probably not fronto-parallel,
    #: or an arm crosses the body)
    warn_residual: float = 0.35

    def __post_init__(self):
        if self.size_prior not in SIZE_SEGMENTS:
            raise ValueError(f"CalibrationConfig.size_prior must be one of {sorted(SIZE_SEGMENTS)}, "
                             f"got {self.size_prior!r}")
        if self.shape_search not in ("simplex", "population"):
            raise ValueError(f"CalibrationConfig.shape_search must be 'simplex' or 'population', "
                             f"got {self.shape_search!r}")
        if isinstance(self.population, dict):  # from JSON
            object.__setattr__(self, "population", CrossEntropyConfig(**self.population))
        if not isinstance(self.population, CrossEntropyConfig):
            raise ValueError(f"CalibrationConfig.population must be a CrossEntropyConfig or a dict of its fields, "
                             f"got {self.population!r}")
        if self.shape_classes not in ("silhouette", "labels"):
            raise ValueError(f"CalibrationConfig.shape_classes must be 'silhouette' or 'labels', "
                             f"got {self.shape_classes!r}")
        if not (self.depth_min_mm < self.depth_max_mm and self.depth_steps >= 2):
            raise ValueError("CalibrationConfig needs depth_min_mm < depth_max_mm and depth_steps >= 2")
        if not (0.0 < self.shape_min < 1.0 < self.shape_max):
            raise ValueError("CalibrationConfig needs 0 < shape_min < 1 < shape_max")
        if self.pose_iters < 1 or self.shape_iters < 1 or self.shape_rounds < 1 or not self.restart_factors:
            raise ValueError("CalibrationConfig needs pose_iters, shape_iters and shape_rounds >= 1 and at least "
                             "one restart factor")
        if self.arm_proposals < 0:
            raise ValueError("CalibrationConfig.arm_proposals must be >= 0")
        if not self.planar_arms_weight >= 0.0:
            raise ValueError("CalibrationConfig.planar_arms_weight must be >= 0")
        for name, top, what in (("trunk_below_vl5_mm", 2000.0, "a length in (0, 2000] mm"),
                                ("upright_trunk_deg", 180.0, "an angle in (0, 180] degrees")):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v <= top:
                raise ValueError(f"CalibrationConfig.{name} must be None or {what}, got {v!r}")
            object.__setattr__(self, name, float(v))
        if isinstance(self.start_pose, str):
            if self.start_pose not in START_POSES and self.start_pose != "hanging":
                raise ValueError(f"CalibrationConfig.start_pose must be 'hanging', one of {sorted(START_POSES)} or a "
                                 f"dict of the left arm's angles in degrees, got {self.start_pose!r}")
        else:  # a dict or (name, degrees) pairs: stored as sorted pairs, hashable for the compile cache
            try:
                pairs = dict(self.start_pose).items()
            except (TypeError, ValueError):
                raise ValueError(f"CalibrationConfig.start_pose must be a name or a dict of the left arm's angles in "
                                 f"degrees, got {self.start_pose!r}") from None
            object.__setattr__(self, "start_pose", tuple(sorted((str(k), float(v)) for k, v in pairs)))
            _start_angles(self)  # names and limits checked now, not at the first frame
        if isinstance(self.gradient, dict):  # from JSON
            object.__setattr__(self, "gradient", GradientConfig(**self.gradient))
        if self.gradient is not None and not isinstance(self.gradient, GradientConfig):
            raise ValueError(f"CalibrationConfig.gradient must be a GradientConfig, a dict of its fields or None, "
                             f"got {self.gradient!r}")


#: named first-frame poses (the left arm's Table 2-1 angles, degrees; the right arm is
#: mirrored).  "cactus": upper arms horizontal to the sides (flexion -90 turns the arm to
#: the front, abduct 90 then swings it sideways), elbows bent 90 degrees, forearms up.
START_POSES: dict[str, dict[str, float]] = {
    "cactus": {"shoulder_flexion": -90.0, "shoulder_abduct": 90.0, "shoulder_twisting": 0.0, "elbow_flexion": -90.0},
}
#: the population search's starting standard deviation of the shape scales (the subjects'
#: proportions differ from the default by up to +-15 %)
POPULATION_SHAPE_STD = 0.08
#: the population search's box of the scales before the size prior is applied: the
#: proportions' +-15 % times the first depth's error (found with the default shape)
POPULATION_SCALE_BOX = (0.6, 1.6)
#: the trunk's angles (Table 2-1) that CalibrationConfig.upright_trunk_deg bounds
TRUNK_ANGLES = ("vl5_torsion", "vl5_roll", "vl5_tilt")
_TRUNK_INDEX = np.array([ANGLE_INDEX[n] for n in TRUNK_ANGLES])
#: arm angles whose sign flips between the left and the right arm (Table 2-1's mirrored ranges)
MIRRORED_ARM_ANGLES = ("shoulder_abduct", "shoulder_twisting")


def arm_pose_angles(left_arm_deg: dict[str, float], base=None) -> np.ndarray:
    """(20,) radians: ``base`` (default zeros) with the left arm's angles from
    ``left_arm_deg`` ({name without "l_": degrees}) and the right arm's mirrored.
    Raises ValueError for an unknown name or an angle outside Table 2-1."""
    a = np.zeros(N_ANGLES) if base is None else np.array(base, np.float64)
    for name, deg in dict(left_arm_deg).items():
        if f"l_{name}" not in ANGLE_INDEX:
            raise ValueError(f"unknown arm angle {name!r}: use a Table 2-1 name without the side, e.g. "
                             f"'shoulder_abduct' or 'elbow_flexion'")
        a[ANGLE_INDEX[f"l_{name}"]] = np.radians(deg)
        a[ANGLE_INDEX[f"r_{name}"]] = np.radians(-deg if name in MIRRORED_ARM_ANGLES else deg)
    validate_angles(a[None], "calibration start pose")
    return a


def _start_angles(cfg: CalibrationConfig) -> np.ndarray:
    if cfg.start_pose == "hanging":
        return arm_pose_angles({"shoulder_abduct": cfg.start_abduct_deg, "elbow_flexion": cfg.start_elbow_deg})
    return arm_pose_angles(START_POSES[cfg.start_pose] if isinstance(cfg.start_pose, str) else dict(cfg.start_pose))


def _head_centre_cam(model: BodyModel, angles, translation, shape):
    kin = forward_kinematics(angles, translation, shape, model.proportions)
    v0, v1 = model.segment_vertex_slices[1]
    local = model.vertices_local_mm[v0:v1].mean(0) * shape_to_xyz_scale(shape)[1]
    return kin.R_cam_segment[1] @ local + kin.t_cam_segment_mm[1]


#: which of the five searched (length, width) pairs each of the eight segments takes:
#: chest, head, upper arm, forearm, hand (the right arm shares the left's)
_SHAPE_GROUP = np.array([0, 1, 2, 3, 4, 2, 3, 4])
N_SHAPE_PARAMS = 2 * 5


#: the segments whose length scales set the overall size (CalibrationConfig.size_prior):
#: "all", the eight segments; "bones", the chest and the arms' two bones, whose lengths
#: are the skeleton's
SIZE_SEGMENTS = {"all": tuple(range(8)), "bones": (0, 2, 3, 5, 6)}


def size_scale(shape, size_prior: str = "all"):
    """The overall size of an (8, 3) shape over the default's: the geometric mean of the
    length scales (column 0) of ``SIZE_SEGMENTS[size_prior]`` (1 for every shape the
    calibration returns: the size comes from the prior)."""
    seg = np.asarray(SIZE_SEGMENTS[size_prior])
    xp = np if isinstance(shape, np.ndarray) else jnp  # NumPy in float64, traced arrays in JAX
    return xp.exp(xp.mean(xp.log(shape[seg, 0])))


def _free_shape(lw: jnp.ndarray) -> jnp.ndarray:
    """(10,) searched (length, width) scales -> (8, 3) shape, not normalised."""
    lw = jnp.asarray(lw).reshape(5, 2)[_SHAPE_GROUP]
    return jnp.stack([lw[:, 0], lw[:, 1], lw[:, 1]], axis=-1)


def _normalise_shape(lw: jnp.ndarray, size_prior: str = "all") -> jnp.ndarray:
    """(10,) searched (length, width) scales -> (8, 3) shape of size_scale 1 (the
    lengths divided by the overall size, the widths kept)."""
    shape = _free_shape(lw)
    return shape.at[:, 0].divide(size_scale(shape, size_prior))


def joints_outside_frame(angles, translation, shape, camera: Camera) -> list[str]:
    """Names of the arm joints (elbows, wrists) that project outside the image."""
    j = np.asarray(joints_cam_mm(jnp.asarray(angles, jnp.float32), jnp.asarray(translation, jnp.float32),
                                 jnp.asarray(shape, jnp.float32)))
    uv, _ = camera.project_np(j)
    out = []
    for name in ("l_elbow", "l_wrist", "r_elbow", "r_wrist"):
        u, v = uv[JOINT_INDEX[name]]
        if not (0 <= u < camera.width and 0 <= v < camera.height):
            out.append(name)
    return out


def parts_at_frame_border(labels) -> dict[str, list[str]]:
    """Which of the head and the arms (skin) reach which edges of the image
    ("top", "bottom", "left", "right"): {"head": [...], "arms": [...]}, the parts that
    reach none left out (the clothed trunk is usually cut by the frame's bottom and is
    not listed)."""
    labels = np.asarray(labels)
    rims = {"top": labels[0], "bottom": labels[-1], "left": labels[:, 0], "right": labels[:, -1]}
    out = {}
    for part, cls in (("head", HEAD), ("arms", ARMS)):
        edges = [edge for edge, rim in rims.items() if (rim == cls).any()]
        if edges:
            out[part] = edges
    return out


#: variants of a model the calibration renders with, newest first: (model, key, variant)
_MODEL_VARIANTS: list = []


def _model_variant(model: BodyModel, key, build) -> BodyModel:
    """``build()``, once per (model, key): the calibration's programs are compiled per
    model, so a variant rebuilt at every calibration would recompile them."""
    for m, k, v in _MODEL_VARIANTS:
        if m is model and k == key:
            return v
    v = build()
    _MODEL_VARIANTS[:] = ([(model, key, v)] + _MODEL_VARIANTS)[:8]
    return v


def silhouette_model(model: BodyModel) -> BodyModel:
    """``model`` with its arm faces labelled clothes: renders head / body silhouettes
    (cached per model, so the shape search compiles once per model)."""
    import equinox as eqx

    def build():
        fc = np.where(np.asarray(model.face_class) == ARMS, CLOTHES, model.face_class).astype(np.int32)
        return eqx.tree_at(lambda m: m.face_class, model, fc)

    return _model_variant(model, "silhouette", build)


def silhouette_observation(observation: Observation) -> Observation:
    """The observation with arms merged into clothes (head / body silhouettes)."""
    import equinox as eqx

    labels = jnp.asarray(observation.labels)
    return eqx.tree_at(lambda o: o.labels, observation, jnp.where(labels == ARMS, CLOTHES, labels).astype(labels.dtype))


def trunk_model(model: BodyModel, below_vl5_mm: float | None) -> BodyModel:
    """``model`` rebuilt with its trunk reaching ``below_vl5_mm`` below vl5 (the joints
    and every other surface unchanged); ``model`` itself for None or its own length.
    Cached, so that the calibration compiles once per (model, length)."""
    if below_vl5_mm is None or float(below_vl5_mm) == float(model.proportions.chest_below_vl5):
        return model
    length = float(below_vl5_mm)
    return _model_variant(model, ("trunk", length), lambda: BodyModel.build(
        dataclasses.replace(model.proportions, chest_below_vl5=length), model.config))


def calibration_pose_box(translation, reg: RegistrationConfig, upright_trunk_deg: float | None):
    """Bounds (lower, upper) of [20 angles, 3 translation] around ``translation``: the
    registration's box (Table 2-1), with the trunk's angles (TRUNK_ANGLES) within
    +- ``upright_trunk_deg`` of 0 (None: their Table 2-1 ranges)."""
    lower, upper = search_box(translation, reg)
    if upright_trunk_deg is not None:
        trunk, u = _TRUNK_INDEX, float(np.radians(upright_trunk_deg))
        lower = lower.at[trunk].set(jnp.maximum(lower[trunk], -u))
        upper = upper.at[trunk].set(jnp.minimum(upper[trunk], u))
    return lower, upper


_STEPS: dict = {}
#: (parent, child) joint indices of the upper arms and forearms
_ARM_BONES = np.array([(JOINT_INDEX[f"{s}_{a}"], JOINT_INDEX[f"{s}_{b}"]) for s in "lr"
                       for a, b in (("shoulder", "elbow"), ("elbow", "wrist"))])


#: CalibrationConfig fields that the pose-alignment and shape-search programs do not read
_NOT_IN_SEARCH = ("gradient", "planar_arms_weight", "depth_min_mm", "depth_max_mm", "depth_steps", "adjust_shape",
                  "start_pose", "start_abduct_deg", "start_elbow_deg", "trunk_below_vl5_mm", "warn_residual")
#: CalibrationConfig fields that the gradient refinement's program does not read (both
#: lists name what a program ignores, so that a new field keeps programs apart until it
#: is listed)
_NOT_IN_REFINE = tuple(n for n in _NOT_IN_SEARCH if n not in ("gradient", "planar_arms_weight")) + (
    "pose_iters", "shape_iters", "restart_factors", "shape_rounds", "joint_pose", "shape_classes", "arm_proposals",
    "shape_search", "population")


def _search_ignores(config: CalibrationConfig) -> tuple[str, ...]:
    """The fields the shape step's program does not read: the simplex's
    (_NOT_IN_SEARCH and the population's settings) or the population search's (which
    reads the planar prior but none of the simplex's settings)."""
    if config.shape_search == "simplex":
        return _NOT_IN_SEARCH + ("population", "shape_rounds")
    return tuple(n for n in _NOT_IN_SEARCH if n != "planar_arms_weight") + (
        "shape_iters", "joint_pose", "restart_factors", "shape_rounds", "pose_iters", "arm_proposals")


#: CalibrationConfig fields that the pose alignment's program does not read
_NOT_IN_ALIGN = _NOT_IN_SEARCH + ("shape_iters", "shape_rounds", "joint_pose", "shape_classes", "shape_search",
                                  "population", "shape_min", "shape_max", "size_prior")
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(CalibrationConfig)}


def _calibration_steps(model: BodyModel, camera: Camera, config: CalibrationConfig, rc):
    """The compiled (pose alignment, shape search, gradient refinement or None), cached
    per (model, camera, config, render config): the observation is an argument, so a
    second calibration with the same camera (the next sequence, the next subject) does
    not recompile.  Each is cached per the fields it reads: two configs that differ
    only elsewhere (the gradient refinement, say) share them, so that one process
    never compiles the same program twice as two jitted functions (the second one is
    read back from the persistent compilation cache, and with jaxlib 0.10.2 on the CPU
    reading back a program that this process has already loaded aborted it)."""
    key = (id(model), camera.cache_key(), config, rc)
    if key not in _STEPS:
        steps = ()
        for which, ignored in ((0, _NOT_IN_ALIGN), (1, _search_ignores(config))):
            reduced = dataclasses.replace(config, **{n: _DEFAULTS[n] for n in ignored})
            key_step = (id(model), camera.cache_key(), reduced, rc, which)
            if key_step not in _STEPS:
                _STEPS[key_step] = (model, jax.jit(_build_steps(model, camera, reduced, rc)[which]))
            steps += (_STEPS[key_step][1],)
        steps += (None,)
        if config.gradient is not None:
            refine_cfg = dataclasses.replace(config, **{n: _DEFAULTS[n] for n in _NOT_IN_REFINE})
            key_refine = (id(model), camera.cache_key(), refine_cfg, rc, "refine")
            if key_refine not in _STEPS:
                _STEPS[key_refine] = (model, jax.jit(_build_steps(model, camera, refine_cfg, rc)[2]))
            steps = steps[:2] + (_STEPS[key_refine][1],)
        _STEPS[key] = (model, steps)
    return _STEPS[key][1]


def _arms_out_of_plane(angles, translation, shape, proportions):
    """The fronto-parallel prior on the arms: the mean squared depth (camera z) component
    of the unit upper-arm and forearm directions (0 with every bone in the image plane)."""
    j = joints_cam_mm(angles, translation, shape, proportions)
    bones = j[_ARM_BONES[:, 1]] - j[_ARM_BONES[:, 0]]
    return jnp.mean((bones[:, 2] / jnp.linalg.norm(bones, axis=-1)) ** 2)


def _build_steps(model: BodyModel, camera: Camera, config: CalibrationConfig, rc):
    """(align, shape_search, refine), not yet jitted (refine None without the gradient
    refinement)."""
    from .costs import evaluate_prepared
    from .render import RenderConfig
    from .render.soft import soft_costs_prepared

    reg = RegistrationConfig(translation_box_mm=150.0)

    def pose_box(t):
        return calibration_pose_box(t, reg, config.upright_trunk_deg)

    factors = jnp.asarray(config.restart_factors, jnp.float32)

    def restarted(fn, x0, base_step, lower, upper, iters, obs):
        """Nelder-Mead restarted around its best vertex with each of the step factors."""
        def one(x, factor):
            verts = initial_simplex(x[None], factor * base_step, lower, upper)
            sol = minimise(fn, verts, lower, upper, obs, max_iters=iters, solver=BoundedNelderMead(rtol=1e-6))
            return sol.x[0], sol.value[0]

        x, values = jax.lax.scan(one, x0, factors)
        return x, values[-1]

    def seed_arms(a, t, shape_, obs):
        """Per arm, the best by F of the current angles and ``arm_proposals`` fixed
        poses spread over Table 2-1 (the subject's arms may be bent any way)."""
        if not config.arm_proposals:
            return a
        for side in (0, 1):
            cand = jnp.concatenate([a[None], arm_proposals(a, config.arm_proposals)[side]])
            F = evaluate_prepared(cand, t, obs, model=model, camera=camera, shape=shape_, config=rc)[0]
            a = cand[jnp.argmin(F)]
        return a

    def align(a_init, t_init, shape_, obs):
        lower, upper = pose_box(t_init)
        a_init = seed_arms(a_init, t_init, shape_, obs)
        q0 = jnp.clip(pack(a_init, t_init), lower, upper)

        def fn(points, o):
            a, t = unpack(points)
            return evaluate_prepared(a, t, o, model=model, camera=camera, shape=shape_, config=rc)[0]

        q, value = restarted(fn, q0, jnp.asarray(reg.base_step, jnp.float32), lower, upper, config.pose_iters, obs)
        return unpack(q), value

    shape_model = silhouette_model(model) if config.shape_classes == "silhouette" else model
    lo = jnp.full(N_SHAPE_PARAMS, config.shape_min, jnp.float32)
    hi = jnp.full(N_SHAPE_PARAMS, config.shape_max, jnp.float32)
    shape_step = jnp.full(N_SHAPE_PARAMS, 0.06, jnp.float32)

    def shape_pose_box(t):
        """Bounds of [10 shape scales, 20 angles, 3 translation] around translation t."""
        p_lo, p_hi = pose_box(t)
        return jnp.concatenate([lo, p_lo]), jnp.concatenate([hi, p_hi])

    def decode_shape_pose(x):
        """[10 shape scales, 20 angles, 3 translation] -> (lw, a, t)."""
        return (x[:N_SHAPE_PARAMS],) + tuple(unpack(x[N_SHAPE_PARAMS:]))

    def shape_search(a1, t1, shape_obs):
        """The 10 shape scales, and with ``joint_pose`` the pose too (the arms' angles
        were aligned to the default shoulders and lengths: holding them fixed holds the
        shape near the default), minimising F over ``shape_classes``.  Returns (lw, a, t)."""
        x0 = jnp.ones(N_SHAPE_PARAMS, jnp.float32)
        if config.joint_pose:
            lower, upper = shape_pose_box(t1)
            x0 = jnp.clip(jnp.concatenate([x0, pack(a1, t1)]), lower, upper)
            step = jnp.concatenate([shape_step, 0.5 * jnp.asarray(reg.base_step, jnp.float32)])
            decode = decode_shape_pose
        else:
            lower, upper, step = lo, hi, shape_step

            def decode(x):
                return x, a1, t1

        def cost(points, o):
            def one(x):
                lw, a, t = decode(x)
                return evaluate_prepared(a[None], t[None], o, model=shape_model, camera=camera,
                                         shape=_normalise_shape(lw, config.size_prior), config=rc)[0][0]
            return jax.vmap(one)(points)

        x, _ = restarted(cost, x0, step, lower, upper, config.shape_iters, shape_obs)
        return decode(x)

    def population_search(a1, t1, shape_obs):
        """The 10 shape scales and the pose together by the cross-entropy method, from
        the default shape and the aligned pose.  Returns (lw, a, t).

        The scales are searched without the size prior (lengths and widths free, in
        ``POPULATION_SCALE_BOX``) at the translation's depth, and the result is then
        brought to the prior's size by scaling the whole scene about the camera's
        centre: shape / s and translation / s project exactly as shape and translation
        do (a pinhole camera), so F is unchanged.  Searched with the size held, a depth
        found with the default shape (step 1, 11 % off for a subject of other
        proportions) could only be left by moving the depth and every scale together,
        which the search did not do (F 0.065 where the truth has 0)."""
        # the translation is searched as the head centre's place (the root follows from
        # the pose and shape): the head is seen, the root (vl5) is not, and with the
        # root as the parameter a longer chest had to move with it to keep the head
        # in place, a correlated valley that a diagonal Gaussian does not follow (a
        # subject's chest 11 % too long, F 0.10 where the truth has 0)
        def root_from_head(head, a, shape_):
            return head - _head_centre_cam(model, a, jnp.zeros(3), shape_)

        head0 = _head_centre_cam(model, a1, t1, jnp.ones((8, 3), jnp.float32))
        lower, upper = shape_pose_box(head0)
        lower = lower.at[:N_SHAPE_PARAMS].set(POPULATION_SCALE_BOX[0])
        upper = upper.at[:N_SHAPE_PARAMS].set(POPULATION_SCALE_BOX[1])
        x0 = jnp.clip(jnp.concatenate([jnp.ones(N_SHAPE_PARAMS, jnp.float32), pack(a1, head0)]), lower, upper)
        std0 = jnp.concatenate([jnp.full(N_SHAPE_PARAMS, POPULATION_SHAPE_STD, jnp.float32),
                                jnp.asarray(reg.base_step, jnp.float32)])

        def decode(x):
            lw, a, head = decode_shape_pose(x)
            shape_ = _free_shape(lw)
            return lw, shape_, a, root_from_head(head, a, shape_)

        def cost(points, o):
            _, shapes, a, t = jax.vmap(decode)(points)
            F = evaluate_prepared(a, t, o, model=shape_model, camera=camera, shape=shapes, config=rc)[0]
            if not config.planar_arms_weight:
                return F
            return F + config.planar_arms_weight * jax.vmap(lambda *x: _arms_out_of_plane(*x, model.proportions))(a, t, shapes)

        sol = cross_entropy_minimise(cost, x0, std0, lower, upper, shape_obs, config=config.population)
        lw, shape_, a, t = decode(sol.x)
        s = size_scale(shape_, config.size_prior)
        return lw / s, a, t / s

    def refine(lw0, a0, t0, obs):
        """Pose and the 10 shape scales together, BFGS on the soft F + w D_C; returns
        (lw, a, t, hard F, accepted): the refined state, or the start where the start's
        hard F + w D_C is lower."""
        g = config.gradient
        soft_rc = RenderConfig(sigma=g.sigma_px)
        lower, upper = shape_pose_box(t0)
        # the start inside the box (the population search's widths may leave it)
        lower = lower.at[:N_SHAPE_PARAMS].set(jnp.minimum(lower[:N_SHAPE_PARAMS], lw0))
        upper = upper.at[:N_SHAPE_PARAMS].set(jnp.maximum(upper[:N_SHAPE_PARAMS], lw0))
        # the five length scales are normalised to geometric mean 1, so their common
        # factor changes nothing: a flat direction of the loss, along which BFGS (through
        # the box's sigmoid, where it is not even straight) drifted the scales towards
        # the box's bounds.  Holding one of them (the chest's, a box of width 0) fixes
        # it without restricting the normalised shape: lengths 5.7 -> 4.4 % (README)
        lower, upper = lower.at[0].set(lw0[0]), upper.at[0].set(lw0[0])
        decode = decode_shape_pose

        def loss(q, o):
            lw, a, t = decode(q)
            shape_ = _normalise_shape(lw, config.size_prior)
            F, D = soft_costs_prepared(a, t, shape_, o, model=model, camera=camera, config=soft_rc)
            if not config.planar_arms_weight:
                return F + g.edge_weight * D
            return F + g.edge_weight * D + config.planar_arms_weight * _arms_out_of_plane(a, t, shape_, model.proportions)

        def hard(q):
            lw, a, t = decode(q)
            F, D = evaluate_prepared(a[None], t[None], obs, model=model, camera=camera,
                                     shape=_normalise_shape(lw, config.size_prior), config=rc)
            return F[0], D[0]

        q0 = jnp.concatenate([lw0, pack(a0, t0)])
        q1 = minimise_in_box(loss, q0, lower, upper, obs, g)
        (F0, D0), (F1, D1) = hard(q0), hard(q1)
        better = F1 + g.edge_weight * D1 <= F0 + g.edge_weight * D0
        q = jnp.where(better, q1, q0)
        return decode(q) + (jnp.where(better, F1, F0), better)

    search = population_search if config.shape_search == "population" else shape_search
    return align, search, (refine if config.gradient is not None else None)


def calibrate(
    observation: Observation,
    *,
    camera: Camera,
    model: BodyModel,
    shape=None,
    config: CalibrationConfig = CalibrationConfig(),
    render_config=None,
):
    """Fit translation, pose and (unless ``shape`` is given) shape to the first frame.

    Returns ``(shape (8, 3), (angles (20,), translation (3,)), report dict)``."""
    from .costs import evaluate_poses, prepare_observation
    from .render import RenderConfig

    rc = render_config or RenderConfig()
    prepared = prepare_observation(observation)
    labels = np.asarray(observation.labels)
    fg = labels > 0
    if fg.sum() < 0.002 * labels.size:
        raise CalibrationError("nobody found in the first frame (the segmented foreground is empty); check the "
                               "background frames and that the subject is in view")
    head = labels == HEAD
    if head.sum() < 4:
        raise CalibrationError("no head found in the first frame's segmentation; the subject must face the camera "
                               "in the first frame (or pass initial_pose= to track)")
    vs, us = np.nonzero(head)
    uv_head = np.array([us.mean(), vs.mean()])

    model = trunk_model(model, config.trunk_below_vl5_mm)
    known_shape = shape is not None
    shp = default_shape() if shape is None else jnp.asarray(shape, jnp.float32)
    a0 = jnp.asarray(_start_angles(config), jnp.float32)

    # 1. translation: head centre on the ray through the head centroid, depth by F.
    ray = camera.backproject(uv_head, 1.0)  # point at depth 1 mm on the ray
    offset = np.asarray(_head_centre_cam(model, a0, jnp.zeros(3), shp))  # head centre relative to the root
    depths = np.linspace(config.depth_min_mm, config.depth_max_mm, config.depth_steps)
    head_z = depths  # depth of the head centre
    trans = ray[None, :] * head_z[:, None] - offset[None, :]
    F, _ = evaluate_poses(jnp.broadcast_to(a0, (len(depths), N_ANGLES)), jnp.asarray(trans, jnp.float32),
                          prepared, model=model, camera=camera, shape=shp, config=rc)
    F = np.asarray(F)
    k = int(np.argmin(F))
    # finer search around the best coarse depth
    step = depths[1] - depths[0]
    fine = np.linspace(depths[k] - step, depths[k] + step, 21)
    trans_f = ray[None, :] * fine[:, None] - offset[None, :]
    # padded to the coarse search's batch (repeating the last depth), so that both
    # searches run one compiled program (a batch size of its own compiles the renderer
    # again: 20-35 s on 2 cores)
    n_pad = max(len(depths) - len(fine), 0)
    trans_p = np.concatenate([trans_f, np.repeat(trans_f[-1:], n_pad, axis=0)])
    Ff, _ = evaluate_poses(jnp.broadcast_to(a0, (len(trans_p), N_ANGLES)), jnp.asarray(trans_p, jnp.float32),
                           prepared, model=model, camera=camera, shape=shp, config=rc)
    Ff = np.asarray(Ff)[: len(fine)]
    kf = int(np.argmin(Ff))
    t0 = jnp.asarray(trans_f[kf], jnp.float32)

    align_j, shape_j, refine_j = _calibration_steps(model, camera, config, rc)
    (a1, t1), F1 = align_j(a0, t0, shp, prepared)
    F1 = float(F1)

    F2, refined = F1, False
    if config.adjust_shape and not known_shape:
        shape_prepared = prepare_observation(silhouette_observation(observation)
                                             if config.shape_classes == "silhouette" else observation)
        for _ in range(config.shape_rounds):
            lw, a1, t1 = shape_j(a1, t1, shape_prepared)
            shp = _normalise_shape(lw, config.size_prior)
            (a1, t1), F2 = align_j(a1, t1, shp, prepared)
        F2 = float(F2)
        if refine_j is not None:
            lw, a1, t1, F3, accepted = refine_j(lw, a1, t1, prepared)
            shp, F2, refined = _normalise_shape(lw, config.size_prior), float(F3), bool(accepted)

    outside = joints_outside_frame(a1, t1, shp, camera)
    at_border = parts_at_frame_border(labels)
    trunk_deg = dict(zip(TRUNK_ANGLES, np.degrees(np.asarray(a1, np.float64)[_TRUNK_INDEX]).tolist()))
    report = dict(head_centroid_px=uv_head.tolist(), depth_mm=float(t1[2]), coarse_depth_mm=float(trans_f[kf][2]),
                  residual_after_translation=float(Ff[kf]), residual_after_pose=F1,
                  residual_final=F2, gradient_refined=refined, shape=np.asarray(shp).tolist(), joints_outside_frame=outside,
                  parts_at_frame_border=at_border, trunk_angles_deg=trunk_deg)
    if outside and not known_shape:
        warnings.warn(f"calibration: {', '.join(outside)} outside the first frame; the lengths of the segments beyond "
                      "them are not observed (they follow the rest of the body); step back from the camera or "
                      "pass a known shape", RuntimeWarning, stacklevel=2)
    if at_border and not known_shape:
        edges = ", ".join(f"{part} at the {edge}" for part, edges_ in at_border.items() for edge in edges_)
        warnings.warn(f"calibration: the first frame's segmentation reaches the frame's edge ({edges}); what lies "
                      "beyond it is not observed (a cut-off hand takes the forearm's length with it): centre the "
                      "subject in the view with some room around the head and hands, or pass a known shape",
                      RuntimeWarning, stacklevel=2)
    u = config.upright_trunk_deg
    at_bound = [] if u is None else [n for n, v in trunk_deg.items() if abs(v) >= u - 0.5]
    if at_bound:
        warnings.warn(f"calibration: the trunk leans against the upright bound (upright_trunk_deg = {u:g}) in "
                      f"{', '.join(at_bound)}; the subject may not face the camera upright in the first frame, or "
                      "the camera is pitched: widen CalibrationConfig.upright_trunk_deg or set it to None",
                      RuntimeWarning, stacklevel=2)
    if F2 > config.warn_residual:
        warnings.warn(f"calibration residual F = {F2:.2f} is high: the first frame may not be fronto-parallel or "
                      "an arm may cross the body; tracking may start from a wrong pose", RuntimeWarning, stacklevel=2)
    return np.asarray(shp), (np.asarray(a1), np.asarray(t1)), report
