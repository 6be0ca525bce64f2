"""Colour models (thesis 2.4.4.1): (H, S) Gaussians with circular hue, the ellipse of
inertia, skin/clothes segmentation and the face detector's negatives."""

import math

import cv2
import numpy as np
import pytest

from jaxmocap.frontend import Ellipse, FrontendConfig, FrontendError, HSGaussian, Unmatched, detect_faces, skin_and_clothes
from jaxmocap.frontend.colour import clothes_sample_box, skin_sample_box


def _fit(hs, **kw):
    return HSGaussian.fit(hs, min_hue_std=kw.pop("min_hue_std", 0.01), min_saturation_std=kw.pop("min_s", 0.01), **kw)


def test_gaussian_recovers_mean_and_covariance():
    rng = np.random.default_rng(0)
    cov = np.array([[9.0, 4.0], [4.0, 25.0]])
    hs = rng.multivariate_normal([60.0, 120.0], cov, 5000)
    g = _fit(hs, trim_iterations=0)
    assert abs(g.hue_mean - 60.0) < 0.3 and abs(g.mean[1] - 120.0) < 0.3 and abs(g.mean[0]) < 0.3
    np.testing.assert_allclose(g.cov, cov, rtol=0.1, atol=0.5)


def test_hue_wraps_around():
    """Reddish samples straddle hue 0 == 180: the mean is ~0, not ~90, the spread small."""
    rng = np.random.default_rng(1)
    h = np.mod(rng.normal(0.0, 3.0, 2000), 180.0)
    s = rng.normal(150, 10, 2000)
    g = _fit(np.stack([h, s], 1), trim_iterations=0)
    assert min(g.hue_mean, 180 - g.hue_mean) < 0.5
    assert abs(math.sqrt(g.cov[0, 0]) - 3.0) < 0.3
    # pixels at hue 178 and 2 are both one-ish sigma away, hue 90 is far
    hsv = np.array([[[178, 150, 0], [2, 150, 0], [90, 150, 0]]], np.uint8)
    m = g.mahalanobis_sq(hsv)[0]
    assert m[0] < 2 and m[1] < 2 and m[2] > 100


def test_trimming_drops_outliers():
    rng = np.random.default_rng(2)
    good = rng.multivariate_normal([20.0, 140.0], np.diag([4.0, 36.0]), 800)
    bad = rng.multivariate_normal([110.0, 40.0], np.diag([4.0, 36.0]), 150)  # hair, background
    hs = np.concatenate([good, bad])
    loose, tight = _fit(hs, trim_iterations=0), _fit(hs, trim_iterations=3)
    assert abs(tight.hue_mean - 20.0) < 0.5 and abs(tight.mean[1] - 140.0) < 1.0
    assert tight.cov[0, 0] < 6 and loose.cov[0, 0] > 100
    assert tight.n_samples < 900


def test_too_small_sample_is_an_error():
    with pytest.raises(FrontendError, match="face_box"):
        _fit(np.zeros((3, 2)), what="skin")


@pytest.mark.parametrize("angle", [0.0, 30.0, 100.0])
def test_ellipse_of_inertia(angle):
    m = np.zeros((120, 160), np.uint8)
    cv2.ellipse(m, (80, 60), (30, 14), angle, 0, 360, 1, -1)
    e = Ellipse.of_inertia(m.astype(bool))
    assert abs(e.centre[0] - 80) < 0.1 and abs(e.centre[1] - 60) < 0.1
    assert abs(e.axes[0] - 30) < 0.8 and abs(e.axes[1] - 14) < 0.8
    assert abs(np.angle(np.exp(2j * np.deg2rad(e.angle_deg - angle)))) < 0.02
    # its mask covers the same pixels
    mask = e.mask(m.shape)
    iou = (mask & m.astype(bool)).sum() / (mask | m.astype(bool)).sum()
    assert iou > 0.95
    yy, xx = np.nonzero(m)
    assert e.scaled(1.05).contains(xx, yy).all()


def test_ellipse_needs_pixels():
    with pytest.raises(FrontendError, match="skin pixels"):
        Ellipse.of_inertia(np.zeros((10, 10), bool))


def test_skin_and_clothes_masks():
    rng = np.random.default_rng(3)
    skin = _fit(np.stack([rng.normal(12, 2, 500), rng.normal(130, 8, 500)], 1), min_hue_std=1, min_s=1)
    clothes = _fit(np.stack([rng.normal(115, 2, 500), rng.normal(200, 8, 500)], 1), min_hue_std=1, min_s=1)
    hsv = np.zeros((1, 4, 3), np.uint8)
    hsv[0, :, :2] = [[12, 130], [115, 200], [60, 60], [13, 135]]
    fg = np.array([[True, True, True, False]])
    s, c = skin_and_clothes(hsv, fg, skin, clothes, FrontendConfig(unmatched=Unmatched.BACKGROUND))
    assert s.tolist() == [[True, False, False, False]] and c.tolist() == [[False, True, False, False]]
    s, c = skin_and_clothes(hsv, fg, skin, clothes, FrontendConfig(unmatched=Unmatched.NEAREST))
    assert (s | c).tolist() == [fg[0].tolist()] and not (s & c).any()


def test_sample_boxes_follow_the_face():
    cfg = FrontendConfig()
    face = (40, 20, 20, 24)
    x, y, w, h = skin_sample_box(face, cfg)
    assert 40 <= x and x + w <= 60 and 20 <= y and y + h <= 44
    x, y, w, h = clothes_sample_box(face, cfg)
    assert y >= 44 and abs((x + w / 2) - 50) <= 1


def test_no_face_on_a_plain_scene():
    # (on busy textures the cascade does fire: Frontend.learn keeps only detections on
    # the foreground, see test_frontend.py)
    yy, xx = np.mgrid[0:120, 0:160]
    img = np.stack([xx, yy, 255 - xx], -1).astype(np.uint8)
    assert detect_faces(img, FrontendConfig()) == []


def test_colour_table_equals_the_gaussians():
    from jaxmocap.frontend.segment import colour_table, skin_and_clothes_from_table

    rng = np.random.default_rng(4)
    skin = _fit(np.stack([np.mod(rng.normal(2, 3, 500), 180), rng.normal(130, 8, 500)], 1), min_hue_std=1, min_s=1)
    clothes = _fit(np.stack([rng.normal(115, 2, 500), rng.normal(200, 8, 500)], 1), min_hue_std=1, min_s=1)
    hsv = np.stack([rng.integers(0, 180, (60, 80)), rng.integers(0, 256, (60, 80)), rng.integers(0, 256, (60, 80))], -1)
    hsv = hsv.astype(np.uint8)
    fg = rng.random((60, 80)) < 0.7
    for unmatched in Unmatched:
        cfg = FrontendConfig(unmatched=unmatched)
        a = skin_and_clothes(hsv, fg, skin, clothes, cfg)
        b = skin_and_clothes_from_table(hsv, fg, colour_table(skin, clothes, cfg))
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("skin_rows", [None, 4])
def test_silhouette_head_box_is_a_face_sized_square_on_the_head(skin_rows):
    # the toy person's head (an ellipse 22 px wide, rows 13-41, shoulders from row 48);
    # with skin_rows, hair above and a dark beard below leave a strip of 4 skin rows:
    # the box stays a square of the head's width on the head, not a 4-px strip, so that
    # the clothes sample below it reaches the clothes
    from jaxmocap.body import BACKGROUND, CLOTHES
    from jaxmocap.frontend.colour import silhouette_head_box
    from jaxmocap.frontend.toyscene import toy_person

    cfg = FrontendConfig()
    colour, cm = toy_person()
    if skin_rows is not None:
        colour[:22] = np.where((cm[:22] != BACKGROUND)[..., None], (20, 25, 30), colour[:22])
        colour[22 + skin_rows:48] = np.where((cm[22 + skin_rows:48] != BACKGROUND)[..., None], (25, 30, 40),
                                             colour[22 + skin_rows:48])
    frame = np.clip(colour, 0, 255).astype(np.uint8)
    box = silhouette_head_box(cm != BACKGROUND, frame, cfg)
    assert box is not None
    x, y, w, h = box
    assert w == h and 18 <= w <= 24, box
    assert abs(x + w / 2 - 80) <= 2 and 12 <= y and y + h <= 48, box
    cx, cy, cw, ch = clothes_sample_box(box, cfg)
    assert (cm[cy:cy + ch, cx:cx + cw] == CLOTHES).mean() > 0.9


def test_silhouette_head_box_follows_a_head_leaning_off_the_trunks_axis():
    # the toy person's head above its chin shifted 14 px sideways: no head pixel lies on
    # the trunk's axis above row 36; the box is on the head, not on the neck below it
    from jaxmocap.body import BACKGROUND
    from jaxmocap.frontend.colour import silhouette_head_box
    from jaxmocap.frontend.toyscene import toy_person

    colour, cm = toy_person()
    colour[:36], cm[:36] = np.roll(colour[:36], 14, axis=1), np.roll(cm[:36], 14, axis=1)
    assert not (cm[:36, 78:83] != BACKGROUND).any()
    box = silhouette_head_box(cm != BACKGROUND, np.clip(colour, 0, 255).astype(np.uint8), FrontendConfig())
    assert box is not None
    x, y, w, h = box
    assert y <= 16 and 86 <= x + w / 2 <= 98 and w == h and 18 <= w <= 26, box


def test_silhouette_head_box_needs_shoulders_below_the_head():
    # a skin-coloured blob with no wider part below it (a hand, an arm) is no head
    from jaxmocap.frontend.colour import silhouette_head_box
    from jaxmocap.frontend.toyscene import SKIN_BGR

    fg = np.zeros((120, 160), bool)
    fg[20:90, 70:84] = True
    frame = np.zeros((120, 160, 3), np.uint8)
    frame[fg] = SKIN_BGR
    assert silhouette_head_box(fg, frame, FrontendConfig()) is None
