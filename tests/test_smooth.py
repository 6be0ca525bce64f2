"""Sequence refinement (jaxmocap.smooth): the temporal part on noisy synthetic tracks
with a quadratic data term (against the closed-form smoother), the box, bad input; the
soft costs on a tiny rendered clip (slow)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.evaluate import motion_errors
from jaxmocap.prior import PosePrior, log_ratio_to_box
from jaxmocap.smooth import SmoothConfig, refine_sequence, sequence_objective, smooth_poses, window_starts

BASE = np.asarray(SmoothConfig().base_step)
CAM = jm.Camera.default()
T_FRAMES = 12


def pull_to(q, q_obs):
    """A stand-in for the image term: |(q - q_obs) / base_step|^2 (one frame)."""
    return jnp.sum(((q - q_obs) / jnp.asarray(BASE, jnp.float32)) ** 2)


def true_motion(n=T_FRAMES):
    """Smooth motion well inside Table 2-1: every angle a slow sine about its range's
    middle, the root walking sideways at constant speed."""
    lo, hi = jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD
    t = np.arange(n)[:, None]
    phase = np.linspace(0.0, 2.0 * np.pi, jm.N_ANGLES, endpoint=False)
    angles = (lo + hi) / 2 + 0.15 * (hi - lo) * np.sin(2 * np.pi * t / 48.0 + phase)
    translation = np.array([0.0, 250.0, 1500.0]) + np.array([4.0, 0.0, 0.0]) * t
    return np.concatenate([angles, translation], axis=1)


def noisy(q, seed=0, scale=0.5):
    """``q`` plus white noise of ``scale`` base steps per parameter, angles kept inside
    Table 2-1."""
    out = q + scale * BASE * np.random.default_rng(seed).standard_normal(q.shape)
    out[:, :jm.N_ANGLES] = np.clip(out[:, :jm.N_ANGLES], jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD)
    return out


_JOINTS = jax.jit(jax.vmap(lambda q: jm.joints_cam_mm(q[:20], q[20:])))


def joints_of(q):
    return np.asarray(_JOINTS(jnp.asarray(q, jnp.float32)), np.float64)


def scores(q, q_true):
    e = motion_errors(joints_of(q), joints_of(q_true), camera=CAM).summary_dict()
    return e["root_relative_mm"], e["jitter_mm"]


def whittaker(y, lam):
    """The closed-form minimiser of sum |x - y|^2 + lam sum |D2 x|^2 in base steps."""
    n = len(y)
    D2 = np.diff(np.eye(n), 2, axis=0)
    x = np.linalg.solve(np.eye(n) + lam * D2.T @ D2, y / BASE)
    return x * BASE


CFG = SmoothConfig(accel_weight=2.0, window_frames=6, stride_frames=3, max_steps=60)


def test_windows_cover_every_frame():
    for T, W, S in [(12, 6, 3), (13, 6, 4), (40, 8, 4), (5, 8, 4), (8, 8, 8)]:
        starts = window_starts(T, W, S)
        covered = np.zeros(T, bool)
        for s in starts:
            covered[s:s + min(W, T)] = True
        assert covered.all() and starts[0] == 0 and starts[-1] + min(W, T) == T, (T, W, S, starts)


def test_smoothing_lowers_jitter_and_error():
    q_true = true_motion()
    q_obs = noisy(q_true)
    q = smooth_poses(q_obs, config=CFG, data_fn=pull_to, data_args=jnp.asarray(q_obs, jnp.float32))
    err0, jit0 = scores(q_obs, q_true)
    err1, jit1 = scores(q, q_true)
    _, jit_true = scores(q_true, q_true)
    assert jit1 < 0.5 * jit0, (jit0, jit1, jit_true)
    assert err1 < 0.9 * err0, (err0, err1)
    assert sequence_objective(q, config=CFG, data_fn=pull_to, data_args=q_obs) < sequence_objective(
        q_obs, config=CFG, data_fn=pull_to, data_args=q_obs)


def test_one_window_reaches_the_closed_form_smoother():
    q_true = true_motion()
    q_obs = noisy(q_true, seed=1)
    cfg = dataclasses.replace(CFG, window_frames=T_FRAMES, max_steps=200, rtol=1e-6, atol=1e-6)
    q = smooth_poses(q_obs, config=cfg, data_fn=pull_to, data_args=jnp.asarray(q_obs, jnp.float32))
    ref = whittaker(q_obs, cfg.accel_weight)
    assert jm.within_limits(ref[:, :20]).all()  # the box is not active: the closed form is the optimum
    np.testing.assert_allclose(q / BASE, ref / BASE, atol=0.02)
    # the fixed-lag windows of CFG come close to the joint optimum
    qw = smooth_poses(q_obs, config=CFG, data_fn=pull_to, data_args=jnp.asarray(q_obs, jnp.float32))
    f = lambda x: sequence_objective(x, config=CFG, data_fn=pull_to, data_args=q_obs)  # noqa: E731
    assert f(qw) - f(ref) < 0.05 * (f(q_obs) - f(ref)), (f(q_obs), f(qw), f(ref))


def test_without_weights_or_data_the_poses_stay():
    q0 = noisy(true_motion(), seed=2)
    q = smooth_poses(q0, config=dataclasses.replace(CFG, accel_weight=0.0))
    np.testing.assert_allclose(q, q0, rtol=1e-6, atol=1e-6)


def test_the_prior_alone_moves_only_angles_towards_likelier_poses():
    prior = PosePrior.load_default()
    q0 = true_motion()
    q0[:, :20] = np.clip(np.asarray(prior.means_rad[0]), jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD)  # a pose it knows
    q0 = noisy(q0, seed=3)
    q = smooth_poses(q0, config=dataclasses.replace(CFG, accel_weight=0.0, prior_weight=0.05, max_steps=10))
    np.testing.assert_allclose(q[:, 20:], q0[:, 20:], rtol=1e-6)
    before = np.asarray(log_ratio_to_box(prior, jnp.asarray(q0[:, :20], jnp.float32)))
    after = np.asarray(log_ratio_to_box(prior, jnp.asarray(q[:, :20], jnp.float32)))
    assert after.sum() > before.sum() and jm.within_limits(q[:, :20]).all()


def test_result_stays_inside_table_2_1_and_the_translation_box():
    lo, hi = jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD
    rng = np.random.default_rng(4)
    q0 = noisy(true_motion(), seed=4, scale=2.0)
    q0[:, :20] = np.where(rng.random((T_FRAMES, 20)) < 0.5, lo, hi)  # every angle on a limit, flipping
    target = q0.copy()
    target[:, :20] = np.where(q0[:, :20] == lo, lo - 0.3, hi + 0.3)  # data pulling outside the box
    target[:, 20:] += 500.0
    cfg = dataclasses.replace(CFG, accel_weight=5.0, prior_weight=0.05)
    q = smooth_poses(q0, config=cfg, data_fn=pull_to, data_args=jnp.asarray(target, jnp.float32))
    assert jm.within_limits(q[:, :20], tol_rad=1e-6).all()
    assert np.all(np.abs(q[:, 20:] - q0[:, 20:]) <= cfg.translation_box_mm + 1e-3)


def test_a_pose_on_a_limit_can_leave_it():
    q0 = np.repeat(true_motion(1), 4, axis=0)
    q0[:, 0] = jm.ANGLE_MIN_RAD[0]
    target = q0.copy()
    target[:, 0] = (jm.ANGLE_MIN_RAD[0] + jm.ANGLE_MAX_RAD[0]) / 2
    cfg = dataclasses.replace(CFG, accel_weight=0.0)
    q = smooth_poses(q0, config=cfg, data_fn=pull_to, data_args=jnp.asarray(target, jnp.float32))
    np.testing.assert_allclose(q[:, 0], target[:, 0], atol=1e-3)


def test_bad_input_raises():
    q0 = true_motion()
    bad = q0.copy()
    bad[3, 5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        smooth_poses(bad)
    with pytest.raises(ValueError, match=r"\(T, 23\)"):
        smooth_poses(q0[:, :20])
    with pytest.raises(ValueError, match="leading axis of 12 frames"):
        smooth_poses(q0, data_fn=pull_to, data_args=jnp.asarray(q0[:-1], jnp.float32))
    with pytest.raises(ValueError, match="accel_weight"):
        SmoothConfig(accel_weight=-1.0)
    with pytest.raises(ValueError, match="stride_frames"):
        SmoothConfig(window_frames=4, stride_frames=5)
    with pytest.raises(ValueError, match="prior_mix"):
        SmoothConfig(prior_mix=1.0)
    with pytest.raises(ValueError, match="sigma_px"):
        SmoothConfig(sigma_px=0.0)
    cam = jm.Camera.from_fov(64, 48)
    track = jm.Track(angles=q0[:, :20], translation=q0[:, 20:], joints=np.zeros((12, 9, 3)),
                     region_residual=np.zeros(12), edge_residual=np.zeros(12), seconds=np.zeros(12),
                     shape=np.ones((8, 3)), camera=cam)
    obs = jm.observation_from_class_map(np.zeros((48, 64), np.int32))
    with pytest.raises(ValueError, match="11 observations for a track of 12 frames"):
        refine_sequence(track, [obs] * 11, camera=cam)
    with pytest.raises(ValueError, match="observation 0 is 64x48 but the camera is 160x120"):
        refine_sequence(track, [obs] * 12, camera=CAM)
    nan_track = dataclasses.replace(track, angles=bad[:, :20])
    with pytest.raises(ValueError, match="NaN"):
        refine_sequence(nan_track, [obs] * 12, camera=cam)


def test_a_sweep_over_the_weights_shares_one_program():
    from jaxmocap.smooth import _refine_window

    q_obs = noisy(true_motion(), seed=6)
    args = jnp.asarray(q_obs, jnp.float32)
    smooth_poses(q_obs, config=CFG, data_fn=pull_to, data_args=args)
    n = _refine_window._cache_size()
    for w in (0.5, 7.0):
        smooth_poses(q_obs, config=dataclasses.replace(CFG, accel_weight=w, translation_box_mm=10.0), data_fn=pull_to,
                     data_args=args)
    assert _refine_window._cache_size() == n


@pytest.mark.slow
def test_refine_sequence_keeps_the_silhouette_fit_and_lowers_jitter():
    """8 frames of a rendered gesture at 64x48, ideal observations from the true class
    maps, the true poses plus noise as the track (compiles the soft costs' window
    program: about 90 s on 2 cores, 3 minutes for the test)."""
    from jaxmocap.costs import soft_costs
    from jaxmocap.render import RenderConfig
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=0, width=64, height=48, n_background=0, first_frames=8)
    obs = [jm.observation_from_class_map(c) for c in seq.class_maps]
    q_true = np.concatenate([seq.angles, seq.translation], axis=1)
    q0 = noisy(q_true, seed=5, scale=0.5)
    model = jm.default_model()
    joints0 = joints_of(q0)
    track = jm.Track(angles=q0[:, :20], translation=q0[:, 20:], joints=joints0, region_residual=np.zeros(8),
                     edge_residual=np.zeros(8), seconds=np.zeros(8), shape=np.ones((8, 3)), camera=seq.camera)
    cfg = SmoothConfig(window_frames=8, stride_frames=8, max_steps=15)
    out = refine_sequence(track, obs, model=model, camera=seq.camera, config=cfg)
    assert out.n_frames == 8 and jm.within_limits(out.angles).all()
    rc = RenderConfig(sigma=cfg.sigma_px)

    F_of = jax.jit(lambda p, o: soft_costs(p[:20], p[20:], o, model=model, camera=seq.camera, config=rc)[0])

    def soft_F(q):
        return np.array([float(F_of(jnp.asarray(p, jnp.float32), o)) for p, o in zip(q, obs)])

    q1 = np.concatenate([out.angles, out.translation], axis=1)
    assert soft_F(q1).mean() <= soft_F(q0).mean() + 0.02
    true_names = seq.joint_names
    e0 = motion_errors(joints0, seq.joints, true_names=true_names, camera=seq.camera).summary_dict()
    e1 = motion_errors(out.joints, seq.joints, true_names=true_names, camera=seq.camera).summary_dict()
    assert e1["jitter_mm"] < 0.25 * e0["jitter_mm"], (e0["jitter_mm"], e1["jitter_mm"])  # 48 -> 1.7 measured
    assert e1["root_relative_mm"] <= e0["root_relative_mm"], (e0["root_relative_mm"], e1["root_relative_mm"])
    np.testing.assert_allclose(out.joints, joints_of(q1), atol=1e-3)
    assert np.isfinite(out.region_residual).all() and np.isfinite(out.edge_residual).all()


# ---------------------------------------------------------------------------
# The offline zero-phase smoothing (local_linear, TrackerConfig.offline_smoothing_frames)
# ---------------------------------------------------------------------------


def test_local_linear_is_the_gaussian_filter_inside_an_even_run():
    from scipy.ndimage import gaussian_filter1d

    from jaxmocap.smooth import local_linear

    y = np.random.default_rng(3).standard_normal((80, 5)).cumsum(0)
    for sigma in (0.7, 1.0, 2.0):  # where scipy's radius, round(3 sigma), is floor(3 sigma) as ours
        ours = local_linear(y, np.arange(80), sigma)
        ref = gaussian_filter1d(y, sigma, axis=0, truncate=3.0, mode="nearest")
        r = int(np.floor(3 * sigma))  # the rows whose window lies wholly inside
        np.testing.assert_allclose(ours[r:-r], ref[r:-r], atol=1e-9, err_msg=str(sigma))
        assert np.abs(ours[:r] - ref[:r]).max() > 1e-6  # at the ends they differ: the line, not the mean


def test_local_linear_keeps_a_steady_motion_at_the_ends_and_across_gaps():
    from jaxmocap.smooth import local_linear

    f = np.array([0, 1, 2, 3, 7, 8, 9, 10, 11, 30, 31])  # gaps, and a frame alone far away
    f = np.concatenate([f, [60]])
    y = np.stack([2.0 + 0.3 * f, -1.0 * f, np.full(len(f), 5.0)], 1)
    for sigma in (0.5, 1.0, 3.0):
        np.testing.assert_allclose(local_linear(y, f, sigma), y, atol=1e-9)
    # a one-sided Gaussian mean would lag there: the first row pulled towards later ones
    w = np.exp(-0.5 * (f[:4] / 1.0) ** 2)
    assert abs((w @ y[:4, 0]) / w.sum() - y[0, 0]) > 0.1


def test_local_linear_lowers_jitter_without_lag():
    from jaxmocap.smooth import local_linear

    t = np.arange(120)
    truth = np.stack([np.sin(2 * np.pi * t / 50), np.cos(2 * np.pi * t / 37)], 1)
    y = truth + 0.1 * np.random.default_rng(0).standard_normal(truth.shape)
    s = local_linear(y, t, 1.5)
    jitter = lambda x: np.linalg.norm(np.diff(x, 2, axis=0), axis=1).mean()  # noqa: E731
    assert jitter(s) < 0.25 * jitter(y)
    assert np.abs(s - truth).mean() < 0.6 * np.abs(y - truth).mean()
    # no lag: the smoothed motion's best alignment with the truth is at shift 0
    err = [np.abs(s[5 + k:-5 + k or None] - truth[5:-5]).mean() for k in (-2, -1, 0, 1, 2)]
    assert int(np.argmin(err)) == 2, err


def test_local_linear_bad_input_and_zero_sigma():
    from jaxmocap.smooth import local_linear

    y = np.ones((4, 2))
    np.testing.assert_array_equal(local_linear(y, np.arange(4), 0.0), y)
    with pytest.raises(ValueError, match="increase"):
        local_linear(y, np.array([0, 2, 1, 3]), 1.0)
    with pytest.raises(ValueError, match="sigma_frames"):
        local_linear(y, np.arange(4), -1.0)
    with pytest.raises(ValueError, match=r"\(T, D\)"):
        local_linear(y, np.arange(3), 1.0)
