"""The registration costs of a pose against an observed frame (thesis 2.5 and 3.5.3).

* F, the non-overlapping ratio (eq. 2.5): over the three classes (head, arms, clothes)
  with A_c the observed and B_c the rendered pixels of class c,
  ``F = sum_c (|A_c u B_c| - |A_c n B_c|) / |A_c u B_c|`` (a class absent from both is 0).
* D_C, the mean edge distance (eq. 3.13): the mean of the observation's edge distance map
  over the visible occluding-edge pixels of the model (the image diagonal when there are
  none).

Three entry points:

* :func:`evaluate_poses` -- a batch (N, 20) from Python: chunked with ``lax.map`` so that
  memory stays bounded, compiled once per (model, camera, config, batch size); with
  ``mesh=`` (:func:`jaxmocap.sharding.batch_mesh`) the batch is split over several
  devices.
* :func:`evaluate_prepared` -- the same, pure JAX, for use inside the caller's own ``jit``
  (an optimiser's loop): give it a :class:`PreparedObservation` built once per frame.
* :func:`soft_costs` -- one pose, differentiable (``RenderConfig.sigma > 0``).

With ``sigma == 0`` (the default) the costs are those of the reference renderer
(:mod:`jaxmocap.render.reference`) up to a few boundary pixels; a pose whose silhouette
overflows the renderer's fixed slots gets +inf for both (never seen at sensible poses).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .body import N_ANGLES
from .camera import Camera
from .mesh import BodyModel
from .observation import Observation
from .render import renderer as _renderer
from .render import shade as _shade
from .render import soft as _soft
from .render import edges as _edges
from .render.config import RenderConfig
from .render.structure import render_structure

__all__ = [
    "PreparedObservation",
    "prepare_observation",
    "evaluate_prepared",
    "evaluate_poses",
    "soft_costs",
    "non_overlap_ratio",
]


class PreparedObservation(eqx.Module):
    """An :class:`~jaxmocap.observation.Observation` in the form the costs read:
    ``class_bits`` (3, nw, H) uint32 rows of bits of the three classes, ``class_count``
    (3,) their pixel counts, ``labels`` (H, W) and ``edge_distance_px`` (H, W); the
    observation's ``keypoints`` (K, 3) or None."""

    class_bits: jnp.ndarray
    class_count: jnp.ndarray
    labels: jnp.ndarray
    edge_distance_px: jnp.ndarray
    keypoints: jnp.ndarray | None = None


def prepare_observation(observation: Observation) -> PreparedObservation:
    """Once per frame (jittable)."""
    labels = jnp.asarray(observation.labels).astype(jnp.int32)
    if labels.ndim != 2:
        raise ValueError(f"observation labels must be (H, W), got shape {labels.shape}")
    masks = jnp.stack([labels == c for c in (1, 2, 3)])
    return PreparedObservation(
        class_bits=_shade.bits_of_mask(masks),
        class_count=jnp.sum(masks, axis=(1, 2)).astype(jnp.int32),
        labels=labels,
        edge_distance_px=jnp.asarray(observation.edge_distance_px, jnp.float32),
        keypoints=observation.keypoints,
    )


def non_overlap_ratio(n_model, n_both, n_observed):
    """F from per-class counts (3,) of model pixels, shared pixels and observed pixels."""
    union = n_observed + n_model - n_both
    return jnp.sum(jnp.where(union > 0, (union - n_both) / jnp.maximum(union, 1e-9), 0.0))


def _check_camera(prepared: PreparedObservation, camera: Camera):
    H, W = prepared.labels.shape[-2:]
    if (H, W) != (camera.height, camera.width):
        raise ValueError(
            f"observation is {W}x{H} but the camera is {camera.width}x{camera.height}; "
            "build the observation at the camera's resolution (or Camera.scaled)"
        )


def _hard_one(angles, translation, shape, prepared: PreparedObservation, *, model, camera, config):
    st = render_structure(model)
    frame = _renderer.hard_frame(angles, translation, shape, model=model, camera=camera, structure=st)
    n_b, n_ab = _shade.class_counts(frame.painted, prepared.class_bits, st)
    F = non_overlap_ratio(n_b, n_ab, prepared.class_count)
    es = _renderer.edge_samples(frame, st, config.edge_samples_hard)
    vis = _shade.segment_visible_bits(frame.painted, st)
    total, count = _edges.hard_edge_sum(es, vis, prepared.edge_distance_px, camera.width, camera.height)
    diag = float(np.hypot(camera.width, camera.height))
    D = jnp.where(count > 0, total / jnp.maximum(count, 1e-9), diag)
    bad = frame.overflow
    return jnp.where(bad, jnp.inf, F), jnp.where(bad, jnp.inf, D)


def _one(angles, translation, shape, prepared, *, model, camera, config):
    if config.hard:
        return _hard_one(angles, translation, shape, prepared, model=model, camera=camera, config=config)
    return _soft.soft_costs_prepared(angles, translation, shape, prepared, model=model, camera=camera, config=config)


def evaluate_prepared(angles, translation, prepared: PreparedObservation, *, model: BodyModel, camera: Camera,
                      shape=None, config: RenderConfig = RenderConfig(), mesh=None):
    """(F (N,), D_C (N,)) of a batch of poses, pure JAX (usable inside ``jit``/``vmap``).

    ``angles`` (N, 20) rad, ``translation`` (N, 3) or (3,) mm (HumanoidRoot, camera frame),
    ``shape`` None or (8, 3) shared by the batch, or (N, 8, 3) one per pose (a
    population of shapes, as the calibration's population search draws).  Poses are
    rendered at most ``config.chunk_size`` at a time (chunks of equal width) under
    ``vmap`` inside a ``lax.map``; N need not be a multiple of it.

    ``mesh``: None, or a :func:`jaxmocap.sharding.batch_mesh` (a ``jax.sharding.Mesh``,
    not a body mesh) to split the batch over its d devices: each device renders its own
    contiguous block of the poses, ``config.chunk_size`` at a time (a trip of the
    ``lax.map`` renders up to d x chunk_size poses; the observation is whole on every
    device); the batch is padded with copies of its last pose and the padding cut off.
    A pose's costs do not depend on the split.
    """
    return _evaluate(angles, translation, prepared, model=model, camera=camera, shape=shape, config=config,
                     mesh=mesh)


def _evaluate(angles, translation, prepared, *, model, camera, shape, config, mesh, padded=False):
    """:func:`evaluate_prepared`; with a mesh and ``padded``, the padded costs (split
    over the mesh, the N poses' first) are returned uncut."""
    angles = jnp.asarray(angles, jnp.float32)
    if angles.ndim != 2 or angles.shape[-1] != N_ANGLES:
        raise ValueError(f"angles must be (N, {N_ANGLES}) radians in Table 2-1 order, got shape {angles.shape}")
    translation = jnp.asarray(translation, jnp.float32)
    if translation.shape == (3,):
        translation = jnp.broadcast_to(translation, (angles.shape[0], 3))
    if translation.shape != (angles.shape[0], 3):
        raise ValueError(f"translation must be (3,) or (N, 3) mm with N = {angles.shape[0]}, got {translation.shape}")
    _check_camera(prepared, camera)
    shape = None if shape is None else jnp.asarray(shape, jnp.float32)
    N = angles.shape[0]
    per_pose = shape is not None and shape.ndim == 3
    if shape is not None and shape.shape not in ((8, 3), (N, 8, 3)):
        raise ValueError(f"shape must be None, (8, 3) or (N, 8, 3) with N = {N}, got {shape.shape}")
    if mesh is not None:
        F, D = _evaluate_sharded(angles, translation, prepared, shape, per_pose, mesh=mesh, model=model,
                                 camera=camera, config=config)
        return (F, D) if padded else (F[:N], D[:N])
    n_chunks, c = _chunks(N, config.chunk_size)
    pad = n_chunks * c - N
    if pad:
        angles = jnp.concatenate([angles, jnp.broadcast_to(angles[-1:], (pad, N_ANGLES))])
        translation = jnp.concatenate([translation, jnp.broadcast_to(translation[-1:], (pad, 3))])
        if per_pose:
            shape = jnp.concatenate([shape, jnp.broadcast_to(shape[-1:], (pad, 8, 3))])
    xs = (angles.reshape(n_chunks, c, N_ANGLES), translation.reshape(n_chunks, c, 3))
    if per_pose:
        xs += (shape.reshape(n_chunks, c, 8, 3),)
    f = _chunk_fn(prepared, shape, per_pose, model=model, camera=camera, config=config)
    F, D = jax.lax.map(lambda x: f(*x), xs)
    return F.reshape(-1)[:N], D.reshape(-1)[:N]


def _chunks(n: int, chunk_size: int) -> tuple[int, int]:
    """(number, width) of the chunks ``n`` poses are rendered in: as many as chunks of at
    most ``chunk_size`` need, of equal width.  129 poses in chunks of at most 32 are 5 of
    26 (130 rendered), not 5 of 32 (160): the registration's frame 2.5% and the
    200-particle filter's 2.8% faster (interleaved sessions on the joy sequence, 138.0 ->
    134.6 and 109.8 -> 106.7 ms), the same tracks.  No chunk for no pose."""
    n_chunks = -(-n // int(chunk_size))
    return n_chunks, (-(-n // n_chunks) if n_chunks else 1)


def _chunk_fn(prepared, shape, per_pose, *, model, camera, config):
    """The costs of one chunk of poses under ``vmap``: f(angles (c, 20), translation (c, 3)
    [, shape (c, 8, 3) when ``per_pose``]) -> (F (c,), D_C (c,))."""
    one = functools.partial(_one, model=model, camera=camera, config=config)
    if per_pose:
        return jax.vmap(lambda a, t, s: one(a, t, s, prepared))
    return jax.vmap(lambda a, t: one(a, t, shape, prepared))


def _evaluate_sharded(angles, translation, prepared, shape, per_pose, *, mesh, model, camera, config):
    """:func:`evaluate_prepared` with the batch split over ``mesh``'s d devices: the
    costs of the padded batch (n_pad,), split over the mesh.

    The batch is padded to d blocks of m rows (:func:`jaxmocap.sharding.padded_length`,
    the layout of :func:`jaxmocap.sharding.over_batch`), one block per device; each block
    is padded on its own device to n_chunks x c rows, and trip j of the ``lax.map``
    renders chunk j of every block: (d c,) poses split d ways.  The reshapes only
    relabel each device's own rows: no pose moves between devices."""
    from . import sharding

    N = angles.shape[0]
    n_pad = sharding.padded_length(N, mesh)
    d = mesh.size
    m = n_pad // d  # rows per device
    n_chunks, c = _chunks(m, config.chunk_size)  # c: poses per device per trip
    prepared = sharding.constrain_replicated(prepared, mesh)
    if shape is not None and not per_pose:
        shape = sharding.constrain_replicated(shape, mesh)

    def lay_out(x):  # (N, ...) -> (n_chunks, d c, ...): row (j, b c + k) is row k of chunk j of block b
        rest = x.shape[1:]
        x = sharding.split_batch(x, mesh).reshape(d, m, *rest)
        x = sharding.constrain_batch(x, mesh)
        if n_chunks * c > m:  # each block padded with copies of its own last row
            x = jnp.concatenate([x, jnp.broadcast_to(x[:, -1:], (d, n_chunks * c - m, *rest))], axis=1)
        x = x.reshape(d, n_chunks, c, *rest).swapaxes(0, 1).reshape(n_chunks, d * c, *rest)
        return sharding.constrain_batch(x, mesh, axis=1)

    def gather_back(y):  # (n_chunks, d c) -> (n_pad,), split like the padded batch
        y = sharding.constrain_batch(y, mesh, axis=1).reshape(n_chunks, d, c).swapaxes(0, 1)
        y = sharding.constrain_batch(y.reshape(d, n_chunks * c)[:, :m], mesh)
        return sharding.constrain_batch(y.reshape(n_pad), mesh)

    xs = (lay_out(angles), lay_out(translation)) + ((lay_out(shape),) if per_pose else ())
    f = _chunk_fn(prepared, shape, per_pose, model=model, camera=camera, config=config)

    def trip(x):
        return f(*(sharding.constrain_batch(v, mesh) for v in x))

    F, D = jax.lax.map(trip, xs)
    return gather_back(F), gather_back(D)


@functools.partial(jax.jit, static_argnames=("model_key", "camera_key", "config", "mesh"))
def _evaluate_program(angles, translation, prepared, shape, *, model_key, camera_key, config: RenderConfig,
                      mesh=None):
    """:func:`evaluate_prepared` compiled per (model structure, camera, render config,
    device mesh, shapes): jit's own cache, keyed by the static arguments' values.  With
    a mesh the costs come back padded and split over it (the caller cuts them)."""
    from .mesh import model_of

    return _evaluate(angles, translation, prepared, model=model_of(model_key), camera=Camera(*camera_key),
                     shape=shape, config=config, mesh=mesh, padded=mesh is not None)


def evaluate_poses(angles, translation, observation, *, model: BodyModel, camera: Camera, shape=None,
                   config: RenderConfig = RenderConfig(), mesh=None):
    """(F (N,), D_C (N,)) of a batch of poses against one observation (from Python).

    ``observation`` is an :class:`~jaxmocap.observation.Observation` or a
    :class:`PreparedObservation` (prepare it once per frame when calling repeatedly).
    Compiled once per model, camera, config, device mesh and batch size.  Inside your
    own ``jit`` use :func:`evaluate_prepared`.

    ``mesh``: None (one device, as always), or a :func:`jaxmocap.sharding.batch_mesh`:
    the poses (and per-pose shapes) are laid over its devices in equal blocks and
    evaluated there in one jitted program (see :func:`evaluate_prepared`); the results
    equal the unsplit ones, split over the mesh when N is a multiple of the device
    count (else the padding is cut off and they are whole on each device).
    """
    prepared = observation if isinstance(observation, PreparedObservation) else prepare_observation(observation)
    angles = jnp.asarray(angles, jnp.float32)
    if angles.ndim == 1:
        angles = angles[None]
    F, D = _evaluate_program(angles, translation, prepared, None if shape is None else jnp.asarray(shape, jnp.float32),
                             model_key=model.key, camera_key=camera.cache_key(), config=config, mesh=mesh)
    N = angles.shape[0]
    return (F, D) if F.shape[0] == N else (F[:N], D[:N])


def soft_costs(angles, translation, observation, *, model: BodyModel, camera: Camera, shape=None,
               config: RenderConfig = RenderConfig(sigma=0.7)):
    """(F, D_C) of one pose, differentiable in ``angles`` (20,), ``translation`` (3,) and
    ``shape`` (soft coverage, soft depth order, sampled edges; see :mod:`jaxmocap.render.soft`).
    Jittable.  ``config.sigma`` must be > 0."""
    if config.hard:
        raise ValueError("soft_costs needs RenderConfig(sigma > 0); for hard costs use evaluate_poses")
    prepared = observation if isinstance(observation, PreparedObservation) else prepare_observation(observation)
    _check_camera(prepared, camera)
    return _soft.soft_costs_prepared(jnp.asarray(angles, jnp.float32), jnp.asarray(translation, jnp.float32),
                                     None if shape is None else jnp.asarray(shape, jnp.float32), prepared,
                                     model=model, camera=camera, config=config)
