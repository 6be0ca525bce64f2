"""Bounded downhill simplex (Nelder and Mead 1965; thesis 2.4.4.4) for many simplices
at once, written in optimistix's init / step / terminate / postprocess style.

Why not ``optimistix.NelderMead``: it has no box constraints (Table 2-1 is a box) and
under ``vmap`` its step evaluates the objective on all n+1 vertices every iteration
(its shrink branch is a ``lax.cond``, which becomes a ``select``).  Here every
iteration costs exactly two objective evaluations per simplex, whatever the branch:

* phase A evaluates the reflected point;
* phase B evaluates the expansion or the (outside / inside) contraction point.

A shrink ("multiple contraction", eq. 2.9) moves the n non-best vertices at once but
does not evaluate them: they are marked stale and the following iterations spend their
two evaluations re-evaluating stale vertices (n/2 iterations, the same n evaluations as
the textbook algorithm) before reflecting again.  So a batch of S simplices always costs
two batched calls of S points per iteration, and the objective is written for a batch:
``fn(points (S, n), args) -> (S,)``.

The loop evaluates one batch per trip (the n+1 initial vertices, then phase A, phase B
alternately), so the objective appears once in the compiled program.  With the
renderer as the objective, XLA inlines one copy of it per simplex loop instead of three
(the vertices, phase A, phase B): on 2 CPU cores the default registration program
compiled in 35-40 s against 45 s, and a tracker's first frame took 45 s against 66 s
(no gain in run time per frame was established).

Every trial point is clipped into the box [lower, upper].  Convergence is the
fractional range 2|f_worst - f_best| / (|f_worst| + |f_best| + tiny) < ``rtol`` (Press
et al., Numerical Recipes, amoeba); converged simplices are frozen while the others go
on, and the loop stops when all have converged or ``max_iters`` is reached.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

_TINY = 1e-10


class SimplexState(eqx.Module):
    """State of S simplices in n dimensions (all fields arrays)."""

    vertices: jnp.ndarray  # (S, n+1, n)
    values: jnp.ndarray  # (S, n+1), valid once the first n+1 trips have evaluated them
    stale: jnp.ndarray  # (S, n+1) bool: moved by a shrink, value not yet re-evaluated
    converged: jnp.ndarray  # (S,) bool
    n_iters: jnp.ndarray  # (S,) int32, iterations actually used by each simplex
    n_evals: jnp.ndarray  # (S,) int32
    budget: jnp.ndarray  # (S,) int32, iteration budget of each simplex
    trip: jnp.ndarray  # () int32, batched evaluations done (n+1 for the vertices, then 2 an iteration)
    f_first: jnp.ndarray  # (S,) value of the current iteration's phase-A point


class SimplexSolution(eqx.Module):
    x: jnp.ndarray  # (S, n) best vertex
    value: jnp.ndarray  # (S,)
    vertices: jnp.ndarray  # (S, n+1, n) final simplex (to start the next step from)
    values: jnp.ndarray  # (S, n+1)
    converged: jnp.ndarray  # (S,)
    n_iters: jnp.ndarray  # (S,)
    n_evals: jnp.ndarray  # (S,)


class _Geometry(NamedTuple):
    """What an iteration reads of the simplex before its first evaluation."""

    rows: jnp.ndarray
    i_best: jnp.ndarray
    i_worst: jnp.ndarray
    f_best: jnp.ndarray
    f_worst: jnp.ndarray
    f_second: jnp.ndarray
    centroid: jnp.ndarray
    x_worst: jnp.ndarray
    x_r: jnp.ndarray
    any_stale: jnp.ndarray
    s0: jnp.ndarray
    s1: jnp.ndarray
    has_s1: jnp.ndarray


class BoundedNelderMead(eqx.Module):
    """Hyperparameters: reflection alpha, expansion gamma, contraction rho, shrink sigma
    (thesis: 1, 2, 0.5, 0.5) and the fractional-range tolerance ``rtol``.

    The solver is driven one *trip* (one batched objective call) at a time
    (:meth:`step`, which reads the simplex's geometry once per trip).  The first n+1
    trips evaluate the initial vertices, then every iteration takes two trips (phase A,
    phase B).  So a compiled loop holds the objective once, not three times (the
    vertices, phase A, phase B), and evaluates the same points in the same order."""

    alpha: float = 1.0
    gamma: float = 2.0
    rho: float = 0.5
    sigma: float = 0.5
    rtol: float = 1e-4

    def init(self, vertices, lower, upper, budget=None) -> SimplexState:
        """The state before any evaluation (the vertices clipped into the box)."""
        S, n1, n = vertices.shape
        assert n1 == n + 1, vertices.shape
        return SimplexState(
            vertices=jnp.clip(vertices, _vbox(lower), _vbox(upper)),
            values=jnp.zeros((S, n1), vertices.dtype),
            stale=jnp.zeros((S, n1), bool),
            converged=jnp.zeros(S, bool),
            n_iters=jnp.zeros(S, jnp.int32),
            n_evals=jnp.full(S, n1, jnp.int32),
            budget=jnp.broadcast_to(jnp.asarray(2**30 if budget is None else budget, jnp.int32), (S,)),
            trip=jnp.int32(0),
            f_first=jnp.zeros(S, vertices.dtype),
        )

    def _converged(self, values):
        vmax, vmin = values.max(-1), values.min(-1)
        return 2.0 * jnp.abs(vmax - vmin) <= self.rtol * (jnp.abs(vmax) + jnp.abs(vmin) + _TINY)

    def _geometry(self, state: SimplexState, lower, upper) -> _Geometry:
        X, f = state.vertices, state.values
        S, n1, n = X.shape
        rows = jnp.arange(S)
        # Order: worst, second worst, best (stale vertices are never the best because a
        # shrink keeps the best vertex in place).
        order = jnp.argsort(f, axis=-1)
        i_best, i_worst, i_second = order[:, 0], order[:, -1], order[:, -2]
        x_worst = X[rows, i_worst]
        centroid = (X.sum(1) - x_worst) / n
        # Stale vertices to re-evaluate (first two in index order).
        stale_order = jnp.argsort(~state.stale, axis=-1, stable=True)
        s0, s1 = stale_order[:, 0], stale_order[:, 1]
        return _Geometry(
            rows=rows, i_best=i_best, i_worst=i_worst, f_best=f[rows, i_best], f_worst=f[rows, i_worst],
            f_second=f[rows, i_second], centroid=centroid, x_worst=x_worst,
            x_r=jnp.clip(centroid + self.alpha * (centroid - x_worst), lower, upper),
            any_stale=state.stale.any(-1), s0=s0, s1=s1, has_s1=state.stale[rows, s1],
        )

    def _phase_b(self, g: _Geometry, f_r, lower, upper):
        """The phase-B point (expansion or contraction) given the reflection's value, and
        the case flags."""
        x_e = jnp.clip(g.centroid + self.gamma * (g.x_r - g.centroid), lower, upper)
        x_oc = jnp.clip(g.centroid + self.rho * (g.x_r - g.centroid), lower, upper)
        x_ic = jnp.clip(g.centroid + self.rho * (g.x_worst - g.centroid), lower, upper)
        expand = f_r < g.f_best
        accept_r = (f_r >= g.f_best) & (f_r < g.f_second)
        outside = (f_r >= g.f_second) & (f_r < g.f_worst)
        pb = jnp.where(expand[:, None], x_e, jnp.where(outside[:, None], x_oc, x_ic))
        return pb, expand, accept_r, outside

    def _phase(self, state: SimplexState):
        """Whether the next trip evaluates an initial vertex, and whether it is phase B."""
        n1 = state.vertices.shape[1]
        return state.trip < n1, (state.trip - n1) % 2 == 1

    def step(self, fn, state: SimplexState, lower, upper, args) -> SimplexState:
        """One trip: evaluate this trip's points with ``fn(points (S, n), args) -> (S,)``
        (an initial vertex; phase A: the reflection, or the first stale vertex; phase B:
        expansion / contraction, or the second stale vertex) and take their values."""
        g = self._geometry(state, lower, upper)
        b = self._phase_b(g, state.f_first, lower, upper)
        X = state.vertices
        pa = jnp.where(g.any_stale[:, None], X[g.rows, g.s0], g.x_r)
        pb = jnp.where(g.any_stale[:, None], X[g.rows, g.s1], b[0])
        vertex = jax.lax.dynamic_index_in_dim(X, jnp.minimum(state.trip, X.shape[1] - 1), axis=1, keepdims=False)
        initial, phase_b = self._phase(state)
        fval = fn(jnp.where(initial, vertex, jnp.where(phase_b, pb, pa)), args)

        k = state.trip
        values0 = jnp.where(jnp.arange(X.shape[1])[None, :] == k, fval[:, None], state.values)
        after_vertex = dataclasses.replace(state, values=values0, trip=k + 1, converged=jnp.where(
            k == X.shape[1] - 1, self._converged(values0), state.converged))
        after_a = dataclasses.replace(state, f_first=fval, trip=k + 1)  # kept for phase B
        after_b = self._iterate(state, g, b, state.f_first, fval, lower, upper)
        pick = lambda v, a, c: jnp.where(initial, v, jnp.where(phase_b, c, a))  # noqa: E731
        return jax.tree_util.tree_map(pick, after_vertex, after_a, after_b)

    def _iterate(self, state: SimplexState, g: _Geometry, b, fa, fb, lower, upper) -> SimplexState:
        """The end of an iteration: phase A gave ``fa``, phase B (the point of ``b``,
        :meth:`_phase_b` at ``fa``) gave ``fb``."""
        X, f = state.vertices, state.values
        S, n1, n = X.shape
        active = ~state.converged & (state.n_iters < state.budget)
        rows, i_best, i_worst, any_stale = g.rows, g.i_best, g.i_worst, g.any_stale
        f_r, x_r = fa, g.x_r
        pb, expand, accept_r, outside = b

        # --- normal update -------------------------------------------------------
        new_x = jnp.where((expand & (fb < f_r))[:, None], pb, x_r)
        new_f = jnp.where(expand & (fb < f_r), fb, f_r)
        contract_ok = jnp.where(outside, fb <= f_r, fb < g.f_worst)
        take_c = ~expand & ~accept_r & contract_ok
        new_x = jnp.where(take_c[:, None], pb, new_x)
        new_f = jnp.where(take_c, fb, new_f)
        replace = expand | accept_r | take_c
        shrink = ~expand & ~accept_r & ~contract_ok

        onehot_w = jax.nn.one_hot(i_worst, n1, dtype=bool)  # (S, n1)
        X_norm = jnp.where((onehot_w & replace[:, None])[..., None], new_x[:, None, :], X)
        f_norm = jnp.where(onehot_w & replace[:, None], new_f[:, None], f)
        x_best = X[rows, i_best]
        X_shr = jnp.clip(x_best[:, None, :] + self.sigma * (X - x_best[:, None, :]), _vbox(lower), _vbox(upper))
        onehot_b = jax.nn.one_hot(i_best, n1, dtype=bool)
        X_norm = jnp.where(shrink[:, None, None], X_shr, X_norm)
        stale_norm = jnp.where(shrink[:, None], ~onehot_b, jnp.zeros_like(state.stale))

        # --- stale update --------------------------------------------------------
        oh0 = jax.nn.one_hot(g.s0, n1, dtype=bool)
        oh1 = jax.nn.one_hot(g.s1, n1, dtype=bool) & g.has_s1[:, None]
        f_st = jnp.where(oh0, fa[:, None], f)
        f_st = jnp.where(oh1, fb[:, None], f_st)
        stale_st = state.stale & ~oh0 & ~oh1

        sel = any_stale
        X_new = jnp.where(sel[:, None, None], X, X_norm)
        f_new = jnp.where(sel[:, None], f_st, f_norm)
        stale_new = jnp.where(sel[:, None], stale_st, stale_norm)

        # Frozen once converged.
        X_new = jnp.where(active[:, None, None], X_new, X)
        f_new = jnp.where(active[:, None], f_new, f)
        stale_new = jnp.where(active[:, None], stale_new, state.stale)
        converged = state.converged | (self._converged(f_new) & ~stale_new.any(-1))
        return SimplexState(
            vertices=X_new,
            values=f_new,
            stale=stale_new,
            converged=converged,
            n_iters=state.n_iters + active.astype(jnp.int32),
            n_evals=state.n_evals + 2 * active.astype(jnp.int32),
            budget=state.budget,
            trip=state.trip + 1,
            f_first=state.f_first,
        )

    def running(self, state: SimplexState) -> jnp.ndarray:
        """Whether a trip is due: an initial vertex left, an iteration half done, or an
        active simplex."""
        initial, phase_b = self._phase(state)
        return initial | phase_b | ~self.terminate(state)

    def terminate(self, state: SimplexState) -> jnp.ndarray:
        return (state.converged | (state.n_iters >= state.budget)).all()

    def postprocess(self, state: SimplexState) -> SimplexSolution:
        i = jnp.argmin(jnp.where(state.stale, jnp.inf, state.values), axis=-1)
        rows = jnp.arange(state.values.shape[0])
        return SimplexSolution(
            x=state.vertices[rows, i],
            value=state.values[rows, i],
            vertices=state.vertices,
            values=state.values,
            converged=state.converged,
            n_iters=state.n_iters,
            n_evals=state.n_evals,
        )


def _vbox(bound):
    """A box bound (n,) or (S, n) shaped to broadcast against vertices (S, n+1, n)."""
    bound = jnp.asarray(bound)
    return bound[..., None, :] if bound.ndim == 2 else bound


def initial_simplex(x0: jnp.ndarray, step: jnp.ndarray, lower, upper) -> jnp.ndarray:
    """Axis-aligned simplex(es) around ``x0`` (n,) or (S, n): vertex 0 = x0, vertex i =
    x0 + step_i e_i, turned inwards where it would leave the box (bounds (n,) or (S, n)).
    Returns (..., n+1, n)."""
    x0 = jnp.asarray(x0)
    n = x0.shape[-1]
    step = jnp.broadcast_to(jnp.asarray(step, x0.dtype), x0.shape)
    up_room = upper - x0
    step = jnp.where(step > up_room, -step, step)  # flip towards the inside
    eye = jnp.eye(n, dtype=x0.dtype)
    verts = x0[..., None, :] + eye * step[..., None, :]
    verts = jnp.concatenate([x0[..., None, :], verts], axis=-2)
    return jnp.clip(verts, _vbox(lower), _vbox(upper))


def minimise(
    fn: Callable,
    vertices: jnp.ndarray,
    lower: jnp.ndarray,
    upper: jnp.ndarray,
    args=None,
    *,
    max_iters: int,
    solver: BoundedNelderMead = BoundedNelderMead(),
) -> SimplexSolution:
    """Run ``solver`` on S simplices ``vertices`` (S, n+1, n) for at most ``max_iters``
    iterations (an int, or (S,) budgets, one per simplex: a simplex that used its budget
    is frozen like a converged one).  Box bounds (n,) or per simplex (S, n).  ``fn(points (S, n), args) -> (S,)``.  Jittable
    (``max_iters`` static or traced) and vmappable."""
    lower = jnp.asarray(lower, vertices.dtype)
    upper = jnp.asarray(upper, vertices.dtype)
    state = solver.init(vertices, lower, upper, budget=max_iters)
    state = jax.lax.while_loop(solver.running, lambda st: solver.step(fn, st, lower, upper, args), state)
    return solver.postprocess(state)


def nelder_mead(fn, x0, step, lower, upper, args=None, *, max_iters: int, solver=BoundedNelderMead()):
    """One simplex on an unbatched objective ``fn(x (n,), args) -> scalar``.
    Returns a SimplexSolution with a leading batch axis of 1."""
    verts = initial_simplex(jnp.asarray(x0)[None], step, lower, upper)
    batched = jax.vmap(fn, in_axes=(0, None))
    return minimise(batched, verts, lower, upper, args, max_iters=max_iters, solver=solver)
