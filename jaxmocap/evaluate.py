"""Accuracy and robustness measures of thesis 3.6 (eqs. 3.16-3.18)."""

from __future__ import annotations

import dataclasses

import numpy as np

from .body import EVAL_JOINTS, JOINT_NAMES
from .camera import Camera


@dataclasses.dataclass(frozen=True)
class MistrackCriteria:
    """When a frame counts as mistracked (from its residuals alone) or lost (from the
    ground truth).

    The thesis counts the *peaks* of the residual curves (3.6.1, 4.5): frames whose F or
    D_C stands out above the sequence's level, which visually are tracking failures.  The
    level itself depends on the segmentation (against a real front end even the true pose
    leaves F of 0.3 to 0.6: the classes never match pixel for pixel), so a fixed threshold
    either flags every frame or none.  A frame is mistracked when

    * its F exceeds the sequence's median F by more than ``region_peak`` or by three
      robust standard deviations (1.4826 x MAD), whichever is larger, or its D_C does so
      by ``edge_peak_px`` (a peak), or
    * its F exceeds ``max_region_residual`` or its D_C ``max_edge_residual_px`` (plainly
      wrong whatever the level; F is at most 3, one per class).

    A frame is *lost* when the mean 3-D error of elbows and wrists exceeds ``lost_mm``.
    """

    region_peak: float = 0.15
    edge_peak_px: float = 1.5
    max_region_residual: float = 1.2
    max_edge_residual_px: float = 6.0
    lost_mm: float = 100.0


@dataclasses.dataclass
class Errors:
    mean_3d_mm: float  # eq. 3.17: mean over frames of the mean elbow/wrist 3-D error
    mean_2d_px: float  # eq. 3.18 on the image projections
    per_frame_3d_mm: np.ndarray  # (T,)
    per_frame_2d_px: np.ndarray  # (T,)
    per_joint_3d_mm: dict  # joint -> mean error
    lost_frames: int
    mistracked_frames: int | None = None

    def summary(self) -> str:
        s = (f"3-D error {self.mean_3d_mm:.1f} mm, 2-D error {self.mean_2d_px:.2f} px "
             f"(elbows and wrists, {len(self.per_frame_3d_mm)} frames); lost frames {self.lost_frames}")
        if self.mistracked_frames is not None:
            s += f", mistracked frames {self.mistracked_frames}"
        return s

    def to_dict(self) -> dict:
        return dict(
            mean_3d_mm=self.mean_3d_mm, mean_2d_px=self.mean_2d_px, lost_frames=self.lost_frames,
            mistracked_frames=self.mistracked_frames, per_joint_3d_mm=self.per_joint_3d_mm,
        )


def _select(joints: np.ndarray, names) -> np.ndarray:
    names = tuple(names)
    missing = [j for j in EVAL_JOINTS if j not in names]
    if missing:
        raise ValueError(f"joints lack {', '.join(missing)} (joint names: {names})")
    return np.asarray(joints)[:, [names.index(j) for j in EVAL_JOINTS]]


def mistracked(region_residual, edge_residual, criteria: MistrackCriteria = MistrackCriteria()) -> np.ndarray:
    """Boolean (T,) of frames whose residuals peak above the sequence's level or exceed
    the absolute limits (see :class:`MistrackCriteria`)."""
    F = np.asarray(region_residual, dtype=np.float64)
    D = np.asarray(edge_residual, dtype=np.float64)
    if F.shape != D.shape or F.ndim != 1:
        raise ValueError(f"residuals must be two (T,) arrays, got {F.shape} and {D.shape}")
    if F.size == 0:
        return np.zeros(0, bool)

    def peaks(x, margin):
        med = np.median(x)
        mad = 1.4826 * np.median(np.abs(x - med))
        return x > med + max(margin, 3.0 * mad)

    return (peaks(F, criteria.region_peak) | peaks(D, criteria.edge_peak_px)
            | (F > criteria.max_region_residual) | (D > criteria.max_edge_residual_px))


def joint_errors(
    joints_est_mm,
    joints_true_mm,
    camera: Camera,
    *,
    est_names=JOINT_NAMES,
    true_names=JOINT_NAMES,
    region_residual=None,
    edge_residual=None,
    criteria: MistrackCriteria = MistrackCriteria(),
) -> Errors:
    """Elbow and wrist errors of estimated joints (T, J, 3) against the truth (T, J', 3)."""
    est = _select(joints_est_mm, est_names)
    true = _select(joints_true_mm, true_names)
    if est.shape != true.shape:
        raise ValueError(f"estimated joints cover {est.shape[0]} frames, the truth {true.shape[0]}")
    if not np.isfinite(est).all():
        raise ValueError("estimated joints contain NaN or inf")
    d3 = np.linalg.norm(est - true, axis=-1)  # (T, 4)
    uv_e, _ = camera.project_np(est)
    uv_t, _ = camera.project_np(true)
    d2 = np.linalg.norm(uv_e - uv_t, axis=-1)
    per_frame_3d = d3.mean(-1)
    mis = None
    if region_residual is not None and edge_residual is not None:
        mis = int(mistracked(region_residual, edge_residual, criteria).sum())
    return Errors(
        mean_3d_mm=float(per_frame_3d.mean()),
        mean_2d_px=float(d2.mean()),
        per_frame_3d_mm=per_frame_3d,
        per_frame_2d_px=d2.mean(-1),
        per_joint_3d_mm={j: float(d3[:, k].mean()) for k, j in enumerate(EVAL_JOINTS)},
        lost_frames=int((per_frame_3d > criteria.lost_mm).sum()),
        mistracked_frames=mis,
    )


# ---------------------------------------------------------------------------
# Real-motion measures: root-relative, absolute, 2-D, mistracked, jitter, bones
# ---------------------------------------------------------------------------

#: the joints the shoulder midpoint (the root of the root-relative measures) is made of
SHOULDERS: tuple[str, str] = ("l_shoulder", "r_shoulder")
#: (parent, child) of the bones whose lengths should stay constant
ARM_BONES: tuple[tuple[str, str], ...] = (("l_shoulder", "l_elbow"), ("l_elbow", "l_wrist"),
                                          ("r_shoulder", "r_elbow"), ("r_elbow", "r_wrist"))
#: a frame is mistracked when any elbow or wrist is this far off, root-relative (mm)
MISTRACK_ROOT_RELATIVE_MM = 150.0


@dataclasses.dataclass
class MotionErrors:
    """Errors of a tracked clip against its ground truth, per frame and summarised.

    * ``root_relative_mm`` (T,): mean over elbows and wrists of the distance after the
      shoulder midpoints are aligned (a translation only: no scale, no rotation).
    * ``absolute_mm`` (T,) or None: the same in the camera frame, nothing aligned (None
      for an estimate without a camera-frame position, such as MediaPipe's).
    * ``image_px`` (T,) or None: the mean 2-D error of elbows and wrists at the frame's
      own size.
    * ``mistracked``: frames with any elbow or wrist over ``mistrack_mm`` root-relative.
    * ``jitter_mm`` and ``true_jitter_mm``: the mean norm of the second difference of the
      root-relative elbow and wrist positions (mm per frame squared), estimated and true.
    * ``bone_std_mm``: the standard deviation over frames of each arm bone's length in the
      estimate (0 for a rigid skeleton), ``per_joint_root_relative_mm`` per joint.
    * ``bone_length_ratio``: each arm bone's mean length in the estimate over the truth's
      (1 for the right length); ``summary_dict``'s ``bone_length_error`` is the mean of
      |ratio - 1| over the four bones.
    * ``root_relative_depth_mm`` (T,): the part of the root-relative error along the
      camera's depth axis, the mean over elbows and wrists of |dz| (what a monocular view
      sees least; the image-plane part is the rest); ``root_relative_dz_mm`` (T, 4) the
      signed dz of each elbow and wrist (``EVAL_JOINTS`` order), the estimate's less the
      truth's (:func:`root_relative_dz_mm`).
    """

    root_relative_mm: np.ndarray
    absolute_mm: np.ndarray | None
    image_px: np.ndarray | None
    per_joint_root_relative_mm: dict
    mistracked: np.ndarray
    jitter_mm: float
    true_jitter_mm: float
    bone_std_mm: dict
    mistrack_mm: float = MISTRACK_ROOT_RELATIVE_MM
    root_relative_depth_mm: np.ndarray | None = None
    bone_length_ratio: dict | None = None
    root_relative_dz_mm: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(len(self.root_relative_mm))

    def summary_dict(self) -> dict:
        def mean(x):
            return None if x is None else float(np.mean(x))

        return dict(
            frames=self.n_frames, root_relative_mm=mean(self.root_relative_mm),
            root_relative_depth_mm=mean(self.root_relative_depth_mm), absolute_mm=mean(self.absolute_mm),
            image_px=mean(self.image_px), mistracked_frames=int(self.mistracked.sum()),
            mistracked_fraction=float(self.mistracked.mean()) if self.n_frames else 0.0,
            jitter_mm=self.jitter_mm, true_jitter_mm=self.true_jitter_mm,
            jitter_ratio=self.jitter_mm / self.true_jitter_mm if self.true_jitter_mm > 0 else None,
            per_joint_root_relative_mm=dict(self.per_joint_root_relative_mm), bone_std_mm=dict(self.bone_std_mm),
            bone_length_ratio=None if self.bone_length_ratio is None else dict(self.bone_length_ratio),
            bone_length_error=None if self.bone_length_ratio is None else
            float(np.mean([abs(r - 1.0) for r in self.bone_length_ratio.values()])),
        )


def _named(joints, names, wanted) -> np.ndarray:
    names = tuple(names)
    missing = [j for j in wanted if j not in names]
    if missing:
        raise ValueError(f"joints lack {', '.join(missing)} (joint names: {names})")
    return np.asarray(joints, np.float64)[:, [names.index(j) for j in wanted]]


def _jitter(x) -> float:
    """Mean norm of the second difference over frames of (T, J, 3) positions."""
    if len(x) < 3:
        return float("nan")
    return float(np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1).mean())


def _root_relative(joints) -> np.ndarray:
    """(T, 2 + 4, 3) shoulders then elbows and wrists -> (T, 4, 3): the elbows and wrists
    less the shoulders' midpoint (the benchmark's root)."""
    return joints[:, 2:] - joints[:, :2].mean(1, keepdims=True)


def root_relative_dz_mm(joints_est_mm, joints_true_mm, *, est_names=JOINT_NAMES, true_names=JOINT_NAMES) -> np.ndarray:
    """(T, 4) mm: each elbow's and wrist's (``EVAL_JOINTS``) depth relative to the
    shoulders' midpoint, the estimate's less the truth's (both (T, J, 3) mm, camera
    frame): the signed depth part of :func:`motion_errors`' root-relative error."""
    wanted = SHOULDERS + EVAL_JOINTS
    return (_root_relative(_named(joints_est_mm, est_names, wanted))[..., 2]
            - _root_relative(_named(joints_true_mm, true_names, wanted))[..., 2])


def motion_errors(joints_est_mm, joints_true_mm, *, est_names=JOINT_NAMES, true_names=JOINT_NAMES,
                  camera: Camera | None = None, est_uv_px=None, absolute: bool = True,
                  mistrack_mm: float = MISTRACK_ROOT_RELATIVE_MM) -> MotionErrors:
    """:class:`MotionErrors` of estimated joints (T, J, 3) mm against the truth (T, J', 3)
    mm, both in the camera frame (or, with ``absolute=False``, the estimate in any frame
    with the camera's axes, e.g. a peer's hip-centred world landmarks).  The 2-D error
    projects both with ``camera`` (the frame's own size), or takes the estimate's image
    positions ``est_uv_px`` (T, 4, 2) of the elbows and wrists (EVAL_JOINTS order)."""
    wanted = SHOULDERS + EVAL_JOINTS
    est = _named(joints_est_mm, est_names, wanted)
    true = _named(joints_true_mm, true_names, wanted)
    if est.shape != true.shape:
        raise ValueError(f"estimated joints cover {est.shape[0]} frames, the truth {true.shape[0]}")
    if not np.isfinite(est).all():
        raise ValueError("estimated joints contain NaN or inf")
    rel_e, rel_t = _root_relative(est), _root_relative(true)
    d_rel = np.linalg.norm(rel_e - rel_t, axis=-1)  # (T, 4)
    dz = rel_e[..., 2] - rel_t[..., 2]  # (T, 4) along the camera's z
    d_abs = np.linalg.norm(est[:, 2:] - true[:, 2:], axis=-1).mean(-1) if absolute else None
    image = None
    if camera is not None:
        uv_t, _ = camera.project_np(true[:, 2:])
        uv_e = camera.project_np(est[:, 2:])[0] if est_uv_px is None and absolute else est_uv_px
        if uv_e is not None:
            image = np.linalg.norm(np.asarray(uv_e, np.float64) - uv_t, axis=-1).mean(-1)
    bones, ratios = {}, {}
    for a, b in ARM_BONES:  # their joints are among ``wanted``, already taken out above
        i, j = wanted.index(a), wanted.index(b)
        length = np.linalg.norm(est[:, j] - est[:, i], axis=-1)
        bones[f"{a}-{b}"] = float(length.std())
        ratios[f"{a}-{b}"] = float(length.mean() / np.linalg.norm(true[:, j] - true[:, i], axis=-1).mean())
    return MotionErrors(
        root_relative_mm=d_rel.mean(-1), absolute_mm=d_abs, image_px=image,
        per_joint_root_relative_mm={j: float(d_rel[:, k].mean()) for k, j in enumerate(EVAL_JOINTS)},
        mistracked=(d_rel > mistrack_mm).any(-1), jitter_mm=_jitter(rel_e), true_jitter_mm=_jitter(rel_t),
        bone_std_mm=bones, mistrack_mm=float(mistrack_mm), root_relative_depth_mm=np.abs(dz).mean(-1),
        bone_length_ratio=ratios, root_relative_dz_mm=dz)


def summarise_clips(per_clip: dict[str, dict]) -> dict:
    """The overall figures of several clips' :meth:`MotionErrors.summary_dict`: the mean
    over clips of each mean (every clip weighs the same), the mistracked fraction over
    all frames, and the jitter ratio of the mean jitters."""
    rows = list(per_clip.values())
    if not rows:
        return {}

    def mean_of(key):
        v = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(v)) if v else None

    frames = sum(r["frames"] for r in rows)
    jit, true_jit = mean_of("jitter_mm"), mean_of("true_jitter_mm")
    return dict(clips=len(rows), frames=frames, root_relative_mm=mean_of("root_relative_mm"),
                root_relative_depth_mm=mean_of("root_relative_depth_mm"), bone_length_error=mean_of("bone_length_error"),
                absolute_mm=mean_of("absolute_mm"), image_px=mean_of("image_px"),
                mistracked_frames=int(sum(r["mistracked_frames"] for r in rows)),
                mistracked_fraction=float(sum(r["mistracked_frames"] for r in rows) / max(frames, 1)),
                jitter_mm=jit, true_jitter_mm=true_jit,
                jitter_ratio=jit / true_jit if jit is not None and true_jit else None)
