"""The soft renderer: tends to the hard maps as sigma -> 0, gradients match finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap import costs, render
from jaxmocap.observation import observation_from_class_map
from jaxmocap.render import reference as R

T0 = np.array([0.0, 170.0, 1400.0])


sample_angles = R.random_gesture_angles
#: the pose the module's observation is rendered from
SETUP_POSE = sample_angles(np.random.default_rng(5))


@pytest.fixture(scope="module")
def setup():
    model = jm.default_model()
    cam = jm.Camera.default()
    rng = np.random.default_rng(5)
    a_obs = SETUP_POSE
    obs = observation_from_class_map(R.render_labels_reference(a_obs, T0, model=model, camera=cam))
    prepared = costs.prepare_observation(obs)
    cfg = render.RenderConfig(sigma=0.7)
    f = jax.jit(lambda a, t: jnp.stack(costs.soft_costs(a, t, prepared, model=model, camera=cam, config=cfg)))
    jac = jax.jit(jax.jacfwd(lambda a, t: jnp.stack(costs.soft_costs(a, t, prepared, model=model, camera=cam, config=cfg)), argnums=(0, 1)))
    return model, cam, prepared, f, jac, rng


def test_soft_maps_tend_to_the_hard_ones(setup):
    model, cam, _, _, _, rng = setup
    soft = jax.jit(lambda a, t: render.render_labels(a, t, model=model, camera=cam, config=render.RenderConfig(sigma=0.05)))
    cov = jax.jit(lambda a, t: render.render_soft(a, t, model=model, camera=cam, config=render.RenderConfig(sigma=0.05)))
    for _ in range(3):
        a = sample_angles(rng)
        ref = R.render_labels_reference(a, T0, model=model, camera=cam)
        lab = np.asarray(soft(a, T0))
        assert (lab == ref).mean() >= 0.99
        c = np.asarray(cov(a, T0))
        assert c.shape == (cam.height, cam.width, 3) and c.min() >= 0 and c.sum(-1).max() <= 1.0 + 1e-5


def test_soft_costs_are_finite_and_close_to_hard(setup):
    model, cam, prepared, f, _, rng = setup
    a = sample_angles(rng)
    Fs, Ds = np.asarray(f(a, T0))
    Fh, Dh = costs.evaluate_poses(a[None], T0, prepared, model=model, camera=cam)
    assert np.isfinite([Fs, Ds]).all()
    assert abs(Fs - float(Fh[0])) < 0.15 * float(Fh[0]) + 0.05
    assert abs(Ds - float(Dh[0])) < 0.15 * float(Dh[0]) + 0.3


def test_gradients_match_finite_differences(setup):
    """Directional derivatives at sigma = 0.7 px against central differences.

    The soft costs are smooth but for rare kinks (a face turning, two pieces trading
    their painter's order); a few of the random directions may straddle one."""
    model, cam, prepared, f, jac, rng = setup
    ok_f, ok_d, n = 0, 0, 0
    for _ in range(4):
        a = jnp.asarray(sample_angles(rng), jnp.float32)
        t = jnp.asarray(T0 + rng.normal(0, 20, 3), jnp.float32)
        Ja, Jt = jac(a, t)
        assert np.isfinite(np.asarray(Ja)).all() and np.isfinite(np.asarray(Jt)).all()
        for kind in ("angles", "translation"):
            if kind == "angles":
                v = rng.normal(size=20)
                v = jnp.asarray(v / np.linalg.norm(v), jnp.float32)
                h = 2e-3
                fd = (f(a + h * v, t) - f(a - h * v, t)) / (2 * h)
                ad = Ja @ v
            else:
                v = jnp.asarray(rng.normal(size=3), jnp.float32)
                h = 0.5
                fd = (f(a, t + h * v) - f(a, t - h * v)) / (2 * h)
                ad = Jt @ v
            fd, ad = np.asarray(fd), np.asarray(ad)
            n += 1
            ok_f += abs(ad[0] - fd[0]) <= 0.1 * abs(fd[0]) + 2e-3
            ok_d += abs(ad[1] - fd[1]) <= 0.15 * abs(fd[1]) + 2e-2
    assert ok_f >= n - 1, (ok_f, n)
    assert ok_d >= n - 2, (ok_d, n)


def test_soft_costs_guide_towards_the_observed_pose(setup):
    """Plain gradient descent on the soft F (its gradient from the module's compiled
    Jacobian: one compiled program fewer) moves a perturbed arm towards the observed pose."""
    model, cam, prepared, f, jac, rng = setup
    a_obs = np.asarray(SETUP_POSE)
    t = jnp.asarray(T0, jnp.float32)
    a = jnp.asarray(a_obs, jnp.float32).at[jm.ANGLE_NAMES.index("l_shoulder_abduct")].add(0.25)
    F0 = float(f(a, t)[0])
    for _ in range(10):
        grad = jac(a, t)[0][0]  # dF/dangles
        a = a - 0.02 * grad / (jnp.linalg.norm(grad) + 1e-9)
    assert float(f(a, t)[0]) < F0
    i = jm.ANGLE_NAMES.index("l_shoulder_abduct")
    assert abs(float(a[i]) - a_obs[i]) < 0.25
