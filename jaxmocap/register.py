"""Two-step registration of the model to one frame (thesis 2.4.4.4, 3.5.4): a bounded
downhill simplex on the non-overlapping ratio F (region step), then on the mean edge
distance D_C (edge step) starting from the region step's final simplex, or from a
small fixed simplex where that one collapsed; optionally a gradient refinement of the
soft costs (optimistix BFGS) inside the same box.

The search vector is ``q = [angles (20) rad, translation (3) mm]``; the box is Table
2-1 for the angles and the previous translation +- ``translation_box_mm``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .body import ANGLE_MAX_RAD, ANGLE_MIN_RAD, ANGLE_NAMES, N_ANGLES
from .camera import Camera
from .mesh import BodyModel
from .observation import Observation
from .optim.simplex import BoundedNelderMead, initial_simplex, minimise

N_PARAMS = N_ANGLES + 3
#: the iteration cap of a compiled registration program (far above any budget)
ITER_CAP = 1 << 20


def _default_base_step() -> tuple[float, ...]:
    """Per-parameter base step of the initial simplex: about the largest per-frame
    change at 25 fps of natural upper-body gestures (radians, mm)."""
    step = []
    for name in ANGLE_NAMES:
        if name.startswith("vl5"):
            step.append(0.04)
        elif name.startswith("skullbase"):
            step.append(0.03)
        elif "shoulder" in name:
            step.append(0.10)
        elif "elbow" in name:
            step.append(0.12)
        else:  # wrists: barely observable at 160x120
            step.append(0.06)
    return tuple(step) + (10.0, 10.0, 15.0)


@dataclasses.dataclass(frozen=True)
class GradientConfig:
    """Gradient refinement of the soft costs (BFGS through the soft rasterizer)."""

    max_steps: int = 30
    edge_weight: float = 0.02  # D_C (px) weight against F in the refined objective
    sigma_px: float = 0.7  # smoothness of the soft rasterizer
    rtol: float = 1e-4
    atol: float = 1e-5


@dataclasses.dataclass(frozen=True)
class RegistrationConfig:
    """Settings of one frame's registration, with the thesis's defaults.

    ``simplex_factor`` is the initial simplex size ratio (thesis: 1.5 to 2.0 tracks
    best; 0.5 gets trapped, 3.0 loses temporal coherence), multiplying ``base_step``.
    The edge step starts from the region step's final simplex unless its extent fell
    below ``collapse_fraction`` of the initial one, then from a fixed simplex of
    ``edge_simplex_factor`` x base step.
    """

    #: iterations of the region and the edge step per frame.  100 + 40 chosen on the
    #: development set's validation clips (first 60 frames, root-relative error of elbows
    #: and wrists: 169.4 mm against 169.6 at the previous 120 + 60; 120 + 40 179.2, 100 +
    #: 20 175.4, 80 + 40 176.1, 180 + 0 183.0, 60 + 30 185.3) as the fewest that kept the
    #: error; on test 202.1 against 218.5 mm; 0.84x the time per frame
    #: (experiments/README.md, "Iterations per frame")
    region_iters: int = 100
    edge_iters: int = 40
    simplex_factor: float = 1.5
    edge_simplex_factor: float = 0.3
    collapse_fraction: float = 0.05
    base_step: tuple[float, ...] = dataclasses.field(default_factory=_default_base_step)
    optimise_translation: bool = True
    translation_box_mm: float = 80.0
    rtol: float = 1e-4
    #: temporal-coherence prior (an extension of the thesis, 0 = off): each step's
    #: objective gets ``motion_prior * mean(((q - q_prev) / base_step)^2)`` added (F
    #: units; x ``edge_prior_scale`` for D_C in pixels), so that directions the image
    #: does not constrain (depth at 160x120) do not drift.
    motion_prior: float = 0.02
    edge_prior_scale: float = 20.0
    #: pose prior learned from motion capture (an extension, :mod:`jaxmocap.prior`; 0 =
    #: off): each step's objective gets ``- pose_prior_weight * log_ratio_to_box(a)``
    #: added (F units per nat; x ``edge_prior_scale`` for D_C), the shipped mixture
    #: mixed with the uniform density over Table 2-1 at ``pose_prior_mix``.  0.03 chosen
    #: on the development set's validation clips (first 60 frames each, root-relative
    #: error of elbows and wrists: 234.7 mm at 0, 230.4 at 0.002, 208.7 at 0.01, 196.0 at
    #: 0.03, the largest weight tried; experiments/README.md, "Pose prior")
    pose_prior_weight: float = 0.03
    pose_prior_mix: float = 0.1
    gradient: GradientConfig | None = None
    #: kinematic jumps (thesis 4.4, :mod:`jaxmocap.jumps`): the previous pose's six
    #: depth-reflected arm poses are scored too and the simplex starts from the best
    #: (6 extra evaluations per frame), and the result's are scored after it
    kinematic_jumps: bool = False
    #: a jump is taken only if it lowers the region objective by more than this
    jump_margin: float = 0.1
    #: arm re-detection (an extension): this many fixed quasi-random poses of each arm
    #: (its four angles over Table 2-1, the rest of the pose kept) are scored by F with
    #: the jumps, and the simplex starts from the best if it beats the previous pose by
    #: ``jump_margin``; it re-finds an arm the simplex lost (fast motion, folding in
    #: front of the chest); 0 = off
    arm_proposals: int = 64
    #: 2-D keypoints of a learned detector (an extension, :mod:`jaxmocap.keypoints`;
    #: only where the observation carries them): each step's objective and the
    #: proposals' scores get ``keypoint_weight x`` the robust reprojection cost (in [0,
    #: 1], F units; x ``edge_prior_scale`` for D_C) added, its scale
    #: ``keypoint_scale_px`` at the working resolution.  Chosen on the development set's
    #: validation split with MediaPipe's landmarks (experiments/README.md, "Keypoints"):
    #: weights 0.3 / 1 / 3 / 10 at 8 px gave 185 / 168 / 168 / 189 mm root-relative
    #: (196 without), 3 at 4 / 16 px 179 / 177 mm
    keypoint_weight: float = 3.0
    keypoint_scale_px: float = 8.0

    def __post_init__(self):
        if len(self.base_step) != N_PARAMS:
            raise ValueError(f"base_step needs {N_PARAMS} entries (20 angles, 3 translations)")
        if self.region_iters < 0 or self.edge_iters < 0:
            raise ValueError("iteration counts must be >= 0")
        from .keypoints import validate_keypoint_settings

        validate_keypoint_settings("RegistrationConfig", self.keypoint_weight, self.keypoint_scale_px)

    def compiled(self) -> "RegistrationConfig":
        """The part of this config a compiled registration program is keyed by: the
        iteration counts are passed as traced budgets (at most ``ITER_CAP``), so only
        whether each step runs is structural, and configs that differ only in their
        counts (time budgets, the allocation sweep) share one program."""
        return dataclasses.replace(self, region_iters=ITER_CAP if self.region_iters > 0 else 0,
                                   edge_iters=ITER_CAP if self.edge_iters > 0 else 0)


class RegistrationResult(NamedTuple):
    angles: jnp.ndarray  # (20,)
    translation: jnp.ndarray  # (3,)
    region_residual: jnp.ndarray  # F at the result
    edge_residual: jnp.ndarray  # D_C at the result (px)
    region_iters: jnp.ndarray
    edge_iters: jnp.ndarray
    edge_from_region_simplex: jnp.ndarray  # bool


def pack(angles, translation) -> jnp.ndarray:
    return jnp.concatenate([jnp.asarray(angles), jnp.asarray(translation, jnp.asarray(angles).dtype)], -1)


def unpack(q):
    return q[..., :N_ANGLES], q[..., N_ANGLES:]


def search_box(translation_prev, cfg: RegistrationConfig):
    """Bounds (lower, upper) of q (23,): Table 2-1 and the previous translation +- the
    config's translation box."""
    return box_around(translation_prev, cfg.translation_box_mm if cfg.optimise_translation else 0.0)


def box_around(translation_prev, box_mm: float):
    """Bounds (lower, upper) of q (23,): Table 2-1 and ``translation_prev`` +- ``box_mm``."""
    t = jnp.asarray(translation_prev, jnp.float32)
    box = box_mm
    lower = jnp.concatenate([jnp.asarray(ANGLE_MIN_RAD, jnp.float32), t - box])
    upper = jnp.concatenate([jnp.asarray(ANGLE_MAX_RAD, jnp.float32), t + box])
    return lower, upper


def make_cost_fns(model: BodyModel, camera: Camera, shape, render_config, mesh=None):
    """Batched objectives (points (S, 23), obs) -> (S,) for the region and edge steps.
    ``obs`` is a :class:`jaxmocap.costs.PreparedObservation` (prepare it once per frame).
    ``mesh``: None, or a :func:`jaxmocap.sharding.batch_mesh` to split each batch's
    rendering over its devices (``evaluate_prepared(mesh=...)``)."""
    from .costs import evaluate_prepared
    from .render import RenderConfig

    rc = render_config or RenderConfig()

    def both(points, obs):
        a, t = unpack(points)
        return evaluate_prepared(a, t, obs, model=model, camera=camera, shape=shape, config=rc, mesh=mesh)

    def region(points, obs):
        return both(points, obs)[0]

    def edge(points, obs):
        return both(points, obs)[1]

    return region, edge, both


def prior_terms(points, q_ref, cfg: RegistrationConfig):
    """The priors added to the region objective (F units; x ``edge_prior_scale`` for the
    edge step) of poses ``points`` (..., 23): the motion prior around ``q_ref`` (the
    previous pose) and, where configured, the learned pose prior."""
    base = jnp.asarray(cfg.base_step, jnp.float32)
    out = cfg.motion_prior * jnp.mean(((points - q_ref) / base) ** 2, axis=-1)
    if cfg.pose_prior_weight:
        from .prior import PosePrior, log_ratio_to_box

        out = out - cfg.pose_prior_weight * log_ratio_to_box(PosePrior.load_default(), points[..., :N_ANGLES],
                                                             cfg.pose_prior_mix)
    return out


def keypoint_term(points, obs, *, model, camera, shape, cfg: RegistrationConfig):
    """``keypoint_weight x`` the keypoint cost (...,) of poses ``points`` (..., 23), or 0
    where the observation has no keypoints (a static choice: the program without them is
    the one without this term)."""
    from .keypoints import weighted_keypoint_cost

    return weighted_keypoint_cost(points, obs.keypoints, weight=cfg.keypoint_weight, scale_px=cfg.keypoint_scale_px,
                                  camera=camera, shape=shape, proportions=model.proportions)


def register_simplices(
    vertices0, obs: Observation, lower, upper, *, model, camera, shape, cfg: RegistrationConfig, render_config,
    region_budget=None, edge_budget=None,
):
    """Two-step region -> edge registration of S simplices at once (S, 24, 23).

    ``region_budget`` / ``edge_budget``: optional (S,) per-simplex iteration counts
    (at most ``cfg.region_iters`` / ``cfg.edge_iters``).
    Returns (q_best (S, 23), F (S,), D_C (S,), info dict).  Jittable."""
    _, _, both_fn = make_cost_fns(model, camera, shape, render_config)
    solver = BoundedNelderMead(rtol=cfg.rtol)
    base = jnp.asarray(cfg.base_step, jnp.float32)
    q_ref = vertices0[:, 0]  # the start pose of each simplex (the previous frame's)

    def prior(points, o):
        return prior_terms(points, q_ref, cfg) + keypoint_term(points, o, model=model, camera=camera, shape=shape,
                                                               cfg=cfg)

    def region_fn(points, o):
        return both_fn(points, o)[0] + prior(points, o)

    def edge_fn(points, o):
        return both_fn(points, o)[1] + cfg.edge_prior_scale * prior(points, o)

    if cfg.region_iters > 0:
        budget = cfg.region_iters if region_budget is None else jnp.minimum(region_budget, cfg.region_iters)
        reg = minimise(region_fn, vertices0, lower, upper, obs, max_iters=budget, solver=solver)
        verts, best, reg_iters = reg.vertices, reg.x, reg.n_iters
    else:
        verts, best = vertices0, vertices0[:, 0]
        reg_iters = jnp.zeros(vertices0.shape[0], jnp.int32)
    if cfg.edge_iters > 0:
        extent0 = jnp.ptp(vertices0, axis=1) / base
        extent = jnp.ptp(verts, axis=1) / base
        collapsed = extent.max(-1) < cfg.collapse_fraction * jnp.maximum(extent0.max(-1), 1e-6)
        fixed = initial_simplex(best, cfg.edge_simplex_factor * base, lower, upper)
        start = jnp.where(collapsed[:, None, None], fixed, verts)
        budget = cfg.edge_iters if edge_budget is None else jnp.minimum(edge_budget, cfg.edge_iters)
        edg = minimise(edge_fn, start, lower, upper, obs, max_iters=budget, solver=solver)
        used = jnp.broadcast_to(jnp.asarray(budget) > 0, (vertices0.shape[0],))
        best = jnp.where(used[:, None], edg.x, best)  # a zero edge budget keeps the region result
        edge_iters = edg.n_iters
        from_region = ~collapsed
    else:
        edge_iters = jnp.zeros(vertices0.shape[0], jnp.int32)
        from_region = jnp.zeros(vertices0.shape[0], bool)
    F, D = both_fn(best, obs)
    return best, F, D, dict(region_iters=reg_iters, edge_iters=edge_iters, edge_from_region_simplex=from_region)


def minimise_in_box(loss, q0, lower, upper, args, cfg: GradientConfig):
    """BFGS (optimistix) on ``loss(q, args)`` inside the box [lower, upper], through
    q = lower + (upper - lower) * sigmoid(z); returns q (the start if BFGS diverged).
    Shared by the per-frame refinement and the calibration's pose + shape refinement."""
    span = upper - lower
    u0 = jnp.clip((q0 - lower) / jnp.maximum(span, 1e-9), 1e-3, 1 - 1e-3)
    z0 = jnp.log(u0) - jnp.log1p(-u0)

    def to_q(z):
        return lower + span * jax.nn.sigmoid(z)

    solver = optx.BFGS(rtol=cfg.rtol, atol=cfg.atol)
    sol = optx.minimise(lambda z, o: loss(to_q(z), o), solver, z0, args, max_steps=cfg.max_steps, throw=False)
    z = jnp.where(jnp.isfinite(sol.value).all(), sol.value, z0)
    return to_q(z)


def gradient_refine(q0, obs, lower, upper, *, model, camera, shape, cfg: GradientConfig, render_config):
    """Minimise F + w D_C of the *soft* rasterizer with BFGS from q0 (23,), inside the
    box (:func:`minimise_in_box`).  Returns q (23,)."""
    from .costs import soft_costs
    from .render import RenderConfig

    soft_rc = RenderConfig(sigma=cfg.sigma_px)

    def loss(q, o):
        a, t = unpack(q)
        F, D = soft_costs(a, t, o, model=model, camera=camera, shape=shape, config=soft_rc)
        return F + cfg.edge_weight * D

    return minimise_in_box(loss, q0, lower, upper, obs, cfg)


def arm_proposals(a, n):
    """Per arm, ``n`` poses with that arm's four angles from a fixed Halton set over
    Table 2-1 (the same every frame), the rest of ``a`` kept."""
    from .jumps import ARM_ANGLES

    primes = (2, 3, 5, 7)
    k = np.arange(1, n + 1)
    u = np.zeros((n, 4))
    for d, p in enumerate(primes):  # radical inverse: a low-discrepancy grid
        f, x, kk = 1.0 / p, np.zeros(n), k.copy()
        while kk.max() > 0:
            x += f * (kk % p)
            kk //= p
            f /= p
        u[:, d] = x
    out = []
    for side in "lr":
        idx = ARM_ANGLES[side]
        vals = ANGLE_MIN_RAD[idx] + u * (ANGLE_MAX_RAD[idx] - ANGLE_MIN_RAD[idx])
        out.append(jnp.broadcast_to(a, (n, a.shape[0])).at[:, idx].set(jnp.asarray(vals, jnp.float32)))
    return out


def _best_jump(q, obs, lower, upper, model, camera, shape, cfg, render_config):
    """q (23,), or the best by F of its kinematic jumps and arm proposals (as configured)
    where that beats q by ``cfg.jump_margin``."""
    from .jumps import kinematic_jumps

    a, t = unpack(q)
    cand = [a[None]]
    if cfg.kinematic_jumps:
        cand.append(kinematic_jumps(a, t, shape, model.proportions))
    if cfg.arm_proposals:
        cand.extend(arm_proposals(a, cfg.arm_proposals))
    cand = jnp.concatenate(cand)
    cand = jnp.clip(pack(cand, jnp.broadcast_to(t, (cand.shape[0], 3))), lower, upper)
    region, _, _ = make_cost_fns(model, camera, shape, render_config)
    F = region(cand, obs) + keypoint_term(cand, obs, model=model, camera=camera, shape=shape, cfg=cfg)
    F = F.at[1:].add(cfg.jump_margin)
    return cand[jnp.argmin(F)]


def register_frame(
    angles_prev, translation_prev, obs: Observation, *, model: BodyModel, camera: Camera, shape=None,
    cfg: RegistrationConfig = RegistrationConfig(), render_config=None, region_budget=None, edge_budget=None,
) -> RegistrationResult:
    """Register one frame starting from the previous frame's pose.  Jittable.

    ``obs``: an Observation or a PreparedObservation.  ``region_budget`` /
    ``edge_budget``: optional traced iteration counts (at most ``cfg.region_iters`` /
    ``cfg.edge_iters``), so that one compiled program serves many budgets.  The gradient refinement (if
    configured) is kept only where it lowers the hard F + w D_C."""
    from .costs import PreparedObservation, prepare_observation

    if not isinstance(obs, PreparedObservation):
        obs = prepare_observation(obs)
    q_prev = pack(jnp.asarray(angles_prev, jnp.float32), jnp.asarray(translation_prev, jnp.float32))
    lower, upper = search_box(translation_prev, cfg)
    q_prev = jnp.clip(q_prev, lower, upper)
    step = cfg.simplex_factor * jnp.asarray(cfg.base_step, jnp.float32)
    if not cfg.optimise_translation:
        step = step.at[N_ANGLES:].set(0.0)
    q_start = q_prev
    if cfg.kinematic_jumps or cfg.arm_proposals:
        q_start = _best_jump(q_prev, obs, lower, upper, model, camera, shape, cfg, render_config)
    verts0 = initial_simplex(q_start[None], step, lower, upper)
    as_budget = lambda b: None if b is None else jnp.reshape(jnp.asarray(b, jnp.int32), (1,))  # noqa: E731
    best, F, D, info = register_simplices(
        verts0, obs, lower, upper, model=model, camera=camera, shape=shape, cfg=cfg, render_config=render_config,
        region_budget=as_budget(region_budget), edge_budget=as_budget(edge_budget),
    )
    q = best[0]
    if cfg.kinematic_jumps:  # the result's own jumps (proposals only seed the simplex)
        q_j = _best_jump(q, obs, lower, upper, model, camera, shape, dataclasses.replace(cfg, arm_proposals=0),
                         render_config)
        _, _, both = make_cost_fns(model, camera, shape, render_config)
        Fj, Dj = both(q_j[None], obs)
        q, F, D = q_j, Fj, Dj
    if cfg.gradient is not None:
        q_ref = gradient_refine(q, obs, lower, upper, model=model, camera=camera, shape=shape, cfg=cfg.gradient,
                                render_config=render_config)
        _, _, both = make_cost_fns(model, camera, shape, render_config)
        Fr, Dr = both(q_ref[None], obs)
        better = (Fr[0] + cfg.gradient.edge_weight * Dr[0]) <= (F[0] + cfg.gradient.edge_weight * D[0])
        q = jnp.where(better, q_ref, q)
        F = jnp.where(better, Fr, F)
        D = jnp.where(better, Dr, D)
    a, t = unpack(q)
    return RegistrationResult(a, t, F[0], D[0], info["region_iters"][0], info["edge_iters"][0],
                              info["edge_from_region_simplex"][0])
