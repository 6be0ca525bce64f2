"""The batched rasterizer: label maps and occluding edges of the limb mesh (issue 3).

Pipeline (one pose; ``vmap`` for batches), split the way the data flows:

1. :mod:`~jaxmocap.render.project`: pose -> projected mesh, per-triangle facing, the
   silhouette of every convex *piece* compacted into fixed slots, the painter's order;
2. :mod:`~jaxmocap.render.raster`: row spans of the pieces (for the hard path OpenCV's
   fill and outline rule, from half-planes where the pieces are convex and exactly in
   int32 otherwise; float boundaries for the soft one);
3. :mod:`~jaxmocap.render.shade`: painting on rows of 32-bit masks, class counts, maps;
4. :mod:`~jaxmocap.render.edges` / :mod:`~jaxmocap.render.soft`: occluding edges, D_C and
   the differentiable renderer;
5. :mod:`~jaxmocap.render.reference`: the NumPy/OpenCV reference they are tested against.

See :mod:`jaxmocap.costs` for F, D_C and the batched evaluator.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..body import BACKGROUND
from ..camera import Camera
from ..mesh import BodyModel
from . import reference
from .config import RenderConfig
from .renderer import hard_edge_map, hard_frame, hard_label_map
from .soft import soft_edge_points, soft_frame
from .structure import RenderStructure, render_structure

__all__ = [
    "RenderConfig",
    "RenderStructure",
    "render_structure",
    "render_labels",
    "render_soft",
    "render_edges",
    "render_edge_points",
    "reference",
]


def _pose(angles, translation, shape):
    a = jnp.asarray(angles, jnp.float32)
    t = jnp.asarray(translation, jnp.float32)
    if a.shape != (20,):
        raise ValueError(f"angles must be (20,) radians in Table 2-1 order, got shape {a.shape}")
    if t.shape != (3,):
        raise ValueError(f"translation must be (3,) mm (HumanoidRoot in the camera frame), got shape {t.shape}")
    return a, t, None if shape is None else jnp.asarray(shape, jnp.float32)


def render_labels(angles, translation, *, model: BodyModel, camera: Camera, shape=None,
                  config: RenderConfig = RenderConfig()) -> jnp.ndarray:
    """(H, W) int32 label map of one pose: 0 background, 1 head, 2 arms, 3 clothes.

    ``sigma == 0``: the hard map (the reference's rasterization rule); ``sigma > 0``: the
    most probable class of the soft map (background where coverage is below one half).
    """
    a, t, s = _pose(angles, translation, shape)
    st = render_structure(model)
    if config.hard:
        return hard_label_map(hard_frame(a, t, s, model=model, camera=camera, structure=st), st, camera.width)
    fr = soft_frame(a, t, s, model=model, camera=camera, structure=st, config=config)
    lab = 1 + jnp.argmax(fr.class_prob, axis=0)
    return jnp.where(fr.alpha >= 0.5, lab, BACKGROUND).astype(jnp.int32)


def render_soft(angles, translation, *, model: BodyModel, camera: Camera, shape=None,
                config: RenderConfig = RenderConfig(sigma=0.7)) -> jnp.ndarray:
    """(H, W, 3) soft coverage of the classes head, arms, clothes (differentiable)."""
    if config.hard:
        raise ValueError("render_soft needs RenderConfig(sigma > 0)")
    a, t, s = _pose(angles, translation, shape)
    st = render_structure(model)
    return jnp.moveaxis(soft_frame(a, t, s, model=model, camera=camera, structure=st, config=config).class_prob, 0, -1)


def render_edges(angles, translation, *, model: BodyModel, camera: Camera, shape=None,
                 config: RenderConfig = RenderConfig()):
    """The model's visible occluding edges (thesis 3.5.2) of one pose.

    ``sigma == 0``: an (H, W) bool map of the edge pixels, the reference's
    ``polylines`` pixels kept where the painted segment is the edge's own or none.
    ``sigma > 0``: sampled points (N, 2) and their soft visibility weights (N,), see
    :func:`render_edge_points`.
    """
    if not config.hard:
        return render_edge_points(angles, translation, model=model, camera=camera, shape=shape, config=config)
    a, t, s = _pose(angles, translation, shape)
    st = render_structure(model)
    return hard_edge_map(hard_frame(a, t, s, model=model, camera=camera, structure=st), st, camera)


def render_edge_points(angles, translation, *, model: BodyModel, camera: Camera, shape=None,
                       config: RenderConfig = RenderConfig(sigma=0.7)):
    """(points (N, 2) px, weights (N,)): ``config.edge_samples`` points per silhouette edge,
    each weighted by the edge pixels it stands for and its soft visibility."""
    if config.hard:
        raise ValueError("render_edge_points samples the soft renderer: use RenderConfig(sigma > 0)")
    a, t, s = _pose(angles, translation, shape)
    st = render_structure(model)
    fr = soft_frame(a, t, s, model=model, camera=camera, structure=st, config=config)
    return soft_edge_points(fr, st, camera, config.edge_samples)
