"""The articulated upper-body model: H-Anim 1.1 joints, Table 2-1 angles and limits,
24 shape parameters and forward kinematics in JAX.

Frames and conventions
----------------------
* The *body frame* of every joint follows MPEG-4 / H-Anim: x towards the subject's
  left, y up, z forward (out of the chest).  Rotations are right-handed about these
  axes, the same axes for the left and the right side, which is why the Table 2-1
  ranges of abduct and twisting are mirrored between the arms.
* The *camera frame* is OpenCV's: x right, y down, z forward, millimetres.  A subject
  facing the camera has her body frame turned by 180 degrees about x relative to the
  camera (``R_CAM_BODY = diag(1, -1, -1)``), so her left is the camera's +x.
* ``translation`` is the position of HumanoidRoot in the camera frame (mm).  The root
  sits at vl5 (the lower back), where the three root rotations act.

Angle conventions (zero = initial pose: upright, facing the camera, arms hanging),
each checked in ``tests/test_body.py``:

* root torsion (about up): positive turns the chest to the subject's left (the left
  shoulder moves backwards, away from the camera).
* root roll (about forward): positive leans the trunk to the subject's right.
* root tilt (about left): positive leans the trunk forwards, towards the camera.
* neck roll / torsion / tilt: the same axes, for the head at skullbase.
* shoulder flexion (about left): negative raises the arm forwards (-90 deg points it
  at the camera), positive swings it backwards.
* left shoulder abduct (about forward): positive raises the left arm sideways; for
  the right arm the same rotation moves it across the body, so raising the right arm
  sideways is negative (hence the mirrored ranges -20..100 and -100..20).
* shoulder twisting (about the upper arm's long axis, up at rest): positive turns a
  forward-pointing forearm towards the subject's left, i.e. outwards (external
  rotation) for the left arm and towards the midline (internal) for the right arm;
  hence the mirrored ranges -60..30 and -30..60 (internal rotation up to 60 deg).
* elbow flexion (about left): negative folds the forearm towards the front of the
  upper arm (-90 deg: forearm horizontal, pointing forwards).
* wrist flexion (about left), pivot (about forward), twisting (about the forearm's
  long axis).

Euler order: a three-angle joint composes ``R = R_a(first) R_b(second) R_c(third)`` in
the order given by ``EULER_AXES`` (root and neck: torsion, roll, tilt; shoulders:
flexion, abduct, twisting; wrists: twisting, flexion, pivot).

Limits: :func:`forward_kinematics` accepts any angle (so that it stays
differentiable); optimisers work inside the box; :func:`clip_angles` clips into it and
:func:`validate_angles` rejects poses outside it with an error that names the angle.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

# ---------------------------------------------------------------------------
# Table 2-1 / Table 2-2
# ---------------------------------------------------------------------------

#: Angle names in Table 2-1 order (also the MPEG-4 BAP names of Table 2-2).
ANGLE_NAMES: tuple[str, ...] = (
    "vl5_torsion",
    "vl5_roll",
    "vl5_tilt",
    "skullbase_roll",
    "skullbase_torsion",
    "skullbase_tilt",
    "l_shoulder_flexion",
    "l_shoulder_twisting",
    "l_shoulder_abduct",
    "r_shoulder_flexion",
    "r_shoulder_twisting",
    "r_shoulder_abduct",
    "l_elbow_flexion",
    "r_elbow_flexion",
    "l_wrist_flexion",
    "l_wrist_twisting",
    "l_wrist_pivot",
    "r_wrist_flexion",
    "r_wrist_twisting",
    "r_wrist_pivot",
)
N_ANGLES = len(ANGLE_NAMES)

#: MPEG-4 BAP ids of the 20 angles (Table 2-2), same order as ANGLE_NAMES.
BAP_IDS: tuple[int, ...] = (121, 120, 122, 48, 49, 50, 32, 36, 34, 33, 37, 35, 38, 39, 42, 46, 44, 43, 47, 45)

_LIMITS_DEG = np.array(
    [
        (-180, 180), (-45, 45), (-45, 45),
        (-10, 10), (-10, 10), (-10, 10),
        (-110, 25), (-60, 30), (-20, 100),
        (-110, 25), (-30, 60), (-100, 20),
        (-150, 0), (-150, 0),
        (-20, 20), (-100, 100), (-37, 27),
        (-20, 20), (-100, 100), (-37, 27),
    ],
    dtype=np.float64,
)
#: Lower and upper limits of Table 2-1, radians, shape (20,).
ANGLE_MIN_RAD: np.ndarray = np.deg2rad(_LIMITS_DEG[:, 0])
ANGLE_MAX_RAD: np.ndarray = np.deg2rad(_LIMITS_DEG[:, 1])

#: Index of each angle by name.
ANGLE_INDEX: dict[str, int] = {n: i for i, n in enumerate(ANGLE_NAMES)}

# ---------------------------------------------------------------------------
# Joints and segments
# ---------------------------------------------------------------------------

#: H-Anim joint names, topologically ordered.  Left is the subject's left.
JOINT_NAMES: tuple[str, ...] = (
    "HumanoidRoot",
    "vl5",
    "skullbase",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
)
JOINT_PARENTS: tuple[int, ...] = (-1, 0, 1, 1, 3, 4, 1, 6, 7)
JOINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(JOINT_NAMES)}
N_JOINTS = len(JOINT_NAMES)

#: The four joints of the thesis's accuracy measure (3.16-3.18).
EVAL_JOINTS: tuple[str, ...] = ("l_elbow", "l_wrist", "r_elbow", "r_wrist")

#: Eight rigid segments and the joint each hangs from.
SEGMENT_NAMES: tuple[str, ...] = (
    "chest",
    "head",
    "l_upperarm",
    "l_forearm",
    "l_hand",
    "r_upperarm",
    "r_forearm",
    "r_hand",
)
SEGMENT_JOINT: tuple[int, ...] = tuple(
    JOINT_INDEX[j] for j in ("vl5", "skullbase", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")
)
N_SEGMENTS = len(SEGMENT_NAMES)

#: Pixel classes of label maps and segmented images.
BACKGROUND, HEAD, ARMS, CLOTHES = 0, 1, 2, 3
CLASS_NAMES: tuple[str, ...] = ("background", "head", "arms", "clothes")
N_CLASSES = 3  # foreground classes (head, arms, clothes)

#: Class of each segment (2.4.4.2): arms = skin, chest = clothes, head = head.
SEGMENT_CLASS: tuple[int, ...] = (CLOTHES, HEAD, ARMS, ARMS, ARMS, ARMS, ARMS, ARMS)

# For each joint, which Table 2-1 angles drive it and about which body axes, in the
# order they are composed.  Axis 0 = x (left), 1 = y (up), 2 = z (forward).
_JOINT_DOFS: dict[str, tuple[tuple[str, int], ...]] = {
    "HumanoidRoot": (),
    "vl5": (("vl5_torsion", 1), ("vl5_roll", 2), ("vl5_tilt", 0)),
    "skullbase": (("skullbase_torsion", 1), ("skullbase_roll", 2), ("skullbase_tilt", 0)),
    "l_shoulder": (("l_shoulder_flexion", 0), ("l_shoulder_abduct", 2), ("l_shoulder_twisting", 1)),
    "l_elbow": (("l_elbow_flexion", 0),),
    "l_wrist": (("l_wrist_twisting", 1), ("l_wrist_flexion", 0), ("l_wrist_pivot", 2)),
    "r_shoulder": (("r_shoulder_flexion", 0), ("r_shoulder_abduct", 2), ("r_shoulder_twisting", 1)),
    "r_elbow": (("r_elbow_flexion", 0),),
    "r_wrist": (("r_wrist_twisting", 1), ("r_wrist_flexion", 0), ("r_wrist_pivot", 2)),
}
EULER_AXES: dict[str, tuple[str, ...]] = {j: tuple(n for n, _ in d) for j, d in _JOINT_DOFS.items()}

#: Rotation from the body frame (x left, y up, z forward) to the camera frame
#: (x right, y down, z forward) for a subject facing the camera.
R_CAM_BODY = np.diag([1.0, -1.0, -1.0])


# ---------------------------------------------------------------------------
# Shape
# ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Proportions:
    """Rest dimensions of the body, millimetres.

    Defaults are an adult of about 1.75 m, from the segment-length fractions of stature
    of Drillis and Contini (1966) as tabulated in D. A. Winter, *Biomechanics and Motor
    Control of Human Movement*, 4th ed. (2009), Fig. 4.1: upper arm 0.186 H, forearm
    0.146 H, hand 0.108 H, shoulder height 0.818 H; the distance between the shoulder
    joint centres (about 380 mm) is the biacromial breadth (0.259 H) less the deltoid
    and acromion widths.  Radii are of the average adult (about the 50th percentile of
    the ANSUR II circumferences), rounded.
    """

    shoulder_half_width: float = 190.0  # vl5 -> shoulder, along x
    shoulder_height: float = 380.0  # vl5 -> shoulder line, along y
    shoulder_depth: float = -10.0  # shoulders slightly behind the chest centre
    skullbase_height: float = 530.0  # vl5 -> skullbase, along y
    upper_arm_length: float = 300.0
    forearm_length: float = 250.0
    hand_length: float = 180.0
    chest_half_width: float = 160.0
    chest_half_depth: float = 105.0
    chest_length: float = 430.0  # vl5 -> top of the chest
    chest_below_vl5: float = 320.0  # the trunk below vl5 (abdomen, hips: usually cut by the frame)
    head_half_width: float = 78.0
    head_half_height: float = 115.0
    head_half_depth: float = 98.0
    head_centre_height: float = 85.0  # skullbase -> head centre
    upper_arm_radius: float = 48.0
    forearm_radius: float = 38.0
    hand_half_width: float = 42.0
    hand_half_thickness: float = 16.0

    def joint_offsets_mm(self) -> np.ndarray:
        """Rest offset of each joint from its parent, in the parent's body frame, (9, 3)."""
        p = self
        offsets = {
            "HumanoidRoot": (0.0, 0.0, 0.0),
            "vl5": (0.0, 0.0, 0.0),
            "skullbase": (0.0, p.skullbase_height, 0.0),
            "l_shoulder": (p.shoulder_half_width, p.shoulder_height, p.shoulder_depth),
            "l_elbow": (0.0, -p.upper_arm_length, 0.0),
            "l_wrist": (0.0, -p.forearm_length, 0.0),
            "r_shoulder": (-p.shoulder_half_width, p.shoulder_height, p.shoulder_depth),
            "r_elbow": (0.0, -p.upper_arm_length, 0.0),
            "r_wrist": (0.0, -p.forearm_length, 0.0),
        }
        return np.array([offsets[j] for j in JOINT_NAMES], dtype=np.float64)


#: Which segment's shape scales each joint's offset (the parent segment), or -1.
_OFFSET_SEGMENT = np.array([-1, -1, 0, 0, 2, 3, 0, 5, 6])


def default_shape() -> jnp.ndarray:
    """The 24 shape parameters of the default body: all scales 1, shape (8, 3).

    Columns are (length, height, width) scales of each segment (thesis 3.3, eq. 3.4):
    length along the segment's long axis (body y), height along its depth (body z),
    width across it (body x).
    """
    return jnp.ones((N_SEGMENTS, 3))


def shape_to_xyz_scale(shape: jnp.ndarray) -> jnp.ndarray:
    """(8, 3) (length, height, width) scales -> (8, 3) scales along body (x, y, z)."""
    shape = jnp.asarray(shape)
    return jnp.stack([shape[..., 2], shape[..., 0], shape[..., 1]], axis=-1)


# ---------------------------------------------------------------------------
# Rotations
# ---------------------------------------------------------------------------

def axis_rotation(angle_rad: jnp.ndarray, axis: int) -> jnp.ndarray:
    """Right-handed rotation matrix about body axis 0 (x), 1 (y) or 2 (z)."""
    c, s = jnp.cos(angle_rad), jnp.sin(angle_rad)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    if axis == 0:
        rows = ((o, z, z), (z, c, -s), (z, s, c))
    elif axis == 1:
        rows = ((c, z, s), (z, o, z), (-s, z, c))
    else:
        rows = ((c, -s, z), (s, c, z), (z, z, o))
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def joint_rotations(angles_rad: jnp.ndarray) -> jnp.ndarray:
    """Local rotation of every joint relative to its parent, (9, 3, 3)."""
    mats = []
    for joint in JOINT_NAMES:
        R = jnp.eye(3, dtype=angles_rad.dtype)
        for name, axis in _JOINT_DOFS[joint]:
            R = R @ axis_rotation(angles_rad[ANGLE_INDEX[name]], axis)
        mats.append(R)
    return jnp.stack(mats)


# ---------------------------------------------------------------------------
# Forward kinematics
# ---------------------------------------------------------------------------

class Kinematics(NamedTuple):
    """Output of :func:`forward_kinematics` (camera frame, millimetres)."""

    R_cam_joint: jnp.ndarray  # (9, 3, 3) orientation of each joint frame
    joints_cam_mm: jnp.ndarray  # (9, 3) joint centres
    R_cam_segment: jnp.ndarray  # (8, 3, 3)
    t_cam_segment_mm: jnp.ndarray  # (8, 3) segment origin (its joint)


def forward_kinematics(
    angles_rad: jnp.ndarray,
    translation_mm: jnp.ndarray,
    shape: jnp.ndarray | None = None,
    proportions: Proportions = Proportions(),
) -> Kinematics:
    """Joint and segment transforms for one pose.

    ``angles_rad`` (20,) in Table 2-1 order, ``translation_mm`` (3,) the camera-frame
    position of HumanoidRoot, ``shape`` (8, 3) (length, height, width) scales.
    Jittable, vmappable (vmap over poses), differentiable.  Angles are not clipped.
    """
    angles_rad = jnp.asarray(angles_rad)
    translation_mm = jnp.asarray(translation_mm, dtype=angles_rad.dtype)
    assert angles_rad.shape == (N_ANGLES,), angles_rad.shape
    assert translation_mm.shape == (3,), translation_mm.shape
    if shape is None:
        shape = default_shape()
    scale_xyz = shape_to_xyz_scale(shape)  # (8, 3)
    offsets = jnp.asarray(proportions.joint_offsets_mm(), dtype=angles_rad.dtype)
    seg_of = _OFFSET_SEGMENT
    offset_scale = jnp.where(
        (seg_of >= 0)[:, None], scale_xyz[np.maximum(seg_of, 0)], jnp.ones_like(offsets)
    )
    offsets = offsets * offset_scale
    R_local = joint_rotations(angles_rad)

    R_cam = [None] * N_JOINTS
    p_cam = [None] * N_JOINTS
    for j, parent in enumerate(JOINT_PARENTS):
        if parent < 0:
            R_cam[j] = jnp.asarray(R_CAM_BODY, dtype=angles_rad.dtype) @ R_local[j]
            p_cam[j] = translation_mm
        else:
            R_cam[j] = R_cam[parent] @ R_local[j]
            p_cam[j] = p_cam[parent] + R_cam[parent] @ offsets[j]
    R_cam_joint = jnp.stack(R_cam)
    joints = jnp.stack(p_cam)
    assert R_cam_joint.shape == (N_JOINTS, 3, 3) and joints.shape == (N_JOINTS, 3)
    seg = np.array(SEGMENT_JOINT)
    return Kinematics(R_cam_joint, joints, R_cam_joint[seg], joints[seg])


def joints_cam_mm(angles_rad, translation_mm, shape=None, proportions: Proportions = Proportions()):
    """Joint centres (9, 3) in the camera frame, mm (a shortcut of forward_kinematics)."""
    return forward_kinematics(angles_rad, translation_mm, shape, proportions).joints_cam_mm


def bone_lengths_mm(joints: jnp.ndarray) -> jnp.ndarray:
    """Length of each joint's bone to its parent, (..., 9); 0 for the root."""
    parents = np.array([max(p, 0) for p in JOINT_PARENTS])
    return jnp.linalg.norm(joints - joints[..., parents, :], axis=-1)


# ---------------------------------------------------------------------------
# Limits
# ---------------------------------------------------------------------------

def clip_angles(angles_rad: jnp.ndarray) -> jnp.ndarray:
    """Clip angles (..., 20) into the Table 2-1 box."""
    return jnp.clip(angles_rad, ANGLE_MIN_RAD, ANGLE_MAX_RAD)


def within_limits(angles_rad, tol_rad: float = 1e-6) -> np.ndarray:
    """Boolean (...,) whether every angle lies inside Table 2-1 (up to ``tol_rad``)."""
    a = np.asarray(angles_rad)
    return np.all((a >= ANGLE_MIN_RAD - tol_rad) & (a <= ANGLE_MAX_RAD + tol_rad), axis=-1)


def validate_angles(angles_rad, what: str = "pose") -> np.ndarray:
    """Check a pose (20,) or poses (T, 20) at the API edge; return them as float64.

    Raises ``ValueError`` naming the first offending angle for NaN/inf or a value
    outside Table 2-1.
    """
    a = np.asarray(angles_rad, dtype=np.float64)
    if a.shape[-1:] != (N_ANGLES,):
        raise ValueError(f"{what}: expected {N_ANGLES} joint angles (Table 2-1 order), got shape {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(f"{what}: angle {ANGLE_NAMES[idx[-1]]} is not finite ({a[tuple(idx)]}) at index {tuple(idx)}")
    low = a < ANGLE_MIN_RAD - 1e-6
    high = a > ANGLE_MAX_RAD + 1e-6
    if (low | high).any():
        idx = tuple(np.argwhere(low | high)[0])
        k = idx[-1]
        raise ValueError(
            f"{what}: {ANGLE_NAMES[k]} = {math.degrees(a[idx]):.1f} deg is outside its Table 2-1 range "
            f"[{_LIMITS_DEG[k, 0]:.0f}, {_LIMITS_DEG[k, 1]:.0f}] deg; clip it with jaxmocap.clip_angles "
            "or fix the input"
        )
    return a


def rest_angles() -> np.ndarray:
    """The initial pose: all 20 angles zero (arms hanging, facing the camera)."""
    return np.zeros(N_ANGLES)


def degrees(**kw: float) -> np.ndarray:
    """Build a (20,) radian pose from angle names in degrees, e.g. ``degrees(l_elbow_flexion=-90)``."""
    a = np.zeros(N_ANGLES)
    for k, v in kw.items():
        if k not in ANGLE_INDEX:
            raise KeyError(f"unknown angle {k!r}; known: {', '.join(ANGLE_NAMES)}")
        a[ANGLE_INDEX[k]] = math.radians(v)
    return a


class Body(eqx.Module):
    """A body: rest proportions plus the 24 shape scales (8, 3)."""

    shape: jnp.ndarray
    proportions: Proportions = eqx.field(static=True, default=Proportions())

    @staticmethod
    def default() -> "Body":
        return Body(default_shape())

    def kinematics(self, angles_rad, translation_mm) -> Kinematics:
        return forward_kinematics(angles_rad, translation_mm, self.shape, self.proportions)

    def joints(self, angles_rad, translation_mm) -> jnp.ndarray:
        return self.kinematics(angles_rad, translation_mm).joints_cam_mm

