"""A fusion fence for XLA on CPU.

XLA fuses an elementwise producer into every consumer and recomputes it there; for a
per-edge coefficient broadcast over 120 rows, or a row span read by several bit-mask
consumers, that multiplies the work (``lax.optimization_barrier`` is dropped early by the
CPU pipeline).  :func:`materialize` passes a pytree through a one-trip ``while_loop``
whose trip count XLA cannot prove, so the value is computed once into a buffer.  The
result is bitwise the input; forward-mode derivatives flow through (the loop changes
nothing).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def _probe(leaves):
    """One element of the first leaf that has any, as float32: the trip count depends on
    it, so XLA cannot prove it.  (A reduction over the leaf, as before 2026-12-24, cost
    a pass over every fenced buffer: about 1 us a pose on the span bits alone in XLA's
    profile.)"""
    for leaf in leaves:
        if leaf.size:
            return leaf.reshape(-1)[0].astype(jnp.float32)
    return None


def _perturb(i, x):
    """``x`` with its first element changed where ``i`` > 2^30, which never happens in
    the loop: the value is bitwise the input, but XLA cannot hoist it out of the loop.
    One element, updated in place: the body costs O(1), not a pass over ``x``."""
    if not x.size:
        return x

    def bump(v):
        return ~v if v.dtype == jnp.bool_ else v + jnp.ones((), v.dtype)

    never = i > (1 << 30)
    if x.ndim == 0:
        return jnp.where(never, bump(x), x)
    at = (0,) * x.ndim
    first = lax.dynamic_slice(x, at, (1,) * x.ndim)
    return lax.dynamic_update_slice(x, jnp.where(never, bump(first), first), at)


def materialize(tree):
    """``tree`` unchanged, computed once (see the module docstring)."""
    leaves = jax.tree_util.tree_leaves(tree)
    probe = _probe(leaves)
    if probe is None:  # nothing to compute
        return tree
    trip = 1 + (probe != probe).astype(jnp.int32)  # 1 unless NaN; not foldable

    def body(c):
        i, t = c
        return i + 1, jax.tree_util.tree_map(lambda x: _perturb(i, x), t)

    return lax.while_loop(lambda c: c[0] < trip, body, (jnp.int32(0), tree))[1]
