"""F and D_C: the batched evaluator (chunking, broadcasting, jit/vmap use) and their meaning."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap import costs, render
from jaxmocap.observation import observation_from_class_map
from jaxmocap.render import reference as R

T0 = np.array([0.0, 170.0, 1400.0])
CFG = render.RenderConfig(chunk_size=4)


@pytest.fixture(scope="module")
def setup():
    model = jm.default_model()
    cam = jm.Camera.default()
    rng = np.random.default_rng(11)
    a_true = R.random_gesture_angles(rng)
    obs = observation_from_class_map(R.render_labels_reference(a_true, T0, model=model, camera=cam))
    prepared = costs.prepare_observation(obs)
    ev = jax.jit(lambda A, T, p: costs.evaluate_prepared(A, T, p, model=model, camera=cam, config=CFG))

    def evaluate(A, T, p=prepared):  # one compilation for every (8, 20) batch of this file
        return ev(jnp.asarray(A, jnp.float32), jnp.asarray(T, jnp.float32), p)

    return model, cam, a_true, obs, prepared, evaluate, rng


def perturbed(a, rng, deg, n):
    return np.clip(a + np.deg2rad(rng.normal(0, deg, (n, 20))), jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD)


def test_own_pose_costs_vanish_and_grow_with_perturbation(setup):
    model, cam, a_true, _, _, evaluate, rng = setup
    A = np.stack([a_true, *perturbed(a_true, rng, 3, 3), *perturbed(a_true, rng, 15, 4)])
    F, D = (np.asarray(x) for x in evaluate(A, np.tile(T0, (8, 1))))
    # against the reference's map of the same pose: a few boundary pixels at most; the
    # observation's edges are the class boundaries, which the occluding edges run along
    assert F[0] < 0.01 and D[0] < 1.0
    assert F[1:4].min() > F[0] and F[4:].mean() > F[1:4].mean()
    assert D[4:].mean() > D[0]


def test_own_rendering_gives_zero(setup):
    model, cam, a_true, _, _, evaluate, rng = setup
    own = np.asarray(jax.jit(lambda a, t: render.render_labels(a, t, model=model, camera=cam))(a_true, T0))
    prepared = costs.prepare_observation(observation_from_class_map(own))
    A = np.stack([a_true, *perturbed(a_true, rng, 10, 7)])
    F, D = evaluate(A, np.tile(T0, (8, 1)), prepared)
    assert float(F[0]) == 0.0 and float(D[0]) < 1.0
    assert np.asarray(F)[1:].min() > 0.0


def test_batched_equals_looped_and_chunking_is_invisible(setup):
    """A pose's costs do not depend on its batch-mates, its place in the batch or the chunking."""
    model, cam, a_true, _, prepared, evaluate, rng = setup
    A = perturbed(a_true, rng, 10, 8)
    T = T0 + rng.normal(0, 15, (8, 3))
    F, D = (np.asarray(x) for x in evaluate(A, T))
    perm = rng.permutation(8)
    Fp, Dp = (np.asarray(x) for x in evaluate(A[perm], T[perm]))
    np.testing.assert_allclose(Fp, F[perm], atol=1e-6)
    np.testing.assert_allclose(Dp, D[perm], atol=1e-5)
    for i in range(3):  # each pose alone among copies of another
        Ai = np.repeat(A[perm[:1]], 8, 0)
        Ai[i + 1] = A[i]
        Ti = np.repeat(T[perm[:1]], 8, 0)
        Ti[i + 1] = T[i]
        Fi, Di = evaluate(Ai, Ti)
        assert float(Fi[i + 1]) == pytest.approx(float(F[i]), abs=1e-6)
        assert float(Di[i + 1]) == pytest.approx(float(D[i]), abs=1e-5)
    # another chunk size (8 = 3 + 3 + 2, the last chunk padded), through the Python entry point
    F2, D2 = costs.evaluate_poses(A, T, prepared, model=model, camera=cam, config=render.RenderConfig(chunk_size=3))
    np.testing.assert_allclose(np.asarray(F2), F, atol=1e-6)
    np.testing.assert_allclose(np.asarray(D2), D, atol=1e-5)
    # a shared translation (3,) is broadcast over the batch
    out = jax.eval_shape(lambda a: costs.evaluate_prepared(a, jnp.asarray(T0), prepared, model=model, camera=cam, config=CFG), jnp.zeros((5, 20)))
    assert out[0].shape == (5,) and out[1].shape == (5,)


def test_evaluator_runs_inside_jit_and_vmap(setup):
    """An optimiser's use: many simplices, two poses each, inside its own jit."""
    model, cam, a_true, _, prepared, evaluate, rng = setup
    A = perturbed(a_true, rng, 5, 8).reshape(4, 2, 20)

    @jax.jit
    def step(A, prepared):
        f = lambda a: costs.evaluate_prepared(a, jnp.asarray(T0, jnp.float32), prepared, model=model, camera=cam, config=CFG)[0]  # noqa: E731
        return jax.vmap(f)(A)

    Fv = np.asarray(step(jnp.asarray(A, jnp.float32), prepared))
    Ff, _ = evaluate(A.reshape(8, 20), np.tile(T0, (8, 1)))
    np.testing.assert_allclose(Fv.reshape(-1), np.asarray(Ff), atol=1e-6)


def test_one_shape_per_pose_equals_each_shape_alone(setup):
    """(N, 8, 3) shapes, one per pose (the calibration's population of shapes), give each
    pose the costs it has with its shape shared by the batch; chunking and padding too."""
    model, cam, a_true, _, prepared, _, rng = setup
    A = perturbed(a_true, rng, 5, 5)
    T = T0 + rng.normal(0, 10, (5, 3))
    S = rng.uniform(0.85, 1.15, (5, 8, 3))
    F, D = (np.asarray(x) for x in costs.evaluate_poses(A, T, prepared, model=model, camera=cam, shape=S,
                                                        config=render.RenderConfig(chunk_size=2)))
    for i in range(5):
        Fi, Di = costs.evaluate_poses(A[i:i + 1], T[i], prepared, model=model, camera=cam, shape=S[i],
                                      config=render.RenderConfig(chunk_size=2))
        assert F[i] == pytest.approx(float(Fi[0]), abs=1e-6) and D[i] == pytest.approx(float(Di[0]), abs=1e-5)
    assert len(set(np.round(F, 6))) > 1  # the shapes matter
    with pytest.raises(ValueError, match="shape must be"):
        costs.evaluate_prepared(jnp.zeros((5, 20)), jnp.asarray(T0), prepared, model=model, camera=cam,
                                shape=jnp.ones((4, 8, 3)))


def test_non_overlap_ratio_formula():
    # A: 10 head, 20 arms, 0 clothes observed; B: 10 head (5 shared), 0 arms, 4 clothes
    F = costs.non_overlap_ratio(jnp.array([10, 0, 4.0]), jnp.array([5, 0, 0.0]), jnp.array([10, 20, 0.0]))
    assert float(F) == pytest.approx((15 - 5) / 15 + 1.0 + 1.0)
    assert float(costs.non_overlap_ratio(jnp.zeros(3), jnp.zeros(3), jnp.zeros(3))) == 0.0


def test_bad_inputs_are_rejected(setup):
    model, cam, a_true, obs, prepared, _, _ = setup
    with pytest.raises(ValueError, match="angles must be"):
        costs.evaluate_prepared(jnp.zeros((3, 19)), jnp.asarray(T0), prepared, model=model, camera=cam)
    with pytest.raises(ValueError, match="translation must be"):
        costs.evaluate_prepared(jnp.zeros((3, 20)), jnp.zeros((2, 3)), prepared, model=model, camera=cam)
    with pytest.raises(ValueError, match="camera"):
        costs.evaluate_prepared(jnp.zeros((1, 20)), jnp.asarray(T0), prepared, model=model, camera=cam.scaled(80, 60))
    with pytest.raises(ValueError, match="sigma"):
        costs.soft_costs(a_true, T0, obs, model=model, camera=cam, config=render.RenderConfig())
