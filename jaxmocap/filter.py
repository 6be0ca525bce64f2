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

* Proposal moves (thesis 4.4, after Sminchisescu and Triggs 2003): after the diffusion a
  share of the particles (``jump_fraction``) is replaced by one of its kinematic jumps
  (an elbow and/or wrist reflected in depth along its camera ray,
  :func:`jaxmocap.jumps.random_jumps`), and a share (``redetect_fraction``) has one arm's
  four angles drawn anew over Table 2-1 (re-detection of a lost arm); the weights then
  judge them like any other particle.
* End-effector diffusion (4.4.2.2.3, :mod:`jaxmocap.endeffector`): a share of the
  particles (``effector_fraction``) diffuses its arms as wrist positions in the camera
  frame and elbow swivels, with a larger spread along the camera's depth direction
  (where one view constrains the pose least) than across it.
* Pose prior (an extension, :mod:`jaxmocap.prior`): the weights times the learned
  prior's density ratio to the uniform box, raised to ``prior_weight``.
* Estimate: the heaviest particle or the weighted mean (``estimate``); both are in
  :class:`FilterInfo`, with the weighted mean and covariance of every joint centre
  over the particles (the per-joint uncertainty).

* Several devices (``shard_particles``, :mod:`jaxmocap.sharding`): every cost
  evaluation's particles split over ``jax.devices()``, the rest of the step whole on
  each device.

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
    base step, about the largest frame-to-frame change at 25 fps).

    The defaults are the ablation's best on the development set's validation clips
    (``experiments/ablation.py``, experiments/README.md "Particle filter ablation"),
    measured with the front end's luminance term: the full set, i.e. deterministic
    resampling, partitioned sampling, local optimisation, kinematic jumps (10% of the
    particles), end-effector diffusion (30%) and the pose prior in the weights (232.7 mm
    root-relative against 245.3 mm without partitioned sampling; with the thesis's
    background model it was the other way round, 257.0 against 211.2 mm)."""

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
    #: share of the particles replaced each frame by a kinematic jump of themselves
    jump_fraction: float = 0.1
    #: share of the particles with one arm's four angles drawn uniformly over Table 2-1
    redetect_fraction: float = 0.0
    #: share of the particles whose arms diffuse in end-effector space
    #: (:func:`jaxmocap.endeffector.diffuse_effectors`: each wrist moved with
    #: ``effector_std_depth_mm`` along its camera ray and ``effector_std_across_mm``
    #: across it, the elbow's swivel with ``effector_std_swivel_rad``), instead of in
    #: their four angles
    effector_fraction: float = 0.3
    effector_std_across_mm: float = 20.0
    effector_std_depth_mm: float = 60.0
    effector_std_swivel_rad: float = 0.15
    #: the pose prior as a factor of the weights (:mod:`jaxmocap.prior`): ``log w`` gets
    #: ``prior_weight * log_ratio_to_box(a)`` added (0 = off), the mixture mixed with
    #: the uniform density over Table 2-1 at ``prior_mix``
    prior_weight: float = 0.5
    prior_mix: float = 0.1
    #: a detector's 2-D keypoints (:mod:`jaxmocap.keypoints`; only where the observation
    #: carries them): ``keypoint_weight x`` their robust reprojection cost (scale
    #: ``keypoint_scale_px``) is added to F in the local optimisation and the weights
    keypoint_weight: float = 3.0
    keypoint_scale_px: float = 8.0
    #: the frame's estimate: "best" (the heaviest particle) or "mean" (weighted mean)
    estimate: str = "best"
    #: split every cost evaluation's particles over all of ``jax.devices()``
    #: (:mod:`jaxmocap.sharding`: a 1-D mesh over the batch, each device rendering its own
    #: block; the results equal the unsplit ones).  Off by default rather than automatic
    #: with several devices: the compiled program and the saved config then say how a run
    #: was made whatever the process's device count, and on one CPU, host devices
    #: (``--xla_force_host_platform_device_count``) share its cores: measure before
    #: turning it on there.
    shard_particles: bool = False
    seed: int = 0

    @classmethod
    def thesis(cls, **changes) -> "ParticleFilterConfig":
        """The thesis's filter (chapter 4): CONDENSATION with deterministic resampling,
        partitioned sampling and local optimisation, none of the later additions (no
        proposal moves, no prior in the weights); ``changes`` replace fields."""
        base = dict(deterministic_resampling=True, partitioned_sampling=True, local_optimisation=True,
                    jump_fraction=0.0, redetect_fraction=0.0, effector_fraction=0.0, prior_weight=0.0)
        return cls(**{**base, **changes})

    def compiled(self) -> "ParticleFilterConfig":
        """The part of this config a compiled filter step is keyed by: the ``seed`` only
        starts the random key of the filter's state (:func:`init_state`), outside it."""
        return dataclasses.replace(self, seed=0)

    def __post_init__(self):
        if self.n_particles < 2:
            raise ValueError("a particle filter needs at least 2 particles")
        if len(self.diffusion_std) != N_PARAMS:
            raise ValueError(f"diffusion_std needs {N_PARAMS} entries")
        shares = (self.jump_fraction, self.redetect_fraction, self.effector_fraction)
        if min(shares) < 0 or sum(shares) > 1:
            raise ValueError("jump_fraction, redetect_fraction and effector_fraction must be >= 0 and sum to at most 1")
        if self.estimate not in ("best", "mean"):
            raise ValueError(f"estimate must be 'best' or 'mean', got {self.estimate!r}")
        from .keypoints import validate_keypoint_settings

        validate_keypoint_settings("ParticleFilterConfig", self.keypoint_weight, self.keypoint_scale_px)

    def move_counts(self) -> tuple[int, int, int]:
        """(particles jumped, re-detected, diffused in end-effector space) each frame;
        the undiffused elite is never moved, so together they are at most N - 1."""
        left, out = self.n_particles - 1, []
        for share in (self.jump_fraction, self.redetect_fraction, self.effector_fraction):
            out.append(min(int(round(share * self.n_particles)), left))
            left -= out[-1]
        return tuple(out)


class FilterState(eqx.Module):
    particles: jnp.ndarray  # (N, 23)
    log_weights: jnp.ndarray  # (N,)
    key: jnp.ndarray


class FilterInfo(eqx.Module):
    estimate: jnp.ndarray  # (23,) the configured estimate (``ParticleFilterConfig.estimate``)
    best: jnp.ndarray  # (23,) the heaviest particle
    mean: jnp.ndarray  # (23,) the weighted mean of the particles
    F: jnp.ndarray  # (N,)
    D: jnp.ndarray  # (N,)
    ancestors: jnp.ndarray  # (N,)
    n_simplices: jnp.ndarray  # number of families optimised
    #: (J, 3) mm and (J, 3, 3) mm^2: weighted mean and covariance of each joint centre
    #: over the particles (camera frame), None without a body (``filter_step(body=...)``)
    joints_mean_mm: jnp.ndarray | None = None
    joints_cov_mm2: jnp.ndarray | None = None


def init_state(q0, cfg: ParticleFilterConfig) -> FilterState:
    """All particles at ``q0`` (23,), equal weights.  With ``cfg.shard_particles`` the
    state is whole on each of ``jax.devices()``, where :func:`filter_step` returns it, so
    that a jitted step sees the same placement every frame (one compilation)."""
    q0 = jnp.asarray(q0, jnp.float32)
    N = cfg.n_particles
    state = FilterState(jnp.broadcast_to(q0, (N, N_PARAMS)), jnp.zeros(N), jax.random.PRNGKey(cfg.seed))
    if cfg.shard_particles:
        from .sharding import batch_mesh, replicated

        state = jax.device_put(state, replicated(batch_mesh()))
    return state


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


def _moves(key, x, x_parent, keep, mask, lower, upper, cfg: ParticleFilterConfig, body):
    """The proposal moves on random particles (never ``keep``): kinematic jumps, arm
    re-detection, and the end-effector diffusion (from the parents' arms ``x_parent``,
    in place of their angle diffusion; only the arms that ``mask`` diffuses)."""
    from .jumps import ARM_ANGLES, random_jumps

    n_jump, n_redetect, n_effector = cfg.move_counts()
    if n_jump + n_redetect + n_effector == 0:
        return x
    if (n_jump or n_effector) and body is None:
        raise ValueError("jumps and the end-effector diffusion need the body: filter_step(body=(shape, proportions))")
    N = x.shape[0]
    k_perm, k_jump, k_arm, k_eff = jax.random.split(key, 4)
    perm = jax.random.permutation(k_perm, N)
    # the undiffused elite keeps its place: its slot in the drawn prefix takes perm[-1]
    take = perm[: n_jump + n_redetect + n_effector]
    take = jnp.where(take == keep, perm[-1], take)
    if n_jump:
        shape, proportions = body
        sel = take[:n_jump]
        a = random_jumps(k_jump, x[sel, :N_ANGLES], x[sel, N_ANGLES:], shape, proportions)
        x = x.at[sel, :N_ANGLES].set(a)
    if n_redetect:
        sel = take[n_jump:n_jump + n_redetect]
        half = n_redetect // 2
        for side, rows in (("l", sel[:half]), ("r", sel[half:])):
            if rows.shape[0]:
                idx = jnp.asarray(ARM_ANGLES[side])
                k_arm, k = jax.random.split(k_arm)
                u = jax.random.uniform(k, (rows.shape[0], idx.shape[0]))
                x = x.at[rows[:, None], idx[None, :]].set(lower[idx] + u * (upper[idx] - lower[idx]))
    if n_effector:
        from .endeffector import diffuse_effectors

        shape, proportions = body
        sel = take[n_jump + n_redetect:]
        arms = jnp.asarray(np.concatenate([ARM_ANGLES["l"], ARM_ANGLES["r"]]))
        start = x[sel, :N_ANGLES].at[:, arms].set(x_parent[sel][:, arms])  # the parents' arms, the rest diffused
        a = diffuse_effectors(k_eff, start, x[sel, N_ANGLES:], shape, proportions, cfg.effector_std_across_mm,
                              cfg.effector_std_depth_mm, cfg.effector_std_swivel_rad)
        a = jnp.where(mask[:N_ANGLES], a, start)  # an arm that did not move keeps its angles
        x = x.at[sel, :N_ANGLES].set(a)
    return jnp.clip(x, lower, upper)


def _joint_moments(x, w, body):
    """Mean (J, 3) and covariance (J, 3, 3) of the particles' joint centres under the
    normalised weights ``w`` (N,)."""
    from .body import forward_kinematics

    shape, proportions = body
    joints = jax.vmap(lambda q: forward_kinematics(q[:N_ANGLES], q[N_ANGLES:], shape, proportions).joints_cam_mm)(x)
    mean = jnp.einsum("n,njk->jk", w, joints)
    d = joints - mean
    return mean, jnp.einsum("n,nja,njb->jab", w, d, d)


def filter_step(state: FilterState, obs, moved, lower, upper, *, cost_fn, cfg: ParticleFilterConfig, body=None,
                extra_cost=None):
    """One frame: resample, predict (diffusion / HPM / proposal moves / local
    optimisation), weigh.

    ``cost_fn(points (S, 23), obs) -> (F (S,), D (S,))``; ``extra_cost(points, obs) ->
    (S,)``, None or a cost in F's units added to F in the local optimisation and the
    weights (the keypoint term; ``FilterInfo.F`` stays F); ``moved`` (4,) bool from
    :func:`moved_parts` (all True disables partitioned sampling); ``lower``/``upper``
    (23,) the box; ``body``: (shape (8, 3), :class:`~jaxmocap.body.Proportions`) of the
    model, needed by the jumps and for the joints' moments.  Jittable (N and the family
    capacity are static).

    With ``cfg.shard_particles`` every ``cost_fn`` call (the weighing and the simplices'
    trips) gets its points split over all of ``jax.devices()``
    (:func:`jaxmocap.sharding.over_batch`: padded to a multiple of the device count);
    a renderer cost keeps the split with ``make_cost_fns(..., mesh=batch_mesh())``, as
    the particle filter tracker builds it.  The new state is then whole on each device,
    as :func:`init_state` places it."""
    N = cfg.n_particles
    mesh = None
    if cfg.shard_particles:
        from .sharding import batch_mesh, constrain_replicated, over_batch

        mesh = batch_mesh()
        cost_fn = over_batch(cost_fn, mesh)
    key, k_res, k_diff = jax.random.split(state.key, 3)
    k_move = jax.random.fold_in(k_diff, 1)  # (the moves' key: the other draws stay as they were without them)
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
    first_child = jnp.asarray(-1)
    if cfg.deterministic_resampling:
        # one child of the heaviest parent stays undiffused (sample depletion guard)
        heaviest = jnp.argmax(state.log_weights)
        first_child = jnp.argmax(anc == heaviest)
        eps = eps.at[first_child].set(0.0)
    x_parent = x
    x = jnp.clip(x + eps, lower, upper)
    x = _moves(k_move, x, x_parent, first_child, mask, lower, upper, cfg, body)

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
            region = (lambda p, o: cost_fn(p, o)[0]) if extra_cost is None else \
                (lambda p, o: cost_fn(p, o)[0] + extra_cost(p, o))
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
    F_w = F if extra_cost is None else F + extra_cost(x, obs)
    logw = -(F_w ** 2) / (2 * cfg.sigma_F ** 2) - (D ** 2) / (2 * cfg.sigma_D_px ** 2)
    if cfg.prior_weight:
        from .prior import PosePrior, log_ratio_to_box

        logw = logw + cfg.prior_weight * log_ratio_to_box(PosePrior.load_default(), x[:, :N_ANGLES], cfg.prior_mix)
    logw = jnp.where(jnp.isfinite(logw), logw, -jnp.inf)
    best = x[jnp.argmax(logw)]
    w = _normalised(logw)
    mean = jnp.einsum("n,nk->k", w, x)
    moments = _joint_moments(x, w, body) if body is not None else (None, None)
    info = FilterInfo(estimate=best if cfg.estimate == "best" else mean, best=best, mean=mean, F=F, D=D,
                      ancestors=anc, n_simplices=n_simplices, joints_mean_mm=moments[0], joints_cov_mm2=moments[1])
    state = FilterState(x, logw, key)
    if mesh is not None:  # placed as init_state places it
        state = constrain_replicated(state, mesh)
    return state, info
