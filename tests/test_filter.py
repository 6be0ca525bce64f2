import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.filter import (
    ParticleFilterConfig,
    deterministic,
    deterministic_counts,
    filter_step,
    init_state,
    motion_measures,
    moved_parts,
    multinomial,
    part_masks,
)
from jaxmocap.register import N_PARAMS, RegistrationConfig, search_box


def test_deterministic_counts_sum_and_proportion():
    w = jnp.log(jnp.array([0.5, 0.3, 0.15, 0.05]))
    c = np.asarray(deterministic_counts(w, 20))
    assert c.sum() == 20 and c.tolist() == [10, 6, 3, 1]
    c = np.asarray(deterministic_counts(jnp.log(jnp.array([1 / 3, 1 / 3, 1 / 3])), 10))
    assert c.sum() == 10 and c.max() - c.min() <= 1
    # all weights zero (log -inf): uniform, no NaN
    c = np.asarray(deterministic_counts(jnp.full(5, -jnp.inf), 10))
    assert c.tolist() == [2, 2, 2, 2, 2]


def test_deterministic_ancestors_sorted_and_jittable():
    w = jnp.log(jnp.array([0.1, 0.6, 0.3]))
    a = np.asarray(jax.jit(deterministic, static_argnums=2)(jax.random.PRNGKey(0), w, 10))
    assert a.tolist() == [0, 1, 1, 1, 1, 1, 1, 2, 2, 2]


def test_multinomial_statistics():
    w = jnp.log(jnp.array([0.7, 0.2, 0.1]))
    a = np.asarray(multinomial(jax.random.PRNGKey(1), w, 20000))
    freq = np.bincount(a, minlength=3) / 20000
    np.testing.assert_allclose(freq, [0.7, 0.2, 0.1], atol=0.015)


def test_part_masks_cover_every_parameter_once():
    m = part_masks()
    assert m.shape == (4, N_PARAMS)
    assert (m.sum(0) == 1).all()
    assert m[2, jm.ANGLE_NAMES.index("l_elbow_flexion")] and m[3, jm.ANGLE_NAMES.index("r_wrist_pivot")]


def test_motion_measures_detect_the_moving_part():
    prev = np.zeros((20, 20), int)
    prev[2:6, 8:12] = jm.HEAD
    prev[8:18, 6:14] = jm.CLOTHES
    prev[8:18, 2:5] = jm.ARMS
    prev[8:18, 15:18] = jm.ARMS
    parts = np.zeros_like(prev)
    parts[2:6, 8:12] = 2
    parts[8:18, 6:14] = 1
    parts[8:18, 15:18] = 3  # left arm on the image right
    parts[8:18, 2:5] = 4
    now = prev.copy()
    now[8:18, 15:18] = 0  # the left arm moved away
    now[8:11, 15:20] = jm.ARMS
    meas = motion_measures(prev, now, parts)
    moved = moved_parts(meas, tau=0.1)
    assert moved.tolist() == [False, False, True, False]


def _toy_cost(target):
    def cost(points, obs):
        d = (points - target) / jnp.asarray(RegistrationConfig().base_step)
        return jnp.sqrt(jnp.mean(d ** 2, -1)) * 0.1, jnp.zeros(points.shape[0])
    return cost


MOVED = [jm.ANGLE_NAMES.index("l_shoulder_abduct"), jm.ANGLE_NAMES.index("l_elbow_flexion")]


@pytest.mark.parametrize("variant", ["condensation", "deterministic", "local"])
def test_filter_tracks_a_moving_target(variant):
    cfg = ParticleFilterConfig.thesis(n_particles=96, deterministic_resampling=variant != "condensation",
                               local_optimisation=variant == "local", partitioned_sampling=False,
                               sigma_F=0.02, seed=3)
    q0 = jnp.concatenate([jnp.zeros(20), jnp.array([0.0, 200.0, 1500.0])])
    target = q0.at[jm.ANGLE_NAMES.index("l_shoulder_abduct")].set(0.6).at[jm.ANGLE_NAMES.index("l_elbow_flexion")].set(-0.5)
    lower, upper = search_box(q0[20:], RegistrationConfig())
    state = init_state(q0, cfg)
    step = jax.jit(lambda s: filter_step(s, None, np.ones(4, bool), lower, upper, cost_fn=_toy_cost(target),
                                         cfg=cfg))
    errs, n_simplex = [], 0
    for _ in range(12):
        state, info = step(state)
        errs.append(float(jnp.abs(info.estimate - target)[jnp.array(MOVED)].sum()))
        n_simplex = max(n_simplex, int(info.n_simplices))
    assert np.mean(errs[-3:]) < 0.35 * 1.1, errs  # started 1.1 rad away in total
    assert np.all(np.asarray(state.particles[:, :20]) >= jm.ANGLE_MIN_RAD - 1e-6)
    if variant == "local":
        assert n_simplex >= 1


def _arm_pose():
    q0 = jnp.concatenate([jnp.asarray(jm.degrees(l_shoulder_flexion=-40, l_shoulder_abduct=30, l_elbow_flexion=-70,
                                                 r_shoulder_flexion=-30, r_elbow_flexion=-60), jnp.float32),
                          jnp.array([0.0, 200.0, 1800.0])])
    return q0


def test_jump_moves_reach_the_other_side_of_the_depth_ambiguity():
    """The truth is a kinematic jump of the start pose (the elbow reflected in depth):
    diffusion alone does not get there in a few frames, the jump moves do."""
    from jaxmocap.jumps import kinematic_jumps

    q0 = _arm_pose()
    target = q0.at[:20].set(jax.jit(kinematic_jumps)(q0[:20], q0[20:])[0])  # the left elbow reflected
    assert float(jnp.abs(target - q0).max()) > 0.3
    lower, upper = search_box(q0[20:], RegistrationConfig())
    body = (None, jm.Proportions())

    def run(jump_fraction):
        cfg = ParticleFilterConfig.thesis(n_particles=32, partitioned_sampling=False, local_optimisation=False,
                                          sigma_F=0.01, jump_fraction=jump_fraction, seed=1)
        step = jax.jit(lambda s: filter_step(s, None, np.ones(4, bool), lower, upper, cost_fn=_toy_cost(target),
                                             cfg=cfg, body=body))
        state = init_state(q0, cfg)
        for _ in range(4):
            state, info = step(state)
        return float(_toy_cost(target)(info.best[None], None)[0][0])

    with_jumps, without = run(0.25), run(0.0)
    assert with_jumps < 0.5 * without, (with_jumps, without)


def test_moves_keep_the_elite_and_the_box():
    assert ParticleFilterConfig.thesis(n_particles=32, jump_fraction=0.5, redetect_fraction=0.5).move_counts() == (16, 15, 0)
    cfg = ParticleFilterConfig.thesis(n_particles=32, redetect_fraction=1.0)
    assert cfg.move_counts() == (0, 31, 0)  # the undiffused elite is never moved
    with pytest.raises(ValueError, match="sum to at most 1"):
        ParticleFilterConfig(jump_fraction=0.7, redetect_fraction=0.5)
    with pytest.raises(ValueError, match="estimate"):
        ParticleFilterConfig(estimate="median")
    q0 = _arm_pose()
    lower, upper = search_box(q0[20:], RegistrationConfig())
    logw = jnp.zeros(32).at[5].set(3.0)  # parent 5 is the heaviest
    state = init_state(q0, cfg)
    state = state.__class__(state.particles.at[5, 0].set(0.01), logw, state.key)
    new, info = jax.jit(lambda s: filter_step(s, None, np.ones(4, bool), lower, upper, cost_fn=_toy_cost(q0),
                                              cfg=dataclasses.replace(cfg, local_optimisation=False)))(state)
    x = np.asarray(new.particles)
    anc = np.asarray(info.ancestors)
    first_child = int(np.argmax(anc == 5))
    np.testing.assert_array_equal(x[first_child], np.asarray(state.particles[5]))
    assert (x >= np.asarray(lower) - 1e-5).all() and (x <= np.asarray(upper) + 1e-5).all()


def test_estimate_mean_and_the_joints_moments():
    """The weighted mean and the per-joint covariance against NumPy over the particles."""
    cfg = ParticleFilterConfig.thesis(n_particles=48, partitioned_sampling=False, local_optimisation=False,
                                      estimate="mean", diffusion_scale=2.0, seed=4)
    q0 = _arm_pose()
    lower, upper = search_box(q0[20:], RegistrationConfig())
    props = jm.Proportions()
    state, info = jax.jit(lambda s: filter_step(s, None, np.ones(4, bool), lower, upper, cost_fn=_toy_cost(q0),
                                                cfg=cfg, body=(None, props)))(init_state(q0, cfg))
    x, lw = np.asarray(state.particles, np.float64), np.asarray(state.log_weights, np.float64)
    w = np.exp(lw - lw.max())
    w /= w.sum()
    np.testing.assert_allclose(np.asarray(info.estimate), w @ x, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(np.asarray(info.mean), w @ x, rtol=1e-4, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(info.best), x[np.argmax(lw)].astype(np.float32))
    joints = np.asarray(jax.jit(jax.vmap(lambda q: jm.body.joints_cam_mm(q[:20], q[20:], None, props)))(
        jnp.asarray(x, jnp.float32)), np.float64)
    mean = np.einsum("n,njk->jk", w, joints)
    cov = np.einsum("n,nja,njb->jab", w, joints - mean, joints - mean)
    np.testing.assert_allclose(np.asarray(info.joints_mean_mm), mean, atol=0.05)
    np.testing.assert_allclose(np.asarray(info.joints_cov_mm2), cov, rtol=2e-3, atol=0.5)
    wrist = jm.JOINT_NAMES.index("l_wrist")
    assert np.linalg.eigvalsh(cov[wrist]).min() > -1e-6 and np.trace(cov[wrist]) > 1.0  # the diffusion spread it


def test_effector_diffusion_spreads_the_wrists_along_the_camera_ray():
    """With the end-effector diffusion alone (no angle diffusion), the particles' left
    wrists spread about 3x more along the camera ray than across it (60 mm / 20 mm);
    an arm that did not move (partitioned sampling) keeps its angles."""
    cfg = ParticleFilterConfig.thesis(n_particles=256, local_optimisation=False, diffusion_scale=0.0,
                                      effector_fraction=1.0, effector_std_across_mm=20.0, effector_std_depth_mm=60.0, seed=2)
    q0 = _arm_pose()
    lower, upper = search_box(q0[20:], RegistrationConfig())
    moved = np.array([False, False, True, False])  # only the left arm moved
    state, info = jax.jit(lambda s: filter_step(s, None, moved, lower, upper, cost_fn=_toy_cost(q0), cfg=cfg,
                                                body=(None, jm.Proportions())))(init_state(q0, cfg))
    x = np.asarray(state.particles)
    r_arm = jm.filter.part_masks()[3]
    np.testing.assert_array_equal(x[:, r_arm], np.broadcast_to(np.asarray(q0)[r_arm], (256, r_arm.sum())))
    joints = np.asarray(jax.jit(jax.vmap(lambda q: jm.body.joints_cam_mm(q[:20], q[20:])))(jnp.asarray(x)))
    w = joints[:, jm.JOINT_NAMES.index("l_wrist")]
    w0 = np.asarray(jm.body.joints_cam_mm(q0[:20], q0[20:]))[jm.JOINT_NAMES.index("l_wrist")]
    ray = w0 / np.linalg.norm(w0)
    d = w - w0
    along = d @ ray
    across = d - along[:, None] * ray
    ratio = along.std() / np.sqrt((across ** 2).sum(1).mean() / 2)  # along the ray / per direction across it
    assert 1.8 < ratio < 4.5, ratio


def test_extra_cost_steers_the_weights_and_the_simplices_but_not_the_reported_F():
    # an uninformative image cost (F = D = 0 everywhere, as an ambiguous silhouette) and
    # an extra cost toward a target (the keypoint term's role): the filter follows the
    # extra cost, and FilterInfo.F stays the image's
    cfg = ParticleFilterConfig.thesis(n_particles=96, partitioned_sampling=False, sigma_F=0.02, seed=3)
    q0 = jnp.concatenate([jnp.zeros(20), jnp.array([0.0, 200.0, 1500.0])])
    target = q0.at[MOVED[0]].set(0.6).at[MOVED[1]].set(-0.5)
    lower, upper = search_box(q0[20:], RegistrationConfig())
    flat = lambda points, obs: (jnp.zeros(points.shape[0]), jnp.zeros(points.shape[0]))
    toward = lambda points, obs: _toy_cost(target)(points, obs)[0]
    errs = {}
    for name, extra in (("without", None), ("with", toward)):
        state = init_state(q0, cfg)
        step = jax.jit(lambda s: filter_step(s, None, np.ones(4, bool), lower, upper, cost_fn=flat, cfg=cfg,
                                             extra_cost=extra))
        for _ in range(12):
            state, info = step(state)
        errs[name] = float(jnp.abs(info.estimate - target)[jnp.array(MOVED)].sum())
        assert float(jnp.abs(info.F).max()) == 0.0
    assert errs["with"] < 0.35 * 1.1 < errs["without"], errs
