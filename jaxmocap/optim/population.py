"""Cross-entropy method (Rubinstein 1999) in a box: a population search that evaluates a
whole generation in one batched call, so that ``vmap`` renders it (the design card's
"thousands of particles in a batch").

Why a population search beside the downhill simplex: the hard non-overlapping ratio F
is piecewise constant in the pose and shape (it counts pixels), and a simplex of 33
vertices stalls on its plateaus after a few hundred evaluations, while the batched
renderer evaluates about two thousand poses per second on two CPU cores.  A diagonal
Gaussian is drawn, the best ``elite`` of each generation refit it, and the best point
ever seen is kept and re-entered into every generation (so the result is never worse
than the start).  Written here rather than taken from a library: evosax and pycma ask
for the objective from Python per generation (pycma) or bring their own state and
dependencies (evosax), while this is one ``lax.scan`` that jits with the renderer.

The objective is written for a batch, as the simplex's: ``fn(points (N, n), args) -> (N,)``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class CrossEntropyConfig:
    """Population size, generations, elite count, the smoothing of the Gaussian's update
    (1: replace it by the elites' fit) and the smallest standard deviation as a fraction
    of the start's (keeps the search from collapsing onto one pixel plateau)."""

    population: int = 256
    generations: int = 40
    elite: int = 24
    smoothing: float = 0.7
    min_std_fraction: float = 0.02
    #: the search is run once per factor, each time from the best point so far with the
    #: start's standard deviations times the factor (a collapsed Gaussian is widened again)
    restart_std_factors: tuple[float, ...] = (1.0, 0.5, 0.25)
    seed: int = 0

    def __post_init__(self):
        if self.population < 2 or self.generations < 1 or not 1 <= self.elite < self.population:
            raise ValueError("CrossEntropyConfig needs population >= 2, generations >= 1 and 1 <= elite < population")
        if not 0.0 < self.smoothing <= 1.0 or not 0.0 <= self.min_std_fraction < 1.0:
            raise ValueError("CrossEntropyConfig needs 0 < smoothing <= 1 and 0 <= min_std_fraction < 1")
        factors = tuple(float(f) for f in self.restart_std_factors)
        if not factors or not all(f > 0 for f in factors):
            raise ValueError("CrossEntropyConfig.restart_std_factors needs at least one factor, all > 0")
        object.__setattr__(self, "restart_std_factors", factors)


class PopulationSolution(eqx.Module):
    x: jnp.ndarray  # (n,) best point seen
    value: jnp.ndarray  # () its objective
    mean: jnp.ndarray  # (n,) the final Gaussian
    std: jnp.ndarray  # (n,)
    history: jnp.ndarray  # (restarts * generations,) best value after each generation


def cross_entropy_minimise(fn: Callable, x0, std0, lower, upper, args=None, *,
                           config: CrossEntropyConfig = CrossEntropyConfig()) -> PopulationSolution:
    """Minimise ``fn`` over the box [lower, upper] from the Gaussian N(x0, std0^2)
    (diagonal); every drawn point is clipped into the box.  Pure JAX (jittable)."""
    cfg = config
    x0 = jnp.clip(jnp.asarray(x0, jnp.float32), lower, upper)
    std0 = jnp.broadcast_to(jnp.asarray(std0, jnp.float32), x0.shape)
    floor = cfg.min_std_fraction * std0

    def generation(carry, key):
        mean, std, best_x, best_f = carry
        eps = jax.random.normal(key, (cfg.population - 1,) + x0.shape, jnp.float32)
        pts = jnp.clip(mean + std * eps, lower, upper)
        pts = jnp.concatenate([best_x[None], pts])  # the best so far competes in every generation
        vals = fn(pts, args)
        vals = jnp.where(jnp.isfinite(vals), vals, jnp.inf)
        _, idx = jax.lax.top_k(-vals, cfg.elite)
        el = pts[idx]
        a = cfg.smoothing
        mean = a * el.mean(0) + (1 - a) * mean
        std = jnp.maximum(a * el.std(0) + (1 - a) * std, floor)
        k = jnp.argmin(vals)
        better = vals[k] < best_f
        best_x = jnp.where(better, pts[k], best_x)
        best_f = jnp.where(better, vals[k], best_f)
        return (mean, std, best_x, best_f), best_f

    def restart(carry, xs):
        best_x, best_f = carry
        factor, ks = xs
        (mean, std, best_x, best_f), h = jax.lax.scan(generation, (best_x, factor * std0, best_x, best_f), ks)
        return (best_x, best_f), (h, mean, std)

    # the start's value comes from the first generation, where the start is candidate 0
    # (no evaluation of its own: a batch of one would be a second renderer program); the
    # restarts are one scan, so the objective is traced once
    factors = jnp.asarray(cfg.restart_std_factors, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), (len(cfg.restart_std_factors), cfg.generations))
    (bx, bf), (hist, means, stds) = jax.lax.scan(restart, (x0, jnp.float32(jnp.inf)), (factors, keys))
    return PopulationSolution(x=bx, value=bf, mean=means[-1], std=stds[-1], history=hist.reshape(-1))
