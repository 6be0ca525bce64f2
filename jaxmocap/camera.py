"""Pinhole camera.  Camera frame: OpenCV's (x right, y down, z forward), millimetres;
pixel (u, v) with u to the right and v down, pixel centres at integer coordinates."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np


class Camera(eqx.Module):
    """Pinhole intrinsics ``Camera(width, height, fx, fy, cx, cy)`` (pixels).

    ``width`` and ``height`` are static (they fix array shapes); the focal lengths and
    principal point are leaves, so a camera can be traced through ``jit``.
    """

    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    fx: float
    fy: float
    cx: float
    cy: float

    def __check_init__(self):
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"Camera size must be positive, got {self.width}x{self.height}")

    @staticmethod
    def from_fov(width: int, height: int, hfov_deg: float = 55.0) -> "Camera":
        """Square pixels, principal point at the image centre, horizontal field of view."""
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return Camera(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @staticmethod
    def default() -> "Camera":
        """The thesis's webcam: 160x120 pixels, 55 degrees horizontal field of view."""
        return Camera.from_fov(160, 120, 55.0)

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def cache_key(self) -> tuple:
        """Hashable intrinsics, for caches of programs compiled per camera."""
        return (self.width, self.height, float(self.fx), float(self.fy), float(self.cx), float(self.cy))

    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (NumPy, for OpenCV)."""
        return np.array([[float(self.fx), 0, float(self.cx)], [0, float(self.fy), float(self.cy)], [0, 0, 1.0]])

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera resampled to another image size (e.g. a working resolution)."""
        sx, sy = width / self.width, height / self.height
        return Camera(
            int(width), int(height), self.fx * sx, self.fy * sy,
            (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
        )

    def project(self, points_cam_mm: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """Points (..., 3) in the camera frame -> pixels (..., 2) and depth z (...,) in mm.

        Depth is clamped at 1 mm to keep the division finite for points behind the camera.
        """
        p = jnp.asarray(points_cam_mm)
        z = p[..., 2]
        zc = jnp.maximum(z, 1.0)
        u = self.fx * p[..., 0] / zc + self.cx
        v = self.fy * p[..., 1] / zc + self.cy
        return jnp.stack([u, v], axis=-1), z

    def project_np(self, points_cam_mm) -> tuple[np.ndarray, np.ndarray]:
        """NumPy version of :meth:`project` (for the reference renderers and plots)."""
        p = np.asarray(points_cam_mm, dtype=np.float64)
        z = p[..., 2]
        zc = np.maximum(z, 1.0)
        u = float(self.fx) * p[..., 0] / zc + float(self.cx)
        v = float(self.fy) * p[..., 1] / zc + float(self.cy)
        return np.stack([u, v], axis=-1), z

    def backproject(self, uv_px, depth_mm) -> np.ndarray:
        """Pixels (..., 2) at depth z (...,) -> camera-frame points (..., 3), mm."""
        uv = np.asarray(uv_px, dtype=np.float64)
        z = np.asarray(depth_mm, dtype=np.float64)
        x = (uv[..., 0] - float(self.cx)) / float(self.fx) * z
        y = (uv[..., 1] - float(self.cy)) / float(self.fy) * z
        return np.stack([x, y, np.broadcast_to(z, x.shape)], axis=-1)

    def to_dict(self) -> dict:
        return dict(width=int(self.width), height=int(self.height), fx=float(self.fx), fy=float(self.fy),
                    cx=float(self.cx), cy=float(self.cy))


def working_camera(camera: Camera, size: tuple[int, int] | None) -> Camera:
    """The camera the tracker works with for frames of ``camera`` and a working size
    (width, height): downsampled keeping the aspect ratio, never upsampled (None: the
    frames' own camera)."""
    if size is None:
        return camera
    w, h = size
    if camera.width * h != camera.height * w:
        # keep the aspect ratio: scale the width and height by the same factor
        s = w / camera.width
        w, h = int(round(camera.width * s)), int(round(camera.height * s))
    if w >= camera.width:
        return camera
    return camera.scaled(w, h)
