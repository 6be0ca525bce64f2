import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import linalg
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

import jaxmocap as jm
from jaxmocap.prior import (VARIANCE_FLOOR_RAD2, PosePrior, fit_prior, load, load_info, log_density, save)


# one compiled program per input shape (the eager call compiles each of its operations)
_log_density = jax.jit(log_density)


def _prior_from_covariances(weights, means, covariances) -> PosePrior:
    """A mixture from its covariances (the precision Cholesky factors as scikit-learn's)."""
    chol = []
    for cov in covariances:
        cov_chol = linalg.cholesky(cov, lower=True)
        chol.append(linalg.solve_triangular(cov_chol, np.eye(len(cov)), lower=True).T)
    return PosePrior(np.asarray(weights), np.asarray(means), np.stack(chol))


def _random_covariance(rng, d, scale_rad):
    A = rng.normal(size=(d, d))
    Q, _ = np.linalg.qr(A)
    stds = scale_rad * rng.uniform(0.3, 1.0, size=d)
    return Q @ np.diag(stds**2) @ Q.T


def _covariances(prior: PosePrior) -> np.ndarray:
    L = np.asarray(prior.precision_cholesky_per_rad, np.float64)
    return np.linalg.inv(np.einsum("kij,klj->kil", L, L))


def _two_blobs(rng, n=600):
    a = rng.normal([0.3, -0.2], [0.10, 0.05], size=(n, 2))
    b = rng.normal([-0.4, 0.5], [0.05, 0.15], size=(n // 2, 2))
    return np.concatenate([a, b])


# --- normalisation --------------------------------------------------------------------


def test_single_gaussian_matches_scipy(rng):
    d = jm.N_ANGLES
    mean = rng.uniform(jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD) * 0.3
    cov = _random_covariance(rng, d, 0.3)
    prior = _prior_from_covariances([1.0], mean[None], cov[None])
    x = mean + rng.normal(size=(50, d)) * 0.3
    want = multivariate_normal(mean, cov).logpdf(x)
    np.testing.assert_allclose(np.asarray(_log_density(prior, x)), want, rtol=1e-5, atol=2e-3)


def test_mixture_matches_scipy_logsumexp(rng):
    d, k = jm.N_ANGLES, 4
    weights = rng.dirichlet(np.ones(k))
    means = rng.normal(size=(k, d)) * 0.4
    covs = np.stack([_random_covariance(rng, d, 0.2) for _ in range(k)])
    prior = _prior_from_covariances(weights, means, covs)
    x = means[rng.integers(k, size=60)] + rng.normal(size=(60, d)) * 0.2
    per = np.stack([multivariate_normal(means[j], covs[j]).logpdf(x) for j in range(k)], -1)
    want = logsumexp(per + np.log(weights), axis=-1)
    np.testing.assert_allclose(np.asarray(_log_density(prior, x)), want, rtol=1e-5, atol=2e-3)


def test_fitted_2d_mixture_integrates_to_one(rng):
    prior = fit_prior(_two_blobs(rng), 3, seed=0)
    u = np.linspace(-1.6, 1.6, 641)
    step = u[1] - u[0]
    grid = np.stack(np.meshgrid(u, u, indexing="ij"), -1)  # (641, 641, 2)
    density = np.exp(np.asarray(_log_density(prior, grid), np.float64))
    assert abs(density.sum() * step * step - 1.0) < 2e-3


# --- fitting --------------------------------------------------------------------------


def test_fit_is_reproducible_under_a_seed(rng):
    x = _two_blobs(rng)
    a, b = fit_prior(x, 3, seed=7), fit_prior(x, 3, seed=7)
    for field in ("weights", "means_rad", "precision_cholesky_per_rad"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)))


def test_fit_recovers_a_known_mixture(rng):
    prior = fit_prior(_two_blobs(rng, n=2000), 2, seed=0)
    order = np.argsort(-np.asarray(prior.weights))
    np.testing.assert_allclose(np.asarray(prior.weights)[order], [2 / 3, 1 / 3], atol=0.02)
    np.testing.assert_allclose(np.asarray(prior.means_rad)[order], [[0.3, -0.2], [-0.4, 0.5]], atol=0.02)
    stds = np.sqrt(np.diagonal(_covariances(prior), axis1=-2, axis2=-1))[order]
    np.testing.assert_allclose(stds, [[0.10, 0.05], [0.05, 0.15]], rtol=0.1)


def test_variance_floor_keeps_a_clipped_angle_finite(rng):
    x = rng.normal(size=(400, 3)) * 0.2
    x[:, 1] = math.radians(10.0)  # e.g. the neck held at its Table 2-1 limit
    prior = fit_prior(x, 2, seed=0)
    variances = np.diagonal(_covariances(prior), axis1=-2, axis2=-1)
    assert np.all(variances >= VARIANCE_FLOOR_RAD2 * (1 - 1e-4))
    np.testing.assert_allclose(variances[:, 1], VARIANCE_FLOOR_RAD2, rtol=1e-3)
    assert np.all(np.isfinite(np.asarray(_log_density(prior, x))))


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="finite"):
        fit_prior(np.full((10, 2), np.nan), 1, seed=0)
    with pytest.raises(ValueError, match="n_components"):
        fit_prior(np.zeros((3, 2)), 5, seed=0)


def test_fit_without_scikit_learn_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "sklearn.mixture", None)
    with pytest.raises(ImportError, match="scikit-learn"):
        fit_prior(np.zeros((10, 2)), 1, seed=0)


# --- files ----------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path, rng):
    prior = fit_prior(_two_blobs(rng), 2, seed=0)
    path = tmp_path / "prior.npz"
    save(path, prior, dict(n_components=2, note="synthetic"))
    back = load(path)
    for field in ("weights", "means_rad", "precision_cholesky_per_rad"):
        np.testing.assert_array_equal(np.asarray(getattr(back, field)), np.asarray(getattr(prior, field)))
    assert load_info(path) == dict(n_components=2, note="synthetic")


def test_load_rejects_an_invalid_mixture(tmp_path):
    bad = PosePrior(np.array([0.5, 0.2]), np.zeros((2, 2)), np.stack([np.eye(2)] * 2))
    save(tmp_path / "bad.npz", bad)
    with pytest.raises(ValueError, match="sum to 1"):
        load(tmp_path / "bad.npz")
    with pytest.raises(FileNotFoundError, match="fit_prior"):
        load(tmp_path / "missing.npz")


# --- the shipped prior ----------------------------------------------------------------


@pytest.fixture(scope="module")
def default_prior():
    return PosePrior.load_default()


def test_default_prior_loads_with_its_record(default_prior):
    info = load_info()
    assert default_prior.n_angles == jm.N_ANGLES
    assert default_prior.n_components == info["n_components"]
    assert info["variance_floor_rad2"] == VARIANCE_FLOOR_RAD2
    assert info["takes"] > 0 and info["frames"] > 0 and info["takes_excluded_devset"] > 0
    assert math.isfinite(info["heldout_mean_loglik"])
    assert not any(r.startswith(("guide", "bye", "call", "raise-up", "wave")) for r in info["devset_sources"])


def _typical_poses():
    return np.stack([
        jm.degrees(l_shoulder_abduct=15, r_shoulder_abduct=-15),  # arms hanging by the sides
        jm.degrees(l_shoulder_abduct=15, r_shoulder_abduct=-15, l_shoulder_flexion=-20, r_shoulder_flexion=15,
                   l_elbow_flexion=-40, r_elbow_flexion=-30),  # walking
        jm.degrees(l_shoulder_abduct=20, r_shoulder_abduct=-20, l_elbow_flexion=-90, r_elbow_flexion=-90,
                   l_shoulder_flexion=-10, r_shoulder_flexion=-10),  # forearms forward
        jm.degrees(vl5_tilt=20, l_shoulder_abduct=10, r_shoulder_abduct=-10),  # bowing
    ])


def _implausible_pose():
    """Both arms at odd corners of Table 2-1: swung back, raised, fully twisted, elbows folded."""
    return jm.degrees(l_shoulder_flexion=25, l_shoulder_twisting=-60, l_shoulder_abduct=100, r_shoulder_flexion=25,
                      r_shoulder_twisting=60, r_shoulder_abduct=-100, l_elbow_flexion=-150, r_elbow_flexion=-150,
                      l_wrist_flexion=20, l_wrist_pivot=-37, r_wrist_flexion=20, r_wrist_pivot=27)


def test_default_prior_prefers_plausible_poses(default_prior):
    rest = float(_log_density(default_prior, jnp.zeros(jm.N_ANGLES)))
    typical = np.asarray(_log_density(default_prior, _typical_poses()))
    odd = float(_log_density(default_prior, _implausible_pose()))
    assert math.isfinite(rest) and np.all(np.isfinite(typical))
    assert odd < rest - 50.0
    assert odd < typical.min() - 50.0
    assert typical.max() > rest  # arms slightly abducted are commoner than the model's exact zero


def test_jit_and_vmap_agree_with_the_batched_call(default_prior):
    poses = np.concatenate([_typical_poses(), _implausible_pose()[None]])
    batched = np.asarray(log_density(default_prior, poses))
    jitted = np.asarray(jax.jit(log_density)(default_prior, poses))
    mapped = np.asarray(jax.jit(jax.vmap(log_density, in_axes=(None, 0)))(default_prior, poses))
    np.testing.assert_allclose(jitted, batched, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(mapped, batched, rtol=1e-6, atol=1e-4)
    grid = np.asarray(_log_density(default_prior, poses.reshape(1, -1, 1, jm.N_ANGLES)))
    assert grid.shape == (1, len(poses), 1)
    np.testing.assert_allclose(grid.ravel(), batched, rtol=1e-6, atol=1e-4)


def test_gradient_matches_the_closed_form(default_prior):
    """d log p / da = -sum_k r_k Lambda_k (a - mu_k), r_k the responsibilities (NumPy, float64)."""
    poses = np.concatenate([_typical_poses(), _implausible_pose()[None]])
    grad = np.asarray(jax.jit(jax.vmap(jax.grad(log_density, argnums=1), in_axes=(None, 0)))(default_prior, poses))
    w, mu = np.asarray(default_prior.weights, np.float64), np.asarray(default_prior.means_rad, np.float64)
    covs = _covariances(default_prior)
    per = np.stack([multivariate_normal(mu[k], covs[k]).logpdf(poses) for k in range(len(w))], -1) + np.log(w)
    r = np.exp(per - logsumexp(per, axis=-1, keepdims=True))  # (n, K)
    want = -np.einsum("nk,kij,nkj->ni", r, np.linalg.inv(covs), poses[:, None] - mu)
    np.testing.assert_allclose(grad, want, rtol=2e-3, atol=2e-3 * np.abs(want).max())


def test_the_registration_and_the_filter_take_the_prior_as_configured():
    """The registration's prior term: the motion prior alone at weight 0, minus w x the
    prior's log ratio to the box otherwise (lower for a likelier pose); the filter's
    weights favour a likelier pose by prior_weight x the same ratio."""
    import jax

    import jaxmocap as jm
    from jaxmocap.filter import ParticleFilterConfig, filter_step, init_state
    from jaxmocap.prior import PosePrior, log_ratio_to_box
    from jaxmocap.register import RegistrationConfig, prior_terms, search_box

    prior = PosePrior.load_default()
    likely = jnp.asarray(jm.degrees(l_shoulder_abduct=20, r_shoulder_abduct=-20, l_elbow_flexion=-20,
                                    r_elbow_flexion=-20), jnp.float32)
    odd = jnp.asarray(jm.degrees(l_shoulder_flexion=-170, l_shoulder_abduct=-20, l_shoulder_twisting=-60,
                                 r_shoulder_flexion=20, r_shoulder_abduct=100, r_elbow_flexion=-140), jnp.float32)
    t = jnp.array([0.0, 200.0, 1800.0])
    q = jnp.stack([jnp.concatenate([likely, t]), jnp.concatenate([odd, t])])
    ratio = np.asarray(log_ratio_to_box(prior, q[:, :20]))
    assert ratio[0] > ratio[1] + 5 and ratio.min() >= np.log(0.1) - 1e-5
    off = np.asarray(prior_terms(q, q[:1], RegistrationConfig(pose_prior_weight=0.0)))
    on = np.asarray(prior_terms(q, q[:1], RegistrationConfig(pose_prior_weight=0.01)))
    np.testing.assert_allclose(on - off, -0.01 * ratio, rtol=1e-5, atol=1e-6)
    assert on[0] < on[1]

    cost = lambda p, o: (jnp.full(p.shape[0], 0.3), jnp.zeros(p.shape[0]))  # noqa: E731 (the image says nothing)
    lower, upper = search_box(t, RegistrationConfig())
    cfg = ParticleFilterConfig.thesis(n_particles=8, local_optimisation=False, partitioned_sampling=False,
                                      diffusion_scale=0.0, prior_weight=0.5)
    state = init_state(q[0], cfg)
    state = state.__class__(state.particles.at[4:].set(q[1]), state.log_weights, state.key)
    new, _ = jax.jit(lambda s: filter_step(s, None, np.ones(4, bool), lower, upper, cost_fn=cost, cfg=cfg))(state)
    lw = np.asarray(new.log_weights)
    is_likely = np.abs(np.asarray(new.particles) - np.asarray(q[0])).max(1) < 1e-5
    assert is_likely.any() and (~is_likely).any()
    np.testing.assert_allclose(lw[is_likely].min() - lw[~is_likely].max(), 0.5 * (ratio[0] - ratio[1]), rtol=1e-3)


def test_the_shipped_prior_can_first_be_loaded_inside_a_compiled_loop():
    """The registration first reads the prior while its simplex loop is traced."""
    import jax

    import jaxmocap.prior as prior_module
    from jaxmocap.register import RegistrationConfig, prior_terms

    prior_module._default_arrays.cache_clear()
    cfg = RegistrationConfig(pose_prior_weight=0.01)

    def body(carry, _):
        return carry + prior_terms(jnp.zeros((2, 23)), jnp.zeros((2, 23)), cfg).sum(), None

    total = jax.jit(lambda: jax.lax.scan(body, 0.0, None, length=2)[0])()
    expected = -0.01 * 4 * float(prior_module.log_ratio_to_box(prior_module.PosePrior.load_default(), jnp.zeros(20)))
    np.testing.assert_allclose(float(total), expected, rtol=1e-5)
