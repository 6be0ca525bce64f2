"""jaxmocap.optim.population: the cross-entropy method in a box."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap.optim.population import CrossEntropyConfig, cross_entropy_minimise

LO, HI = jnp.full(5, -2.0), jnp.full(5, 2.0)
SMALL = CrossEntropyConfig(population=64, elite=8, generations=25)


def _quadratic(centre):
    c = jnp.asarray(centre, jnp.float32)
    return lambda pts, _: jnp.sum((pts - c) ** 2, axis=-1)


def test_finds_the_minimum_of_a_quadratic_inside_the_box():
    c = np.array([0.5, -1.2, 0.3, 1.1, -0.4])
    sol = jax.jit(lambda x0: cross_entropy_minimise(_quadratic(c), x0, 0.5, LO, HI, config=SMALL))(jnp.zeros(5))
    np.testing.assert_allclose(np.asarray(sol.x), c, atol=0.05)
    hist = np.asarray(sol.history)
    assert hist.shape == (3 * 25,) and np.all(np.diff(hist) <= 0)  # the best never gets worse
    assert float(sol.value) == pytest.approx(float(np.sum((np.asarray(sol.x) - c) ** 2)), rel=1e-3)


def test_a_minimum_outside_the_box_ends_on_its_bound():
    sol = cross_entropy_minimise(_quadratic([3.0, 0, 0, 0, -5.0]), jnp.zeros(5), 0.5, LO, HI, config=SMALL)
    x = np.asarray(sol.x)
    assert x[0] == pytest.approx(2.0) and x[4] == pytest.approx(-2.0) and np.all(np.abs(x[1:4]) < 0.05)


def test_a_piecewise_constant_objective_is_searched_across_its_plateaus():
    # F counts pixels: flat almost everywhere, which a simplex cannot descend
    def steps(pts, _):
        return jnp.sum(jnp.floor(jnp.abs(pts - 1.0) * 4.0), axis=-1)

    sol = cross_entropy_minimise(steps, jnp.full(5, -1.5), 0.5, LO, HI, config=SMALL)
    assert float(sol.value) == 0.0 and np.all(np.abs(np.asarray(sol.x) - 1.0) < 0.25)


def test_the_start_is_kept_where_nothing_is_better_and_the_search_is_deterministic():
    c = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    sol = cross_entropy_minimise(_quadratic(c), jnp.asarray(c), 0.5, LO, HI, config=SMALL)
    np.testing.assert_array_equal(np.asarray(sol.x), c.astype(np.float32))
    a = cross_entropy_minimise(_quadratic(-c), jnp.zeros(5), 0.5, LO, HI, config=SMALL)
    b = cross_entropy_minimise(_quadratic(-c), jnp.zeros(5), 0.5, LO, HI, config=SMALL)
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))
    other = cross_entropy_minimise(_quadratic(-c), jnp.zeros(5), 0.5, LO, HI,
                                   config=CrossEntropyConfig(population=64, elite=8, generations=25, seed=1))
    assert not np.array_equal(np.asarray(a.x), np.asarray(other.x))


def test_non_finite_values_are_never_chosen():
    def fn(pts, _):
        v = jnp.sum((pts - 0.5) ** 2, axis=-1)
        return jnp.where(pts[:, 0] > 0.0, v, jnp.nan)  # NaN on half the box (a render overflow)

    sol = cross_entropy_minimise(fn, jnp.full(5, 0.2), 0.5, LO, HI, config=SMALL)
    assert np.isfinite(float(sol.value)) and float(sol.x[0]) > 0.0


def test_config_rejects_bad_settings():
    for bad in (dict(population=1), dict(elite=0), dict(elite=256), dict(generations=0), dict(smoothing=0.0),
                dict(min_std_fraction=1.0), dict(restart_std_factors=()), dict(restart_std_factors=(1.0, -1.0))):
        with pytest.raises(ValueError, match="CrossEntropyConfig"):
            CrossEntropyConfig(**bad)
    assert CrossEntropyConfig(restart_std_factors=[1, 0.5]).restart_std_factors == (1.0, 0.5)  # from JSON
