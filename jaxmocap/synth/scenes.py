"""Backgrounds of the synthetic scenes: the room (:func:`jaxmocap.synth.avatar.room_background`),
a patterned wallpaper full of edges, and a warm room whose wall, wood and cork lie in
the hues of skin (what stresses the colour models and the face detector).  Float32 BGR
0..255 at any size (drawn in units of the image width), one scene per seed."""

from __future__ import annotations

import cv2
import numpy as np

from .avatar import _fractal_noise, room_background

#: the scene styles :func:`scene_background` draws
STYLES = ("room", "texture", "skin")


def scene_background(width: int, height: int, seed: int = 0, style: str = "room") -> np.ndarray:
    """A static background of ``style`` (one of :data:`STYLES`), (height, width, 3)."""
    if style == "room":
        return room_background(width, height, seed)
    if style == "texture":
        return _wallpaper(int(width), int(height), seed)
    if style == "skin":
        return _warm_room(int(width), int(height), seed)
    raise ValueError(f"unknown background style {style!r}; choose one of {', '.join(STYLES)}")


def _wallpaper(W: int, H: int, seed: int) -> np.ndarray:
    """Stripes and a repeating motif over plaster noise, a door frame and a radiator."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x7E47])
    u = W / 320.0
    base = rng.uniform(120, 210, 3)
    accent = np.clip(base + rng.uniform(-70, 70, 3), 20, 240)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    period = rng.uniform(14, 26) * u
    stripes = (np.floor(xx / period).astype(int) % 2).astype(np.float32)
    img = base[None, None, :] * (1 - 0.25 * stripes[..., None]) + accent[None, None, :] * 0.25 * stripes[..., None]
    # a motif (rings) on a diagonal lattice
    cell = rng.uniform(28, 44) * u
    cx = (xx + 0.5 * cell * (np.floor(yy / cell) % 2)) % cell - cell / 2
    cy = yy % cell - cell / 2
    r = np.hypot(cx, cy)
    ring = (np.abs(r - 0.3 * cell) < 1.6 * u).astype(np.float32)
    img = img * (1 - 0.5 * ring[..., None]) + accent[None, None, :] * 0.5 * ring[..., None]
    img += 5.0 * _fractal_noise(rng, H, W)[..., None]
    # a door frame on one side, a radiator low on the other
    left = rng.random() < 0.5
    x0 = int((rng.uniform(0.04, 0.12) if left else rng.uniform(0.74, 0.82)) * W)
    x1 = x0 + int(rng.uniform(0.14, 0.2) * W)
    wood = rng.uniform(60, 160, 3)
    cv2.rectangle(img, (x0, int(0.08 * H)), (x1, H), tuple(wood.tolist()), -1)
    cv2.rectangle(img, (x0 + int(5 * u), int(0.08 * H) + int(5 * u)), (x1 - int(5 * u), H),
                  tuple((wood * 0.8).tolist()), -1)
    rx0 = int((rng.uniform(0.62, 0.72) if left else rng.uniform(0.1, 0.2)) * W)
    for k in range(8):
        xk = rx0 + int(k * 6 * u)
        cv2.rectangle(img, (xk, int(0.78 * H)), (xk + int(4 * u), int(0.97 * H)), (226.0, 228.0, 230.0), -1)
    return np.clip(img, 0, 255).astype(np.float32)


def _warm_room(W: int, H: int, seed: int) -> np.ndarray:
    """A peach or beige wall, a wooden door and cabinet, a cork board and a terracotta
    pot: hues and saturations of skin in much of the frame."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x5C1A])
    u = W / 320.0
    hsv = np.array([rng.uniform(8, 18), rng.uniform(60, 115), rng.uniform(175, 225)], np.float32)
    wall = cv2.cvtColor(hsv.reshape(1, 1, 3).astype(np.uint8), cv2.COLOR_HSV2BGR).reshape(3).astype(np.float32)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    fall = 1.05 - 0.15 * ((xx - rng.uniform(0.3, 0.7) * W) / W) ** 2 - 0.1 * (yy / H) ** 1.5
    img = wall[None, None, :] * fall[..., None] + 4.0 * _fractal_noise(rng, H, W)[..., None]
    left = rng.random() < 0.5
    # a wooden door with panels
    dx0 = int((rng.uniform(0.03, 0.1) if left else rng.uniform(0.74, 0.8)) * W)
    dx1 = dx0 + int(rng.uniform(0.17, 0.22) * W)
    wood = np.array([60.0, 110.0, 170.0]) * rng.uniform(0.75, 1.05)
    grain = 10.0 * _fractal_noise(rng, H, W, cells=(3, 2), weights=(1.0, 0.5))
    door = np.zeros((H, W), bool)
    door[int(0.06 * H):, dx0:dx1] = True
    img[door] = wood + grain[door][:, None]
    for py0, py1 in ((0.12, 0.45), (0.52, 0.95)):
        cv2.rectangle(img, (dx0 + int(6 * u), int(py0 * H)), (dx1 - int(6 * u), int(py1 * H)),
                      tuple((wood * 0.82).tolist()), max(1, int(2 * u)))
    # a cork board with pinned notes, and a cabinet with a terracotta pot
    bx0 = int((rng.uniform(0.62, 0.7) if left else rng.uniform(0.12, 0.2)) * W)
    bw, bh = int(rng.uniform(0.16, 0.22) * W), int(rng.uniform(0.16, 0.22) * H)
    by0 = int(rng.uniform(0.12, 0.22) * H)
    cork = np.array([90.0, 140.0, 185.0]) * rng.uniform(0.85, 1.0)
    cv2.rectangle(img, (bx0, by0), (bx0 + bw, by0 + bh), tuple(cork.tolist()), -1)
    for _ in range(int(rng.integers(3, 6))):
        nx, ny = bx0 + int(rng.uniform(0.05, 0.7) * bw), by0 + int(rng.uniform(0.05, 0.6) * bh)
        note = tuple(rng.uniform(150, 250, 3).tolist())
        cv2.rectangle(img, (nx, ny), (nx + int(0.22 * bw), ny + int(0.3 * bh)), note, -1)
    cab_y = int(rng.uniform(0.62, 0.7) * H)
    cv2.rectangle(img, (bx0 - int(10 * u), cab_y), (bx0 + bw + int(10 * u), H), tuple((wood * 0.9).tolist()), -1)
    px = bx0 + int(0.5 * bw)
    cv2.ellipse(img, (px, cab_y - int(14 * u)), (int(12 * u), int(14 * u)), 0, 0, 360, (70.0, 105.0, 190.0), -1,
                cv2.LINE_AA)
    return np.clip(img, 0, 255).astype(np.float32)
