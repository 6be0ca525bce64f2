"""The static render structure of a body model, built once in NumPy.

The rasterizer never loops over triangles.  It draws *pieces*, convex regions of one
class whose projection is filled row by row from their outline edges:

* a segment whose faces all have one class (chest, head, forearms, hands) is one piece:
  the segment is a convex mesh, so its projection is the convex polygon bounded by its
  *silhouette edges* (mesh edges between a front- and a back-facing triangle);
* a segment with several classes (the upper arm with its short sleeve) is split into
  connected same-class *components*, each a convex piece closed by the planar polygon
  along its border.  Where one planar loop separates the classes (the sleeve border on
  a ring of the capsule, the default mesh) the two components are all of the faces;
  otherwise (a border that zigzags across the quads of a band) every triangle next to a
  class change is a triangle piece of its own and the rest of the faces form the
  components.  Either way the pieces of a split segment are painted by their depth keys
  (:func:`jaxmocap.render.project.paint_order`).

Outline edges come in *groups* whose silhouette is extracted per pose and compacted
into a fixed number of slots: one group per segment (its silhouette, which also gives the
segment's occluding edges) and one per component.  The slot capacity of each group is
the largest silhouette seen from 2,000 random viewpoints plus a margin; a pose whose
silhouette would not fit is flagged (its costs become +inf, see
:func:`jaxmocap.costs.evaluate_poses`).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ..body import N_SEGMENTS, SEGMENT_NAMES
from ..mesh import BodyModel

__all__ = ["RenderStructure", "render_structure"]


@dataclasses.dataclass(frozen=True, eq=False)
class RenderStructure:
    """Index arrays (NumPy constants under ``jit``) describing pieces, groups and slots.

    Hashed by identity, so it can be a static argument or a static module field.

    Groups ``g``: candidate edges ``group_edges[g]`` (padded with -1), each with the two
    faces whose facing decides whether it is on the silhouette (``group_face_a/b``;
    ``-1 - c`` for component ``c``'s base polygon), oriented as it runs in face a.
    """

    n_faces: int
    n_segments: int
    face_vertices: np.ndarray  # (F, 3) int32
    edge_vertices: np.ndarray  # (E, 2) int32, v0 -> v1 as in face a
    edge_faces: np.ndarray  # (E, 2) int32 (face a, face b)
    # groups: segments 0..7 first, then components
    group_edges: np.ndarray  # (G, Emax) int32 edge ids, -1 pad
    group_face_a: np.ndarray  # (G, Emax) int32 (face on the piece side)
    group_face_b: np.ndarray  # (G, Emax) int32 (other face, or -1-c base)
    group_capacity: tuple  # slots per group
    group_segment: tuple
    # component base polygons (ring loops), vertex ids in the base face's outward winding
    base_vertices: np.ndarray  # (Ncomp, Lmax) int32, -1 pad
    base_length: tuple
    component_faces: tuple  # per component, face ids (tuple of arrays)
    # triangle pieces
    tri_faces: np.ndarray  # (T,) int32 face ids
    tri_edges: np.ndarray  # (3T, 2) int32 vertex ids: triangle t's edges are rows 3t..3t+2
    # pieces, in a fixed static order
    piece_kind: tuple  # 0 segment group, 1 component, 2 triangle
    piece_index: tuple  # group id (kinds 0, 1) or triangle id
    piece_segment: tuple
    piece_class: tuple
    piece_groups: frozenset  # groups whose span is a piece
    segment_pieces: tuple  # per segment, its piece indices
    split_segments: tuple  # segments made of several pieces
    split_segment_pieces: tuple  # their piece indices
    # faces of each segment (for depth keys)
    segment_face_slices: tuple
    segment_vertex_slices: tuple
    # rest-frame geometry for the facing tests and the depth keys
    rest_vertices: np.ndarray  # (V, 3) float32
    face_normal: np.ndarray  # (F, 3) float32, (v1 - v0) x (v2 - v0) in the rest frame
    face_offset: np.ndarray  # (F,) float32, normal . v0
    face_centroid: np.ndarray  # (F, 3) float32
    group_v0: np.ndarray  # (G, Emax) int32, candidate edge start as it runs in face a
    group_v1: np.ndarray  # (G, Emax) int32
    base_segment: np.ndarray  # (Ncomp,) int32
    base_normal: np.ndarray  # (Ncomp, 3) float32, outward normal of the closing polygon
    base_offset: np.ndarray  # (Ncomp,) float32

    @property
    def n_groups(self) -> int:
        return len(self.group_capacity)

    @property
    def n_pieces(self) -> int:
        return len(self.piece_kind)

    @property
    def n_components(self) -> int:
        return len(self.base_length)

    @property
    def convex_pieces(self) -> bool:
        """Whether every piece is convex: no triangle pieces.  ``_build`` makes components
        without triangle pieces only by the plane split (two convex sides of a convex
        capsule); a border that is not one planar loop leaves its faces as triangle pieces
        and the components beside them not convex."""
        return not len(self.tri_faces)

    @property
    def n_group_slots(self) -> int:
        return int(sum(self.group_capacity))

    @property
    def n_segment_slots(self) -> int:
        """Slots of the segment groups (the first ``n_segments`` groups)."""
        return int(sum(self.group_capacity[: self.n_segments]))

    def group_slot_ranges(self) -> list[tuple[int, int]]:
        out, a = [], 0
        for c in self.group_capacity:
            out.append((a, a + c))
            a += c
        return out


def _edges_with_faces(faces: np.ndarray):
    """Unique undirected edges, each oriented as in its first face, with both faces."""
    F = len(faces)
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    owner = np.tile(np.arange(F), 3)
    key = np.sort(half, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, owner, half = key[order], owner[order], half[order]
    if len(key) % 2 or not np.all(key[0::2] == key[1::2]):
        raise ValueError("model mesh is not closed: every edge needs exactly two faces")
    if len(key) > 2 and np.any(np.all(key[2::2] == key[1:-1:2], axis=1)):
        raise ValueError("model mesh has an edge shared by more than two faces")
    return half[0::2].astype(np.int32), np.stack([owner[0::2], owner[1::2]], 1).astype(np.int32)


def _components(face_ids, faces, cls, edge_v, edge_f):
    """Connected components (through shared edges) of same-class faces in ``face_ids``."""
    ids = set(int(f) for f in face_ids)
    parent = {f: f for f in ids}

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for fa, fb in edge_f:
        if fa in ids and fb in ids and cls[fa] == cls[fb]:
            parent[find(fa)] = find(fb)
    groups: dict = {}
    for f in sorted(ids):
        groups.setdefault(find(f), []).append(f)
    return [np.array(g, dtype=np.int32) for g in groups.values()]


def _boundary_loop(comp_faces: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The single border loop of a face patch, in the winding of the closing base face."""
    comp = set(int(f) for f in comp_faces)
    directed = {}
    for f in comp:
        a, b, c = faces[f]
        for u, v in ((a, b), (b, c), (c, a)):
            directed[(int(u), int(v))] = f
    border = [(u, v) for (u, v) in directed if (v, u) not in directed]
    if not border:
        raise NotImplementedError("a same-class face component is closed; cannot build its base polygon")
    nxt = {}
    for u, v in border:
        if u in nxt:
            raise NotImplementedError("a face component's border is not a simple loop")
        nxt[u] = v
    start = border[0][0]
    loop = [start]
    while True:
        v = nxt[loop[-1]]
        if v == start:
            break
        loop.append(v)
        if len(loop) > len(border):
            raise NotImplementedError("a face component's border is not a single loop")
    if len(loop) != len(border):
        raise NotImplementedError("a face component has several border loops; not supported")
    # the patch runs its border u -> v; the base face closing it runs it v -> u
    return np.array(loop[::-1], dtype=np.int32)


def _sampled_silhouette_max(vertices, faces_sets, edges_sets, rng, n_views=2000):
    """Largest silhouette (edges whose two faces differ in facing) over random views."""
    best = np.zeros(len(faces_sets), dtype=int)
    centre = vertices.mean(0)
    radius = np.linalg.norm(vertices - centre, axis=1).max()
    dirs = rng.normal(size=(n_views, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dists = radius * rng.uniform(1.5, 30.0, size=n_views)
    eyes = centre + dirs * dists[:, None]
    for i, (fs, es) in enumerate(zip(faces_sets, edges_sets)):
        # fs: list of (normal (k,3), point (k,3)) for the facing tests; es: (m, 2) indices into fs
        n, p = fs
        front = np.einsum("vki,vki->vk", n[None], p[None] - eyes[:, None, :]) < 0  # (views, k)
        flags = front[:, es[:, 0]] != front[:, es[:, 1]]
        best[i] = flags.sum(1).max()
    return best


def _face_normals(v, faces):
    tri = v[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), tri[:, 0]


def _newell(points: np.ndarray) -> np.ndarray:
    nxt = np.roll(points, -1, axis=0)
    return np.cross(points, nxt).sum(0)


def render_structure(model: BodyModel) -> RenderStructure:
    """The render structure of ``model``, built once per :attr:`BodyModel.key`."""
    import jax

    if isinstance(model.vertices_local_mm, jax.core.Tracer):
        raise ValueError(
            "the BodyModel is being traced: pass it closed over or as a static argument "
            "(its mesh fixes the renderer's structure), not as a jit argument"
        )
    return _structure_of(model.key)


@functools.lru_cache(maxsize=16)
def _structure_of(key) -> RenderStructure:
    import jax

    from ..mesh import model_of

    with jax.ensure_compile_time_eval():
        return _build(model_of(key))


def _plane_split(face_ids, faces, cls, v, edge_v, edge_f):
    """The faces of a convex segment as its two same-class components, when the class
    border is one planar loop (the sleeve border on a ring of the capsule): each side of
    a convex mesh cut by a plane is convex, closed by the loop's polygon, so no face
    needs to be a piece of its own.  None when the border is anything else."""
    comps = _components(face_ids, faces, cls, edge_v, edge_f)
    if len(comps) != 2:
        return None
    try:
        loops = [_boundary_loop(c, faces) for c in comps]
    except NotImplementedError:
        return None
    if len(loops[0]) < 3 or sorted(loops[0].tolist()) != sorted(loops[1].tolist()):
        return None
    ring = v[loops[0]]
    normal = _newell(ring)
    size = np.linalg.norm(normal)
    if size == 0.0:
        return None
    normal = normal / size
    centre = ring.mean(0)
    tol = 1e-4 * max(1.0, float(np.ptp(v[np.unique(faces[face_ids])], axis=0).max()))
    if np.abs((ring - centre) @ normal).max() > tol:
        return None
    for c in comps:  # each component wholly on one side of the plane (convex when closed)
        d = (v[np.unique(faces[c])] - centre) @ normal
        if d.min() < -tol and d.max() > tol:
            return None
    return comps


def _build(model: BodyModel, *, band_triangles: bool = False) -> RenderStructure:
    """The structure of ``model``; ``band_triangles`` makes the faces along every class
    border pieces of their own even where one plane splits the segment (the structure of
    before 2026-12-24, kept for ``experiments/render_variants.py --split`` to time)."""
    faces = np.asarray(model.faces, dtype=np.int64)
    fseg = np.asarray(model.face_segment)
    fcls = np.asarray(model.face_class)
    v = np.asarray(model.vertices_local_mm, dtype=np.float64)
    edge_v, edge_f = _edges_with_faces(faces)
    eseg = fseg[edge_f[:, 0]]
    if np.any(eseg != fseg[edge_f[:, 1]]):
        raise ValueError("model mesh has an edge shared by two segments; segments must be closed meshes")
    normals, points = _face_normals(v, faces)
    rng = np.random.default_rng(1234)

    groups_e, groups_a, groups_b, group_seg = [], [], [], []
    groups_v0, groups_v1 = [], []
    base_seg, base_nrm, base_d = [], [], []
    sample_sets, sample_edges = [], []
    # segment groups
    for s in range(N_SEGMENTS):
        e = np.flatnonzero(eseg == s)
        groups_e.append(e)
        groups_a.append(edge_f[e, 0])
        groups_b.append(edge_f[e, 1])
        groups_v0.append(edge_v[e, 0])
        groups_v1.append(edge_v[e, 1])
        group_seg.append(s)
        f0, f1 = model.segment_face_slices[s]
        sample_sets.append((normals[f0:f1], points[f0:f1]))
        sample_edges.append(edge_f[e] - f0)

    pieces = []  # (kind, index, segment, class)
    comp_faces, base_loops = [], []
    tri_faces = []
    for s in range(N_SEGMENTS):
        f0, f1 = model.segment_face_slices[s]
        classes = np.unique(fcls[f0:f1])
        if len(classes) == 1:
            pieces.append((0, s, s, int(classes[0])))
            continue
        es = np.flatnonzero(eseg == s)
        comps = None if band_triangles else _plane_split(np.arange(f0, f1), faces, fcls, v, edge_v[es], edge_f[es])
        if comps is None:  # the class border is not one planar loop: the faces along it are pieces
            change = es[fcls[edge_f[es, 0]] != fcls[edge_f[es, 1]]]
            boundary = np.unique(edge_f[change].ravel())
            rest = np.setdiff1d(np.arange(f0, f1), boundary)
            comps = _components(rest, faces, fcls, edge_v[es], edge_f[es])
        else:
            boundary = np.zeros(0, np.int64)
        if len(comps) > 4:
            raise NotImplementedError(f"segment {SEGMENT_NAMES[s]}: too many class components ({len(comps)})")
        for comp in comps:
            c = len(comp_faces)
            loop = _boundary_loop(comp, faces)
            comp_faces.append(comp)
            base_loops.append(loop)
            inside = np.isin(edge_f, comp)
            e_int = np.flatnonzero(inside[:, 0] & inside[:, 1])
            e_bnd = np.flatnonzero(inside[:, 0] ^ inside[:, 1])
            fa_bnd = np.where(inside[e_bnd, 0], edge_f[e_bnd, 0], edge_f[e_bnd, 1])
            ge = np.concatenate([e_int, e_bnd])
            ga = np.concatenate([edge_f[e_int, 0], fa_bnd])
            gb = np.concatenate([edge_f[e_int, 1], np.full(len(e_bnd), -1 - c)])
            in_a = inside[e_bnd, 0]  # the edge runs v0 -> v1 in edge face 0, v1 -> v0 in face 1
            gv0 = np.concatenate([edge_v[e_int, 0], np.where(in_a, edge_v[e_bnd, 0], edge_v[e_bnd, 1])])
            gv1 = np.concatenate([edge_v[e_int, 1], np.where(in_a, edge_v[e_bnd, 1], edge_v[e_bnd, 0])])
            groups_e.append(ge)
            groups_a.append(ga)
            groups_b.append(gb)
            groups_v0.append(gv0)
            groups_v1.append(gv1)
            group_seg.append(s)
            # facing-test sampling: component faces + base face
            loc = {int(f): i for i, f in enumerate(comp)}
            base_n = _newell(v[loop])
            base_seg.append(s)
            base_d.append(float(base_n @ v[loop].mean(0)))
            base_nrm.append(base_n)
            n_set = np.concatenate([normals[comp], base_n[None]])
            p_set = np.concatenate([points[comp], v[loop].mean(0)[None]])
            sample_sets.append((n_set, p_set))
            sample_edges.append(np.stack([[loc[int(a)] for a in ga], [loc.get(int(b), len(comp)) for b in gb]], 1))
            pieces.append((1, N_SEGMENTS + c, s, int(fcls[comp[0]])))
        for f in boundary:
            pieces.append((2, len(tri_faces), s, int(fcls[f])))
            tri_faces.append(int(f))

    caps = _sampled_silhouette_max(v, sample_sets, sample_edges, rng)
    capacity = [int(min(len(e), c + max(2, int(np.ceil(0.15 * c))))) for c, e in zip(caps, groups_e)]
    # one capacity per kind (segments, components), so that the slots of a kind reshape
    cap_seg = max(capacity[:N_SEGMENTS])
    cap_comp = max(capacity[N_SEGMENTS:], default=0)
    capacity = tuple([cap_seg] * N_SEGMENTS + [cap_comp] * (len(capacity) - N_SEGMENTS))

    emax = max(len(e) for e in groups_e)

    def pad(rows, fill=-1):
        out = np.full((len(rows), emax), fill, dtype=np.int32)
        for i, r in enumerate(rows):
            out[i, : len(r)] = r
        return out

    # triangle piece edges (unique), and per triangle its three edge slots
    tri_faces_a = np.array(tri_faces, dtype=np.int32)
    # triangle pieces: their three edges, each triangle's own (as it runs them), contiguous
    tri_edge_list = []
    for f in tri_faces_a:
        a, b, c = faces[f]
        tri_edge_list += [(a, b), (b, c), (c, a)]
    lmax = max([len(x) for x in base_loops], default=1)
    base = np.full((max(len(base_loops), 1), lmax), -1, dtype=np.int32)
    for i, loop in enumerate(base_loops):
        base[i, : len(loop)] = loop

    return RenderStructure(
        n_faces=len(faces),
        n_segments=N_SEGMENTS,
        face_vertices=faces.astype(np.int32),
        edge_vertices=edge_v,
        edge_faces=edge_f,
        group_edges=pad(groups_e),
        group_face_a=pad(groups_a),
        group_face_b=pad(groups_b),
        group_capacity=capacity,
        group_segment=tuple(group_seg),
        base_vertices=base,
        base_length=tuple(len(x) for x in base_loops),
        component_faces=tuple(comp_faces),
        tri_faces=tri_faces_a.reshape(-1),
        tri_edges=np.array(tri_edge_list, dtype=np.int32).reshape(-1, 2),
        piece_kind=tuple(p[0] for p in pieces),
        piece_index=tuple(p[1] for p in pieces),
        piece_segment=tuple(p[2] for p in pieces),
        piece_class=tuple(p[3] for p in pieces),
        piece_groups=frozenset(p[1] for p in pieces if p[0] in (0, 1)),
        segment_pieces=tuple(tuple(k for k, p in enumerate(pieces) if p[2] == s) for s in range(N_SEGMENTS)),
        split_segments=tuple(s for s in range(N_SEGMENTS) if sum(p[2] == s for p in pieces) > 1),
        split_segment_pieces=tuple(
            tuple(k for k, p in enumerate(pieces) if p[2] == s)
            for s in range(N_SEGMENTS) if sum(p[2] == s for p in pieces) > 1
        ),
        segment_face_slices=tuple(model.segment_face_slices),
        segment_vertex_slices=tuple(model.segment_vertex_slices),
        rest_vertices=v.astype(np.float32),
        face_normal=normals.astype(np.float32),
        face_offset=np.einsum("fi,fi->f", normals, points).astype(np.float32),
        face_centroid=v[faces].mean(axis=1).astype(np.float32),
        group_v0=pad(groups_v0, 0),
        group_v1=pad(groups_v1, 0),
        base_segment=np.array(base_seg, dtype=np.int32).reshape(-1),
        base_normal=np.array(base_nrm, dtype=np.float32).reshape(-1, 3),
        base_offset=np.array(base_d, dtype=np.float32).reshape(-1),
    )
