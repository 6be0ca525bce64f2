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
    cfg = ParticleFilterConfig(n_particles=96, deterministic_resampling=variant != "condensation",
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
