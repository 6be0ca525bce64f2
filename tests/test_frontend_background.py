"""Background models (thesis 3.4): the per-pixel Gaussians, the foreground of a pasted
object for the three methods, the weak-gradient rule and illumination robustness."""

import math

import cv2
import numpy as np
import pytest

from jaxmocap.frontend import (
    BackgroundMethod,
    FrameFeatures,
    FrontendConfig,
    GradientChromaModel,
    Mog2Model,
    RgbDifferenceModel,
    frame_features,
    open_close,
)
from jaxmocap.frontend.toyscene import toy_frames


def _features(ycrcb, gx, gy):
    mag, ang = cv2.cartToPolar(gx.astype(np.float32), gy.astype(np.float32))
    ycrcb = ycrcb.astype(np.uint8)
    _, cr, cb = cv2.split(ycrcb)
    return FrameFeatures(ycrcb, cr, cb, gx.astype(np.float32), gy.astype(np.float32), mag, ang)


def test_chroma_gaussian_is_learned():
    rng = np.random.default_rng(0)
    n, h, w = 400, 4, 5
    mean = np.array([150.0, 100.0])
    cov = np.array([[16.0, 6.0], [6.0, 9.0]])
    crcb = rng.multivariate_normal(mean, cov, size=(n, h, w))
    feats = []
    for t in range(n):
        ycrcb = np.concatenate([np.full((h, w, 1), 128.0), np.rint(crcb[t])], -1)
        z = np.zeros((h, w))
        feats.append(_features(ycrcb, z, z))
    cfg = FrontendConfig(min_chroma_std=1e-3)
    m = GradientChromaModel(cfg)
    m.learn(None, feats)
    np.testing.assert_allclose(m.chroma_mean, np.broadcast_to(mean, (h, w, 2)), atol=0.6)
    a, b, c = m.chroma_inv
    inv = np.linalg.inv(cov + np.eye(2) / 12)  # rounding to integers adds 1/12 variance
    np.testing.assert_allclose(a, inv[0, 0], rtol=0.25)
    np.testing.assert_allclose(b, inv[0, 1], rtol=0.4, atol=0.01)
    np.testing.assert_allclose(c, inv[1, 1], rtol=0.25)


def test_orientation_gaussian_wraps_around_pi():
    rng = np.random.default_rng(1)
    n, h, w = 300, 3, 3
    sigma = 0.2
    ang = math.pi + rng.normal(0, sigma, (n, h, w))  # straddles the +-pi cut
    feats = [_features(np.full((h, w, 3), 128.0), 5 * np.cos(ang[t]), 5 * np.sin(ang[t])) for t in range(n)]
    m = GradientChromaModel(FrontendConfig(min_orientation_std_rad=0.01))
    m.learn(None, feats)
    d = np.angle(np.exp(1j * (m.theta_mean - math.pi)))
    assert np.abs(d).max() < 0.05
    np.testing.assert_allclose(1 / np.sqrt(m.theta_inv_var), sigma, rtol=0.2)
    assert m.strong.all()
    # the orientation feature of a test frame: 1 sigma away -> m^2 ~ 1, across the cut
    test = _features(np.full((h, w, 3), 128.0), 5 * np.cos(np.full((h, w), -math.pi + sigma)),
                     5 * np.sin(np.full((h, w), -math.pi + sigma)))
    m_theta, _ = m.mahalanobis_sq(test)
    np.testing.assert_allclose(m_theta, 1.0, rtol=0.45)


def test_weak_gradients_give_no_orientation_evidence():
    h, w = 4, 4
    cfg = FrontendConfig(min_gradient=1.0, min_orientation_std_rad=0.1)
    grey = np.full((h, w, 3), 128.0)
    strong = [_features(grey, np.full((h, w), 3.0), np.zeros((h, w))) for _ in range(5)]
    weak = [_features(grey, np.full((h, w), 0.3), np.zeros((h, w))) for _ in range(5)]
    ms, mw = GradientChromaModel(cfg), GradientChromaModel(cfg)
    ms.learn(None, strong)
    mw.learn(None, weak)
    assert ms.strong.all() and not mw.strong.any()
    same_strong = _features(grey, np.full((h, w), 3.0), np.zeros((h, w)))
    same_weak = _features(grey, np.full((h, w), 0.3), np.zeros((h, w)))
    assert np.all(ms.mahalanobis_sq(same_strong)[0] < 1e-6)
    assert np.all(np.isinf(ms.mahalanobis_sq(same_weak)[0]))  # the background edge vanished
    assert np.all(np.isinf(mw.mahalanobis_sq(same_strong)[0]))  # a new edge
    assert np.all(np.isinf(mw.mahalanobis_sq(same_weak)[0]))  # flat on flat: chroma decides
    # inconsistent orientations (uniform over the circle) are not used either
    rng = np.random.default_rng(0)
    rand = [_features(grey, *(3 * f(rng.uniform(0, 2 * np.pi, (h, w))) for f in (np.cos, np.sin))) for _ in range(50)]
    mr = GradientChromaModel(cfg)
    mr.learn(None, rand)
    assert not mr.strong.any()


def _scene(method, **cfg_kw):
    bg, _ = toy_frames(12, person=False, seed=1)
    cfg = FrontendConfig(background_method=method, **cfg_kw)
    model = {BackgroundMethod.GRADIENT_CHROMA: GradientChromaModel, BackgroundMethod.RGB_DIFFERENCE: RgbDifferenceModel,
             BackgroundMethod.MOG2: Mog2Model}[method](cfg)
    model.learn(bg)
    return cfg, model


def _pr(mask, truth):
    tp = (mask & truth).sum()
    return tp / max(mask.sum(), 1), tp / truth.sum()


@pytest.mark.parametrize("method", list(BackgroundMethod))
def test_foreground_of_pasted_person(method):
    cfg, model = _scene(method)
    frames, maps = toy_frames(1, seed=7)
    fg = open_close(model.raw_foreground(frames[0], frame_features(frames[0], cfg)), cfg.open_px, cfg.close_px)
    p, r = _pr(fg, maps[0] > 0)
    assert p > 0.93 and r > 0.9, (method, p, r)
    # the empty scene stays empty
    empty, _ = toy_frames(1, seed=8, person=False)
    raw = model.raw_foreground(empty[0], frame_features(empty[0], cfg))
    assert open_close(raw, cfg.open_px, cfg.close_px).mean() < 0.01


def test_background_probability_is_max_of_the_two():
    cfg, model = _scene(BackgroundMethod.GRADIENT_CHROMA, luminance_threshold=0.0)  # the thesis's model
    frames, maps = toy_frames(1, seed=7)
    f = frame_features(frames[0], cfg)
    p = model.background_probability(f)
    m_theta, m_c = model.mahalanobis_sq(f)
    np.testing.assert_allclose(p, np.maximum(np.exp(-m_theta / 2), np.exp(-m_c / 2)), rtol=1e-5, atol=1e-30)
    assert p[maps[0] == 0].mean() > 0.3 and p[maps[0] > 0].mean() < 0.1
    np.testing.assert_array_equal(model.raw_foreground(frames[0], f), p < cfg.background_threshold)


def test_gradient_chroma_beats_rgb_difference_under_a_brightness_change():
    """The thesis's claim (Figure 3-6) on a drawn scene: a uniform 30% brighter scene
    floods the naive difference, far less so the gradient + chrominance model."""
    frames, maps = toy_frames(1, seed=7, gain_bgr=(1.3, 1.3, 1.3))
    truth = maps[0] > 0
    out = {}
    for method in (BackgroundMethod.GRADIENT_CHROMA, BackgroundMethod.RGB_DIFFERENCE):
        cfg, model = _scene(method)
        fg = open_close(model.raw_foreground(frames[0], frame_features(frames[0], cfg)), cfg.open_px, cfg.close_px)
        out[method] = _pr(fg, truth)
    p_ours, r_ours = out[BackgroundMethod.GRADIENT_CHROMA]
    p_rgb, r_rgb = out[BackgroundMethod.RGB_DIFFERENCE]
    assert r_ours > 0.9 and r_rgb > 0.9
    assert p_rgb < 0.5 and p_ours > p_rgb + 0.25


def test_open_close_removes_specks_and_fills_holes():
    m = np.zeros((40, 40), bool)
    m[10:30, 10:30] = True
    m[20, 20] = False  # a hole
    m[2, 2] = True  # a speck
    out = open_close(m, 3, 5)
    assert out[20, 20] and not out[2, 2]
    assert abs(int(out.sum()) - 400) < 20


def _grey_wall(h=60, w=80, level=150, n=10, seed=0):
    """Flat grey empty-scene frames (sensor noise of 1.5 levels), BGR uint8."""
    rng = np.random.default_rng(seed)
    return np.clip(np.rint(level + rng.normal(0, 1.5, (n, h, w, 3))), 0, 255).astype(np.uint8)


def test_luminance_finds_a_grey_shirt_before_a_grey_wall():
    """A darker grey patch has the wall's chrominance and no texture: the thesis's model
    (orientation + chrominance) calls it background, the luminance term foreground."""
    bg = _grey_wall()
    frame = _grey_wall(n=1, seed=1)[0]
    frame[15:45, 25:55] = np.clip(frame[15:45, 25:55].astype(int) - 45, 0, 255).astype(np.uint8)  # 30% darker
    truth = np.zeros(frame.shape[:2], bool)
    truth[15:45, 25:55] = True
    found = {}
    for threshold in (0.0, 0.2):
        cfg = FrontendConfig(luminance_threshold=threshold)
        model = GradientChromaModel(cfg)
        model.learn(bg)
        found[threshold] = open_close(model.raw_foreground(frame), cfg.open_px, 0)
    assert found[0.0][truth].mean() < 0.3  # only the patch's outline (orientation) is found
    p, r = _pr(found[0.2], truth)
    assert p > 0.95 and r > 0.9, (p, r)


@pytest.mark.parametrize("gain", ["global", "ramp"])
def test_luminance_follows_the_light(gain):
    """A light 40% brighter over the whole scene, or a smooth ramp of brightness across
    it, is absorbed by the local gain: nothing becomes foreground; the shirt before the
    wall is still found under the brighter light."""
    bg = _grey_wall(level=120)
    frame = _grey_wall(n=1, level=120, seed=2)[0].astype(np.float64)
    h, w = frame.shape[:2]
    scale = 1.4 if gain == "global" else np.linspace(0.8, 1.3, w)[None, :, None]
    cfg = FrontendConfig(luminance_threshold=0.2)
    model = GradientChromaModel(cfg)
    model.learn(bg)
    lit = np.clip(np.rint(frame * scale), 0, 255).astype(np.uint8)
    assert open_close(model.raw_foreground(lit), cfg.open_px, 0).mean() < 0.01
    shirt = frame.copy()
    shirt[15:45, 25:55] *= 0.65
    fg = open_close(model.raw_foreground(np.clip(np.rint(shirt * scale), 0, 255).astype(np.uint8)), cfg.open_px, 0)
    assert fg[20:40, 30:50].mean() > 0.95 and fg[:, :15].mean() < 0.01


def test_luminance_settings_are_checked():
    with pytest.raises(ValueError, match="luminance_threshold"):
        FrontendConfig(luminance_threshold=-0.1)
    with pytest.raises(ValueError, match="luminance_gain_sigma_px"):
        FrontendConfig(luminance_gain_sigma_px=0.0)
