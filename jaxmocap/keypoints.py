"""2-D keypoints from a learned detector as an extra term of the costs (an extension
beyond the thesis).

A detector (MediaPipe Pose, OpenPose, a webcam SDK...) gives, per frame, the image
positions of the shoulders, elbows and wrists with a confidence.  The trackers add a
robust reprojection term to the silhouette costs: each keypointed joint of the model is
projected and its distance ``d`` (px, working resolution) to the detection scored by
Geman-McClure, ``d^2 / (d^2 + s^2)`` (1 at most, so a wrong detection costs a bounded
price), the mean over joints weighted by the detections' confidences.

Keypoints are data, not a dependency: the library takes arrays ``(T, K, 3)`` of (x px,
y px, confidence in [0, 1]) in :data:`KEYPOINT_JOINTS` order at the frames' resolution
(:func:`jaxmocap.track`'s ``keypoints=``, :meth:`jaxmocap.Session.push`'s, ``jaxmocap
track --keypoints FILE.npz``); a confidence of 0 marks a joint (or a frame) the detector
missed.  :func:`from_mediapipe` converts MediaPipe Pose's 33 landmarks.  The detector
runs wherever the user runs it (``experiments/peers/mediapipe_pose.py`` runs MediaPipe
in a virtual environment of its own).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .body import JOINT_INDEX, N_ANGLES, forward_kinematics

#: the joints a detector's keypoints give, in the order of the keypoint arrays
KEYPOINT_JOINTS = ("l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")
#: their rows in :data:`jaxmocap.JOINT_NAMES`
KEYPOINT_ROWS = tuple(JOINT_INDEX[j] for j in KEYPOINT_JOINTS)
#: MediaPipe Pose's landmark of each keypoint joint (11/12 shoulders, 13/14 elbows,
#: 15/16 wrists; its "left" is the subject's left, as here)
MEDIAPIPE_LANDMARKS = (11, 13, 15, 12, 14, 16)


def validate_keypoint_settings(owner: str, weight, scale_px) -> None:
    """A config's ``keypoint_weight`` (finite, >= 0) and ``keypoint_scale_px`` (> 0)."""
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not 0.0 <= weight < float("inf"):
        raise ValueError(f"{owner}.keypoint_weight must be a finite number >= 0 (0: keypoints unused), got {weight!r}")
    if isinstance(scale_px, bool) or not isinstance(scale_px, (int, float)) or not 0.0 < scale_px < float("inf"):
        raise ValueError(f"{owner}.keypoint_scale_px must be a number of pixels > 0, got {scale_px!r}")


def check_keypoints(keypoints, n_frames: int | None = None, what: str = "keypoints") -> np.ndarray:
    """``keypoints`` as float32 (T, K, 3) (x px, y px, confidence), with clear errors.

    NaN positions are allowed where the confidence is 0 (they become 0)."""
    k = np.asarray(keypoints, np.float64)
    K = len(KEYPOINT_JOINTS)
    if k.ndim == 2:
        k = k[None]
    if k.ndim != 3 or k.shape[1:] != (K, 3):
        raise ValueError(f"{what}: expected (T, {K}, 3) arrays of (x px, y px, confidence) for "
                         f"{', '.join(KEYPOINT_JOINTS)}, got shape {k.shape}")
    if n_frames is not None and len(k) != n_frames:
        raise ValueError(f"{what}: {len(k)} frames of keypoints for {n_frames} frames; give one row per frame "
                         "(confidence 0 where the detector found nothing)")
    conf = k[..., 2]
    if not np.isfinite(conf).all() or (conf < 0).any() or (conf > 1).any():
        raise ValueError(f"{what}: confidences must be finite numbers in [0, 1]")
    bad = ~np.isfinite(k[..., :2]).all(-1) & (conf > 0)
    if bad.any():
        t, j = np.argwhere(bad)[0]
        raise ValueError(f"{what}: frame {t}, {KEYPOINT_JOINTS[j]}: a NaN or infinite position with confidence "
                         f"{conf[t, j]:.2f}; set its confidence to 0")
    k[..., :2] = np.where(conf[..., None] > 0, k[..., :2], 0.0)
    return k.astype(np.float32)


def load_keypoints(path) -> np.ndarray:
    """A keypoint file (``.npz``): ``keypoints`` (T, K, 3) at the frames' size, one row
    per frame of the input (background frames included), or MediaPipe's landmarks as
    ``experiments/peers/mediapipe_pose.py`` writes them (``image``, ``visibility``,
    ``detected``, optionally prefixed ``0_``).  Raises ValueError naming what is wrong."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--keypoints: no file {path}")
    try:
        data = np.load(path)
        keys = set(data.files)
    except Exception as e:
        raise ValueError(f"--keypoints: {path} is not a readable .npz file ({type(e).__name__}: {e})") from None
    if "keypoints" in keys:
        return check_keypoints(data["keypoints"], what=f"--keypoints {path}")
    for prefix in ("", "0_"):
        if {prefix + k for k in ("image", "visibility", "detected")} <= keys:
            return from_mediapipe(data[prefix + "image"], data[prefix + "visibility"], data[prefix + "detected"])
    raise ValueError(f"--keypoints: {path} has neither a 'keypoints' array (T, {len(KEYPOINT_JOINTS)}, 3) nor "
                     f"MediaPipe's 'image', 'visibility' and 'detected'; it has {', '.join(sorted(keys)) or 'nothing'}")


def scale_keypoints(keypoints: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Keypoints (..., K, 3) at an image of ``from_size`` (w, h) moved to ``to_size``
    (pixel centres kept, as :meth:`jaxmocap.Camera.scaled` moves the principal point)."""
    k = np.array(keypoints, np.float32, copy=True)
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    k[..., 0] = (k[..., 0] + 0.5) * sx - 0.5
    k[..., 1] = (k[..., 1] + 0.5) * sy - 0.5
    return k


def from_mediapipe(image_px, visibility, detected=None) -> np.ndarray:
    """MediaPipe Pose's landmarks -> keypoints (T, K, 3): ``image_px`` (T, 33, 2) its
    normalised landmarks times the image's width and height (the image's corner at 0;
    moved here to this library's convention, pixel centres at integers),
    ``visibility`` (T, 33) as the confidence, ``detected`` (T,) bool (frames without a
    person get confidence 0)."""
    img = np.asarray(image_px, np.float64)
    vis = np.clip(np.asarray(visibility, np.float64), 0.0, 1.0)
    if img.ndim != 3 or img.shape[1:] != (33, 2) or vis.shape != img.shape[:2]:
        raise ValueError(f"MediaPipe landmarks must be (T, 33, 2) pixels and (T, 33) visibilities, got "
                         f"{img.shape} and {vis.shape}")
    idx = list(MEDIAPIPE_LANDMARKS)
    out = np.concatenate([img[:, idx] - 0.5, vis[:, idx, None]], axis=-1)
    if detected is not None:
        out[~np.asarray(detected, bool), :, 2] = 0.0
    return check_keypoints(out, what="MediaPipe keypoints")


def model_keypoints_px(points, camera, shape, proportions):
    """The keypoint joints' projections (..., K, 2) px of poses ``points`` (..., 23)
    (angles rad, translation mm).  Jittable."""
    flat = points.reshape(-1, points.shape[-1])
    joints = jax.vmap(lambda q: forward_kinematics(q[:N_ANGLES], q[N_ANGLES:], shape, proportions).joints_cam_mm)(flat)
    uv, _ = camera.project(joints[:, jnp.asarray(KEYPOINT_ROWS)])
    return uv.reshape(points.shape[:-1] + (len(KEYPOINT_JOINTS), 2))


def keypoint_cost(model_px, keypoints, scale_px: float):
    """The robust reprojection cost (...,) in [0, 1]: the confidence-weighted mean over
    joints of ``d^2 / (d^2 + scale_px^2)``, ``d`` the distance (px) of ``model_px``
    (..., K, 2) to ``keypoints`` (K, 3); 0 where every confidence is 0.  Jittable."""
    kp = jnp.asarray(keypoints, jnp.float32)
    d2 = jnp.sum((model_px - kp[:, :2]) ** 2, axis=-1)
    rho = d2 / (d2 + scale_px ** 2)
    w = kp[:, 2]
    return jnp.sum(rho * w, axis=-1) / jnp.maximum(jnp.sum(w), 1e-6)


def weighted_keypoint_cost(points, keypoints, *, weight: float, scale_px: float, camera, shape, proportions):
    """``weight x`` :func:`keypoint_cost` (...,) of poses ``points`` (..., 23) against
    ``keypoints`` (K, 3), or zeros where ``keypoints`` is None or ``weight`` 0 (a static
    choice while tracing: the program without keypoints is the one without the term).
    The trackers' keypoint term (the registration's objective, the filter's
    ``extra_cost``).  Jittable."""
    if keypoints is None or not weight:
        return jnp.zeros(points.shape[:-1], jnp.float32)
    uv = model_keypoints_px(points, camera, shape, proportions)
    return weight * keypoint_cost(uv, keypoints, scale_px)


def keypoint_cost_reference(angles, translation, keypoints, *, camera, shape=None, proportions=None,
                            scale_px: float) -> float:
    """:func:`keypoint_cost` of one pose, computed joint by joint in NumPy (the test's
    reference)."""
    from .body import Proportions, joints_cam_mm

    j = np.asarray(joints_cam_mm(jnp.asarray(angles, jnp.float32), jnp.asarray(translation, jnp.float32), shape,
                                 proportions or Proportions()), np.float64)
    kp = np.asarray(keypoints, np.float64)
    num = den = 0.0
    for k, row in enumerate(KEYPOINT_ROWS):
        uv, _ = camera.project_np(j[row])
        d2 = float(np.sum((uv - kp[k, :2]) ** 2))
        num += kp[k, 2] * d2 / (d2 + scale_px ** 2)
        den += kp[k, 2]
    return num / max(den, 1e-6)
