"""The hard rasterizer against the NumPy/OpenCV reference (issue 3: 99% / 1% targets)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap import costs, render
from jaxmocap.mesh import BodyModel, MeshConfig
from jaxmocap.observation import observation_from_class_map
from jaxmocap.render import reference as R
from jaxmocap.render.structure import render_structure


sample_poses = R.random_gesture_poses


@pytest.fixture(scope="module")
def setup():
    model = jm.default_model()
    cam = jm.Camera.default()
    labels = jax.jit(lambda a, t: render.render_labels(a, t, model=model, camera=cam))
    edges = jax.jit(lambda a, t: render.render_edges(a, t, model=model, camera=cam))
    return model, cam, labels, edges


def test_numpy_posing_matches_jax(setup):
    model, _, _, _ = setup
    rng = np.random.default_rng(0)
    a, t = sample_poses(rng, 3)
    shape = 1.0 + 0.1 * rng.standard_normal((8, 3))
    for i in range(3):
        v_np = R.posed_vertices_np(model, a[i], t[i], shape)
        v_j = np.asarray(model.posed_vertices(jnp.asarray(a[i], jnp.float32), jnp.asarray(t[i], jnp.float32), jnp.asarray(shape, jnp.float32)))
        assert np.abs(v_np - v_j).max() < 0.05  # mm, float32 vs float64


def test_structure_splits_the_sleeve():
    for tps in (32, 64, 256):
        st = render_structure(BodyModel.build(config=MeshConfig(triangles_per_segment=tps)))
        # two upper arms split, every other segment whole
        assert st.split_segments == (2, 5)
        # the sleeve border lies on a ring of the capsule: each arm is its two sides, whole
        assert len(st.tri_faces) == 0 and st.n_pieces == 10
        for s, pieces in zip(st.split_segments, st.split_segment_pieces):
            kinds = [st.piece_kind[k] for k in pieces]
            assert kinds == [1, 1]  # the two sides
            classes = {st.piece_class[k] for k in pieces}
            assert classes == {jm.ARMS, jm.CLOTHES}
        assert all(len(st.segment_pieces[s]) == 1 for s in range(8) if s not in st.split_segments)
    # a border that zigzags across a band's quads (the threshold between the centroids of
    # a quad's two triangles): the faces along it are triangle pieces, the rest two caps
    st = render_structure(BodyModel.build(config=MeshConfig(sleeve_fraction=0.85)))
    assert st.split_segments == (2, 5) and len(st.tri_faces) > 0
    for pieces in st.split_segment_pieces:
        assert [st.piece_kind[k] for k in pieces].count(1) == 2
    # no sleeve -> no split
    st = render_structure(BodyModel.build(config=MeshConfig(sleeve_fraction=0.0)))
    assert st.split_segments == () and st.n_pieces == 8


def test_reference_sanity(setup):
    model, cam, _, _ = setup
    a, t = np.zeros(20), np.array([0.0, 180.0, 1400.0])
    lab = R.render_labels_reference(a, t, model=model, camera=cam)
    counts = np.bincount(lab.ravel(), minlength=4)
    assert counts[jm.HEAD] > 150 and counts[jm.ARMS] > 400 and counts[jm.CLOTHES] > 1000
    obs = observation_from_class_map(lab)
    F, D = R.costs_reference(a, t, obs, model=model, camera=cam)
    assert F == 0.0 and D < 1.0  # its own map: no non-overlap, edges on the class boundaries
    e = R.occluding_edges_reference(a, t, model=model, camera=cam)
    assert 300 < e.sum() < 700 and not (e & (lab == 0)).sum() > 0.2 * e.sum()
    # out of view: no pixels, D_C is the image diagonal
    far = np.array([5000.0, 0.0, 1400.0])
    assert R.render_labels_reference(a, far, model=model, camera=cam).max() == 0
    assert R.costs_reference(a, far, obs, model=model, camera=cam)[1] == pytest.approx(np.hypot(160, 120))


def test_hull_loop_is_close_to_the_exact_reference(setup):
    # the speed baseline (one convex hull per piece) approximates the per-triangle
    # reference: labels nearly identical, F within 2% on almost every pose, D_C close
    model, cam, _, _ = setup
    rng = np.random.default_rng(5)
    a, t = sample_poses(rng, 41)
    obs = R.observation_np(observation_from_class_map(R.render_labels_reference(a[0], t[0], model=model, camera=cam)))
    a, t = a[1:], t[1:]
    for i in range(3):
        lab, e = R.render_hulls(a[i], t[i], model=model, camera=cam)
        assert (lab == R.render_labels_reference(a[i], t[i], model=model, camera=cam)).mean() > 0.995
        e_ref = R.occluding_edges_reference(a[i], t[i], model=model, camera=cam)
        assert 0.5 * e_ref.sum() < e.sum() < 1.5 * e_ref.sum()
    Fh, Dh = R.costs_hull_batch(a, t, obs, model=model, camera=cam)
    Fr, Dr = R.costs_reference_batch(a, t, obs, model=model, camera=cam)
    assert np.mean(np.abs(Fh - Fr) <= 0.02 * Fr) >= 0.95
    assert np.median(np.abs(Dh - Dr) / Dr) < 0.02
    # its own label map scores F = 0; out of view: D_C is the image diagonal
    lab0, _ = R.render_hulls(a[0], t[0], model=model, camera=cam)
    own = R.observation_np(observation_from_class_map(lab0))
    assert R.costs_hull_batch(a[:1], t[:1], own, model=model, camera=cam)[0][0] == 0.0
    far = np.array([5000.0, 0.0, 1400.0])
    assert R.costs_hull_batch(a[:1], far, obs, model=model, camera=cam)[1][0] == pytest.approx(np.hypot(160, 120))


def test_hard_label_maps_agree_with_reference(setup):
    model, cam, labels, edges = setup
    rng = np.random.default_rng(1)
    a, t = sample_poses(rng, 12)
    agree, edge_agree = [], []
    for i in range(len(a)):
        ref_buf, ref_edge = R.render_reference(a[i], t[i], model=model, camera=cam)
        ref = R.render_labels_reference(a[i], t[i], model=model, camera=cam)
        lab = np.asarray(labels(a[i], t[i]))
        agree.append((lab == ref).mean())
        e = np.asarray(edges(a[i], t[i]))
        edge_agree.append(1.0 - (e != ref_edge).sum() / ref_edge.sum())
    assert min(agree) >= 0.99, agree
    assert np.median(agree) >= 0.999, agree
    # occluding edges: the same pixels but a few per pose
    assert np.median(edge_agree) >= 0.95, edge_agree


@pytest.mark.slow
def test_both_splits_of_the_sleeve_agree_with_reference(monkeypatch):
    """The plane split (each upper arm its two sides) and the faces along the border as
    pieces of their own both agree with the reference, on the default mesh (the latter
    forced) and on a mesh whose border zigzags (where it is the only one)."""
    import functools

    from jaxmocap.render import renderer, shade
    from jaxmocap.render.structure import _build

    cam = jm.Camera.default()
    rng = np.random.default_rng(4)
    a, t = sample_poses(rng, 12)
    hard_spans = shade.hard_spans

    def wrong_pixels(config, band, exact):
        model = BodyModel.build(config=config)
        st = _build(model, band_triangles=band)
        assert (len(st.tri_faces) > 0) == (band or config.sleeve_fraction == 0.85)
        assert st.convex_pieces == (not len(st.tri_faces))
        monkeypatch.setattr(shade, "hard_spans", functools.partial(hard_spans, exact=exact))
        f = jax.jit(lambda a, t: shade.label_map(
            renderer.hard_frame(a, t, None, model=model, camera=cam, structure=st).painted, st, cam.width))
        return [int((np.asarray(f(jnp.asarray(a[i], jnp.float32), jnp.asarray(t[i], jnp.float32)))
                     != R.render_labels_reference(a[i], t[i], model=model, camera=cam)).sum()) for i in range(len(a))]

    cases = {}
    for config, band, exact in ((MeshConfig(), False, False), (MeshConfig(), False, True), (MeshConfig(), True, False),
                                (MeshConfig(sleeve_fraction=0.85), False, False)):
        wrong = wrong_pixels(config, band, exact)
        assert max(wrong) <= 0.01 * cam.width * cam.height and np.median(wrong) <= 20, (config, band, exact, wrong)
        cases[band, exact] = wrong
    # by one span rule, the two splits of the default mesh differ only along the sleeve border
    plane, band = cases[False, True], cases[True, False]
    assert all(abs(p - b) <= 10 for p, b in zip(plane, band)), (plane, band)


def test_half_plane_spans_agree_with_the_exact_rule():
    """The default mesh's spans from half-planes against the exact OpenCV rule, on random
    gestures and on poses anywhere in Table 2-1 farther and nearer: no span end more than a
    pixel off, few rows off at all, and about no row covered by one rule only."""
    from jaxmocap.render import project, shade

    model, cam = jm.default_model(), jm.Camera.default()
    st = render_structure(model)
    assert st.convex_pieces  # the half-planes are the default mesh's rule
    rng = np.random.default_rng(5)
    a, t = sample_poses(rng, 150)
    wide_a = rng.uniform(jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD, (150, 20))
    wide_t = t + rng.normal(0.0, 300.0, t.shape)
    a, t = np.concatenate([a, wide_a]).astype(np.float32), np.concatenate([t, wide_t]).astype(np.float32)

    @jax.jit
    @jax.vmap
    def both(a, t):
        p = project.project(a, t, model=model, camera=cam, structure=st)
        slots, order = project.silhouette_slots(p, st), project.paint_order(p, st)
        s_exact = shade.hard_spans(slots, order.present, st, cam.height, exact=True)
        s_half = shade.hard_spans(slots, order.present, st, cam.height)
        return s_exact.lo, s_exact.hi, s_half.lo, s_half.hi

    lo_e, hi_e, lo_h, hi_h = (np.asarray(x) for x in both(a, t))
    W = cam.width
    lo_e, hi_e, lo_h, hi_h = np.maximum(lo_e, 0), np.minimum(hi_e, W - 1), np.maximum(lo_h, 0), np.minimum(hi_h, W - 1)
    on_e, on_h = lo_e <= hi_e, lo_h <= hi_h
    on = on_e & on_h
    assert on.sum() > 10_000
    assert (on_e != on_h).sum() <= 0.002 * on.sum(), ((on_e & ~on_h).sum(), (on_h & ~on_e).sum())
    d_lo, d_hi = (lo_h - lo_e)[on], (hi_h - hi_e)[on]
    assert np.abs(d_lo).max() <= 1 and np.abs(d_hi).max() <= 1
    assert np.mean((d_lo != 0) | (d_hi != 0)) <= 0.03  # 1.1-1.2% measured; 4% with the lines on every row


def test_compact_flags_takes_the_flagged_entries_in_order():
    """The bit-select compaction against np.flatnonzero: rows empty, full, over capacity,
    and a length that is not a multiple of 32."""
    from jaxmocap.render.project import compact_flags

    rng = np.random.default_rng(3)
    for E, C in ((144, 23), (77, 17), (32, 32), (5, 3)):
        p = rng.uniform(0, 0.5, (40, 1))
        flags = rng.uniform(size=(40, E)) < p
        flags[0], flags[1] = False, True  # nothing flagged; everything flagged (over capacity)
        idx, count = (np.asarray(x) for x in jax.jit(compact_flags, static_argnums=1)(jnp.asarray(flags), C))
        for row, i, c in zip(flags, idx, count):
            nz = np.flatnonzero(row)
            assert c == len(nz)
            k = min(len(nz), C)
            np.testing.assert_array_equal(i[:k], nz[:k])
            assert (i[k:] == E - 1).all()


def test_silhouette_slots_are_the_flagged_edges_of_the_projected_facing():
    """Each group's slots against a NumPy compaction of the candidate edges whose two faces
    face differently by ``Projected.front`` / ``base_front``: the same edges in the same
    order, the same ends, on the default mesh and on the one with band triangles."""
    from jaxmocap.render import project
    from jaxmocap.render.structure import _build

    model, cam = jm.default_model(), jm.Camera.default()
    rng = np.random.default_rng(11)
    a, t = sample_poses(rng, 60)
    wide = rng.uniform(jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD, (60, 20))
    a, t = np.concatenate([a, wide]).astype(np.float32), np.concatenate([t, t]).astype(np.float32)
    for st in (render_structure(model), _build(model, band_triangles=True)):
        def one(a, t, st=st):
            p = project.project(a, t, model=model, camera=cam, structure=st)
            return p, project.silhouette_slots(p, st)

        ps, ss = jax.jit(jax.vmap(one))(a, t)
        fa, fb = st.group_face_a, st.group_face_b
        for i in range(len(a)):
            front, base_front, uv = (np.asarray(x[i]) for x in (ps.front, ps.base_front, ps.uv))
            pos, over = 0, False
            for g, cap in enumerate(st.group_capacity):
                f_a = front[np.maximum(fa[g], 0)]
                f_b = np.where(fb[g] < 0, base_front[np.clip(-1 - fb[g], 0, len(base_front) - 1)],
                               front[np.maximum(fb[g], 0)])
                e = np.flatnonzero((f_a != f_b) & (st.group_edges[g] >= 0))
                over |= len(e) > cap
                e = e[:cap]
                start = np.where(f_a[e], st.group_v0[g][e], st.group_v1[g][e])
                end = np.where(f_a[e], st.group_v1[g][e], st.group_v0[g][e])
                valid = np.asarray(ss.valid[i, pos:pos + cap])
                assert valid.sum() == len(e) and valid[:len(e)].all()
                np.testing.assert_array_equal(np.asarray(ss.a[i, pos:pos + len(e)]), uv[start])
                np.testing.assert_array_equal(np.asarray(ss.b[i, pos:pos + len(e)]), uv[end])
                pos += cap
            assert bool(ss.overflow[i]) == over


def test_materialize_returns_its_input_bitwise():
    """The fusion fence changes no bit (signed zeros, NaN, inf, integers, booleans,
    scalars, empty leaves), inside jit and vmap, and forward derivatives pass through."""
    from jaxmocap.render.fusion import materialize

    tree = dict(f=jnp.array([-0.0, jnp.nan, jnp.inf, -jnp.inf, 1.5], jnp.float32), i=jnp.array([[3, -7]], jnp.int32),
                u=jnp.array([0xFFFFFFFF, 0], jnp.uint32), b=jnp.array([True, False]), s=jnp.float32(-0.0),
                e=jnp.zeros((0, 3), jnp.float32))
    stacked = jax.tree_util.tree_map(lambda v: jnp.stack([v, v]), tree)
    for fn, x in ((jax.jit(materialize), tree), (jax.jit(jax.vmap(materialize)), stacked)):
        out = fn(x)
        for k in x:
            assert out[k].dtype == x[k].dtype and out[k].shape == x[k].shape
            assert np.asarray(out[k]).tobytes() == np.asarray(x[k]).tobytes(), k
    y, dy = jax.jvp(lambda v: materialize(v * v), (jnp.float32(3.0),), (jnp.float32(1.0),))
    assert float(y) == 9.0 and float(dy) == 6.0


def test_hard_costs_agree_with_reference(setup):
    model, cam, _, _ = setup
    rng = np.random.default_rng(2)
    a, t = sample_poses(rng, 16)
    f_err, d_err = [], []
    evaluate = jax.jit(lambda A, T, p: costs.evaluate_prepared(A, T, p, model=model, camera=cam))
    for i in range(len(a)):
        ap = np.clip(a[i] + np.deg2rad(rng.normal(0, 8, 20)), jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD)
        obs = observation_from_class_map(R.render_labels_reference(ap, t[i] + rng.normal(0, 20, 3), model=model, camera=cam))
        Fr, Dr = R.costs_reference(a[i], t[i], obs, model=model, camera=cam)
        F, D = evaluate(jnp.asarray(a[i:i + 1], jnp.float32), jnp.asarray(t[i:i + 1], jnp.float32), costs.prepare_observation(obs))
        f_err.append(abs(float(F[0]) - Fr) / Fr)
        d_err.append(abs(float(D[0]) - Dr) / Dr)
    f_err, d_err = np.array(f_err), np.array(d_err)
    assert np.median(f_err) < 0.003 and np.mean(f_err < 0.01) >= 0.85, f_err
    assert np.median(d_err) < 0.006 and np.mean(d_err < 0.01) >= 0.75, d_err


def test_render_inputs_are_checked(setup):
    model, cam, _, _ = setup
    with pytest.raises(ValueError, match="angles must be"):
        render.render_labels(np.zeros(19), np.zeros(3), model=model, camera=cam)
    with pytest.raises(ValueError, match="translation must be"):
        render.render_labels(np.zeros(20), np.zeros(2), model=model, camera=cam)
    with pytest.raises(ValueError, match="sigma"):
        render.RenderConfig(sigma=-1.0)
    with pytest.raises(ValueError, match="traced"):
        jax.jit(lambda mm: render.render_labels(jnp.zeros(20), jnp.array([0, 0, 1400.0]), model=mm, camera=cam))(model)


def test_class_counts_are_the_label_maps_counts(setup):
    """The evaluator's per-class counts (whole segments and the pieces of split ones summed
    by a static one-hot) are exactly the counts of its own label map against the
    observation's, including the split sleeves' pieces."""
    from jaxmocap.render import renderer, shade

    model, cam, labels, _ = setup
    st = render_structure(model)
    assert st.split_segments  # the default mesh's sleeves split into pieces of two classes
    rng = np.random.default_rng(3)
    a, t = sample_poses(rng, 6)
    obs_labels = R.render_labels_reference(a[0], t[0], model=model, camera=cam)
    prepared = costs.prepare_observation(observation_from_class_map(obs_labels))

    @jax.jit
    def counts(a, t):
        frame = renderer.hard_frame(a, t, None, model=model, camera=cam, structure=st)
        return shade.class_counts(frame.painted, prepared.class_bits, st)

    for i in range(len(a)):
        lab = np.asarray(labels(a[i], t[i]))
        n_b, n_ab = (np.asarray(x) for x in counts(jnp.asarray(a[i], jnp.float32), jnp.asarray(t[i], jnp.float32)))
        want_b = [int((lab == c).sum()) for c in (1, 2, 3)]
        want_ab = [int(((lab == c) & (obs_labels == c)).sum()) for c in (1, 2, 3)]
        assert n_b.tolist() == want_b and n_ab.tolist() == want_ab, (i, n_b, want_b, n_ab, want_ab)
