"""A batch of poses laid over several devices (``jax.sharding``): a 1-D mesh whose one
axis, ``"batch"``, splits a batch-leading array into equal contiguous blocks, one per
device.

XLA does the parallel work: these helpers only say where the rows live
(:class:`jax.sharding.NamedSharding` with ``PartitionSpec("batch")``, constrained with
:func:`jax.lax.with_sharding_constraint` inside ``jit``), and pad a batch to a multiple
of the device count with copies of its last row (a valid pose renders like its
neighbour; the padding is cut off the result: :func:`over_batch`).

:func:`jaxmocap.costs.evaluate_poses` / :func:`~jaxmocap.costs.evaluate_prepared` take
such a mesh (``mesh=``), and so does the particle filter
(``ParticleFilterConfig.shard_particles``).  On the CPU, several host devices are made
with ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` set before JAX starts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["BATCH_AXIS", "batch_mesh", "batch_sharding", "padded_length", "pad_batch", "constrain_batch",
           "constrain_replicated", "split_batch", "over_batch", "replicated"]

#: the mesh axis the batch is split over
BATCH_AXIS = "batch"


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all of :func:`jax.devices`) with the one
    axis ``"batch"``."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("batch_mesh needs at least one device")
    return Mesh(np.asarray(devices, dtype=object), (BATCH_AXIS,))


def _check(mesh: Mesh) -> Mesh:
    if not isinstance(mesh, Mesh) or mesh.axis_names != (BATCH_AXIS,):
        raise ValueError(f"expected a 1-D jax.sharding.Mesh with the axis {BATCH_AXIS!r} (sharding.batch_mesh()), "
                         f"got {mesh!r}")
    return mesh


def batch_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """Axis ``axis`` of an array split over the mesh's devices, the others whole (with
    ``axis=0`` it applies to arrays of any rank)."""
    return NamedSharding(_check(mesh), PartitionSpec(*([None] * axis), BATCH_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """Whole on each of the mesh's devices."""
    return NamedSharding(_check(mesh), PartitionSpec())


def padded_length(n: int, mesh: Mesh) -> int:
    """The least length >= ``n`` (and >= 1) that is a multiple of the device count."""
    d = _check(mesh).size
    return max(-(-int(n) // d), 1) * d


def pad_batch(x, length: int):
    """``x`` (n, ...) extended to ``length`` rows with copies of its last row (``x`` as
    is when it has them already)."""
    x = jnp.asarray(x)
    pad = length - x.shape[0]
    if pad < 0:
        raise ValueError(f"cannot pad a batch of {x.shape[0]} to {length} rows")
    if pad == 0:
        return x
    return jnp.concatenate([x, jnp.broadcast_to(x[-1:], (pad, *x.shape[1:]))])


def constrain_batch(x, mesh: Mesh, axis: int = 0):
    """Inside ``jit``: ``x``'s axis ``axis`` split over the mesh
    (:func:`jax.lax.with_sharding_constraint`); its length must be a multiple of the
    device count (:func:`padded_length`)."""
    if x.shape[axis] % _check(mesh).size:
        raise ValueError(f"axis {axis} of length {x.shape[axis]} does not split over {mesh.size} devices; "
                         "pad it first (sharding.padded_length / pad_batch)")
    return jax.lax.with_sharding_constraint(x, batch_sharding(mesh, axis))


def constrain_replicated(tree, mesh: Mesh):
    """Inside ``jit``: every array of ``tree`` whole on each of the mesh's devices (data
    every row reads, such as the observation)."""
    whole = replicated(mesh)
    return jax.tree_util.tree_map(lambda a: jax.lax.with_sharding_constraint(a, whole), tree)


def split_batch(x, mesh: Mesh):
    """Inside ``jit``: ``x`` (n, ...) padded to :func:`padded_length` rows and split over
    the mesh.  An uneven batch is padded whole on each device and each device then keeps
    its block (left to itself, the partitioner splits the padding's concatenation along
    another axis and exchanges the pieces); an even one is only constrained."""
    n = x.shape[0]
    length = padded_length(n, mesh)
    if n != length:
        x = constrain_replicated(pad_batch(constrain_replicated(x, mesh), length), mesh)
    return constrain_batch(x, mesh)


def over_batch(fn, mesh: Mesh):
    """``fn(x (N, ...), *args) -> pytree of (N, ...)`` evaluated with the rows of ``x``
    split over the mesh (inside ``jit``): ``x`` padded to a multiple of the device count
    (copies of its last row) and split (:func:`split_batch`); ``fn``'s outputs, split the
    same way, are gathered whole onto each device and cut back to N rows, so that the
    split stays inside ``fn`` (what the caller computes from the outputs is not
    partitioned).  A row-wise ``fn`` then runs on each device's rows only; ``fn`` sees
    the padded batch."""
    _check(mesh)

    def split(x, *args):
        n = x.shape[0]
        out = fn(split_batch(x, mesh), *args)
        return jax.tree_util.tree_map(lambda y: constrain_replicated(constrain_batch(y, mesh), mesh)[:n], out)

    return split
