"""Colour models from a face detector (thesis 2.4.4.1): the Haar face detector, single
Gaussians over (H, S) for skin and clothes, and the head's ellipse of inertia."""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import numpy as np

from .config import FrontendConfig, FrontendError

Box = tuple[int, int, int, int]  # (x, y, w, h) pixels

HUE_PERIOD = 180.0  # OpenCV's 8-bit hue: 0..179, 2 degrees per unit


@functools.lru_cache(maxsize=1)
def face_cascade() -> cv2.CascadeClassifier:
    path = cv2.data.haarcascades + "haarcascade_frontalface_default.xml"
    cascade = cv2.CascadeClassifier(path)
    if cascade.empty():
        raise FrontendError(
            f"could not load the Haar face cascade {path}; OpenCV 5 dropped it from opencv-python-headless, "
            "install opencv-python-headless<5 or pass face_box=(x, y, w, h) to Frontend.learn"
        )
    return cascade


def detect_faces(frame_bgr: np.ndarray, config: FrontendConfig) -> list[Box]:
    """Frontal faces (x, y, w, h) in frame pixels, largest first.  Frames narrower than
    ``config.face_detect_width`` are upscaled first (the cascade's window is 24 px)."""
    h, w = frame_bgr.shape[:2]
    scale = max(1.0, config.face_detect_width / w)
    grey = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY)
    if scale > 1.0:
        grey = cv2.resize(grey, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_LINEAR)
    grey = cv2.equalizeHist(grey)
    found = face_cascade().detectMultiScale(
        grey, scaleFactor=config.face_scale_factor, minNeighbors=config.face_min_neighbors, minSize=(24, 24)
    )
    boxes = []
    for x, y, bw, bh in np.asarray(found).reshape(-1, 4):
        x0, y0 = int(round(x / scale)), int(round(y / scale))
        x1, y1 = int(round((x + bw) / scale)), int(round((y + bh) / scale))
        boxes.append((x0, y0, x1 - x0, y1 - y0))
    boxes.sort(key=lambda b: -b[2] * b[3])
    return boxes


def skin_prior_fraction(frame_bgr: np.ndarray, box: Box, config: FrontendConfig) -> float:
    """Fraction of the pixels of ``box`` that pass the generic HSV skin prior."""
    x, y, w, h = clip_box(box, frame_bgr.shape[:2])
    if w * h == 0:
        return 0.0
    return float(skin_prior_mask(frame_bgr[y : y + h, x : x + w], config).mean())


def skin_prior_mask(frame_bgr: np.ndarray, config: FrontendConfig) -> np.ndarray:
    """Boolean (H, W): the pixels that pass the generic HSV skin prior."""
    hsv = cv2.cvtColor(np.ascontiguousarray(frame_bgr), cv2.COLOR_BGR2HSV)
    hue, sat, val = (hsv[..., i].astype(np.int32) for i in range(3))
    h0, h1 = config.skin_prior_hue
    in_hue = ((hue >= h0) | (hue <= h1)) if h0 > h1 else ((hue >= h0) & (hue <= h1))
    s0, s1 = config.skin_prior_saturation
    return in_hue & (sat >= s0) & (sat <= s1) & (val >= config.skin_prior_min_value)


def silhouette_head_box(foreground: np.ndarray, frame_bgr: np.ndarray, config: FrontendConfig) -> Box | None:
    """The face found without the face detector: the skin at the top of the silhouette.

    The largest foreground component's vertical axis is the median column of its lower
    half (the trunk); the head is followed from the component's top (the run of pixels
    nearest that axis) down, row by row through the run overlapping the one above, to
    the shoulders (where the run widens past ``1.8`` times the widest row above, or
    past the widest row below a neck); if the head's pixels that pass the generic skin
    prior cover a quarter of it at least, the face is a square of the head's width (its
    widest row) centred on that skin, from the skin's top down and above the shoulders,
    as a face detector frames a face.  For an upright subject whose face the Haar
    cascade misses (turned a little away, dark skin, a small face); None where the top
    of the silhouette is no head (nothing there, hands above the head, no skin)."""
    fg = np.asarray(foreground, bool)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    comp = lab == k
    x0, y0, w, h = (int(v) for v in stats[k, :4])
    if h < 12 or w < 4:
        return None
    ys, xs = np.nonzero(comp[y0 + h // 2:y0 + h])
    axis = float(np.median(xs)) if len(xs) else x0 + w / 2
    # Follow the head down from the top: in the top row the run of pixels nearest the
    # trunk's axis, then in each row the run that overlaps the previous one most (a
    # head leaning off the trunk's axis is followed; before 2026-12-24 the run was the
    # one through the axis, which missed such a head and framed the chest).
    widths, spans = [], []
    prev = None
    for r in range(y0, y0 + h):
        row = np.concatenate([[0], comp[r].astype(np.int8), [0]])
        edges = np.flatnonzero(np.diff(row))
        runs = list(zip(edges[::2].tolist(), edges[1::2].tolist()))
        if prev is None:  # row y0, the component's top: it has pixels
            left, right = min(runs, key=lambda ab: abs(0.5 * (ab[0] + ab[1]) - axis))
        else:
            overlap = [min(b, prev[1]) - max(a, prev[0]) for a, b in runs]
            if not runs or max(overlap) <= 0:
                break  # the run ended (a gap below the head)
            left, right = runs[int(np.argmax(overlap))]
        prev = (left, right)
        widths.append(right - left)
        spans.append((left, right))
        # The shoulders: past 1.8 times the widest row above, or, once a neck (a row
        # narrower than 0.85 times the widest) was passed, past the widest row (where
        # the neck widens smoothly into the shoulders).  The widest row, not the median
        # of the first rows as before 2026-12-24: a head widens from its crown down to
        # the ears, and the median stopped the run half-way down the head.
        head_w = float(max(widths[:-1], default=widths[-1]))
        necked = len(widths) > 2 and min(widths[int(np.argmax(widths[:-1])):-1]) < 0.85 * head_w
        if len(widths) > 4 and (widths[-1] > 1.8 * head_w or (necked and widths[-1] > head_w)):
            widths.pop(), spans.pop()
            break
    else:
        return None  # no shoulders below: the top of the silhouette is no head
    if len(widths) < 4:
        return None
    rows = slice(y0, y0 + len(widths))  # the run starts at the component's top row
    cols = slice(min(a for a, _ in spans), max(b for _, b in spans))
    skin = skin_prior_mask(frame_bgr, config)[rows, cols] & comp[rows, cols]
    if skin.sum() < max(8, 0.25 * comp[rows, cols].sum()):
        return None
    # The box a face detector would give: a square of the head's width centred on the
    # skin, from the top of the skin down, kept above the shoulders.  The skin alone is
    # no face box: where hair, a beard or shading hide part of the face, its bounding
    # box is a strip a few pixels high (10 x 4 px at 160x120 on the development set),
    # and the clothes sample below it then falls on the neck.
    sy, sx = np.nonzero(skin)
    side = max(4, int(max(widths)))
    cx = cols.start + 0.5 * (int(sx.min()) + int(sx.max()) + 1)
    by = min(rows.start + int(sy.min()), max(y0, rows.stop - side))
    return (int(round(cx - side / 2)), by, side, min(side, fg.shape[0] - by))


def clip_box(box: Box, shape: tuple[int, int]) -> Box:
    """The part of ``box`` inside an image of ``shape`` (H, W) (may be empty)."""
    x, y, w, h = box
    x0, y0 = max(0, x), max(0, y)
    x1, y1 = min(shape[1], x + w), min(shape[0], y + h)
    return (x0, y0, max(0, x1 - x0), max(0, y1 - y0))


def box_mask(box: Box, shape: tuple[int, int]) -> np.ndarray:
    x, y, w, h = clip_box(box, shape)
    m = np.zeros(shape, bool)
    m[y : y + h, x : x + w] = True
    return m


def skin_sample_box(face: Box, config: FrontendConfig) -> Box:
    x, y, w, h = face
    fw, fh = config.skin_box
    sw, sh = max(1, int(round(w * fw))), max(1, int(round(h * fh)))
    return (int(round(x + (w - sw) / 2)), int(round(y + (h - sh) / 2)), sw, sh)


def clothes_sample_box(face: Box, config: FrontendConfig) -> Box:
    x, y, w, h = face
    dx, dy, fw, fh = config.clothes_box
    cx, bottom = x + w / 2 + dx * w, y + h + dy * h
    cw, ch = max(1, int(round(fw * w))), max(1, int(round(fh * h)))
    return (int(round(cx - cw / 2)), int(round(bottom)), cw, ch)


@dataclasses.dataclass(frozen=True)
class HSGaussian:
    """A single Gaussian over (H, S) (OpenCV 8-bit HSV).  Hue is circular: it is
    measured as the signed difference to ``hue_mean`` wrapped into [-90, 90)."""

    hue_mean: float
    mean: np.ndarray  # (2,) (centred hue, saturation): the centred hue mean is ~0
    inv_cov: np.ndarray  # (2, 2)
    cov: np.ndarray  # (2, 2)
    n_samples: int

    @staticmethod
    def centred_hue(h: np.ndarray, hue_mean: float) -> np.ndarray:
        half = HUE_PERIOD / 2
        return np.remainder(np.asarray(h, np.float32) - np.float32(hue_mean) + half, HUE_PERIOD) - half

    @staticmethod
    def fit(hs: np.ndarray, *, min_hue_std: float, min_saturation_std: float, trim_iterations: int = 2,
            what: str = "colour") -> "HSGaussian":
        """Fit to samples ``hs`` (N, 2) of (H, S); ``trim_iterations`` rounds drop the
        samples beyond 3 standard deviations and refit (hair, background, shadows)."""
        hs = np.asarray(hs, np.float64).reshape(-1, 2)
        if hs.shape[0] < 10:
            raise FrontendError(
                f"the {what} sample has {hs.shape[0]} pixels (at least 10 needed): the sample box lies outside the "
                "image or outside the foreground; pass a face_box=(x, y, w, h) that frames the face"
            )
        keep = np.ones(hs.shape[0], bool)
        model = None
        for it in range(trim_iterations + 1):
            s = hs[keep]
            ang = s[:, 0] * (2 * math.pi / HUE_PERIOD)
            hue_mean = math.atan2(np.sin(ang).mean(), np.cos(ang).mean()) * HUE_PERIOD / (2 * math.pi)
            hue_mean %= HUE_PERIOD
            v = np.stack([HSGaussian.centred_hue(s[:, 0], hue_mean).astype(np.float64), s[:, 1]], 1)
            mean = v.mean(0)
            cov = np.cov(v.T, bias=True) + np.diag([min_hue_std**2, min_saturation_std**2])
            model = HSGaussian(hue_mean, mean, np.linalg.inv(cov), cov, int(keep.sum()))
            if it == trim_iterations:
                break
            new_keep = model.mahalanobis_sq_samples(hs) <= 9.0
            if new_keep.sum() < 10 or np.array_equal(new_keep, keep):
                break
            keep = new_keep
        return model

    def mahalanobis_sq_samples(self, hs: np.ndarray) -> np.ndarray:
        hs = np.asarray(hs, np.float64)
        d = np.stack([self.centred_hue(hs[:, 0], self.hue_mean) - self.mean[0], hs[:, 1] - self.mean[1]], 1)
        return np.einsum("ni,ij,nj->n", d, self.inv_cov, d)

    def mahalanobis_sq(self, hsv: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of every pixel of an (H, W, 3) HSV image, float32."""
        dh = self.centred_hue(hsv[..., 0], self.hue_mean) - np.float32(self.mean[0])
        ds = hsv[..., 1].astype(np.float32) - np.float32(self.mean[1])
        a, b, c = (np.float32(self.inv_cov[0, 0]), np.float32(self.inv_cov[0, 1]), np.float32(self.inv_cov[1, 1]))
        return a * dh * dh + 2.0 * b * dh * ds + c * ds * ds

    def probability(self, hsv: np.ndarray) -> np.ndarray:
        """The Gaussian scaled to 1 at its mean, exp(-m^2/2) (2.3, 2.4 up to a constant)."""
        return np.exp(-0.5 * self.mahalanobis_sq(hsv))


@dataclasses.dataclass(frozen=True)
class Ellipse:
    """An ellipse in pixels: centre (x, y), semi-axes (a >= b), angle of the a axis
    (degrees, cv2.ellipse convention, y down)."""

    centre: tuple[float, float]
    axes: tuple[float, float]
    angle_deg: float

    @staticmethod
    def of_inertia(mask: np.ndarray) -> "Ellipse":
        """The ellipse with the same centroid and second moments as the pixels of
        ``mask`` (semi-axes 2 sqrt(eigenvalues): exact for a filled ellipse)."""
        m = cv2.moments(mask.astype(np.uint8), binaryImage=True)
        if m["m00"] < 5:
            raise FrontendError(
                f"only {int(m['m00'])} skin pixels in the face box: cannot fit the head ellipse; "
                "pass a face_box=(x, y, w, h) that frames the face, or check the lighting"
            )
        cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
        cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
        evals, evecs = np.linalg.eigh(cov)
        a, b = 2.0 * math.sqrt(max(evals[1], 1e-6)), 2.0 * math.sqrt(max(evals[0], 1e-6))
        angle = math.degrees(math.atan2(evecs[1, 1], evecs[0, 1]))
        return Ellipse((cx, cy), (a, b), angle)

    def scaled(self, s: float) -> "Ellipse":
        return Ellipse(self.centre, (self.axes[0] * s, self.axes[1] * s), self.angle_deg)

    def moved_to(self, centre: tuple[float, float]) -> "Ellipse":
        return Ellipse(centre, self.axes, self.angle_deg)

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        """Filled ellipse, bool (H, W) (rasterised by cv2.ellipse, 1/16 px precision)."""
        m = np.zeros(shape, np.uint8)
        sh = 4
        c = (int(round(self.centre[0] * 16)), int(round(self.centre[1] * 16)))
        ax = (max(1, int(round(self.axes[0] * 16))), max(1, int(round(self.axes[1] * 16))))
        cv2.ellipse(m, c, ax, self.angle_deg, 0, 360, 1, thickness=-1, lineType=cv2.LINE_8, shift=sh)
        return m.astype(bool)

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Exact membership of points (x, y)."""
        t = math.radians(self.angle_deg)
        dx, dy = np.asarray(x) - self.centre[0], np.asarray(y) - self.centre[1]
        u = dx * math.cos(t) + dy * math.sin(t)
        v = -dx * math.sin(t) + dy * math.cos(t)
        return (u / self.axes[0]) ** 2 + (v / self.axes[1]) ** 2 <= 1.0
