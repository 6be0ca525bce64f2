"""Retargeting motion capture (BVH) onto the 20-DOF H-Anim upper-body model.

A BVH skeleton (this project's motion-capture set, Bandai Namco's: Hips / Spine / Chest
/ Neck / Head / Shoulder_L / UpperArm_L / LowerArm_L / Hand_L; CMU's and Mixamo's:
Hips / LowerBack or Spine / Neck / Head / LeftShoulder / LeftArm / LeftForeArm /
LeftHand) is read, its joints' world positions and orientations computed per frame
(:mod:`jaxmocap.io.bvh_read`), and each H-Anim segment's frame (x = the subject's left,
y = up along the segment, z = forward) rebuilt from them:

* the trunk: the rotation that best maps the model's rigid trunk (vl5, the shoulders,
  skullbase) onto the BVH's spine base, shoulders and head joint (Kabsch), with the
  trunk's proportions fitted to the clip;
* each upper arm: y from the elbow to the shoulder; its twist from the plane of the
  elbow's bend (the forearm always folds to the front of the upper arm) where the elbow
  is bent, and, towards a straight arm, from the BVH upper arm's own axis that the bent
  frames showed to be that front;
* the elbow: the one flexion angle that folds the forearm onto the BVH's wrist;
* the hands and the head: the BVH joints' orientations, turned by the offset between
  the BVH parent joint's axes (forearm, neck) and the model's parent segment (forearm,
  trunk), averaged over the clip: the BVH's joint rotation relative to its parent is
  kept (a rig's zero wrist or neck rotation is a straight one).

The segment rotations relative to their parents are decomposed in Table 2-1's Euler
order per joint (:data:`jaxmocap.body.EULER_AXES`) and clipped into Table 2-1; the
report says how often each angle was clipped and how far the model's joints, posed by
the clipped angles with the clip's fitted proportions, are from the BVH's (mm).

The camera is placed as a webcam would be: in front of the subject's initial facing
(``RetargetConfig.camera_yaw_deg`` around it), at ``camera_distance_mm`` from the root,
looking horizontally at ``look_above_vl5_mm`` above it; ``remove_travel`` takes the
root's horizontal travel out (a walk in place in front of the camera: the trend of its
horizontal position, a local straight-line fit over ``travel_window_s``), so that a
person in front of a webcam stays in view.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np

from .body import (ANGLE_INDEX, ANGLE_MAX_RAD, ANGLE_MIN_RAD, ANGLE_NAMES, EULER_AXES, JOINT_INDEX, N_ANGLES,
                   R_CAM_BODY, Proportions)
from .io.bvh_read import BvhMotion, world_transforms

__all__ = ["RetargetConfig", "Retargeted", "retarget", "find_roles", "euler_from_matrix", "euler_within",
           "matrix_from_euler",
           "resample_motion", "ROLE_ALIASES"]

#: BVH joint names of each role (compared without case, "_", "-", ":" and a namespace prefix)
ROLE_ALIASES: dict[str, tuple[str, ...]] = {
    "hips": ("hips", "hip", "pelvis", "humanoidroot"),
    "neck": ("neck", "neck1", "skullbase"),
    "head": ("head", "skullbase"),
    "l_shoulder": ("upperarml", "leftarm", "leftupperarm", "lupperarm", "lshoulder", "larm"),
    "l_elbow": ("lowerarml", "leftforearm", "leftlowerarm", "lforearm", "lelbow", "llowerarm"),
    "l_wrist": ("handl", "lefthand", "lhand", "lwrist"),
    "r_shoulder": ("upperarmr", "rightarm", "rightupperarm", "rupperarm", "rshoulder", "rarm"),
    "r_elbow": ("lowerarmr", "rightforearm", "rightlowerarm", "rforearm", "relbow", "rlowerarm"),
    "r_wrist": ("handr", "righthand", "rhand", "rwrist"),
}
_AXIS = {"vl5_torsion": 1, "vl5_roll": 2, "vl5_tilt": 0, "skullbase_torsion": 1, "skullbase_roll": 2,
         "skullbase_tilt": 0}


def _norm_name(name: str) -> str:
    return re.sub(r"[_\-: ]", "", name.split(":")[-1]).lower()


def find_roles(names) -> dict[str, int]:
    """Index of the BVH joint of each role (``ROLE_ALIASES``, plus ``vl5``: the lowest
    spine joint, the child of the hips on the way to the neck).  Raises ValueError
    naming the roles it cannot find."""
    normed = [_norm_name(n) for n in names]
    roles, missing = {}, []
    for role, aliases in ROLE_ALIASES.items():
        hit = next((normed.index(a) for a in aliases if a in normed), None)
        if hit is None:
            missing.append(f"{role} ({' / '.join(aliases[:3])})")
        else:
            roles[role] = hit
    if missing:
        raise ValueError(f"the BVH skeleton has no joint for {', '.join(missing)}; its joints are "
                         f"{', '.join(names)}")
    return roles


def _vl5(parents, roles) -> int:
    chain = [roles["neck"]]
    while parents[chain[-1]] >= 0 and chain[-1] != roles["hips"]:
        chain.append(parents[chain[-1]])
    if chain[-1] != roles["hips"]:
        raise ValueError("the BVH's neck does not hang from its hips")
    return chain[-2] if len(chain) >= 2 and chain[-2] != roles["neck"] else roles["hips"]


# --- rotations ------------------------------------------------------------------------

def _rot(angle, axis: int) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def matrix_from_euler(angles, axes) -> np.ndarray:
    """R = R_axes[0](angles[..., 0]) R_axes[1](...) R_axes[2](...) (right-handed, body axes)."""
    a = np.asarray(angles, np.float64)
    R = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3)).copy()
    for k, axis in enumerate(axes):
        R = R @ _rot(a[..., k], axis)
    return R


def euler_from_matrix(R, axes) -> np.ndarray:
    """The angles (..., 3) of ``R = R_i(a) R_j(b) R_k(c)`` for distinct ``axes`` (i, j, k),
    the middle angle in [-90, 90] degrees."""
    i, j, k = axes
    e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    R = np.asarray(R, np.float64)
    b = np.arcsin(np.clip(e * R[..., i, k], -1.0, 1.0))
    a = np.arctan2(-e * R[..., j, k], R[..., k, k])
    c = np.arctan2(-e * R[..., i, j], R[..., i, i])
    return np.stack([a, b, c], axis=-1)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def euler_within(R, axes, lower, upper) -> np.ndarray:
    """The angles of ``R`` (as :func:`euler_from_matrix`) of the two Euler solutions,
    (a, b, c) and (a + 180, 180 - b, c + 180) degrees, the one nearer the box
    [``lower``, ``upper``] (3,) (the total distance outside it; the first on a tie): a
    middle angle beyond 90 degrees (an arm raised sideways above the shoulder) is the
    second solution's."""
    first = euler_from_matrix(R, axes)
    second = _wrap(first * np.array([1.0, -1.0, 1.0]) + np.array([np.pi, np.pi, np.pi]))
    lower, upper = np.asarray(lower), np.asarray(upper)

    def outside(x):
        return np.sum(np.maximum(lower - x, 0.0) + np.maximum(x - upper, 0.0), axis=-1)

    return np.where((outside(second) < outside(first))[..., None], second, first)


def _unit(v) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frames(y, z) -> np.ndarray:
    """Rotation matrices (..., 3, 3) with columns (x, y, z) from y and a z to be made
    orthogonal to it (x = y cross z)."""
    y = _unit(y)
    z = _unit(z - np.sum(z * y, -1, keepdims=True) * y)
    return np.stack([np.cross(y, z), y, z], axis=-1)


def _mean_rotation(Rs) -> np.ndarray:
    """The rotation nearest the mean of rotations (T, 3, 3) (SVD projection)."""
    U, _, Vt = np.linalg.svd(np.mean(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _kabsch(template, points, weights) -> np.ndarray:
    """Per frame, the rotation R (T, 3, 3) minimising sum_i w_i |R template_i - points_ti|^2."""
    H = np.einsum("i,ia,tib->tab", weights, template, points)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("tab,tbc->tac", U, Vt)))
    D = np.zeros_like(U)
    D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = 1.0, 1.0, d
    return np.einsum("tba,tbc,tdc->tad", Vt, D, U)  # (U D Vt)^T


# --- retargeting ----------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class RetargetConfig:
    """Where the camera sees the subject from, and the BVH's units.

    ``camera_distance_mm``: from the camera to the root (vl5) at the first frame;
    ``camera_yaw_deg``: the camera this far around the subject from straight in front
    (positive: towards the subject's left); ``look_above_vl5_mm``: the camera's height
    above the root, looking horizontally (about the middle of head and hips);
    ``remove_travel``: take the root's horizontal travel out (its trend: local straight
    lines over ``travel_window_s``); ``unit_mm``: the BVH's length unit in mm (None:
    from the skeleton's size, snapped to mm, cm, inch or m)."""

    camera_distance_mm: float = 1800.0
    camera_yaw_deg: float = 0.0
    look_above_vl5_mm: float = 300.0
    remove_travel: bool = True
    travel_window_s: float = 1.5
    unit_mm: float | None = None

    def __post_init__(self):
        if not 300.0 <= self.camera_distance_mm <= 20000.0:
            raise ValueError(f"RetargetConfig.camera_distance_mm must be in [300, 20000], got {self.camera_distance_mm}")
        if not self.travel_window_s > 0:
            raise ValueError(f"RetargetConfig.travel_window_s must be > 0, got {self.travel_window_s}")
        if self.unit_mm is not None and not self.unit_mm > 0:
            raise ValueError(f"RetargetConfig.unit_mm must be positive or None, got {self.unit_mm}")


@dataclasses.dataclass(frozen=True)
class Retargeted:
    """``angles`` (T, 20) rad in Table 2-1 order (clipped into it), ``translation`` (T, 3)
    mm (vl5 in the camera frame), ``fps``, the clip's fitted ``proportions``, the
    BVH's joints in the camera frame ``bvh_joints_cam_mm`` (T, 9, 3; HumanoidRoot and vl5
    both the spine base), and the ``report``: ``joint_error_mm`` (mean per joint),
    ``mean_error_mm`` / ``max_error_mm`` over shoulders, elbows, wrists and skullbase,
    ``clipped_fraction`` (per angle, of the frames), ``unit_mm``, ``n_frames``."""

    angles: np.ndarray
    translation: np.ndarray
    fps: float
    proportions: Proportions
    bvh_joints_cam_mm: np.ndarray
    report: dict


def _unit_mm(p, roles, up) -> float:
    """The file's unit in mm from the median hips-to-head distance (about 620 mm for an
    adult; 530 for the model's vl5 to skullbase), snapped to mm, cm, inch or m when
    within a factor 1.5 of one (neighbouring units differ by 2.5 or more)."""
    if not float(np.median((p[:, roles["head"]] - p[:, roles["hips"]]) @ up)) > 0:
        raise ValueError("the BVH's head is not above its hips; pass RetargetConfig(unit_mm=...)")
    h = float(np.median(np.linalg.norm(p[:, roles["head"]] - p[:, roles["hips"]], axis=-1)))
    raw = 620.0 / h
    for unit in (1.0, 10.0, 25.4, 1000.0):
        if abs(math.log(raw / unit)) < math.log(1.5):
            return unit
    return raw


def _up_axis(p, roles) -> np.ndarray:
    v = np.mean(p[:, roles["head"]] - p[:, roles["hips"]], axis=0)
    up = np.zeros(3)
    k = int(np.argmax(np.abs(v)))
    up[k] = np.sign(v[k])
    return up


def _local_linear_trend(x, n: int) -> np.ndarray:
    """The trend of ``x`` (T, D) along axis 0: at each frame the value of the straight
    line fitted to the frames within ``n // 2`` of it (a moving average that does not lag
    at the ends of a steady walk or run, where its window is one-sided)."""
    T = len(x)
    out = np.empty_like(x)
    h = max(1, n // 2)
    for t in range(T):
        lo, hi = max(0, t - h), min(T, t + h + 1)
        s = np.arange(lo, hi) - t
        A = np.stack([np.ones_like(s), s], 1).astype(np.float64)
        coef, *_ = np.linalg.lstsq(A, x[lo:hi], rcond=None)
        out[t] = coef[0]
    return out


def retarget(motion: BvhMotion, config: RetargetConfig = RetargetConfig()) -> Retargeted:
    """Retarget a BVH motion onto the H-Anim model as seen by the configured camera."""
    roles = find_roles(motion.names)
    roles["vl5"] = _vl5(motion.parents, roles)
    R_bvh, p = world_transforms(motion)
    up = _up_axis(p, roles)
    unit = config.unit_mm if config.unit_mm is not None else _unit_mm(p, roles, up)
    p = p * unit
    T = motion.n_frames
    P = {r: p[:, i] for r, i in roles.items()}
    if config.remove_travel:
        root = P["vl5"]
        vertical = np.outer(root @ up, up)
        n = max(1, int(round(config.travel_window_s * motion.fps)))
        horizontal = root - vertical
        trend = _local_linear_trend(horizontal, n)
        travel = trend - trend[0]
        p = p - travel[:, None, :]
        P = {r: p[:, i] for r, i in roles.items()}

    # the trunk: the model's rigid vl5 / shoulders / skullbase fitted per frame (Kabsch)
    rel = np.stack([P["l_shoulder"], P["r_shoulder"], P["head"]], 1) - P["vl5"][:, None]
    C0 = _frames(rel[:, 2], np.cross(_unit(rel[:, 0] - rel[:, 1]), rel[:, 2]))  # y up the spine, x left
    weights = np.array([1.0, 1.0, 0.5])
    R_world_trunk = C0
    for _ in range(2):
        local = np.einsum("tba,tib->tia", R_world_trunk, rel).mean(0)
        sw, sh, sd = 0.5 * (local[0, 0] - local[1, 0]), 0.5 * (local[0, 1] + local[1, 1]), 0.5 * (local[0, 2] + local[1, 2])
        template = np.array([[sw, sh, sd], [-sw, sh, sd], [0.0, local[2, 1], 0.0]])
        R_world_trunk = _kabsch(template, rel, weights)
    upper = np.linalg.norm(P["l_elbow"] - P["l_shoulder"], axis=-1).mean() / 2 + \
        np.linalg.norm(P["r_elbow"] - P["r_shoulder"], axis=-1).mean() / 2
    fore = np.linalg.norm(P["l_wrist"] - P["l_elbow"], axis=-1).mean() / 2 + \
        np.linalg.norm(P["r_wrist"] - P["r_elbow"], axis=-1).mean() / 2
    proportions = dataclasses.replace(Proportions(), shoulder_half_width=float(sw), shoulder_height=float(sh),
                                      shoulder_depth=float(sd), skullbase_height=float(template[2, 1]),
                                      upper_arm_length=float(upper), forearm_length=float(fore))

    # the camera: in front of the initial facing, looking horizontally
    n0 = max(1, int(round(0.5 * motion.fps)))
    facing = _unit(np.mean(R_world_trunk[:n0, :, 2], 0) - np.dot(np.mean(R_world_trunk[:n0, :, 2], 0), up) * up)
    yaw = math.radians(config.camera_yaw_deg)
    toward_camera = math.cos(yaw) * facing + math.sin(yaw) * np.cross(up, facing)
    eye = P["vl5"][0] + config.camera_distance_mm * toward_camera + config.look_above_vl5_mm * up
    z_cam, y_cam = -toward_camera, -up
    R_cam_world = np.stack([np.cross(y_cam, z_cam), y_cam, z_cam])  # rows: the camera's axes in the world
    to_cam = lambda x: np.einsum("ij,...j->...i", R_cam_world, x - eye)  # noqa: E731

    angles = np.zeros((T, N_ANGLES))
    R_cam_trunk = R_cam_world @ R_world_trunk
    def set_joint(joint, R, axes):
        idx = [ANGLE_INDEX[n] for n in EULER_AXES[joint]]
        angles[:, idx] = euler_within(R, axes, ANGLE_MIN_RAD[idx], ANGLE_MAX_RAD[idx])

    set_joint("vl5", R_CAM_BODY @ R_cam_trunk, (1, 2, 0))

    def oriented(role, C_parent):
        """The BVH joint's world frames turned onto the model segment's (T, 3, 3): by the
        offset between the BVH parent joint's axes and the model's parent segment frame
        ``C_parent`` (T, 3, 3), averaged over the clip (constant up to the parent's twist
        about its bone, which then shows in this joint's angles): the joint's rest
        rotation relative to its parent is the model's rest (a straight wrist, an
        upright head)."""
        R_parent = R_bvh[:, motion.parents[roles[role]]]
        M = _mean_rotation(np.einsum("tba,tbc->tac", R_parent, C_parent))
        return R_bvh[:, roles[role]] @ M

    C_head = oriented("head", R_world_trunk)
    head_rel = np.einsum("tba,tbc->tac", R_world_trunk, C_head)
    set_joint("skullbase", head_rel, (1, 2, 0))

    for side in "lr":
        S, E, W = P[f"{side}_shoulder"], P[f"{side}_elbow"], P[f"{side}_wrist"]
        y = _unit(S - E)
        f = _unit(W - E)
        q = f - np.sum(f * y, -1, keepdims=True) * y
        bend = np.linalg.norm(q, axis=-1)
        Rua = R_bvh[:, roles[f"{side}_shoulder"]]
        bent = bend > 0.5
        if bent.any():  # the BVH upper arm's own axis that points to the front of the arm
            axis_local = _unit(np.einsum("tba,tb->ta", Rua[bent], _unit(q[bent])).mean(0))
        else:  # no bent frame: the trunk's forward, on average in the upper arm's axes
            axis_local = _unit(np.einsum("tba,tb->ta", Rua, R_world_trunk[:, :, 2]).mean(0))
        z_bvh = np.einsum("tab,b->ta", Rua, axis_local)
        w = np.clip((bend - 0.25) / 0.25, 0.0, 1.0)[:, None]
        z = w * _unit(q) + (1.0 - w) * _unit(z_bvh - np.sum(z_bvh * y, -1, keepdims=True) * y)
        C_ua = _frames(y, z)
        sh_rel = np.einsum("tba,tbc->tac", R_world_trunk, C_ua)
        set_joint(f"{side}_shoulder", sh_rel, (0, 2, 1))
        fl = np.einsum("tba,tb->ta", C_ua, f)
        phi = np.arctan2(-fl[:, 2], -fl[:, 1])
        k = ANGLE_INDEX[f"{side}_elbow_flexion"]
        angles[:, k] = phi
        C_fa = C_ua @ _rot(np.clip(phi, ANGLE_MIN_RAD[k], ANGLE_MAX_RAD[k]), 0)
        C_hand = oriented(f"{side}_wrist", C_fa)
        wr_rel = np.einsum("tba,tbc->tac", C_fa, C_hand)
        set_joint(f"{side}_wrist", wr_rel, (1, 0, 2))

    tol = math.radians(0.5)
    clipped = (angles < ANGLE_MIN_RAD - tol) | (angles > ANGLE_MAX_RAD + tol)  # (T, 20)
    angles = np.clip(angles, ANGLE_MIN_RAD, ANGLE_MAX_RAD)
    translation = to_cam(P["vl5"])
    bvh_cam = np.stack([to_cam(P[j]) for j in ("vl5", "vl5", "head", "l_shoulder", "l_elbow", "l_wrist",
                                               "r_shoulder", "r_elbow", "r_wrist")], 1)
    import jax

    from .body import forward_kinematics

    model = np.asarray(jax.vmap(lambda a, t: forward_kinematics(a, t, None, proportions).joints_cam_mm)(
        angles.astype(np.float32), translation.astype(np.float32)), np.float64)
    err = np.linalg.norm(model - bvh_cam, axis=-1)  # (T, 9)
    compared = [JOINT_INDEX[j] for j in ("skullbase", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow",
                                         "r_wrist")]
    report = dict(
        n_frames=T, fps=motion.fps, unit_mm=float(unit),
        joint_error_mm={n: float(err[:, JOINT_INDEX[n]].mean()) for n in
                        ("skullbase", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")},
        mean_error_mm=float(err[:, compared].mean()), max_error_mm=float(err[:, compared].max()),
        clipped_fraction={n: float(v) for n, v in zip(ANGLE_NAMES, clipped.mean(0))},
        frames_with_a_clipped_angle=float(clipped.any(-1).mean()),
    )
    return Retargeted(angles, translation, motion.fps, proportions, bvh_cam, report)


def resample_motion(angles, translation, fps_in: float, fps_out: float) -> tuple[np.ndarray, np.ndarray]:
    """Angles (T, 20) and translations (T, 3) resampled from ``fps_in`` to ``fps_out`` by
    linear interpolation (vl5 torsion unwrapped first and wrapped back into +-180 deg)."""
    angles, translation = np.asarray(angles, np.float64), np.asarray(translation, np.float64)
    T = len(angles)
    t_in = np.arange(T) / fps_in
    n_out = int(math.floor(t_in[-1] * fps_out + 1e-9)) + 1
    t_out = np.arange(n_out) / fps_out
    a = angles.copy()
    k = ANGLE_INDEX["vl5_torsion"]
    a[:, k] = np.unwrap(a[:, k])
    out_a = np.stack([np.interp(t_out, t_in, a[:, i]) for i in range(N_ANGLES)], 1)
    out_a[:, k] = (out_a[:, k] + np.pi) % (2 * np.pi) - np.pi
    out_t = np.stack([np.interp(t_out, t_in, translation[:, i]) for i in range(3)], 1)
    return np.clip(out_a, ANGLE_MIN_RAD, ANGLE_MAX_RAD), out_t
