"""Synthetic GRETA-style test sequences with ground truth (thesis 3.6.2).

``make_sequence("joy")`` renders one of the four gestures (:data:`GESTURES`) played by
an avatar that is not the tracker's model (:mod:`jaxmocap.synth.avatar`) in front of
a static room, with sensor noise, 20 empty-scene background frames first, and the
ground truth: angles, root translation, joints (from
:func:`jaxmocap.body.forward_kinematics` with the avatar's proportions) and the true
per-pixel class map.  ``illumination_change=True`` switches on warm window sunlight
half-way (the thesis's Figure 3-6 / Table 3-1 experiment).  :func:`write_previews`
writes an mp4 and a contact sheet with top-down views.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import cv2
import jax
import numpy as np

from ..body import JOINT_NAMES, Proportions, forward_kinematics, validate_angles
from ..camera import Camera
from ..sequence import Sequence
from .avatar import (
    AVATAR_PROPORTIONS,
    AvatarSubject,
    Lighting,
    RenderSettings,
    build_avatar_mesh,
    render_frame,
    room_background,
    sunlit,
    sunlit_background,
)
from .gestures import (
    DEFAULT_DISTANCE_MM,
    FPS,
    GESTURES,
    REFERENCE_FRAMES,
    check_distance,
    check_gesture,
    gesture_trajectory,
)
from .preview import write_previews

#: Horizontal field of view of the synthetic camera (the thesis's webcam), degrees.
HFOV_DEG = 55.0
N_BACKGROUND = 20


@functools.partial(jax.jit, static_argnames=("proportions",))
def _kinematics_batch(angles, translation, proportions: Proportions):
    return jax.vmap(lambda a, t: forward_kinematics(a, t, None, proportions))(angles, translation)


def _change_frame(illumination_change, n_frames: int) -> int | None:
    if illumination_change is None or illumination_change is False:
        return None
    if illumination_change is True:
        k = n_frames // 2
    elif isinstance(illumination_change, (int, np.integer)):
        k = int(illumination_change)
    else:
        raise ValueError(f"illumination_change must be False, True or a frame index, got {illumination_change!r}")
    if not (1 <= k < n_frames):
        raise ValueError(
            f"illumination_change frame {k} must lie inside the sequence (1..{n_frames - 1}) so that some "
            "frames come before and after the change"
        )
    return k


def make_sequence(
    gesture: str,
    *,
    seed: int = 0,
    width: int = 160,
    height: int = 120,
    n_frames: int = REFERENCE_FRAMES,
    n_background: int = N_BACKGROUND,
    subject: AvatarSubject | None = None,
    distance_mm: float | None = None,
    illumination_change: bool | int = False,
    settings: RenderSettings | None = None,
    first_frames: int | None = None,
) -> Sequence:
    """Render one GRETA-style gesture sequence with its ground truth.

    ``seed`` varies the motion (amplitudes, timing), the room and the noise;
    ``width`` x ``height`` with a 55 degree horizontal field of view;
    ``subject`` the avatar (default :class:`AvatarSubject`, proportions
    :data:`AVATAR_PROPORTIONS`); ``distance_mm`` the root's depth (1000-2000 mm,
    default about 1.5 m); ``illumination_change`` ``True`` (at ``n_frames // 2``) or
    a frame index: from that frame on, warm sunlight from the image left lights the
    room and the subject (the ``background`` frames show the scene before it).
    Frames are BGR uint8; ``class_maps`` (T, H, W) are the true classes (0 background,
    1 head, 2 arms, 3 clothes) of the same z-buffer.
    ``first_frames``: render only the first frames of the ``n_frames`` gesture (the
    same frames as the full sequence's; for short tests at the real speed of motion).
    """
    t_start = time.perf_counter()
    check_gesture(gesture)
    width, height, n_frames, n_background = int(width), int(height), int(n_frames), int(n_background)
    if width < 32 or height < 24:
        raise ValueError(f"frame size {width}x{height} is too small; use at least 32x24 (e.g. 160x120)")
    if width * height > 1280 * 960:
        raise ValueError(f"frame size {width}x{height} is too large for the offline renderer; use at most 1280x960")
    if n_frames < 1:
        raise ValueError(f"n_frames must be at least 1, got {n_frames}")
    if n_background < 0:
        raise ValueError(f"n_background must be >= 0, got {n_background}")
    if distance_mm is not None:
        distance_mm = check_distance(distance_mm)
    subject = AvatarSubject() if subject is None else subject
    if not isinstance(subject, AvatarSubject):
        raise TypeError(f"subject must be an AvatarSubject, got {type(subject).__name__}")
    settings = RenderSettings() if settings is None else settings
    change = _change_frame(illumination_change, n_frames)
    camera = Camera.from_fov(width, height, HFOV_DEG)
    proportions = subject.proportions_mm()

    angles, translation = gesture_trajectory(gesture, n_frames, seed, proportions=proportions,
                                             distance_mm=distance_mm, camera=camera)
    validate_angles(angles, f"{gesture} trajectory")
    if first_frames is not None:
        if not 1 <= int(first_frames) <= n_frames:
            raise ValueError(f"first_frames must be in 1..{n_frames}, got {first_frames}")
        angles, translation = angles[: int(first_frames)], translation[: int(first_frames)]
    s = int(settings.supersample)
    bg_hr = room_background(width * s, height * s, seed)
    lighting = Lighting()
    lit_after = sunlit(lighting) if change is not None else None
    bg_hr_after = sunlit_background(bg_hr, seed) if change is not None else None
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, GESTURES.index(gesture), 0x0153])
    frames, background, class_maps, joints, n_triangles = render_motion(
        angles, translation, camera=camera, subject=subject, background_hr=bg_hr, settings=settings, rng=rng,
        n_background=n_background, lighting=lighting, change=(change, bg_hr_after, lit_after))

    name = gesture if change is None else f"{gesture}_illumination"
    meta = dict(
        name=name,
        gesture=gesture,
        seed=int(seed),
        generator="jaxmocap.synth",
        fps=FPS,
        n_frames=n_frames,
        n_background=n_background,
        distance_mm=float(translation[0, 2]),
        default_distance_mm=DEFAULT_DISTANCE_MM[gesture],
        camera=camera.to_dict(),
        hfov_deg=HFOV_DEG,
        avatar=subject.to_dict(),
        renderer=dict(dataclasses.asdict(settings), n_triangles=n_triangles, rasterizer="numpy z-buffer",
                      shading="lambert + blinn-phong, per-pixel normals"),
        illumination=dict(
            before=lighting.to_dict(),
            after=None if lit_after is None else lit_after.to_dict(),
            change="window sunlight from the image left (warmer, brighter), abrupt" if change is not None else None,
        ),
        illumination_change_frame=change,
        seconds=round(time.perf_counter() - t_start, 3),
    )
    return Sequence(frames=frames, background=background, camera=camera, fps=FPS, angles=angles,
                    translation=translation, joints=joints, joint_names=tuple(JOINT_NAMES),
                    class_maps=class_maps, meta=meta)


def motion_sequence(angles, translation, *, fps: float, width: int = 320, height: int = 240,
                    subject: AvatarSubject | None = None, background: str = "room", seed: int = 0,
                    n_background: int = N_BACKGROUND, settings: RenderSettings | None = None, name: str = "motion",
                    meta: dict | None = None) -> Sequence:
    """A sequence of any motion (angles (T, 20) rad inside Table 2-1, root translation
    (T, 3) mm in the camera frame of a ``width`` x ``height`` camera with the synthetic
    camera's field of view) played by ``subject`` in front of a ``background`` scene
    (:data:`jaxmocap.synth.scenes.STYLES`), with its ground truth, as
    :func:`make_sequence` renders the gestures."""
    from .scenes import scene_background

    t_start = time.perf_counter()
    angles = validate_angles(angles, f"{name} motion")
    translation = np.asarray(translation, np.float64)
    if angles.ndim != 2 or translation.shape != (len(angles), 3) or not np.isfinite(translation).all():
        raise ValueError(f"{name}: expected angles (T, 20) and finite translations (T, 3), got {angles.shape} and "
                         f"{translation.shape}")
    subject = AvatarSubject() if subject is None else subject
    settings = RenderSettings() if settings is None else settings
    camera = Camera.from_fov(int(width), int(height), HFOV_DEG)
    s = int(settings.supersample)
    bg_hr = scene_background(camera.width * s, camera.height * s, seed, background)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xB7B])
    frames, bg, class_maps, joints, n_triangles = render_motion(
        angles, translation, camera=camera, subject=subject, background_hr=bg_hr, settings=settings, rng=rng,
        n_background=n_background)
    meta = dict(name=name, seed=int(seed), generator="jaxmocap.synth.motion_sequence", fps=float(fps),
                n_frames=len(angles), n_background=int(n_background), background=background,
                distance_mm=float(translation[0, 2]), camera=camera.to_dict(), hfov_deg=HFOV_DEG,
                avatar=subject.to_dict(), renderer=dict(dataclasses.asdict(settings), n_triangles=n_triangles),
                seconds=round(time.perf_counter() - t_start, 3), **(meta or {}))
    return Sequence(frames=frames, background=bg, camera=camera, fps=float(fps), angles=angles,
                    translation=translation, joints=joints, joint_names=tuple(JOINT_NAMES), class_maps=class_maps,
                    meta=meta)


def render_motion(angles, translation, *, camera: Camera, subject: AvatarSubject, background_hr: np.ndarray,
                  settings: RenderSettings, rng: np.random.Generator, n_background: int = N_BACKGROUND,
                  lighting: Lighting | None = None, change=(None, None, None)):
    """Render a motion (angles (T, 20) rad, root translation (T, 3) camera mm) played by
    ``subject`` in front of ``background_hr`` (float BGR at ``settings.supersample``
    times the camera's size), with Gaussian sensor noise drawn from ``rng``.  ``change``:
    (frame, background, lighting) from which the scene is lit otherwise (or Nones).

    Returns (frames (T, H, W, 3) uint8, background (n_background, H, W, 3) uint8, true
    class maps (T, H, W) uint8, joints (T, 9, 3) camera mm, the mesh's triangle count)."""
    width, height = camera.width, camera.height
    proportions = subject.proportions_mm()
    lighting = Lighting() if lighting is None else lighting
    k_change, bg_after, lit_after = change
    kin = _kinematics_batch(np.asarray(angles, np.float32), np.asarray(translation, np.float32), proportions)
    R_seg = np.asarray(kin.R_cam_segment, np.float64)
    t_seg = np.asarray(kin.t_cam_segment_mm, np.float64)
    joints = np.asarray(kin.joints_cam_mm, np.float64)
    s = int(settings.supersample)
    mesh = build_avatar_mesh(subject, settings)
    sigma = float(settings.noise_sigma)

    def finish(img):
        if sigma > 0:
            img = img + rng.normal(0.0, sigma, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    bg_lr = background_hr if s == 1 else _downsample(background_hr, width, height)
    background = np.stack([finish(bg_lr) for _ in range(n_background)]) if n_background else \
        np.zeros((0, height, width, 3), np.uint8)
    n_out = len(R_seg)
    frames = np.empty((n_out, height, width, 3), np.uint8)
    class_maps = np.empty((n_out, height, width), np.uint8)
    for i in range(n_out):
        after = k_change is not None and i >= k_change
        r = render_frame(mesh, subject, R_seg[i], t_seg[i], camera, bg_after if after else background_hr,
                         lit_after if after else lighting, settings)
        frames[i] = finish(r.image_bgr)
        class_maps[i] = r.class_map
    return frames, background, class_maps, joints, mesh.n_faces


def _downsample(img_hr, width, height):
    return cv2.resize(img_hr, (width, height), interpolation=cv2.INTER_AREA)


__all__ = [
    "GESTURES", "REFERENCE_FRAMES", "FPS", "AVATAR_PROPORTIONS", "AvatarSubject", "RenderSettings", "Lighting",
    "make_sequence", "motion_sequence", "render_motion", "gesture_trajectory", "write_previews",
]
