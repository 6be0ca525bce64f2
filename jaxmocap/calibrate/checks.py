"""The calibration's checks of its input and of its result, and their warnings.

What F cannot tell from one first frame: where the elbow lies along a nearly straight
arm, where the wrist lies between forearm and hand (one skin blob), the trunk's length
to the hidden vl5, any segment whose far end is outside the frame
(:func:`joints_outside_frame`, with a warning), and how long a hand is that the frame's
edge cuts off, and with it the forearm (:func:`parts_at_frame_border`, with a warning).
A trunk leaning against the upright bound (:func:`trunk_at_bound`) and a high final F
warn too.
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

from ..body import ARMS, HEAD, JOINT_INDEX, joints_cam_mm
from ..camera import Camera
from .parameters import TRUNK_ANGLES, TRUNK_INDEX


class CalibrationError(ValueError):
    """The first frame cannot be calibrated (nobody in it, no head found)."""


def head_centroid_px(labels) -> np.ndarray:
    """(2,) (u, v) pixel centroid of the head class of a first frame's label map.
    Raises :class:`CalibrationError` for an empty segmentation or one without a head."""
    labels = np.asarray(labels)
    if (labels > 0).sum() < 0.002 * labels.size:
        raise CalibrationError("nobody found in the first frame (the segmented foreground is empty); check the "
                               "background frames and that the subject is in view")
    head = labels == HEAD
    if head.sum() < 4:
        raise CalibrationError("no head found in the first frame's segmentation; the subject must face the camera "
                               "in the first frame (or pass initial_pose= to track)")
    vs, us = np.nonzero(head)
    return np.array([us.mean(), vs.mean()])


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


def trunk_angles_deg(angles) -> dict[str, float]:
    """{TRUNK_ANGLES name: degrees} of a pose (20,)."""
    return dict(zip(TRUNK_ANGLES, np.degrees(np.asarray(angles, np.float64)[TRUNK_INDEX]).tolist()))


def trunk_at_bound(trunk_deg: dict[str, float], upright_trunk_deg: float | None) -> list[str]:
    """The trunk angles within 0.5 degrees of the upright bound (none without one)."""
    if upright_trunk_deg is None:
        return []
    return [n for n, v in trunk_deg.items() if abs(v) >= upright_trunk_deg - 0.5]


def warn_about(report: dict, *, shape_searched: bool, upright_trunk_deg: float | None, warn_residual: float,
               stacklevel: int = 3) -> None:
    """The calibration's warnings for its ``report`` (RuntimeWarning): joints outside
    the frame and parts at its border (where the shape was searched: they leave lengths
    unobserved), the trunk at the upright bound, and a final F above ``warn_residual``."""
    outside, at_border = report["joints_outside_frame"], report["parts_at_frame_border"]
    if outside and shape_searched:
        warnings.warn(f"calibration: {', '.join(outside)} outside the first frame; the lengths of the segments beyond "
                      "them are not observed (they follow the rest of the body); step back from the camera or "
                      "pass a known shape", RuntimeWarning, stacklevel=stacklevel)
    if at_border and shape_searched:
        edges = ", ".join(f"{part} at the {edge}" for part, edges_ in at_border.items() for edge in edges_)
        warnings.warn(f"calibration: the first frame's segmentation reaches the frame's edge ({edges}); what lies "
                      "beyond it is not observed (a cut-off hand takes the forearm's length with it): centre the "
                      "subject in the view with some room around the head and hands, or pass a known shape",
                      RuntimeWarning, stacklevel=stacklevel)
    at_bound = trunk_at_bound(report["trunk_angles_deg"], upright_trunk_deg)
    if at_bound:
        warnings.warn(f"calibration: the trunk leans against the upright bound (upright_trunk_deg = "
                      f"{upright_trunk_deg:g}) in {', '.join(at_bound)}; the subject may not face the camera upright "
                      "in the first frame, or the camera is pitched: widen CalibrationConfig.align.upright_trunk_deg "
                      "or set it to None", RuntimeWarning, stacklevel=stacklevel)
    F = report["residual_final"]
    if F > warn_residual:
        warnings.warn(f"calibration residual F = {F:.2f} is high: the first frame may not be fronto-parallel or "
                      "an arm may cross the body; tracking may start from a wrong pose", RuntimeWarning,
                      stacklevel=stacklevel)
