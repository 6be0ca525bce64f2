"""Errors (thesis 3.16-3.18) and the mistracked / lost frame counts."""

import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.evaluate import MistrackCriteria, joint_errors, mistracked


def test_peaks_above_the_level_are_mistracked_whatever_the_level():
    rng = np.random.default_rng(0)
    for level in (0.05, 0.5):  # an ideal segmentation, a real front end
        F = level + 0.01 * rng.standard_normal(100)
        D = 1.0 + 0.1 * rng.standard_normal(100)
        F[[10, 50]] += 0.4  # two region peaks
        D[70] += 3.0  # one edge peak
        m = mistracked(F, D)
        assert set(np.flatnonzero(m)) == {10, 50, 70}, np.flatnonzero(m)


def test_noisy_residuals_need_a_larger_peak_and_absolute_limits_always_count():
    rng = np.random.default_rng(1)
    F = 0.5 + 0.08 * rng.standard_normal(200)  # noisy: 3 robust sigmas ~ 0.24 > region_peak
    D = np.ones(200)
    F[5] = 0.5 + 0.2  # above median + region_peak but inside the noise band
    assert not mistracked(F, D)[5]
    F[6] = 0.5 + 0.6
    assert mistracked(F, D)[6]
    # a sequence wholly lost: no peak, but the absolute ceiling flags it
    assert mistracked(np.full(20, 1.5), np.ones(20)).all()
    assert mistracked(np.full(20, 0.2), np.full(20, 8.0)).all()
    assert not mistracked(np.full(20, 0.2), np.ones(20)).any()
    c = MistrackCriteria(max_region_residual=10.0, max_edge_residual_px=100.0)
    assert not mistracked(np.full(20, 1.5), np.ones(20), c).any()
    with pytest.raises(ValueError, match="residuals"):
        mistracked(np.zeros(3), np.zeros(4))
    assert mistracked(np.zeros(0), np.zeros(0)).shape == (0,)


def test_joint_errors_measure_elbows_and_wrists():
    cam = jm.Camera.default()
    T = 5
    true = np.zeros((T, len(jm.JOINT_NAMES), 3))
    true[..., 2] = 1500.0
    est = true.copy()
    k = jm.JOINT_NAMES.index("l_wrist")
    est[:, k, 0] += 40.0  # one of the four joints 40 mm off, sideways
    est[:, jm.JOINT_NAMES.index("vl5"), 0] += 500.0  # not an evaluated joint
    e = joint_errors(est, true, cam, region_residual=np.full(T, 0.3), edge_residual=np.ones(T))
    assert e.mean_3d_mm == pytest.approx(10.0)
    assert e.per_joint_3d_mm["l_wrist"] == pytest.approx(40.0) and e.per_joint_3d_mm["r_elbow"] == 0.0
    assert e.mean_2d_px == pytest.approx(40.0 * cam.fx / 1500.0 / 4, rel=1e-4)
    assert e.lost_frames == 0 and e.mistracked_frames == 0
    est[2, k, 0] += 400.0  # 110 mm mean in frame 2 -> lost
    assert joint_errors(est, true, cam).lost_frames == 1
    with pytest.raises(ValueError, match="NaN"):
        joint_errors(np.full_like(est, np.nan), true, cam)


# --- the real-motion measures -------------------------------------------------------

def _truth(T=50, seed=0):
    rng = np.random.default_rng(seed)
    a = np.tile(np.radians(np.linspace(-60, 0, T))[:, None], (1, 20)) * 0.0
    a[:, jm.ANGLE_NAMES.index("l_elbow_flexion")] = np.radians(np.linspace(-90, -10, T))
    a[:, jm.ANGLE_NAMES.index("r_shoulder_abduct")] = np.radians(np.linspace(-10, -60, T))
    t = np.tile([0.0, 200.0, 1800.0], (T, 1)) + rng.normal(0, 1, (T, 3))
    return np.stack([np.asarray(jm.joints_cam_mm(a[k], t[k])) for k in range(T)])


def test_root_relative_ignores_a_shift_that_absolute_counts():
    from jaxmocap.evaluate import motion_errors

    true = _truth()
    shifted = true + np.array([30.0, -40.0, 500.0])  # the whole body 0.5 m too far
    e = motion_errors(shifted, true)
    np.testing.assert_allclose(e.root_relative_mm, 0.0, atol=1e-9)
    np.testing.assert_allclose(e.absolute_mm, np.linalg.norm([30.0, -40.0, 500.0]), rtol=1e-9)
    assert not e.mistracked.any() and e.summary_dict()["mistracked_frames"] == 0
    cam = jm.Camera.from_fov(320, 240)
    e2 = motion_errors(true, true, camera=cam)
    assert e2.image_px.max() < 1e-9 and e2.jitter_mm == pytest.approx(e2.true_jitter_mm)


def test_mistracked_frames_and_per_joint_errors():
    from jaxmocap.evaluate import motion_errors

    true = _truth()
    est = true.copy()
    wrist = jm.JOINT_NAMES.index("r_wrist")
    est[10:15, wrist] += [0.0, 0.0, 200.0]  # one wrist 200 mm off in 5 frames
    e = motion_errors(est, true)
    assert e.mistracked.sum() == 5 and e.mistracked[10:15].all()
    assert e.per_joint_root_relative_mm["r_wrist"] == pytest.approx(200.0 * 5 / 50)
    assert e.per_joint_root_relative_mm["l_elbow"] == 0.0
    np.testing.assert_allclose(e.root_relative_mm[10:15], 50.0)  # a quarter of the four joints' mean
    # that error is along the camera's depth: all of it in the depth part, nothing elsewhere
    np.testing.assert_allclose(e.root_relative_depth_mm[10:15], 50.0)
    assert e.root_relative_depth_mm[:10].max() == 0.0 and e.summary_dict()["root_relative_depth_mm"] == pytest.approx(5.0)
    sideways = true.copy()
    sideways[10:15, wrist] += [200.0, 0.0, 0.0]
    assert motion_errors(sideways, true).root_relative_depth_mm.max() == 0.0
    # the bones: the estimate's r_elbow-r_wrist length changes, the truth's rigid ones do not
    assert e.bone_length_ratio["l_shoulder-l_elbow"] == pytest.approx(1.0)
    assert e.bone_length_ratio["r_elbow-r_wrist"] > 1.0
    longer = true.copy()
    longer[:, wrist] += 0.1 * (true[:, wrist] - true[:, jm.JOINT_NAMES.index("r_elbow")])  # the forearm 10% longer
    ratios = motion_errors(longer, true).bone_length_ratio
    assert ratios["r_elbow-r_wrist"] == pytest.approx(1.1) and ratios["l_elbow-l_wrist"] == pytest.approx(1.0)
    assert motion_errors(longer, true).summary_dict()["bone_length_error"] == pytest.approx(0.1 / 4)
    assert e.bone_std_mm["r_elbow-r_wrist"] > 10 and e.bone_std_mm["l_shoulder-l_elbow"] < 1e-6


def test_jitter_is_the_second_difference_and_noise_raises_it():
    from jaxmocap.evaluate import motion_errors

    true = _truth()
    noisy = true + np.random.default_rng(1).normal(0, 5.0, true.shape)
    e = motion_errors(noisy, true)
    # white noise of 5 mm per coordinate, relative to the (noisy) shoulder midpoint: std
    # 5 sqrt(1.5) per axis, its second difference std 5 sqrt(1.5) sqrt(6); the mean norm
    # of such a 3-D Gaussian is sqrt(8 / pi) times its per-axis std
    expected = 5.0 * np.sqrt(1.5) * np.sqrt(6.0) * np.sqrt(8.0 / np.pi)
    assert e.jitter_mm > 3 * e.true_jitter_mm
    assert abs(e.jitter_mm - expected) < 0.1 * expected
    d = e.summary_dict()
    assert d["jitter_ratio"] == pytest.approx(e.jitter_mm / e.true_jitter_mm)


def test_peer_landmarks_without_a_camera_frame_position():
    from jaxmocap.evaluate import motion_errors

    true = _truth()
    names = ("l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist")
    idx = [jm.JOINT_NAMES.index(n) for n in names]
    hip_centred = true[:, idx] - true[:, [0]]  # no camera translation, the same axes
    uv = np.zeros((len(true), 4, 2))
    e = motion_errors(hip_centred, true, est_names=names, camera=jm.Camera.from_fov(320, 240), est_uv_px=uv,
                      absolute=False)
    assert e.absolute_mm is None and e.root_relative_mm.max() < 1e-4 and e.image_px.min() > 10


def test_clips_are_summarised_with_equal_weight():
    from jaxmocap.evaluate import summarise_clips

    a = dict(frames=100, root_relative_mm=100.0, absolute_mm=200.0, image_px=4.0, mistracked_frames=10,
             jitter_mm=2.0, true_jitter_mm=1.0)
    b = dict(frames=300, root_relative_mm=50.0, absolute_mm=None, image_px=2.0, mistracked_frames=0,
             jitter_mm=4.0, true_jitter_mm=1.0)
    s = summarise_clips({"a": a, "b": b})
    assert s["root_relative_mm"] == 75.0 and s["absolute_mm"] == 200.0 and s["mistracked_fraction"] == 10 / 400
    assert s["jitter_ratio"] == pytest.approx(3.0) and s["clips"] == 2
