import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap.optim import BoundedNelderMead, initial_simplex, minimise, nelder_mead


def rosen(x, args=None):
    return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)


def shifted_sphere(x, c):
    return jnp.sum((x - c) ** 2)


def test_finds_rosenbrock_minimum_in_box():
    n = 4
    lo, hi = -2 * jnp.ones(n), 2 * jnp.ones(n)
    sol = jax.jit(lambda x0: nelder_mead(rosen, x0, 0.5, lo, hi, max_iters=3000,
                                         solver=BoundedNelderMead(rtol=1e-10)))(jnp.full(n, -1.0))
    np.testing.assert_allclose(np.asarray(sol.x[0]), np.ones(n), atol=2e-2)
    assert float(sol.value[0]) < 1e-4
    assert int(sol.n_evals[0]) == n + 1 + 2 * int(sol.n_iters[0])


def test_minimum_outside_box_lands_on_boundary():
    n = 3
    c = jnp.array([3.0, -0.5, 0.2])  # first coordinate beyond the box
    lo, hi = -jnp.ones(n), jnp.ones(n)
    sol = nelder_mead(shifted_sphere, jnp.zeros(n), 0.3, lo, hi, c, max_iters=500,
                      solver=BoundedNelderMead(rtol=1e-10))
    np.testing.assert_allclose(np.asarray(sol.x[0]), [1.0, -0.5, 0.2], atol=1e-3)


def test_never_evaluates_outside_box():
    n = 3
    lo, hi = jnp.array([0.0, -1.0, 0.5]), jnp.array([1.0, 1.0, 2.0])
    seen = []

    def f(x, args):
        seen.append(np.asarray(x))
        return jax.vmap(shifted_sphere, in_axes=(0, None))(x, jnp.array([5.0, 5.0, -5.0]))

    with jax.disable_jit():
        verts = initial_simplex(jnp.array([[0.9, 0.9, 0.6]]), 0.5, lo, hi)
        sol = minimise(f, verts, lo, hi, None, max_iters=60)
    pts = np.concatenate([p.reshape(-1, n) for p in seen])
    assert len(pts) > 40
    assert np.all(pts >= np.asarray(lo) - 1e-7) and np.all(pts <= np.asarray(hi) + 1e-7)
    np.testing.assert_allclose(np.asarray(sol.x[0]), [1.0, 1.0, 0.5], atol=1e-3)


def test_batched_equals_individual_and_converged_are_frozen():
    n = 3
    lo, hi = -3 * jnp.ones(n), 3 * jnp.ones(n)
    x0 = jnp.array([[0.0, 0.0, 0.0], [1.0, -1.0, 2.0], [2.5, 2.5, 2.5]])
    centres = jnp.array([[1.0, 2.0, -1.0], [0.0, 0.0, 0.0], [-2.0, 1.0, 0.5]])

    def fb(x, c):
        return jnp.sum((x - c) ** 2, -1)

    verts = initial_simplex(x0, 0.4, lo, hi)
    batched = minimise(fb, verts, lo, hi, centres, max_iters=400)
    for i in range(3):
        one = minimise(fb, verts[i : i + 1], lo, hi, centres[i : i + 1], max_iters=400)
        np.testing.assert_allclose(np.asarray(batched.x[i]), np.asarray(one.x[0]), atol=1e-6)
        assert int(batched.n_iters[i]) == int(one.n_iters[0])
    assert bool(batched.converged.all())
    np.testing.assert_allclose(np.asarray(batched.x), np.asarray(centres), atol=1e-2)
    # the simplices stop at different iteration counts
    assert len(set(np.asarray(batched.n_iters).tolist())) > 1


def test_vmap_of_single_simplex():
    lo, hi = -2 * jnp.ones(2), 2 * jnp.ones(2)
    cs = jnp.array([[0.5, 0.5], [-1.0, 1.5]])
    sols = jax.vmap(lambda c: nelder_mead(shifted_sphere, jnp.zeros(2), 0.5, lo, hi, c, max_iters=200))(cs)
    np.testing.assert_allclose(np.asarray(sols.x[:, 0]), np.asarray(cs), atol=1e-2)


def test_budget_is_respected_and_final_simplex_returned():
    n = 5
    lo, hi = -2 * jnp.ones(n), 2 * jnp.ones(n)
    sol = nelder_mead(rosen, jnp.zeros(n), 0.5, lo, hi, max_iters=7)
    assert int(sol.n_iters[0]) == 7 and not bool(sol.converged[0])
    assert sol.vertices.shape == (1, n + 1, n)
    # the returned best is the best of the final simplex
    assert float(sol.value[0]) == pytest.approx(float(jnp.min(sol.values[0])))


def test_shrink_reevaluates_all_vertices():
    # A function whose reflections always fail forces shrinks; the values must stay
    # consistent with the vertices (the deferred re-evaluation of stale vertices).
    n = 4
    lo, hi = -1 * jnp.ones(n), 1 * jnp.ones(n)

    def f(x, args):
        return jnp.sum(jnp.abs(x) ** 0.5, -1)

    verts = initial_simplex(jnp.full((1, n), 0.3), 0.6, lo, hi)
    sol = minimise(f, verts, lo, hi, None, max_iters=100)
    np.testing.assert_allclose(np.asarray(sol.values), np.asarray(f(sol.vertices[0], None))[None], rtol=1e-5)
    assert float(sol.value[0]) < float(f(jnp.full((1, n), 0.3), None)[0])


def test_per_simplex_budgets():
    n = 3
    lo, hi = -3 * jnp.ones(n), 3 * jnp.ones(n)
    verts = initial_simplex(jnp.zeros((3, n)), 0.4, lo, hi)
    c = jnp.ones((3, n))
    sol = minimise(lambda x, c: jnp.sum((x - c) ** 2, -1), verts, lo, hi, c, max_iters=jnp.array([0, 5, 1000]))
    assert np.asarray(sol.n_iters).tolist()[:2] == [0, 5]
    assert bool(sol.converged[2]) and not bool(sol.converged[1])
    # budget 0: the initial simplex is returned untouched
    np.testing.assert_array_equal(np.asarray(sol.vertices[0]), np.asarray(verts[0]))


def test_the_compiled_loop_holds_the_objective_once():
    """One call site (the vertices, phase A and phase B share it): the objective is traced
    once, and the evaluations are still n+1 for the vertices plus two an iteration."""
    n = 3
    lo, hi = -2 * jnp.ones(n), 2 * jnp.ones(n)
    traced = []

    def f(x, c):
        traced.append(x.shape)
        return jnp.sum((x - c) ** 2, -1)

    verts = initial_simplex(jnp.zeros((2, n)), 0.5, lo, hi)
    sol = jax.jit(lambda v, c: minimise(f, v, lo, hi, c, max_iters=jnp.array([7, 40])))(verts, jnp.full((2, n), 0.7))
    assert traced == [(2, n)]
    assert np.asarray(sol.n_iters).tolist()[0] == 7
    np.testing.assert_array_equal(np.asarray(sol.n_evals), n + 1 + 2 * np.asarray(sol.n_iters))
    np.testing.assert_allclose(np.asarray(sol.values), np.asarray(jax.vmap(f, (1, None), 1)(sol.vertices, 0.7)), rtol=1e-6)
