"""Background subtraction (thesis 3.4): the gradient-orientation + chrominance model and
the thesis's two comparisons, the naive RGB difference and OpenCV's MOG2."""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from .config import BackgroundMethod, FrontendConfig
from .deriche import deriche_gradient

_TWO_PI = 2.0 * math.pi
#: grey levels added to the luminance before its log ratio (dark pixels' noise)
_LUMA_OFFSET = 4.0


class FrameFeatures(NamedTuple):
    """Per-pixel features of one BGR frame, computed once and shared by the steps."""

    ycrcb: np.ndarray  # (H, W, 3) uint8
    cr: np.ndarray  # (H, W) uint8, contiguous
    cb: np.ndarray
    gx: np.ndarray  # (H, W) float32 Deriche gradient of Y, grey levels / px
    gy: np.ndarray
    magnitude: np.ndarray  # (H, W) float32
    angle: np.ndarray  # (H, W) float32 radians in [0, 2 pi), atan2(gy, gx) (y down)


def frame_features(frame_bgr: np.ndarray, config: FrontendConfig) -> FrameFeatures:
    ycrcb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2YCrCb)
    y, cr, cb = cv2.split(ycrcb)
    gx, gy = deriche_gradient(y, config.deriche_alpha, config.deriche_tol)
    mag, ang = cv2.cartToPolar(gx, gy)
    return FrameFeatures(ycrcb, cr, cb, gx, gy, mag, ang)


def structuring_element(size: int) -> np.ndarray | None:
    return None if size <= 0 else cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def open_close(mask: np.ndarray, open_px: int, close_px: int) -> np.ndarray:
    """Morphological opening (drops specks) then closing (fills small holes), bool."""
    m = mask.astype(np.uint8)
    if open_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, structuring_element(open_px))
    if close_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, structuring_element(close_px))
    return m.astype(bool)


class GradientChromaModel:
    """Thesis 3.4.1-3.4.2.  Per pixel s, from N_B empty-scene frames:

    * orientation theta(s) = atan2(Gy, Gx) of the Deriche gradient of Y: a wrapped
      Gaussian, mean = circular mean, variance = -2 ln R (R the mean resultant length of
      the unit gradient vectors), floored; plus the mean gradient magnitude.  Only
      pixels whose mean gradient is at least ``min_gradient`` and whose orientation
      standard deviation is at most ``max_orientation_std_rad`` use orientation;
    * chrominance C(s) = (Cr, Cb): mean and 2x2 covariance (+ floor^2 on the diagonal).

    ``background_probability`` = max(p_theta, p_C) with each p = exp(-m^2/2); the
    orientation term is 0 (no evidence) where the background's mean gradient or the
    frame's gradient is weaker than ``min_gradient`` (orientation is noise there).
    """

    def __init__(self, config: FrontendConfig):
        self.config = config
        self.shape: tuple[int, int] | None = None

    def learn(self, frames: np.ndarray, features: list[FrameFeatures] | None = None) -> None:
        cfg = self.config
        if features is None:
            features = [frame_features(f, cfg) for f in frames]
        n = len(features)
        ux = np.zeros(features[0].gx.shape, np.float64)
        uy = np.zeros_like(ux)
        mag = np.zeros_like(ux)
        c = np.zeros(ux.shape + (2,), np.float64)
        cc = np.zeros(ux.shape + (3,), np.float64)
        for f in features:
            m = np.maximum(f.magnitude, 1e-6)
            ux += f.gx / m
            uy += f.gy / m
            mag += f.magnitude
            crcb = f.ycrcb[..., 1:].astype(np.float64)
            c += crcb
            cc += np.stack([crcb[..., 0] ** 2, crcb[..., 0] * crcb[..., 1], crcb[..., 1] ** 2], -1)
        ux, uy, mag, c, cc = ux / n, uy / n, mag / n, c / n, cc / n
        resultant = np.clip(np.hypot(ux, uy), 1e-12, 1.0)
        var_theta = np.maximum(-2.0 * np.log(resultant), cfg.min_orientation_std_rad**2)
        self.theta_mean = np.mod(np.arctan2(uy, ux), _TWO_PI).astype(np.float32)
        self.theta_inv_var = (1.0 / var_theta).astype(np.float32)
        self.strong = (mag >= cfg.min_gradient) & (var_theta <= cfg.max_orientation_std_rad**2)
        self.mean_magnitude = mag.astype(np.float32)
        floor = cfg.min_chroma_std**2
        var_r = cc[..., 0] - c[..., 0] ** 2 + floor
        cov = cc[..., 1] - c[..., 0] * c[..., 1]
        var_b = cc[..., 2] - c[..., 1] ** 2 + floor
        det = var_r * var_b - cov**2
        self.chroma_mean = c.astype(np.float32)
        self.chroma_mean_cr = np.ascontiguousarray(self.chroma_mean[..., 0])
        self.chroma_mean_cb = np.ascontiguousarray(self.chroma_mean[..., 1])
        self.chroma_inv = np.stack([var_b / det, -cov / det, var_r / det], 0).astype(np.float32)
        self._two_b = np.ascontiguousarray(2.0 * self.chroma_inv[1])
        luma = np.mean([f.ycrcb[..., 0] for f in features], axis=0, dtype=np.float64)
        self.log_luma = np.log(luma + _LUMA_OFFSET).astype(np.float32)
        self.shape = ux.shape

    def mahalanobis_sq(self, f: FrameFeatures) -> tuple[np.ndarray, np.ndarray]:
        """Squared Mahalanobis distances (orientation, chrominance), float32 (H, W);
        the orientation one is +inf where orientation gives no evidence.  (OpenCV
        element-wise ops: several times faster than the NumPy equivalents.)"""
        d = cv2.absdiff(f.angle, self.theta_mean)  # both in [0, 2 pi)
        d = cv2.min(d, cv2.subtract(_TWO_PI, d))  # wrapped |difference|
        m_theta = cv2.multiply(cv2.multiply(d, d), self.theta_inv_var)
        usable = self.strong & (f.magnitude >= self.config.min_gradient)
        np.copyto(m_theta, np.float32(np.inf), where=~usable)
        cr = cv2.subtract(f.cr, self.chroma_mean_cr, dtype=cv2.CV_32F)
        cb = cv2.subtract(f.cb, self.chroma_mean_cb, dtype=cv2.CV_32F)
        a, b, c = self.chroma_inv
        m_c = cv2.multiply(cv2.multiply(cr, cr), a)
        m_c += cv2.multiply(cv2.multiply(cr, cb), self._two_b)
        m_c += cv2.multiply(cv2.multiply(cb, cb), c)
        return m_theta, m_c

    def background_probability(self, f: FrameFeatures) -> np.ndarray:
        """p_b(s) = max(p_theta(s), p_C(s)) (3.12), each Gaussian scaled to 1 at its mean."""
        m_theta, m_c = self.mahalanobis_sq(f)
        return np.exp(-0.5 * np.minimum(m_theta, m_c))

    def raw_foreground(self, frame: np.ndarray, f: FrameFeatures | None = None) -> np.ndarray:
        """Foreground where neither the orientation nor the chrominance matches the
        background; with ``luminance_threshold`` the chrominance's match counts only
        where the brightness did not change either (:meth:`luminance_changed`)."""
        cfg = self.config
        if f is None:
            f = frame_features(frame, cfg)
        m_theta, m_c = self.mahalanobis_sq(f)
        limit = cfg.mahalanobis_sq(cfg.background_threshold)
        if cfg.luminance_threshold <= 0:  # the thesis's model
            return cv2.min(m_theta, m_c) > limit
        by_orientation, by_chroma = m_theta <= limit, m_c <= limit
        by_chroma &= ~self.luminance_changed(f, by_orientation, by_chroma)
        return ~(by_orientation | by_chroma)

    def luminance_changed(self, f: FrameFeatures, by_orientation: np.ndarray, by_chroma: np.ndarray) -> np.ndarray:
        """Where the frame's brightness departs from the empty scene's by more than
        ``luminance_threshold`` in log ratio, after the light's gain.  The gain starts
        as the median log ratio of the pixels the orientation or the chrominance calls
        background; then, twice, as the local mean (normalised convolution, a Gaussian
        of ``luminance_gain_sigma_px``) over the pixels the orientation calls background
        (illumination-invariant: always trusted) and those the chrominance calls
        background whose brightness did not change.  A grey shirt before a grey wall has
        the wall's chrominance but not its brightness; a light switched on changes the
        gain of the background around it too.  bool (H, W)."""
        cfg = self.config
        log_ratio = np.log(f.ycrcb[..., 0].astype(np.float32) + _LUMA_OFFSET) - self.log_luma
        background = by_orientation | by_chroma
        if not background.any():
            return np.zeros_like(background)
        height, width = background.shape
        sigma = cfg.luminance_gain_sigma_px * width / 160.0
        # the gain is smooth: computed on a grid `step` times coarser (sigma about 5 cells),
        # with two box filters whose variance (w^2 - 1) / 6 is the Gaussian's (OpenCV's box
        # filter costs the same at any width), and interpolated back
        step = max(1, int(sigma // 5))
        coarse = (max(1, width // step), max(1, height // step))
        box = max(1, int(round(math.sqrt(6.0 * (sigma / step) ** 2 + 1.0)))) | 1  # odd: centred

        def smooth(a):
            a = cv2.resize(a, coarse, interpolation=cv2.INTER_AREA)
            for _ in range(2):
                a = cv2.boxFilter(a, -1, (box, box), borderType=cv2.BORDER_REPLICATE)
            return a

        sample = background[::4, ::4]  # the median of every 16th pixel: a start, refined below
        overall = np.float32(np.median(log_ratio[::4, ::4][sample] if sample.any() else log_ratio[background]))
        changed = np.abs(log_ratio - overall) > cfg.luminance_threshold
        for _ in range(2):
            weight = (by_orientation | (by_chroma & ~changed)).astype(np.float32)
            mass = smooth(weight)
            gain = smooth(log_ratio * weight) / np.maximum(mass, 1e-3)
            gain[mass <= 1e-3] = overall  # no trusted pixel within reach
            gain = cv2.resize(gain, (width, height), interpolation=cv2.INTER_LINEAR)
            changed = np.abs(log_ratio - gain) > cfg.luminance_threshold
        return changed

    def new_edges(self, f: FrameFeatures) -> np.ndarray:
        """Thin edges (Canny on the frame's Deriche gradient, hysteresis at half and all
        of ``new_edge_gradient``) where the empty scene was flat (mean gradient below
        ``min_gradient``): an outline where there was none, bool (H, W)."""
        from .edges import gradient_edges

        g = self.config.new_edge_gradient
        return gradient_edges(f.gx, f.gy, 0.5 * g, g) & (self.mean_magnitude < self.config.min_gradient)


class RgbDifferenceModel:
    """The naive comparison: largest |B, G, R difference| to the mean background frame
    above ``rgb_threshold``."""

    def __init__(self, config: FrontendConfig):
        self.config = config
        self.shape: tuple[int, int] | None = None

    def learn(self, frames: np.ndarray, features=None) -> None:
        self.reference = np.clip(np.rint(np.mean(frames, axis=0)), 0, 255).astype(np.uint8)
        self.shape = self.reference.shape[:2]

    def raw_foreground(self, frame: np.ndarray, f: FrameFeatures | None = None) -> np.ndarray:
        b, g, r = cv2.split(cv2.absdiff(frame, self.reference))
        return cv2.max(cv2.max(b, g), r) > self.config.rgb_threshold


class Mog2Model:
    """Zivkovic's adaptive Gaussian mixture (OpenCV MOG2), trained on the background
    frames; it keeps learning on every frame it sees (``mog2_learning_rate``), so its
    ``raw_foreground`` changes its state.  Shadow pixels count as background."""

    def __init__(self, config: FrontendConfig):
        self.config = config
        self.shape: tuple[int, int] | None = None

    def learn(self, frames: np.ndarray, features=None) -> None:
        cfg = self.config
        self.mog = cv2.createBackgroundSubtractorMOG2(
            history=cfg.mog2_history, varThreshold=cfg.mog2_var_threshold, detectShadows=cfg.mog2_detect_shadows
        )
        for fr in frames:
            self.mog.apply(fr, learningRate=-1)
        self.shape = frames[0].shape[:2]

    def raw_foreground(self, frame: np.ndarray, f: FrameFeatures | None = None) -> np.ndarray:
        return self.mog.apply(frame, learningRate=self.config.mog2_learning_rate) == 255


BackgroundModel = GradientChromaModel | RgbDifferenceModel | Mog2Model

_MODELS = {
    BackgroundMethod.GRADIENT_CHROMA: GradientChromaModel,
    BackgroundMethod.RGB_DIFFERENCE: RgbDifferenceModel,
    BackgroundMethod.MOG2: Mog2Model,
}


def make_background_model(config: FrontendConfig) -> BackgroundModel:
    return _MODELS[config.background_method](config)


def temporal_grey_std(frames: np.ndarray) -> np.ndarray:
    """Per-pixel standard deviation of the grey level over the frames, float32 (H, W)."""
    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]).astype(np.float32)
    return grey.std(axis=0)
