"""A pose prior: a Gaussian mixture over the 20 Table 2-1 joint angles, learned from
motion capture.

The density of a pose ``a`` (20,) in radians, Table 2-1 order
(:data:`jaxmocap.body.ANGLE_NAMES`), is

    p(a) = sum_k w_k N(a; mu_k, Sigma_k),    Sigma_k = S_k + floor I,

with ``S_k`` the covariance EM finds for component k and ``floor`` the variance floor
(:data:`VARIANCE_FLOOR_RAD2`, (1 degree)^2 by default).  Retargeting clips angles onto
their Table 2-1 limits for many frames (the neck's +-10 degrees in about a quarter of
them, shoulder flexion at +25 and shoulder twisting at its limits in about an eighth,
the wrist pivot at its limit in about a sixth), which puts mass on single values and
would let a component collapse onto one with a singular covariance and an unbounded
density; the floor keeps every component at least one degree wide along every axis.

The mixture is normalised over R^20, so :func:`log_density` is in nats per pose with
radians as the unit of volume.  It is not renormalised to the Table 2-1 box: the
components spread across the limits the data pile up on, and only about half of the
shipped mixture's mass lies inside the box (``load_info()["mass_inside_table_2_1"]``);
inside it, ``log_density`` differs from the density renormalised to the box by that
constant (its log).

Each component is stored as its weight, its mean (rad) and the Cholesky factor ``L_k``
of its precision, ``Sigma_k^-1 = L_k L_k^T`` (upper triangular, 1/rad; scikit-learn's
``precisions_cholesky_``), so that ``log N = -(D log 2 pi + |(a - mu_k) L_k|^2) / 2 +
sum log diag L_k``.

The shipped prior (``jaxmocap/data/pose_prior.npz``, :meth:`PosePrior.load_default`)
was fitted by ``experiments/fit_prior.py`` to the allowed contents of the Bandai Namco
Research Motion dataset (CC BY-NC 4.0), retargeted onto the model
(:mod:`jaxmocap.retarget`) at 10 frames per second, every take that the development
set uses left out; the number of components was chosen by the mean log-likelihood of
held-out takes.  :func:`load_info` returns what the fit recorded (takes, frames, K,
seed, floor, held-out log-likelihood per K).

:func:`log_density` is pure JAX, jittable and vmappable, and takes any number of
leading batch axes; :func:`fit_prior` (scikit-learn's EM, imported only when called)
and :func:`save` / :func:`load` are the NumPy edge.
"""

from __future__ import annotations

import functools
import json
import math
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from .body import ANGLE_NAMES, N_ANGLES
from .datafile import read_npz_with_meta

__all__ = ["PosePrior", "log_density", "log_ratio_to_box", "fit_prior", "save", "load", "load_info",
           "VARIANCE_FLOOR_RAD2", "DEFAULT_PRIOR_FILE"]

#: Added to the diagonal of every component's covariance, rad^2: (1 degree)^2.
VARIANCE_FLOOR_RAD2: float = math.radians(1.0) ** 2

#: The shipped prior, inside the package.
DEFAULT_PRIOR_FILE = "pose_prior.npz"

_FORMAT = "jaxmocap.pose_prior/1"


class PosePrior(eqx.Module):
    """A Gaussian mixture over joint angles (rad): ``weights`` (K,) summing to 1,
    ``means_rad`` (K, D) and ``precision_cholesky_per_rad`` (K, D, D), upper triangular
    with a positive diagonal, each component's precision ``L L^T``.  D is 20 for a pose
    prior (Table 2-1 order); any D works."""

    weights: jnp.ndarray = eqx.field(converter=jnp.asarray)
    means_rad: jnp.ndarray = eqx.field(converter=jnp.asarray)
    precision_cholesky_per_rad: jnp.ndarray = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        w, m, L = self.weights.shape, self.means_rad.shape, self.precision_cholesky_per_rad.shape
        if len(m) != 2 or w != m[:1] or L != m + m[1:]:
            raise ValueError(f"PosePrior: inconsistent shapes: weights {w}, means {m}, precision Cholesky factors {L}")

    @property
    def n_components(self) -> int:
        return int(self.means_rad.shape[0])

    @property
    def n_angles(self) -> int:
        return int(self.means_rad.shape[1])

    @staticmethod
    def load_default() -> "PosePrior":
        """The prior shipped with the package (``jaxmocap/data/pose_prior.npz``); read
        once per process (NumPy arrays cached, so that it is safe to call inside a
        traced function)."""
        return PosePrior(*_default_arrays())


def log_density(prior: PosePrior, angles_rad: jnp.ndarray) -> jnp.ndarray:
    """The normalised log density (nats, radians as the unit of volume) of poses
    ``angles_rad`` (..., D) under ``prior``; shape (...).  Pure JAX: jittable,
    vmappable, differentiable in the angles and in the prior's arrays."""
    means = prior.means_rad
    L = prior.precision_cholesky_per_rad
    K, D = means.shape
    a = jnp.asarray(angles_rad, dtype=means.dtype)
    assert a.shape[-1:] == (D,), f"expected poses (..., {D}), got {a.shape}"
    y = jnp.einsum("...kd,kde->...ke", a[..., None, :] - means, L)  # (..., K, D) whitened
    log_det = jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)), axis=-1)  # (K,) = -log sqrt det Sigma_k
    log_normal = log_det - 0.5 * (D * math.log(2.0 * math.pi) + jnp.sum(y * y, axis=-1))  # (..., K)
    out = logsumexp(log_normal + jnp.log(prior.weights), axis=-1)
    assert out.shape == a.shape[:-1]
    return out


def _log_box_volume() -> float:
    """log of the Table 2-1 box's volume (rad^20)."""
    from .body import ANGLE_MAX_RAD, ANGLE_MIN_RAD

    return float(np.sum(np.log(np.asarray(ANGLE_MAX_RAD) - np.asarray(ANGLE_MIN_RAD))))


def log_ratio_to_box(prior: PosePrior, angles_rad: jnp.ndarray, mix: float = 0.1) -> jnp.ndarray:
    """``log((1 - mix) p(a) / u + mix)`` of poses (..., 20): the prior mixed with the
    uniform density u over the Table 2-1 box (weight ``mix``), relative to that uniform
    density (nats).  Positive where the prior finds a pose more likely than a uniform
    draw from the box; never below ``log(mix)``, so that a pose the motion capture never
    showed (a motion outside its contents) pays a bounded price.  The registration's
    and the particle filter's prior term (a negative log-prior up to a constant)."""
    log_p = log_density(prior, angles_rad) + _log_box_volume()
    return jnp.logaddexp(math.log1p(-mix) + log_p, math.log(mix))


def fit_prior(samples_rad, n_components: int, seed: int, *, variance_floor_rad2: float = VARIANCE_FLOOR_RAD2,
              max_iter: int = 500, n_init: int = 1) -> PosePrior:
    """A ``n_components`` Gaussian mixture fitted to ``samples_rad`` (N, D) by EM
    (scikit-learn's ``GaussianMixture``: full covariances, k-means initialisation drawn
    with ``seed``, ``variance_floor_rad2`` added to every covariance's diagonal, the best
    of ``n_init`` starts).  The same samples and seed give the same prior."""
    try:
        from sklearn.mixture import GaussianMixture
    except ImportError as e:
        raise ImportError("fit_prior needs scikit-learn (pip install 'jaxmocap[test]' or pip install scikit-learn); "
                          "loading and evaluating a prior does not") from e
    x = np.asarray(samples_rad, np.float64)
    if x.ndim != 2 or not np.isfinite(x).all():
        raise ValueError(f"fit_prior: expected finite samples (N, D), got shape {x.shape}"
                         + ("" if x.ndim != 2 else " with NaN or inf values"))
    if not 1 <= n_components <= len(x):
        raise ValueError(f"fit_prior: n_components must be in [1, {len(x)}] (the number of samples), "
                         f"got {n_components}")
    if not variance_floor_rad2 > 0:
        raise ValueError(f"fit_prior: variance_floor_rad2 must be positive, got {variance_floor_rad2}")
    from threadpoolctl import threadpool_limits  # a dependency of scikit-learn

    gmm = GaussianMixture(n_components=n_components, covariance_type="full", reg_covar=variance_floor_rad2,
                          max_iter=max_iter, n_init=n_init, random_state=seed)
    # EM on 20-D covariances is many small matrix products: threaded BLAS only adds
    # contention (measured 3x-13x slower with two threads on a busy 2-core machine)
    with threadpool_limits(limits=1):
        gmm.fit(x)
    return PosePrior(np.asarray(gmm.weights_), np.asarray(gmm.means_), np.asarray(gmm.precisions_cholesky_))


# --- files ----------------------------------------------------------------------------

def _default_path():
    return resources.files("jaxmocap") / "data" / DEFAULT_PRIOR_FILE


@functools.lru_cache(maxsize=1)
def _default_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # NumPy only: this may first run inside a traced function, where JAX arrays are tracers
    return _checked_arrays(_default_path())


def save(path, prior: PosePrior, info: dict | None = None) -> None:
    """Write ``prior`` (float64) and ``info`` (a JSON-able dict: how it was fitted) to
    an ``.npz`` file."""
    w, m, L = (np.asarray(v, np.float64) for v in (prior.weights, prior.means_rad, prior.precision_cholesky_per_rad))
    meta = dict(format=_FORMAT, angle_names=list(ANGLE_NAMES) if m.shape[1] == N_ANGLES else None,
                info=info or {})
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez_compressed(f, weights=w, means_rad=m, precision_cholesky_per_rad=L,
                            meta_json=np.array(json.dumps(meta)))


def _read(path) -> tuple[dict, dict]:
    return read_npz_with_meta(path, required={"weights", "means_rad", "precision_cholesky_per_rad"},
                              file_format=_FORMAT, what="pose prior", remedy="run experiments/fit_prior.py to fit one")


def _checked_arrays(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(weights, means, precision Cholesky factors) of a prior file, NumPy (checked)."""
    arrays, meta = _read(path)
    w, m, L = arrays["weights"], arrays["means_rad"], arrays["precision_cholesky_per_rad"]
    if m.ndim != 2 or w.shape != m.shape[:1] or L.shape != m.shape + m.shape[1:]:
        raise ValueError(f"{path}: inconsistent shapes {w.shape}, {m.shape}, {L.shape}")
    if m.shape[1] == N_ANGLES and meta.get("angle_names") not in (None, list(ANGLE_NAMES)):
        raise ValueError(f"{path}: its angles are not in Table 2-1 order (jaxmocap.body.ANGLE_NAMES)")
    diag = np.diagonal(L, axis1=-2, axis2=-1)
    if not (np.all(w >= 0) and abs(w.sum() - 1.0) < 1e-6 and np.all(diag > 0) and np.allclose(np.tril(L, -1), 0)):
        raise ValueError(f"{path}: not a valid mixture (weights must be >= 0 and sum to 1, the precision Cholesky "
                         "factors upper triangular with a positive diagonal)")
    return w, m, L


def load(path) -> PosePrior:
    """Read a prior written by :func:`save`; ValueError if it is not a valid mixture."""
    return PosePrior(*_checked_arrays(path))


def load_info(path=None) -> dict:
    """What the fit recorded in a prior file (the shipped one by default)."""
    return _read(_default_path() if path is None else path)[1]["info"]
