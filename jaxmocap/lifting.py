"""The arms' depth lifted from their image positions, learned from motion capture (an
extension of the thesis; the 2-D-to-3-D "lifting" of Martinez et al. 2017 with a
nearest-neighbour regressor in place of their network).

A silhouette barely tells whether an elbow or a wrist is nearer the camera than the
shoulder or farther (the monocular depth ambiguity of thesis chapter 4): the registration
follows the image to a few pixels but its relative depths are little better than a guess.
Real motion is not uniform over those guesses, though, and for a given image of the arms
the depths people's arms actually take are learned here from motion capture and mixed
into the tracker's estimate.

Features and targets, from joint centres in the camera frame (mm), per frame:

* ``m`` the shoulders' midpoint, ``z_m`` its depth, ``L`` the mean of the two arms'
  lengths (upper arm + forearm, the estimate's own shape);
* the **features** (12): for each shoulder, elbow and wrist (:data:`LIFT_JOINTS`), its
  normalised image position ``(x/z, y/z)`` less the midpoint's, times ``z_m / L``: where
  the joint appears in the image, in arm lengths at the shoulders' depth (a weak-
  perspective view, independent of the camera's intrinsics and of the distance);
* the **targets** (4): ``(z_j - z_m) / L`` for the elbows and wrists
  (:data:`DEPTH_JOINTS`): their depth relative to the shoulders, in arm lengths.

The lifted depth of a frame is the mean of the targets of its ``neighbours`` nearest
training frames in feature space, weighted by the inverse of their distance: an
estimate of the depth's conditional mean given the image, which under an ambiguity sits
between the sides as the data weigh them, where a search picks one.  The training frames
(:data:`DEFAULT_LIFTER_FILE`, written by ``experiments/fit_lifter.py``) are the allowed
contents of the Bandai Namco Research Motion dataset (CC BY-NC 4.0), retargeted onto the
model, every take of the development set left out, seen from cameras placed as the
development set places them, with arm lengths and shoulder widths drawn around the
default body's (:func:`load_info`).

:func:`lift_pose` moves one estimate: each elbow and wrist target goes along its own
camera ray (its image position kept) to the depth ``(1 - w) x`` the estimate's ``+ w x``
the lifted one, and the arm's four angles are refitted to those targets
(:func:`jaxmocap.jumps.fit_arm`: bone lengths kept, Table 2-1 respected; where the bones
cannot reach both targets the fit misses them by the least distance, so the image
positions move a little too).  ``w`` is the configured weight times the frame's
:func:`typicality`: the lifted depth counts fully where the frame's neighbours are as
near as they are for the median frame of motion-capture takes the training frames did
not include, and not at all where they are farther than for nine in ten of those frames
(the gate, measured by ``experiments/fit_lifter.py``).  The gate is there for motion
unlike the training data: on the GRETA-style gestures (arms raised and held before the
body, which the allowed contents hardly hold) the ungated lifting was measured to move
the arms 31 mm farther from the truth on average, the gated one 1 mm.

The same neighbours' spread about their mean (:func:`lift_distribution`) is how
ambiguous the image is; the tracker reports it per elbow and wrist as a depth
uncertainty (:meth:`DepthLiftingConfig.depth_sd_mm`, ``Track.depth_sd_mm``).

The tracker applies it to every frame's estimate as an output stage
(:attr:`jaxmocap.TrackerConfig.depth_lifting`); the tracker itself goes on from its own
estimates.  Its weight and number of neighbours were chosen on the development set's
validation clips (``experiments/depth_lifting.py``).

Why a nearest-neighbour regressor of our own: the lookup has to run inside the jitted
per-frame step (and under ``vmap``) with a fixed shape, which scikit-learn's cannot;
a brute-force search over about ten thousand 12-D points is a few hundred thousand
multiply-adds, well under a millisecond.  A Gaussian mixture's conditional mean (linear
experts, compact) was measured and is worse: its experts extrapolate where the data are
thin (experiments/README.md, "Depth lifted from the image").  :func:`lift_depths_reference`
is the plain NumPy reference the tests compare :func:`lift_distribution` with.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .body import JOINT_INDEX, Proportions, forward_kinematics
from .datafile import read_npz_with_meta
from .jumps import fit_arm

__all__ = ["DepthLiftingConfig", "check_lifting_weight", "DepthLifter", "LIFT_JOINTS", "DEPTH_JOINTS",
           "DEFAULT_LIFTER_FILE", "arm_length_mm", "lift_features", "lift_targets", "with_depths", "lift_depths",
           "typicality", "lift_depths_reference", "LiftedDepths", "lift_distribution",
           "lift_pose", "lift_pose_and_spread", "save", "load", "load_info"]

#: the joints whose image positions are the features (left is the subject's left)
LIFT_JOINTS: tuple[str, ...] = ("l_shoulder", "r_shoulder", "l_elbow", "l_wrist", "r_elbow", "r_wrist")
#: the joints whose depths are lifted
DEPTH_JOINTS: tuple[str, ...] = ("l_elbow", "l_wrist", "r_elbow", "r_wrist")
#: the shipped training frames, inside the package
DEFAULT_LIFTER_FILE = "depth_lifter.npz"

_FORMAT = "jaxmocap.depth_lifter/1"
_LIFT_IDX = np.array([JOINT_INDEX[j] for j in LIFT_JOINTS])
_DEPTH_IDX = np.array([JOINT_INDEX[j] for j in DEPTH_JOINTS])
_SHOULDERS = np.array([JOINT_INDEX["l_shoulder"], JOINT_INDEX["r_shoulder"]])
_ARMS = tuple(tuple(JOINT_INDEX[f"{s}_{j}"] for j in ("shoulder", "elbow", "wrist")) for s in "lr")


def check_lifting_weight(w, what: str = "DepthLiftingConfig.weight") -> None:
    """ValueError unless ``w`` is a number in [0, 1]."""
    if isinstance(w, bool) or not isinstance(w, int | float) or not 0.0 <= w <= 1.0:
        raise ValueError(f"{what} must be a number in [0, 1] (0: the tracker's depths, 1: the lifted ones), got {w!r}")


@dataclasses.dataclass(frozen=True)
class DepthLiftingConfig:
    """How much of the lifted depth goes into each frame's reported pose.

    ``weight``: the share of the lifted relative depth in each elbow's and wrist's
    reported depth (0: the tracker's, 1: the lifted one), times the frame's
    :func:`typicality`.  ``neighbours``: the number of training frames averaged.  Chosen
    on the development set's validation clips (the registration's tracks, first 60
    frames, root-relative error 163.1 mm: 148.6 mm at weight 0.75 and 170 neighbours, the
    best of weights 0.25-1 and 30-1000 neighbours without the gate; 155.7 with it;
    tracked with it, 155.3; experiments/README.md, "Depth lifted from the image").

    ``network_weight``: where the arm keypoint network runs
    (:attr:`jaxmocap.TrackerConfig.arm_keypoints`), the share of its depths (read from
    the frame's segmentation, :class:`jaxmocap.armnet.ArmOutput`) in each reported depth,
    mixed after the lifting: ``(1 - network_weight)`` the lifted depth ``+
    network_weight`` the network's.  Chosen on the same validation clips, first 60 frames,
    tracked with the network: 129.0 mm without its depths, 121.8 / 119.5 / 118.9 mm at
    0.5 / 0.75 / 0.9 (jitter 1.08 / 1.19 / 1.27 times the truth's; 0.75 for the jitter,
    0.6 mm from the least; experiments/README.md, "Depths from the segmentation").

    ``spread_scale`` and ``sd_floor_mm``: the reported depth uncertainty of each elbow
    and wrist (:meth:`depth_sd_mm`, ``Track.depth_sd_mm``) from the spread of the
    neighbours' depths; fitted by maximum likelihood (zero-mean Gaussian errors) to the
    registration's depth errors on the same validation tracks
    (``experiments/depth_uncertainty.py``; experiments/README.md, "The depth's
    uncertainty")."""

    weight: float = 0.75
    neighbours: int = 170
    spread_scale: float = 1.22
    sd_floor_mm: float = 77.0
    network_weight: float = 0.75

    def __post_init__(self):
        check_lifting_weight(self.weight)
        check_lifting_weight(self.network_weight, "DepthLiftingConfig.network_weight")
        n = self.neighbours
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"DepthLiftingConfig.neighbours must be a positive integer, got {n!r}")
        for name, positive in (("spread_scale", True), ("sd_floor_mm", False)):
            k = getattr(self, name)
            if (isinstance(k, bool) or not isinstance(k, int | float) or not np.isfinite(k)
                    or (k <= 0 if positive else k < 0)):
                raise ValueError(f"DepthLiftingConfig.{name} must be a {'positive' if positive else 'non-negative'} "
                                 f"finite number, got {k!r}")

    def depth_sd_mm(self, spread_mm):
        """The reported depth uncertainty (mm, about one standard deviation of the
        error) of the neighbours' spread ``spread_mm``: ``sqrt(sd_floor_mm^2 +
        (spread_scale x spread)^2)``, the tracker's own error beside the image's ambiguity."""
        return np.sqrt(self.sd_floor_mm ** 2 + (self.spread_scale * np.asarray(spread_mm, np.float64)) ** 2)


class DepthLifter(eqx.Module):
    """Training frames: ``features`` (N, 12) and ``depths`` (N, 4) (see the module's
    docstring), float32; ``gate`` (2,): the neighbours' mean distance (in features'
    units) up to which a frame's lifted depth counts fully, and from which it does not
    count at all (:func:`typicality`)."""

    features: jnp.ndarray = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float32))
    depths: jnp.ndarray = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float32))
    gate: jnp.ndarray = eqx.field(converter=lambda x: jnp.asarray(x, jnp.float32))

    def __check_init__(self):
        f, d = self.features.shape, self.depths.shape
        if len(f) != 2 or f[1] != 2 * len(LIFT_JOINTS) or d != (f[0], len(DEPTH_JOINTS)):
            raise ValueError(f"DepthLifter: features (N, {2 * len(LIFT_JOINTS)}) and depths (N, "
                             f"{len(DEPTH_JOINTS)}) expected, got {f} and {d}")
        if self.gate.shape != (2,):
            raise ValueError(f"DepthLifter: gate (2,) expected, got {self.gate.shape}")

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])

    @staticmethod
    def load_default() -> "DepthLifter":
        """The shipped training frames (:data:`DEFAULT_LIFTER_FILE`)."""
        return DepthLifter(*_default_arrays())


# --- features ---------------------------------------------------------------------------

def arm_length_mm(joints_cam_mm):
    """The mean of the two arms' lengths (shoulder-elbow + elbow-wrist), (...,) mm."""
    j = jnp.asarray(joints_cam_mm)
    total = 0.0
    for s, e, w in _ARMS:
        total = total + jnp.linalg.norm(j[..., e, :] - j[..., s, :], axis=-1) \
            + jnp.linalg.norm(j[..., w, :] - j[..., e, :], axis=-1)
    return total / 2.0


def _midpoint(j):
    return j[..., _SHOULDERS, :].mean(-2)


def lift_features(joints_cam_mm):
    """Joint centres (..., 9, 3) mm, camera frame -> features (..., 12)."""
    j = jnp.asarray(joints_cam_mm)
    m = _midpoint(j)
    scale = m[..., 2] / arm_length_mm(j)  # z_m / L
    n = j[..., _LIFT_IDX, :2] / j[..., _LIFT_IDX, 2:3]
    f = (n - (m[..., None, :2] / m[..., None, 2:3])) * scale[..., None, None]
    return f.reshape(f.shape[:-2] + (-1,))


def lift_targets(joints_cam_mm):
    """Joint centres (..., 9, 3) mm -> the elbows' and wrists' depths relative to the
    shoulders' midpoint, in arm lengths (..., 4)."""
    j = jnp.asarray(joints_cam_mm)
    return (j[..., _DEPTH_IDX, 2] - _midpoint(j)[..., None, 2]) / arm_length_mm(j)[..., None]


def with_depths(joints_cam_mm, relative_depths):
    """Joint centres (..., 9, 3) mm with each elbow and wrist moved along its camera ray
    (its image position kept) to the depth ``relative_depths`` (..., 4) (arm lengths,
    relative to the shoulders' midpoint, as :func:`lift_targets` gives them)."""
    j = jnp.asarray(joints_cam_mm)
    z = _midpoint(j)[..., None, 2] + arm_length_mm(j)[..., None] * jnp.asarray(relative_depths)
    p = j[..., _DEPTH_IDX, :]
    return j.at[..., _DEPTH_IDX, :].set(jnp.concatenate([p[..., :2] / p[..., 2:3] * z[..., None], z[..., None]],
                                                         axis=-1))


def _weights(dist):
    return 1.0 / (dist + 1e-3)


class LiftedDepths(NamedTuple):
    """What the training frames say about one image of the arms (:func:`lift_distribution`):
    ``depths`` (..., 4) the lifted relative depths (the weighted mean), ``spread``
    (..., 4) the weighted standard deviation of the neighbours' depths about it (arm
    lengths: how ambiguous the depth is for this image), ``distance`` (...,) the
    neighbours' mean distance in feature space (:func:`typicality`'s input)."""

    depths: jnp.ndarray
    spread: jnp.ndarray
    distance: jnp.ndarray


def lift_distribution(lifter: DepthLifter, features, neighbours: int) -> LiftedDepths:
    """The ``neighbours`` nearest training frames of features (..., 12), weighted by the
    inverse of their distance: their depths' mean and spread, and their mean distance
    (:class:`LiftedDepths`).  Pure JAX; jittable, vmappable (``neighbours`` is static)."""
    f = jnp.asarray(features, jnp.float32)
    k = min(int(neighbours), lifter.n_frames)

    def one(x):
        d2 = jnp.sum((lifter.features - x) ** 2, axis=-1)
        neg, idx = jax.lax.top_k(-d2, k)
        d = jnp.sqrt(jnp.maximum(-neg, 0.0))
        w = _weights(d)
        w = w / w.sum()
        y = lifter.depths[idx]
        mean = (w[:, None] * y).sum(0)
        spread = jnp.sqrt(jnp.maximum((w[:, None] * (y - mean) ** 2).sum(0), 0.0))
        return mean, spread, d.mean()

    flat = f.reshape(-1, f.shape[-1])
    depths, spread, dist = jax.vmap(one)(flat)
    lead = f.shape[:-1]
    return LiftedDepths(depths.reshape(lead + (len(DEPTH_JOINTS),)), spread.reshape(lead + (len(DEPTH_JOINTS),)),
                        dist.reshape(lead))


def lift_depths(lifter: DepthLifter, features, neighbours: int, *, return_distance: bool = False):
    """The lifted depths (..., 4) of features (..., 12): the inverse-distance weighted
    mean of the ``neighbours`` nearest training frames' depths; with
    ``return_distance`` also those neighbours' mean distance (...,).  Pure JAX; jittable,
    vmappable (``neighbours`` and ``return_distance`` are static)."""
    out = lift_distribution(lifter, features, neighbours)
    return (out.depths, out.distance) if return_distance else out.depths


def typicality(lifter: DepthLifter, distance):
    """How far a frame's lifted depth is trusted, from its neighbours' mean distance: 1
    up to ``gate[0]`` (the median held-out frame of the motion capture's), falling
    linearly to 0 at ``gate[1]`` (rarer than nine in ten of them).  The motion the
    training frames do not hold (gestures with the arms before the body, for example)
    keeps the tracker's depth."""
    lo, hi = lifter.gate[0], lifter.gate[1]
    return jnp.clip((hi - jnp.asarray(distance)) / jnp.maximum(hi - lo, 1e-6), 0.0, 1.0)


def lift_depths_reference(features_train, depths_train, features, neighbours: int):
    """:func:`lift_distribution` in plain NumPy (float64, one query at a time): the
    reference.  Returns a :class:`LiftedDepths` of NumPy arrays."""
    X, Y = np.asarray(features_train, np.float64), np.asarray(depths_train, np.float64)
    out, dist, spread = [], [], []
    for x in np.asarray(features, np.float64).reshape(-1, X.shape[1]):
        d = np.sqrt(((X - x) ** 2).sum(-1))
        idx = np.argsort(d, kind="stable")[: min(neighbours, len(X))]
        w = 1.0 / (d[idx] + 1e-3)
        mean = (w[:, None] * Y[idx]).sum(0) / w.sum()
        out.append(mean)
        spread.append(np.sqrt((w[:, None] * (Y[idx] - mean) ** 2).sum(0) / w.sum()))
        dist.append(d[idx].mean())
    lead = np.shape(features)[:-1]
    return LiftedDepths(np.asarray(out).reshape(lead + (Y.shape[1],)), np.asarray(spread).reshape(lead + (Y.shape[1],)),
                        np.asarray(dist).reshape(lead))


# --- the pose ---------------------------------------------------------------------------

def pose_with_depths(angles, translation, shape, proportions: Proportions, relative_depths):
    """The pose (angles (20,) rad) whose elbows and wrists lie on their camera rays at the
    depths ``relative_depths`` (4,) (arm lengths relative to the shoulders, as
    :func:`lift_targets` gives them), the arms refitted (:func:`jaxmocap.jumps.fit_arm`:
    bone lengths kept, Table 2-1 respected); the translation, the trunk and the head are
    unchanged.  Pure JAX."""
    angles, translation, shape, joints = _posed(angles, translation, shape, proportions)
    return _refit_at_depths(angles, translation, shape, proportions, joints, relative_depths)


def _posed(angles, translation, shape, proportions):
    angles = jnp.asarray(angles, jnp.float32)
    translation = jnp.asarray(translation, jnp.float32)
    shape = jnp.asarray(shape, jnp.float32)
    return angles, translation, shape, forward_kinematics(angles, translation, shape, proportions).joints_cam_mm


def _refit_at_depths(angles, translation, shape, proportions, joints, relative_depths):
    targets = with_depths(joints, relative_depths)[_DEPTH_IDX]
    out = fit_arm(angles, translation, shape, proportions, 0, targets[0], targets[1])
    return fit_arm(out, translation, shape, proportions, 1, targets[2], targets[3])


def _lifted_pose(lifter, angles, translation, shape, weight, proportions, neighbours, observed_depths=None,
                 observed_weight=0.0):
    angles, translation, shape, joints = _posed(angles, translation, shape, proportions)
    lifted = lift_distribution(lifter, lift_features(joints), neighbours)
    w = weight * typicality(lifter, lifted.distance)
    depths = (1.0 - w) * lift_targets(joints) + w * lifted.depths
    if observed_depths is not None:  # a static choice: without them the program is the one without the term
        depths = (1.0 - observed_weight) * depths + observed_weight * jnp.asarray(observed_depths, jnp.float32)
    out = _refit_at_depths(angles, translation, shape, proportions, joints, depths)
    return out, lifted.spread * arm_length_mm(joints)


@functools.partial(jax.jit, static_argnames=("proportions", "neighbours"))
def lift_pose(lifter: DepthLifter, angles, translation, shape, weight, *, proportions: Proportions,
              neighbours: int):
    """The pose (angles (20,) rad) with each elbow and wrist moved along its camera ray
    to ``(1 - w)`` its depth relative to the shoulders ``+ w`` the lifted one, ``w`` =
    ``weight`` times the frame's :func:`typicality`, the arms refitted
    (:func:`jaxmocap.jumps.fit_arm`); the translation, the trunk and the head are
    unchanged.  Jitted; ``weight`` may be traced."""
    return _lifted_pose(lifter, angles, translation, shape, weight, proportions, neighbours)[0]


@functools.partial(jax.jit, static_argnames=("proportions", "neighbours"))
def lift_pose_and_spread(lifter: DepthLifter, angles, translation, shape, weight, *, proportions: Proportions,
                         neighbours: int, observed_depths=None, observed_weight=0.0):
    """:func:`lift_pose`, and the spread of the neighbours' depths (4,) mm (the elbows and
    wrists, :data:`DEPTH_JOINTS`; :attr:`LiftedDepths.spread` in the estimate's arm
    lengths) at the estimate's image: the raw material of the depth uncertainty the
    tracker reports (:meth:`DepthLiftingConfig.depth_sd_mm`).

    ``observed_depths`` (4,): relative depths read from the frame itself (the arm
    keypoint network's, :class:`jaxmocap.armnet.ArmOutput`), mixed in at
    ``observed_weight`` ``v`` after the lifting: each depth becomes ``(1 - v)`` the
    lifted estimate's (:func:`lift_pose`'s mixture) ``+ v`` the observed one."""
    return _lifted_pose(lifter, angles, translation, shape, weight, proportions, neighbours, observed_depths,
                        observed_weight)


# --- files ------------------------------------------------------------------------------

def _default_path():
    return resources.files("jaxmocap") / "data" / DEFAULT_LIFTER_FILE


@functools.lru_cache(maxsize=1)
def _default_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _checked_arrays(_default_path())


def save(path, features, depths, gate, info: dict | None = None) -> None:
    """Write training frames (stored as float16: the features and depths are a few
    arm lengths at most, kept to about 1e-3), the gate (2,) and ``info`` (how they
    were made)."""
    lifter = DepthLifter(features, depths, gate)  # checks the shapes
    meta = dict(format=_FORMAT, lift_joints=list(LIFT_JOINTS), depth_joints=list(DEPTH_JOINTS), info=info or {})
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez_compressed(f, features=np.asarray(lifter.features, np.float16),
                            depths=np.asarray(lifter.depths, np.float16), gate=np.asarray(lifter.gate, np.float32),
                            meta_json=np.array(json.dumps(meta)))


def _read(path) -> tuple[dict, dict]:
    arrays, meta = read_npz_with_meta(path, required={"features", "depths", "gate"}, file_format=_FORMAT,
                                      what="depth lifter", remedy="run experiments/fit_lifter.py to make one")
    if meta.get("lift_joints") != list(LIFT_JOINTS) or meta.get("depth_joints") != list(DEPTH_JOINTS):
        raise ValueError(f"{path}: its joints are not jaxmocap.lifting's LIFT_JOINTS and DEPTH_JOINTS")
    return arrays, meta


def _checked_arrays(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arrays, _ = _read(path)
    f, d, g = (np.asarray(arrays[k], np.float32) for k in ("features", "depths", "gate"))
    if not (np.isfinite(f).all() and np.isfinite(d).all()):
        raise ValueError(f"{path}: the training frames contain NaN or inf")
    if not (g.shape == (2,) and np.isfinite(g).all() and 0 <= g[0] < g[1]):
        raise ValueError(f"{path}: the gate must be two distances 0 <= typical < rare, got {g.tolist()}")
    DepthLifter(f, d, g)  # the shapes
    return f, d, g


def load(path) -> DepthLifter:
    """Read training frames written by :func:`save`."""
    return DepthLifter(*_checked_arrays(path))


def load_info(path=None) -> dict:
    """What ``experiments/fit_lifter.py`` recorded (the shipped file by default)."""
    return _read(_default_path() if path is None else path)[1]["info"]
