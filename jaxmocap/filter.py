"""Particle filter for 3-D pose tracking (thesis chapter 4): CONDENSATION with the
thesis's heuristics, all particles evaluated in one batch.

* State: the 20 angles and the 3 translations of a pose (the thesis tracks the 20
  angles with the translation fixed by calibration; a moving subject needs the
  translation too: its diffusion can be set to 0 to get the thesis's state).
* Likelihood (4.12): ``log w = -F^2 / (2 sigma_F^2) - D_C^2 / (2 sigma_D^2)``.
* Diffusion (4.13): ``x' = x + S eps``, eps Gaussian with per-parameter standard
  deviation = the largest frame-to-frame change of that parameter; particles that
  leave Table 2-1 are clipped back onto it (kept valid rather than discarded).
* Resampling: multinomial (CONDENSATION) or weight-based deterministic (4.14), where
  parent i gets ``round(N w_i / sum w)`` children (largest remainders make the total
  N) and one child of the heaviest parent is kept undiffused.
* Hierarchical partitioned motion-based sampling (4.15-4.20): motion measures per part
  (torso, head, left arm, right arm) decide which sub-states are diffused; torso motion
  diffuses everything, parts that did not move keep their values.
* Prediction with local optimisation: a parent with at least N_D + 1 children turns
  N_D + 1 of them into a simplex, and the remaining children become its iterations (two
  evaluations per iteration here, so (n_i - N_D - 1) / 2 iterations), split between
  region and edge steps as the registration's iteration ratio says.

Kinematic jumps and the end-effector parameterisation (4.4.2.2.3 and later, missing
from the thesis text) are not implemented.

Resampling functions follow blackjax's form: ``(key, log_weights, num) -> ancestors``.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .body import ANGLE_NAMES, ARMS, CLOTHES, HEAD, N_ANGLES
from .optim.simplex import minimise
from .register import N_PARAMS, _default_base_step

# --- resampling -----------------------------------------------------------------------


def multinomial(key, log_weights, num: int):
    """CONDENSATION: ancestors drawn in proportion to the weights."""
    return jax.random.categorical(key, log_weights, shape=(num,))


def _normalised(log_weights):
    lw = jnp.where(jnp.isfinite(log_weights), log_weights, -jnp.inf)
    lw = jnp.where(jnp.isfinite(lw).any(), lw, jnp.zeros_like(lw))  # all -inf: uniform
    return jnp.exp(lw - jax.scipy.special.logsumexp(lw))


def deterministic_counts(log_weights, num: int):
    """Children per parent (4.14): round(N w_i), made to sum to N by largest remainders."""
    w = _normalised(log_weights)
    target = num * w
    base = jnp.floor(target).astype(jnp.int32)
    short = num - base.sum()
    rank = jnp.argsort(jnp.argsort(-(target - base)))  # rank of each remainder, largest first
    return base + (rank < short).astype(jnp.int32)


def deterministic(key, log_weights, num: int):
    """Weight-based deterministic resampling: ancestors sorted by parent (the key is
    unused, kept for a common signature)."""
    del key
    counts = deterministic_counts(log_weights, num)
    return jnp.repeat(jnp.arange(log_weights.shape[0]), counts, total_repeat_length=num)


# --- configuration --------------------------------------------------------------------

def part_masks() -> np.ndarray:
    """(4, 23) boolean: which parameters belong to torso, head, left arm, right arm."""
    m = np.zeros((4, N_PARAMS), bool)
    for i, n in enumerate(ANGLE_NAMES):
        if n.startswith("vl5"):
            m[0, i] = True
        elif n.startswith("skullbase"):
            m[1, i] = True
        elif n.startswith("l_"):
            m[2, i] = True
        else:
            m[3, i] = True
    m[0, N_ANGLES:] = True  # translation moves everything, like the torso
    return m


@dataclasses.dataclass(frozen=True)
class ParticleFilterConfig:
    """Particle filter settings.  ``sigma_F`` and ``sigma_D_px``: typical variability of
    F and D_C over a sequence (4.12); ``diffusion_scale``: S of (4.13);
    ``diffusion_std``: per-parameter standard deviation (default: the registration's
    base step, about the largest frame-to-frame change at 25 fps)."""

    n_particles: int = 200
    sigma_F: float = 0.08
    sigma_D_px: float = 2.0
    diffusion_scale: float = 1.0
    diffusion_std: tuple[float, ...] = dataclasses.field(default_factory=_default_base_step)
    deterministic_resampling: bool = True
    partitioned_sampling: bool = True
    #: tau of (4.20): the largest fraction of a part's overlap that changes between frames
    #: without motion; a part moved when its overlap change exceeds tau x its overlap.
    motion_tau: float = 0.05
    local_optimisation: bool = True
    #: fraction of each simplex's iterations spent on the edge step (from the allocation
    #: curve; 0 = region only)
    edge_fraction: float = 0.3
    seed: int = 0

    def compiled(self) -> "ParticleFilterConfig":
        """The part of this config a compiled filter step is keyed by: the ``seed`` only
        starts the random key of the filter's state (:func:`init_state`), outside it."""
        return dataclasses.replace(self, seed=0)

    def __post_init__(self):
        if self.n_particles < 2:
            raise ValueError("a particle filter needs at least 2 particles")
        if len(self.diffusion_std) != N_PARAMS:
            raise ValueError(f"diffusion_std needs {N_PARAMS} entries")


class FilterState(eqx.Module):
    particles: jnp.ndarray  # (N, 23)
    log_weights: jnp.ndarray  # (N,)
    key: jnp.ndarray


class FilterInfo(eqx.Module):
    estimate: jnp.ndarray  # (23,) the heaviest particle
    F: jnp.ndarray  # (N,)
    D: jnp.ndarray  # (N,)
    ancestors: jnp.ndarray  # (N,)
    n_simplices: jnp.ndarray  # number of families optimised


def init_state(q0, cfg: ParticleFilterConfig) -> FilterState:
    q0 = jnp.asarray(q0, jnp.float32)
    N = cfg.n_particles
    return FilterState(jnp.broadcast_to(q0, (N, N_PARAMS)), jnp.zeros(N), jax.random.PRNGKey(cfg.seed))


def motion_measures(labels_prev, labels_now, parts_prev) -> np.ndarray:
    """(4.15) y_k = | |A_k(I_{t-1}) n B_k| - |A_k(I_t) n B_k| | and lambda_k's overlap
    |A_k(I_{t-1}) n B_k| for the parts torso (clothes), head, left arm, right arm
    (arms class); ``parts_prev`` (H, W) int: the previous estimate's projection with
    0 none, 1 torso, 2 head, 3 left arm, 4 right arm.  Returns (2, 4): y and overlap."""
    cls = (CLOTHES, HEAD, ARMS, ARMS)
    y, ov = np.zeros(4), np.zeros(4)
    for k in range(4):
        B = parts_prev == k + 1
        a_prev = np.count_nonzero((labels_prev == cls[k]) & B)
        a_now = np.count_nonzero((labels_now == cls[k]) & B)
        y[k], ov[k] = abs(a_prev - a_now), a_prev
    return np.stack([y, ov])


def moved_parts(measures, tau: float) -> np.ndarray:
    """(4.16-4.20): boolean (4,) of the parts whose motion exceeds lambda_k = tau |A n B|."""
    y, ov = measures
    return y > tau * np.maximum(ov, 1.0)


def filter_step(state: FilterState, obs, moved, lower, upper, *, cost_fn, cfg: ParticleFilterConfig):
    """One frame: resample, predict (diffusion / HPM / local optimisation), weigh.

    ``cost_fn(points (S, 23), obs) -> (F (S,), D (S,))``; ``moved`` (4,) bool from
    :func:`moved_parts` (all True disables partitioned sampling); ``lower``/``upper``
    (23,) the box.  Jittable (N and the family capacity are static)."""
    N = cfg.n_particles
    key, k_res, k_diff = jax.random.split(state.key, 3)
    if cfg.deterministic_resampling:
        anc = deterministic(k_res, state.log_weights, N)
    else:
        anc = jnp.sort(multinomial(k_res, state.log_weights, N))  # families contiguous
    x = state.particles[anc]

    # diffusion mask: torso (or translation) motion diffuses everything
    masks = jnp.asarray(part_masks())
    moved = jnp.asarray(moved)
    if cfg.partitioned_sampling:
        mask = jnp.where(moved[0], jnp.ones(N_PARAMS, bool), (masks & moved[:, None]).any(0))
    else:
        mask = jnp.ones(N_PARAMS, bool)
    std = cfg.diffusion_scale * jnp.asarray(cfg.diffusion_std, jnp.float32)
    eps = jax.random.normal(k_diff, x.shape) * std * mask
    if cfg.deterministic_resampling:
        # one child of the heaviest parent stays undiffused (sample depletion guard)
        heaviest = jnp.argmax(state.log_weights)
        first_child = jnp.argmax(anc == heaviest)
        eps = eps.at[first_child].set(0.0)
    x = jnp.clip(x + eps, lower, upper)

    n_simplices = jnp.asarray(0)
    if cfg.local_optimisation:
        nd1 = N_PARAMS + 1
        G = N // nd1  # family capacity (static)
        if G > 0:
            counts = jnp.bincount(anc, length=state.particles.shape[0])
            order = jnp.argsort(-counts)[:G]  # the G largest families
            fam_n = counts[order]
            active = fam_n >= nd1
            # first index of each family in the (sorted-by-parent) ancestor array
            starts = jnp.argmax(anc[None, :] == order[:, None], axis=1)
            idx = starts[:, None] + jnp.arange(nd1)[None, :]  # (G, nd1)
            idx = jnp.clip(idx, 0, N - 1)
            verts = x[idx]  # (G, nd1, 23)
            iters = jnp.where(active, (fam_n - nd1) // 2, 0)
            edge_it = jnp.round(iters * cfg.edge_fraction).astype(jnp.int32)
            reg_it = iters - edge_it
            region = lambda p, o: cost_fn(p, o)[0]
            edge = lambda p, o: cost_fn(p, o)[1]
            max_it = max(N // 2, 1)
            sol = minimise(region, verts, lower, upper, obs, max_iters=jnp.minimum(reg_it, max_it))
            sol = minimise(edge, sol.vertices, lower, upper, obs, max_iters=jnp.minimum(edge_it, max_it))
            new_verts = jnp.where(active[:, None, None], sol.vertices, verts)
            x = x.at[idx].set(new_verts)
            # the children consumed as iterations take the final simplex's vertices in turn
            fam_all = starts[:, None] + jnp.arange(N)[None, :]  # (G, N) candidate member slots
            member = (jnp.arange(N)[None, :] >= nd1) & (jnp.arange(N)[None, :] < fam_n[:, None]) & active[:, None]
            src = new_verts[:, jnp.arange(N) % nd1]  # (G, N, 23)
            tgt = jnp.where(member, jnp.clip(fam_all, 0, N - 1), N)  # N = dropped
            x = x.at[tgt.reshape(-1)].set(src.reshape(-1, N_PARAMS), mode="drop")
            n_simplices = active.sum()

    F, D = cost_fn(x, obs)
    logw = -(F ** 2) / (2 * cfg.sigma_F ** 2) - (D ** 2) / (2 * cfg.sigma_D_px ** 2)
    logw = jnp.where(jnp.isfinite(logw), logw, -jnp.inf)
    best = jnp.argmax(logw)
    info = FilterInfo(estimate=x[best], F=F, D=D, ancestors=anc, n_simplices=n_simplices)
    return FilterState(x, logw, key), info
