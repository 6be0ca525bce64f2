"""Segment meshes of the tracker's body model (built with trimesh) and posing them.

Each of the eight segments is a closed, consistently oriented triangle mesh with
outward normals, expressed in its joint's body frame (x left, y up, z forward, mm, the
joint at the origin).  Every face carries a class label (head / arms / clothes); the
top of each upper arm is labelled clothes to model short sleeves.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import trimesh

from .body import (
    ARMS,
    CLOTHES,
    N_SEGMENTS,
    SEGMENT_CLASS,
    SEGMENT_NAMES,
    Proportions,
    default_shape,
    forward_kinematics,
    shape_to_xyz_scale,
)


@dataclasses.dataclass(frozen=True)
class MeshConfig:
    """How the tracker's model meshes are built.

    ``triangles_per_segment`` is an approximate target (the capsule/ellipsoid
    resolution is chosen to come closest); ``sleeve_fraction`` is the part of the upper
    arm's length, from the shoulder, labelled clothes (a short sleeve).
    """

    triangles_per_segment: int = 64
    sleeve_fraction: float = 0.35

    def __post_init__(self):
        if int(self.triangles_per_segment) < 16:
            raise ValueError(f"MeshConfig.triangles_per_segment must be >= 16, got {self.triangles_per_segment!r}")
        if not (0.0 <= self.sleeve_fraction < 1.0):
            raise ValueError(f"MeshConfig.sleeve_fraction must be in [0, 1), got {self.sleeve_fraction!r}")


def _capsule(n_around: int, y_top: float, y_bottom: float, rx: float, rz: float, cap_mm: float,
             n_cyl: int = 2, rings_y: tuple[float, ...] = ()) -> trimesh.Trimesh:
    """An elliptic capsule along body y from y_bottom to y_top (outer extent): a profile
    of two quarter-circle caps (height ``cap_mm``) and a cylinder cut into ``n_cyl``
    rings, plus rings at ``rings_y`` (e.g. a sleeve border), revolved with
    trimesh.creation.revolve (closed, outward normals)."""
    cap = min(cap_mm, (y_top - y_bottom) / 2.0 - 1e-3)
    y0, y1 = y_bottom + cap, y_top - cap  # cylinder extent
    a = np.linspace(-np.pi / 2, 0.0, 3)
    bottom = [(np.cos(t), y0 + cap * np.sin(t)) for t in a]
    top = [(np.cos(t), y1 - cap * np.sin(t)) for t in a[::-1]]
    ys = set(np.linspace(y0, y1, n_cyl + 1)[1:-1].tolist())
    ys.update(float(y) for y in rings_y if y0 + 1.0 < y < y1 - 1.0)
    cyl = [(1.0, y) for y in sorted(ys)]
    profile = np.array(bottom + cyl + top)
    m = trimesh.creation.revolve(profile, sections=n_around)
    # revolve turns the profile about z: map its (x, y, z) to body (x, z, y), scale radii
    v = np.asarray(m.vertices)
    verts = np.stack([v[:, 0] * rx, v[:, 2], v[:, 1] * rz], axis=1)
    out = trimesh.Trimesh(verts, np.asarray(m.faces)[:, ::-1], process=True)  # the axis swap mirrors: flip
    out.fix_normals()
    return out


def _ellipsoid(n: int, centre, radii) -> trimesh.Trimesh:
    m = trimesh.creation.uv_sphere(radius=1.0, count=[n, n])
    m.apply_scale(radii)
    m.apply_translation(centre)
    return m


def segment_meshes(proportions: Proportions = Proportions(), config: MeshConfig = MeshConfig()) -> list[trimesh.Trimesh]:
    """The eight rest meshes, in SEGMENT_NAMES order, each in its joint's body frame."""
    p = proportions
    t = config.triangles_per_segment
    # a capsule has n_around * (2 * (rings + 5) - 2) faces with 4 cap rings
    n_around = max(6, round(math.sqrt(t / 1.25)))
    n_cyl = max(2, round(t / (2 * n_around)) - 3)
    n_ell = max(4, round(math.sqrt(t / 3.0)))
    chest = _capsule(n_around, p.chest_length, -p.chest_below_vl5, p.chest_half_width, p.chest_half_depth, 70.0, n_cyl)
    head = _ellipsoid(n_ell, (0.0, p.head_centre_height, 10.0), (p.head_half_width, p.head_half_height,
                                                                 p.head_half_depth))
    r_up = p.upper_arm_radius
    sleeve_y = -config.sleeve_fraction * p.upper_arm_length
    upper = _capsule(n_around, r_up * 0.6, -p.upper_arm_length + 0.3 * r_up, r_up, r_up, r_up, n_cyl, (sleeve_y,))
    r_fo = p.forearm_radius
    fore = _capsule(n_around, r_fo * 0.5, -p.forearm_length, r_fo * 1.05, r_fo * 0.95, r_fo, n_cyl)
    hand = _ellipsoid(n_ell, (0.0, -p.hand_length / 2.0, 0.0), (p.hand_half_thickness, p.hand_length / 2.0,
                                                                 p.hand_half_width))
    meshes = [chest, head, upper, fore, hand, upper.copy(), fore.copy(), hand.copy()]
    for m in meshes:
        m.fix_normals()
    return meshes


class BodyModel(eqx.Module):
    """The tracker's articulated mesh model.

    Arrays: ``vertices_local_mm`` (V, 3) in each vertex's segment frame,
    ``faces`` (F, 3) int32 indices into the concatenated vertices,
    ``vertex_segment`` (V,), ``face_segment`` (F,), ``face_class`` (F,) in
    {HEAD, ARMS, CLOTHES}.  ``segment_vertex_slices`` gives each segment's vertex range.
    """

    vertices_local_mm: jnp.ndarray
    faces: np.ndarray = eqx.field(static=False)
    vertex_segment: np.ndarray = eqx.field(static=False)
    face_segment: np.ndarray = eqx.field(static=False)
    face_class: np.ndarray = eqx.field(static=False)
    segment_vertex_slices: tuple[tuple[int, int], ...] = eqx.field(static=True)
    segment_face_slices: tuple[tuple[int, int], ...] = eqx.field(static=True)
    proportions: Proportions = eqx.field(static=True)
    config: MeshConfig = eqx.field(static=True)

    @staticmethod
    def build(proportions: Proportions = Proportions(), config: MeshConfig = MeshConfig()) -> "BodyModel":
        meshes = segment_meshes(proportions, config)
        verts, faces, vseg, fseg, fcls, vsl, fsl = [], [], [], [], [], [], []
        v0 = f0 = 0
        for s, m in enumerate(meshes):
            v = np.asarray(m.vertices, dtype=np.float64)
            f = np.asarray(m.faces, dtype=np.int64)
            cls = np.full(len(f), SEGMENT_CLASS[s], dtype=np.int32)
            if SEGMENT_NAMES[s].endswith("upperarm") and config.sleeve_fraction > 0:
                centroid_y = v[f].mean(axis=1)[:, 1]
                cls[centroid_y > -config.sleeve_fraction * proportions.upper_arm_length] = CLOTHES
            verts.append(v)
            faces.append(f + v0)
            vseg.append(np.full(len(v), s, dtype=np.int32))
            fseg.append(np.full(len(f), s, dtype=np.int32))
            fcls.append(cls)
            vsl.append((v0, v0 + len(v)))
            fsl.append((f0, f0 + len(f)))
            v0 += len(v)
            f0 += len(f)
        return BodyModel(
            vertices_local_mm=jnp.asarray(np.concatenate(verts), dtype=jnp.float32),
            faces=np.concatenate(faces).astype(np.int32),
            vertex_segment=np.concatenate(vseg),
            face_segment=np.concatenate(fseg),
            face_class=np.concatenate(fcls),
            segment_vertex_slices=tuple(vsl),
            segment_face_slices=tuple(fsl),
            proportions=proportions,
            config=config,
        )

    @property
    def key(self) -> tuple[Proportions, MeshConfig]:
        """The model's static structure as a hashable value: every array of the model
        is built from it (:func:`body_model`), so it keys the compiled programs."""
        return (self.proportions, self.config)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices_local_mm.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def segment_trimesh(self, s: int) -> trimesh.Trimesh:
        """Segment ``s``'s rest mesh as a trimesh (its own vertex numbering)."""
        v0, v1 = self.segment_vertex_slices[s]
        f0, f1 = self.segment_face_slices[s]
        return trimesh.Trimesh(np.asarray(self.vertices_local_mm[v0:v1]), self.faces[f0:f1] - v0, process=False)

    def posed_vertices(self, angles_rad, translation_mm, shape=None) -> jnp.ndarray:
        """Camera-frame vertices (V, 3), mm, for one pose.  Jittable and vmappable."""
        if shape is None:
            shape = default_shape()
        kin = forward_kinematics(angles_rad, translation_mm, shape, self.proportions)
        return pose_vertices(self, kin, shape)


def pose_vertices(model: BodyModel, kin, shape) -> jnp.ndarray:
    """Apply segment transforms (and the shape scales, eq. 3.4) to the rest vertices."""
    seg = model.vertex_segment
    scale = shape_to_xyz_scale(shape)[seg]  # (V, 3)
    v_local = model.vertices_local_mm * scale
    R = kin.R_cam_segment[seg]  # (V, 3, 3)
    return jnp.einsum("vij,vj->vi", R, v_local) + kin.t_cam_segment_mm[seg]


@functools.lru_cache(maxsize=16)
def body_model(proportions: Proportions = Proportions(), config: MeshConfig = MeshConfig()) -> BodyModel:
    """The body model of ``(proportions, config)``, built once per process.

    A model is a deterministic function of these two hashable values
    (:attr:`BodyModel.key`), so the compiled programs take the key as a static
    argument and look the model up here: equal keys share one model and one program."""
    import jax

    with jax.ensure_compile_time_eval():  # concrete arrays even when first asked for inside a trace
        return BodyModel.build(proportions, config)


def model_of(key: tuple[Proportions, MeshConfig]) -> BodyModel:
    """The model of a :attr:`BodyModel.key` (inside jitted programs)."""
    return body_model(*key)


def default_model() -> BodyModel:
    """The tracker's default body model (default proportions and mesh resolution)."""
    return body_model(Proportions(), MeshConfig())


__all__ = ["MeshConfig", "BodyModel", "segment_meshes", "pose_vertices", "body_model", "model_of", "default_model",
           "N_SEGMENTS", "ARMS"]
