"""jaxmocap.calibrate: first-frame calibration (thesis 3.3), its helpers and input checks."""

import dataclasses
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.calibrate import (
    CalibrationConfig,
    CalibrationError,
    _normalise_shape,
    calibrate,
    joints_outside_frame,
    parts_at_frame_border,
    silhouette_model,
    silhouette_observation,
    size_scale,
)
from jaxmocap.synth import make_sequence

QUICK = CalibrationConfig(pose_iters=40, shape_iters=40, restart_factors=(1.0,), depth_steps=23)


def _obs(labels):
    return jm.observation_from_class_map(np.asarray(labels, np.int32))


def test_empty_frame_is_a_clear_error():
    cam = jm.Camera.default()
    with pytest.raises(CalibrationError, match="nobody found"):
        calibrate(_obs(np.zeros((cam.height, cam.width))), camera=cam, model=jm.default_model())


def test_frame_without_a_head_is_a_clear_error():
    cam = jm.Camera.default()
    labels = np.zeros((cam.height, cam.width))
    labels[40:100, 50:110] = jm.CLOTHES
    with pytest.raises(CalibrationError, match="no head found"):
        calibrate(_obs(labels), camera=cam, model=jm.default_model())


def test_shape_search_is_symmetric_and_keeps_the_size_prior():
    lw = jnp.asarray([1.1, 0.9, 0.8, 1.2, 1.25, 1.0, 0.95, 1.05, 1.3, 0.8])
    bones = [0, 2, 3, 5, 6]  # chest, upper arms, forearms
    for prior, segments in (("bones", bones), ("all", list(range(8)))):
        s = np.asarray(_normalise_shape(lw, prior))
        assert s.shape == (8, 3)
        np.testing.assert_allclose(s[2:5], s[5:8])  # left arm == right arm
        # overall size from the prior: the geometric mean over the prior's segments
        assert np.exp(np.mean(np.log(s[segments, 0]))) == pytest.approx(1.0, rel=1e-5)
        assert float(size_scale(s, prior)) == pytest.approx(1.0, rel=1e-5)
        np.testing.assert_allclose(s[:, 1], s[:, 2])  # depth follows width
        # length ratios between segments are kept
        assert s[2, 0] / s[0, 0] == pytest.approx(1.25 / 1.1, rel=1e-5)
        assert s[4, 0] / s[0, 0] == pytest.approx(1.3 / 1.1, rel=1e-5)
    # with "bones" the head's and hands' lengths do not rescale the skeleton
    big_hands = lw.at[8].set(1.3 * 1.2)
    np.testing.assert_allclose(np.asarray(_normalise_shape(big_hands, "bones"))[[0, 2, 3]],
                               np.asarray(_normalise_shape(lw, "bones"))[[0, 2, 3]], rtol=1e-6)
    assert not np.allclose(np.asarray(_normalise_shape(big_hands))[0], np.asarray(_normalise_shape(lw))[0], rtol=1e-3)


def test_parts_at_frame_border_names_the_cut_parts():
    labels = np.zeros((30, 40), np.int32)
    labels[5:25, 15:25] = jm.CLOTHES
    labels[25:, 16:24] = jm.CLOTHES  # the trunk cut by the bottom: not listed
    labels[2:6, 18:22] = jm.HEAD
    assert parts_at_frame_border(labels) == {}
    labels[0:4, 5:8] = jm.ARMS  # a raised hand cut by the top
    labels[10:14, 36:40] = jm.ARMS  # an arm reaching the right edge
    labels[0:2, 19:21] = jm.HEAD
    assert parts_at_frame_border(labels) == {"head": ["top"], "arms": ["top", "right"]}


def test_silhouette_model_merges_arms_into_clothes():
    model = jm.default_model()
    sil = silhouette_model(model)
    assert silhouette_model(model) is sil  # cached: the shape search compiles once
    fc, sc = np.asarray(model.face_class), np.asarray(sil.face_class)
    assert (fc == jm.ARMS).any() and not (sc == jm.ARMS).any()
    np.testing.assert_array_equal(sc[fc == jm.HEAD], jm.HEAD)
    np.testing.assert_array_equal(sc[fc != jm.HEAD], jm.CLOTHES)
    labels = np.array([[0, 1, 2, 3]] * 2)
    merged = np.asarray(silhouette_observation(_obs(labels)).labels)
    np.testing.assert_array_equal(merged, [[0, 1, 3, 3]] * 2)


def test_model_with_a_neck_down_to_the_chest():
    # MeshConfig(neck=True): the head segment reaches down to the top of the chest
    p = jm.Proportions()
    with_neck = jm.BodyModel.build(config=jm.MeshConfig(neck=True)).segment_trimesh(1)
    without = jm.default_model().segment_trimesh(1)
    assert with_neck.is_convex and with_neck.is_watertight
    assert without.bounds[0, 1] > -40.0  # the bare head ends near skullbase
    assert with_neck.bounds[0, 1] == pytest.approx(-(p.skullbase_height - p.chest_length), abs=1e-3)  # the chest's top
    assert with_neck.bounds[0, 1] > -(p.skullbase_height - p.shoulder_height)  # above the shoulder line


def _radius_at(mesh, y_mm, band_mm=4.0):
    v = np.asarray(mesh.vertices)
    sel = np.abs(v[:, 1] - y_mm) < band_mm
    return float(np.abs(v[sel, 0]).max())


def test_tapered_limbs_keep_their_mean_radius():
    # MeshConfig(upper_arm_taper, forearm_taper): the distal radius over the proximal one
    p = jm.Proportions()
    tapered = jm.BodyModel.build(config=jm.MeshConfig(upper_arm_taper=0.8, forearm_taper=0.6))
    default = jm.default_model()
    for seg, taper, r, y_hi, y_lo in ((2, 0.8, p.upper_arm_radius, 0.6 * p.upper_arm_radius - p.upper_arm_radius,
                                       -p.upper_arm_length + 1.3 * p.upper_arm_radius),
                                      (3, 0.6, 1.05 * p.forearm_radius, -0.5 * p.forearm_radius,
                                       -p.forearm_length + p.forearm_radius)):
        m, m0 = tapered.segment_trimesh(seg), default.segment_trimesh(seg)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0
        np.testing.assert_allclose(m.bounds[:, 1], m0.bounds[:, 1], atol=1e-3)  # the same length
        top, bottom = _radius_at(m, y_hi), _radius_at(m, y_lo)  # at the ends of the frustum
        assert bottom / top == pytest.approx(taper, rel=0.02)
        assert (top + bottom) / 2 == pytest.approx(r, rel=0.02)  # the mean radius is the Proportions'
        assert _radius_at(m0, y_hi) == pytest.approx(_radius_at(m0, y_lo), rel=1e-3)  # the default: cylinders
    for bad in (0.0, 1.2, float("nan")):
        with pytest.raises(ValueError, match="forearm_taper"):
            jm.MeshConfig(forearm_taper=bad)


def test_paddle_hand_fills_more_of_its_rectangle_at_the_same_extent():
    # MeshConfig(hand="paddle"): a capsule hand of the ellipsoid's length, width and
    # thickness, whose outline (palm towards the camera: body y by z) is a rounded rectangle
    p = jm.Proportions()
    paddle = jm.BodyModel.build(config=jm.MeshConfig(hand="paddle")).segment_trimesh(4)
    ellipsoid = jm.default_model().segment_trimesh(4)
    assert paddle.is_watertight and paddle.is_winding_consistent and paddle.is_convex
    for m, tol_mm in ((paddle, 0.5), (ellipsoid, 5.0)):  # the coarse uv-sphere stops short of its poles
        np.testing.assert_allclose(m.bounds[:, 1], [-p.hand_length, 0.0], atol=tol_mm)
        np.testing.assert_allclose(m.bounds[1, [0, 2]], [p.hand_half_thickness, p.hand_half_width], rtol=0.06)

    def outline_area(m):  # area of the hand's projection along body x
        import cv2
        yz = np.asarray(m.vertices)[:, [1, 2]].astype(np.float32)
        return cv2.contourArea(cv2.convexHull(yz))

    rect = p.hand_length * 2 * p.hand_half_width
    # an ellipse covers at most pi/4 of its rectangle (the polygon less); a stadium with
    # semicircular ends 1 - (1 - pi/4) 2w/L, 0.90 for the default hand (its polygon less)
    stadium = 1 - (1 - np.pi / 4) * 2 * p.hand_half_width / p.hand_length
    assert outline_area(ellipsoid) / rect < np.pi / 4
    assert 0.8 < outline_area(paddle) / rect < stadium
    assert outline_area(paddle) > 1.1 * outline_area(ellipsoid)
    for bad in ("mitten", None):
        with pytest.raises(ValueError, match="MeshConfig.hand"):
            jm.MeshConfig(hand=bad)
    with pytest.raises(ValueError, match="hand_cap_fraction"):
        jm.MeshConfig(hand_cap_fraction=0.0)


def test_size_matched_subjects_keep_their_proportions():
    # experiments/calibration.py --prior-size: a subject scaled as a whole to the size
    # prior's overall size; its proportions (the ratios between its segments) are kept
    from jaxmocap.synth import AvatarSubject

    E = _experiment()
    for seed in range(4):
        subject = AvatarSubject.random(seed)
        matched = E.size_matched(subject)
        assert matched.scales() == subject.scales()
        assert E.size_prior_depth_error_pct(matched) == pytest.approx(0.0, abs=1e-9)
        s0, s1 = E.subject_shape(subject), E.subject_shape(matched)
        k = s1[0, 0] / s0[0, 0]
        np.testing.assert_allclose(s1, k * s0, rtol=1e-9)  # every dimension by the same factor
        assert abs(E.size_prior_depth_error_pct(subject)) > 0.05  # the drawn subjects are not of the prior's size


def test_posed_first_frames_keep_the_raised_hands_in_view():
    # experiments/calibration.py: the cactus first frame at 1 m, where the sequence's own
    # framing (head near the top) cut the fingertips off, is moved down and centred
    from jaxmocap.synth import AvatarSubject

    E = _experiment()
    subject = E.size_matched(AvatarSubject.random(3))
    seq = make_sequence("raising_arms", seed=103, n_frames=1, width=160, height=120, subject=subject,
                        distance_mm=1000.0)
    frame, cmap, a, t, j = E.posed_first_frame(seq, subject, np.random.default_rng(3), E.FIRST_POSES["cactus"][0])
    assert frame.shape == (120, 160, 3) and cmap.shape == (120, 160)
    assert "top" not in sum(parts_at_frame_border(cmap).values(), [])
    rows = np.nonzero((cmap > 0).any(axis=1))[0]
    assert rows.min() >= round(E.FIRST_FRAME_MARGIN * 120) - 1
    assert t[2] == seq.translation[0, 2] and t[1] > seq.translation[0, 1]  # moved down, not nearer
    ix = {n: i for i, n in enumerate(jm.JOINT_NAMES)}
    u = seq.camera.cx + seq.camera.fx * j[[ix["l_elbow"], ix["r_elbow"]], 0] / j[[ix["l_elbow"], ix["r_elbow"]], 2]
    assert u.mean() == pytest.approx(seq.camera.cx, abs=0.5)  # the elbows centred
    np.testing.assert_allclose(j, np.asarray(jm.joints_cam_mm(jnp.asarray(a, jnp.float32), jnp.asarray(t, jnp.float32),
                                                              None, subject.proportions_mm())), atol=0.05)


def test_joints_outside_frame_names_the_cut_joints():
    cam = jm.Camera.default()
    near = make_sequence("raising_arms", seed=3, n_frames=1, distance_mm=1000.0)
    far = make_sequence("raising_arms", seed=3, n_frames=1, distance_mm=2000.0)
    shape = np.ones((8, 3))
    out_near = joints_outside_frame(near.angles[0], near.translation[0], shape, cam)
    assert {"l_wrist", "r_wrist"} <= set(out_near)  # arms hanging at 1 m with a 55 degree lens
    assert joints_outside_frame(far.angles[0], far.translation[0], shape, cam) == []


def test_quick_calibration_finds_the_depth_and_reports():
    # a smoke test of the whole calibration with few iterations on a small frame; its
    # accuracy is measured by the slow tests below and experiments/calibration.py
    seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1700.0)
    obs = jm.observation_from_class_map(seq.class_maps[0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)  # few iterations: a high residual
        shape, (a, t), report = calibrate(obs, camera=seq.camera, model=jm.default_model(), config=QUICK)
    assert shape.shape == (8, 3) and a.shape == (20,) and t.shape == (3,)
    assert jm.within_limits(a[None]).all()
    np.testing.assert_allclose(shape[2:5], shape[5:8])
    depth = float(seq.translation[0, 2])
    assert abs(report["depth_mm"] - depth) < 0.10 * depth  # searched over 0.8-3 m
    assert report["residual_final"] <= report["residual_after_translation"] + 1e-6
    assert report["joints_outside_frame"] == []
    border = parts_at_frame_border(seq.class_maps[0])
    assert report["parts_at_frame_border"] == border
    assert any("reaches the frame's edge" in str(w.message) for w in caught) == bool(border)


def test_config_rejects_bad_settings():
    for bad in (dict(shape_classes="edges"), dict(depth_min_mm=3000.0), dict(shape_min=1.1), dict(shape_rounds=0),
                dict(arm_proposals=-1), dict(restart_factors=()), dict(planar_arms_weight=-1.0),
                dict(planar_arms_weight=float("nan")), dict(trunk_below_vl5_mm=0.0),
                dict(trunk_below_vl5_mm=float("nan")), dict(upright_trunk_deg=0.0), dict(upright_trunk_deg=True),
                dict(upright_trunk_deg=float("nan")), dict(upright_trunk_deg="10"), dict(size_prior="stature")):
        with pytest.raises(ValueError, match="CalibrationConfig"):
            dataclasses.replace(CalibrationConfig(), **bad)


def test_upright_trunk_bounds_only_the_trunk_angles():
    from jaxmocap.body import ANGLE_INDEX
    from jaxmocap.calibrate import TRUNK_ANGLES, calibration_pose_box
    from jaxmocap.register import RegistrationConfig, search_box

    reg = RegistrationConfig(translation_box_mm=150.0)
    t = jnp.asarray([10.0, -20.0, 1500.0])
    lo0, hi0 = (np.asarray(v) for v in search_box(t, reg))
    lo, hi = (np.asarray(v) for v in calibration_pose_box(t, reg, 10.0))
    trunk = [ANGLE_INDEX[n] for n in TRUNK_ANGLES]
    assert set(TRUNK_ANGLES) == {"vl5_torsion", "vl5_roll", "vl5_tilt"}
    np.testing.assert_allclose(lo[trunk], np.maximum(lo0[trunk], -np.radians(10.0)), rtol=1e-6)
    np.testing.assert_allclose(hi[trunk], np.minimum(hi0[trunk], np.radians(10.0)), rtol=1e-6)
    assert np.all(hi[trunk] - lo[trunk] < hi0[trunk] - lo0[trunk])  # each narrower than Table 2-1
    rest = np.setdiff1d(np.arange(len(lo)), trunk)
    np.testing.assert_array_equal(lo[rest], lo0[rest])
    np.testing.assert_array_equal(hi[rest], hi0[rest])
    none = calibration_pose_box(t, reg, None)
    np.testing.assert_array_equal(np.asarray(none[0]), lo0)
    np.testing.assert_array_equal(np.asarray(none[1]), hi0)
    assert CalibrationConfig(upright_trunk_deg=10).upright_trunk_deg == 10.0 and CalibrationConfig().upright_trunk_deg is None


def test_configs_share_the_programs_of_the_fields_they_agree_on():
    # one jitted program per distinct program: a second jit of the same program in one
    # process is read back from the persistent compilation cache, which aborted the
    # process (jaxlib 0.10.2, CPU).  Building the jitted functions compiles nothing.
    from jaxmocap.calibrate import _calibration_steps
    from jaxmocap.render import RenderConfig

    model, cam, rc = jm.default_model(), jm.Camera.default(), RenderConfig()
    base = QUICK
    grad = dataclasses.replace(base, gradient={"max_steps": 4}, planar_arms_weight=1.0, depth_steps=31)
    grad2 = dataclasses.replace(grad, depth_steps=41, start_pose="cactus", warn_residual=0.5)
    a0, s0, r0 = _calibration_steps(model, cam, base, rc)
    a1, s1, r1 = _calibration_steps(model, cam, grad, rc)
    a2, s2, r2 = _calibration_steps(model, cam, grad2, rc)
    assert r0 is None and r1 is not None
    assert a0 is a1 is a2 and s0 is s1 is s2 and r1 is r2
    other = _calibration_steps(model, cam, dataclasses.replace(grad, upright_trunk_deg=10.0), rc)
    assert other[0] is not a0 and other[2] is not r1  # the trunk's bound is in both programs


def test_population_search_settings_and_their_programs():
    from jaxmocap.calibrate import _calibration_steps
    from jaxmocap.optim.population import CrossEntropyConfig
    from jaxmocap.render import RenderConfig

    c = CalibrationConfig(shape_search="population", population={"population": 64, "elite": 8})  # as from JSON
    assert c.population == CrossEntropyConfig(population=64, elite=8) and CalibrationConfig().shape_search == "simplex"
    for bad in (dict(shape_search="cma"), dict(population=5)):
        with pytest.raises(ValueError, match="CalibrationConfig"):
            CalibrationConfig(**bad)
    # the population search replaces the shape step only: the pose alignment and the
    # gradient refinement are the simplex configuration's programs
    model, cam, rc = jm.default_model(), jm.Camera.default(), RenderConfig()
    simplex = dataclasses.replace(QUICK, gradient={"max_steps": 4})
    a0, s0, r0 = _calibration_steps(model, cam, simplex, rc)
    a1, s1, r1 = _calibration_steps(model, cam, dataclasses.replace(simplex, shape_search="population"), rc)
    assert s1 is not s0 and r1 is r0 and a1 is a0
    # it reads the planar prior (the simplex's shape step does not) and none of the simplex's settings
    pop = dataclasses.replace(simplex, shape_search="population")
    assert _calibration_steps(model, cam, dataclasses.replace(pop, shape_iters=7, joint_pose=True), rc)[1] is s1
    assert _calibration_steps(model, cam, dataclasses.replace(pop, planar_arms_weight=1.0), rc)[1] is not s1
    assert _calibration_steps(model, cam, dataclasses.replace(simplex, planar_arms_weight=1.0), rc)[1] is s0


def test_a_scene_scaled_about_the_camera_projects_the_same():
    # the population search's size prior: shape / s at translation / s renders exactly as
    # shape at translation (every point of the body scales with the shape's entries)
    from jaxmocap.calibrate import START_POSES, arm_pose_angles, trunk_model
    from jaxmocap.render import render_labels

    cam, rng = jm.Camera.default(), np.random.default_rng(3)
    a = jnp.asarray(arm_pose_angles(START_POSES["cactus"]), jnp.float32)
    t = np.array([20.0, 250.0, 1500.0])
    for model in (jm.default_model(), trunk_model(jm.default_model(), 550.0)):
        shape = rng.uniform(0.8, 1.2, (8, 3))
        ref = np.asarray(render_labels(a, jnp.asarray(t, jnp.float32), model=model, camera=cam,
                                       shape=jnp.asarray(shape, jnp.float32)))
        for s in (0.87, 1.13):
            out = np.asarray(render_labels(a, jnp.asarray(t / s, jnp.float32), model=model, camera=cam,
                                           shape=jnp.asarray(shape / s, jnp.float32)))
            assert (ref > 0).sum() > 2000 and (out != ref).sum() == 0


def test_config_takes_the_gradient_refinement_as_config_or_dict():
    from jaxmocap.register import GradientConfig

    assert CalibrationConfig().gradient is None
    c = CalibrationConfig(gradient={"max_steps": 5})  # as from JSON
    assert c.gradient == GradientConfig(max_steps=5) and hash(c) == hash(CalibrationConfig(gradient=GradientConfig(max_steps=5)))
    with pytest.raises(ValueError, match="CalibrationConfig.gradient"):
        CalibrationConfig(gradient=5)


def test_start_pose_presets_and_their_errors():
    from jaxmocap.body import ANGLE_INDEX
    from jaxmocap.calibrate import START_POSES, _start_angles

    # the default: arms slightly abducted (mirrored), elbows a little flexed, the rest 0
    a = np.degrees(_start_angles(CalibrationConfig()))
    assert a[ANGLE_INDEX["l_shoulder_abduct"]] == pytest.approx(15.0)
    assert a[ANGLE_INDEX["r_shoulder_abduct"]] == pytest.approx(-15.0)
    assert a[ANGLE_INDEX["l_elbow_flexion"]] == a[ANGLE_INDEX["r_elbow_flexion"]] == pytest.approx(-10.0)
    assert np.count_nonzero(a) == 4
    # "cactus": upper arms horizontal to the sides, forearms straight up, all in the
    # image plane (camera frame: x right, y down, z forward)
    a = _start_angles(CalibrationConfig(start_pose="cactus"))
    j = np.asarray(jm.joints_cam_mm(jnp.asarray(a, jnp.float32), jnp.asarray([0.0, 0.0, 2000.0])))
    ix = {n: i for i, n in enumerate(jm.JOINT_NAMES)}
    for side, outward in (("l", 1.0), ("r", -1.0)):
        upper = j[ix[f"{side}_elbow"]] - j[ix[f"{side}_shoulder"]]
        fore = j[ix[f"{side}_wrist"]] - j[ix[f"{side}_elbow"]]
        np.testing.assert_allclose(upper / np.linalg.norm(upper), [outward, 0.0, 0.0], atol=1e-3)
        np.testing.assert_allclose(fore / np.linalg.norm(fore), [0.0, -1.0, 0.0], atol=1e-3)
    # the left arm's angles as a dict (from JSON): mirrored, hashable for the compile cache
    c = CalibrationConfig(start_pose={"elbow_flexion": -45, "shoulder_abduct": 30})
    assert c.start_pose == (("elbow_flexion", -45.0), ("shoulder_abduct", 30.0)) and hash(c) is not None
    a = np.degrees(_start_angles(c))
    assert a[ANGLE_INDEX["r_shoulder_abduct"]] == pytest.approx(-30.0) and a[ANGLE_INDEX["r_elbow_flexion"]] == -45.0
    assert CalibrationConfig(start_pose=[["elbow_flexion", -45], ["shoulder_abduct", 30]]) == c  # JSON pairs
    assert set(START_POSES) == {"cactus"}
    for bad, match in (("tpose", "start_pose must be"), ({"elbow": -10}, "unknown arm angle 'elbow'"),
                       ({"elbow_flexion": 30}, "outside its Table 2-1 range"), (3, "start_pose must be")):
        with pytest.raises(ValueError, match=match):
            CalibrationConfig(start_pose=bad)


@pytest.mark.slow
@pytest.mark.parametrize("options", [dict(shape_classes="silhouette"), dict(joint_pose=True),
                                     dict(arm_proposals=16), dict(shape_rounds=2),
                                     dict(gradient={"max_steps": 4}),
                                     dict(gradient={"max_steps": 4}, planar_arms_weight=1.0, start_pose="cactus"),
                                     dict(trunk_below_vl5_mm=550.0), dict(upright_trunk_deg=3.0),
                                     dict(size_prior="bones"),
                                     dict(shape_search="population", population={"population": 32, "elite": 4,
                                                                                 "generations": 5}),
                                     dict(shape_search="population", population={"population": 32, "elite": 4,
                                                                                 "generations": 5},
                                          planar_arms_weight=1.0, start_pose="cactus", size_prior="bones",
                                          upright_trunk_deg=3.0, gradient={"max_steps": 4})])
def test_calibration_options_run_and_keep_the_contract(options):
    seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1700.0)
    obs = jm.observation_from_class_map(seq.class_maps[0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        shape, (a, t), report = calibrate(obs, camera=seq.camera, model=jm.default_model(),
                                          config=dataclasses.replace(QUICK, **options))
    assert jm.within_limits(a[None]).all() and np.isfinite(t).all()
    trunk = report["trunk_angles_deg"]
    assert set(trunk) == {"vl5_torsion", "vl5_roll", "vl5_tilt"}
    np.testing.assert_allclose([trunk[n] for n in ("vl5_torsion", "vl5_roll", "vl5_tilt")],
                               np.degrees(a[:3]), atol=1e-4)
    leaning = any("upright bound" in str(w.message) for w in caught)
    if "upright_trunk_deg" in options:
        u = options["upright_trunk_deg"]
        assert max(abs(v) for v in trunk.values()) <= u + 1e-3
        assert leaning == (max(abs(v) for v in trunk.values()) >= u - 0.5)
    else:
        assert not leaning
    np.testing.assert_allclose(shape[2:5], shape[5:8])
    assert float(size_scale(shape, options.get("size_prior", "all"))) == pytest.approx(1.0, rel=1e-4)
    border = parts_at_frame_border(seq.class_maps[0])
    assert report["parts_at_frame_border"] == border
    assert any("reaches the frame's edge" in str(w.message) for w in caught) == bool(border)
    assert report["residual_final"] <= report["residual_after_translation"] + 1e-6
    assert report["gradient_refined"] in ((False,) if "gradient" not in options else (False, True))


def test_trunk_model_only_lengthens_the_trunk():
    from jaxmocap.calibrate import trunk_model

    model = jm.default_model()
    assert trunk_model(model, None) is model and trunk_model(model, 320.0) is model  # its own length
    long = trunk_model(model, 550.0)
    assert trunk_model(model, 550.0) is long  # cached: the calibration compiles once per length
    assert long.segment_trimesh(0).bounds[0, 1] == pytest.approx(-550.0, abs=1e-3)
    assert model.segment_trimesh(0).bounds[0, 1] == pytest.approx(-320.0, abs=1e-3)
    np.testing.assert_allclose(long.segment_trimesh(0).bounds[1], model.segment_trimesh(0).bounds[1], atol=1e-3)
    for s in range(1, 8):  # every other segment, and so the joints, unchanged
        np.testing.assert_array_equal(long.segment_trimesh(s).vertices, model.segment_trimesh(s).vertices)
    assert long.proportions.joint_offsets_mm().tolist() == model.proportions.joint_offsets_mm().tolist()


def test_known_shape_skips_the_shape_search():
    seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1500.0)
    obs = jm.observation_from_class_map(seq.class_maps[0])
    known = np.full((8, 3), 0.97)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        shape, _, report = calibrate(obs, camera=seq.camera, model=jm.default_model(), shape=known, config=QUICK)
    np.testing.assert_allclose(shape, known)
    assert report["residual_final"] == report["residual_after_pose"]


# ---------------------------------------------------------------------------
# Accuracy on synthetic subjects (slow: about 2 minutes, mostly compilation)
# ---------------------------------------------------------------------------

CASES = [(s, d) for s in range(3) for d in (1000.0, 1500.0, 2000.0)]


def _experiment():
    """experiments/calibration.py as a module (its run_one measures one calibration)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import calibration

    return calibration


def _run_cases(observations, config=None, first_pose="gesture", prior_size=False):
    run_one = _experiment().run_one
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return [run_one(s, d, observations, (160, 120), first_pose, config=config, prior_size=prior_size)
                for s, d in CASES]


@pytest.fixture(scope="module")
def calibrated():
    return _run_cases("ideal")


@pytest.mark.slow
def test_calibration_accuracy_does_not_regress(calibrated):
    # what the calibration reaches today (README, Calibration), with some margin: a guard
    # against regressions, not the issue's targets (next test)
    depth_ok = [abs(r["depth_err_pct"]) <= 5.0 for r in calibrated]
    assert sum(depth_ok) >= 6, [round(r["depth_err_pct"], 1) for r in calibrated]
    lengths = np.array([list(r["length_err_pct"].values()) for r in calibrated])
    assert np.abs(lengths).mean() <= 9.0, lengths.round(1)
    arms = np.array([r["arm_err_rel_shoulders_mm"] for r in calibrated])
    assert np.median(arms) <= 70.0, arms.round(0)
    # the search fits the frame at least as well as the true pose does with the default shape
    for r in calibrated:
        assert r["residual"] <= r["F_true_pose_default_shape"], r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the simplex steps from hanging arms on the avatar's frames (another "
                                       "renderer; the subjects at their drawn sizes): segment lengths 6-9% off on "
                                       "average, elbows and wrists 30-130 mm off relative to the shoulders (README, "
                                       "Calibration)")
def test_calibration_meets_the_issue_tolerances(calibrated):
    for r in calibrated:
        assert max(abs(v) for v in r["length_err_pct"].values()) <= 5.0, r["length_err_pct"]
        assert r["arm_err_rel_shoulders_mm"] <= 30.0, r["arm_err_rel_shoulders_mm"]
        assert abs(r["depth_err_pct"]) <= 5.0


# ---------------------------------------------------------------------------
# The model's own label maps at the subject's proportions (no model mismatch), with the
# gradient refinement: what is left is the search and the size prior (slow: ~5 minutes)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calibrated_model_rendered():
    return _run_cases("model", CalibrationConfig(gradient=_experiment().GRADIENT_SETTINGS))


@pytest.mark.slow
def test_model_rendered_subjects_calibrate_to_their_proportions(calibrated_model_rendered):
    rows = calibrated_model_rendered
    for r in rows:  # the observation is the model's own rendering: the truth fits exactly
        assert r["F_true_pose_subject_shape"] < 1e-6, r
    # measured (README, Calibration): proportions 1.8 % mean, 4.8 % at most, over these 9;
    # without the gradient refinement 4.6 % and 16 %
    prop = np.abs([list(r["proportion_err_pct"].values()) for r in rows])
    assert prop.mean() <= 2.5 and prop.max() <= 6.0, prop.round(1)
    assert sum(r["gradient_refined"] for r in rows) >= 7
    # the absolute size is the prior's: the depth error is about the one the prior implies
    # (measured: 2.2 % apart on average, 5.1 % at most)
    gap = np.array([r["depth_err_pct"] - r["size_prior_depth_err_pct"] for r in rows])
    assert np.abs(gap).mean() <= 3.0, gap.round(1)
    # elbows and wrists relative to the shoulders, the size prior's scale removed:
    # measured median 21.8 mm (8-39 mm)
    arms = np.array([r["arm_err_scale_free_mm"] for r in rows])
    assert np.median(arms) <= 30.0, arms.round(0)


# ---------------------------------------------------------------------------
# A calibration pose: the subject stands with upper arms sideways and forearms up
# ("cactus"), so the elbow's place along the arm shows in the silhouette (slow: ~3 min)
# ---------------------------------------------------------------------------


@pytest.mark.slow
def test_cactus_first_pose_places_the_elbows_and_wrists(calibrated):
    rows = _run_cases("ideal", first_pose="cactus")
    arms = np.array([r["arm_err_rel_shoulders_mm"] for r in rows])
    hanging = np.array([r["arm_err_rel_shoulders_mm"] for r in calibrated])
    # measured over these 9 with the fingertips in view (2026-12-17): median 26.9 mm, mean
    # 25.9, 5 within 30 mm (13-33 mm); before, with the raised hands cut off at 1 m: median
    # 28.6, mean 27.3, 7 within 30 mm, 7 depths within 5 %; from the gestures' first
    # frames (arms hanging) mean 52.1, median 45.7.  Over the README's 6 subjects x 5
    # distances (earlier framing): 38.8 against 54.7 mm
    assert np.median(arms) <= 32.0 and arms.mean() <= 0.7 * hanging.mean(), (arms.round(0), hanging.round(0))
    assert sum(arms <= 30.0) >= 5, arms.round(0)
    depth_ok = [abs(r["depth_err_pct"]) <= 5.0 for r in rows]
    assert sum(depth_ok) >= 6, [round(r["depth_err_pct"], 1) for r in rows]
    for r in rows:
        assert r["joints_outside_frame"] == [] and r["residual"] <= r["F_true_pose_default_shape"], r


@pytest.mark.slow
def test_model_rendered_cactus_with_the_planar_prior_calibrates_as_measured():
    # the model's own label maps in the cactus pose, the gradient refinement with the
    # fronto-parallel prior on the arms (slow: ~7 minutes, mostly compilation)
    config = CalibrationConfig(gradient=_experiment().GRADIENT_SETTINGS, planar_arms_weight=1.0)
    rows = _run_cases("model", config, first_pose="cactus")
    # measured over these 9 with the fingertips in view (2026-12-17): lengths 4.5 % mean,
    # proportions 3.0 %, elbows and wrists 25.0 mm mean, 7 of 9 within 30 mm; before, with
    # the raised hands cut off at 1 m: 3.1 %, 1.7 %, 19.6 mm, 9 of 9 (the search is that
    # sensitive to the frame: README, Calibration)
    lengths = np.abs([list(r["length_err_pct"].values()) for r in rows])
    prop = np.abs([list(r["proportion_err_pct"].values()) for r in rows])
    arms = np.array([r["arm_err_rel_shoulders_mm"] for r in rows])
    assert lengths.mean() <= 5.0 and prop.mean() <= 3.5, (lengths.round(1), prop.round(1))
    # subjects 0 and 2, whose sizes alone imply -0.1 and -3.4 %: measured 5 of their 6
    # depths within 5 % (subject 2 at 1.5 m: 5.3 %), the largest 5.3 %
    near_prior = [r for r in rows if abs(r["size_prior_depth_err_pct"]) <= 5.0]
    depth = np.abs([r["depth_err_pct"] for r in near_prior])
    assert len(near_prior) == 6 and sum(depth <= 5.0) >= 5 and depth.max() <= 6.0, depth.round(1)
    assert arms.mean() <= 27.0 and sum(arms <= 30.0) >= 7, arms.round(0)
    # subject 0, whose overall size is the prior's: the issue's tolerances hold at 1 and
    # 1.5 m (measured: lengths 2.8 % at most, arms 11-21 mm, depth within 2.9 %), not at
    # 2 m (a segment 16.9 % off, arms 39.7 mm; before the re-framing they held there too)
    for r in rows:
        if r["subject_seed"] == 0 and r["distance_mm"] < 2000.0:
            assert max(abs(v) for v in r["length_err_pct"].values()) <= 5.0, r["length_err_pct"]
            assert r["arm_err_rel_shoulders_mm"] <= 30.0 and abs(r["depth_err_pct"]) <= 5.0, r


# ---------------------------------------------------------------------------
# The avatar's frames of subjects scaled to the size prior's overall size (their
# proportions still +-15 % per segment): the depth/size ambiguity taken away, the model
# mismatch left.  Cactus pose, gradient refinement with the planar prior, a trunk
# reaching 550 mm below vl5 in the calibration (slow: ~6 minutes, mostly compilation)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calibrated_prior_size():
    config = CalibrationConfig(gradient=_experiment().GRADIENT_SETTINGS, planar_arms_weight=1.0,
                               trunk_below_vl5_mm=550.0)
    return _run_cases("ideal", config, first_pose="cactus", prior_size=True)


@pytest.mark.slow
def test_prior_size_subjects_on_the_avatar_calibrate_as_measured(calibrated_prior_size):
    rows = calibrated_prior_size
    assert all(abs(r["size_prior_depth_err_pct"]) < 1e-6 for r in rows)
    lengths = np.abs([list(r["length_err_pct"].values()) for r in rows])
    arms = np.array([r["arm_err_rel_shoulders_mm"] for r in rows])
    depth = np.abs([r["depth_err_pct"] for r in rows])
    # measured over these 9 (README, Calibration): lengths 3.9 % mean, the upper arms and
    # forearms 3.4 %, elbows and wrists 23.6 mm mean with 6 of 9 within 30 mm, depth
    # within 5 % for 4 of 9 (subject 2 placed 6-19 % too far, subject 1 4-8 % too near)
    assert lengths.mean() <= 4.8 and lengths[:, :4].mean() <= 4.2, lengths.round(1)
    assert arms.mean() <= 27.0 and sum(arms <= 30.0) >= 5, arms.round(0)
    assert sum(depth <= 5.0) >= 3, depth.round(1)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="on the avatar's frames (another renderer, whose surfaces the model "
                                       "does not take: F is least away from the subject's shape) single segments "
                                       "stay 7-16 % off (the forearms, the shoulders) and the depth 6-19 % for some "
                                       "subjects even where their overall size is the prior's")
def test_prior_size_subjects_on_the_avatar_meet_the_issue_tolerances(calibrated_prior_size):
    for r in calibrated_prior_size:
        assert max(abs(v) for v in r["length_err_pct"].values()) <= 5.0, r["length_err_pct"]
        assert r["arm_err_rel_shoulders_mm"] <= 30.0 and abs(r["depth_err_pct"]) <= 5.0, r


# ---------------------------------------------------------------------------
# The population search (CalibrationConfig(shape_search="population")): synthetic
# subjects of known shape, the model's own label maps at the subject's proportions (F is
# 0 at the truth), of the prior's overall size, in the cactus pose (slow: ~3 minutes)
# ---------------------------------------------------------------------------

POPULATION = CalibrationConfig(shape_search="population", planar_arms_weight=1.0)


def _within_the_issue_tolerances(r):
    return (max(abs(v) for v in r["length_err_pct"].values()) <= 5.0 and r["arm_err_rel_shoulders_mm"] <= 30.0
            and abs(r["depth_err_pct"]) <= 5.0)


@pytest.mark.slow
def test_population_search_calibrates_known_shapes_within_the_issue_tolerances():
    rows = _run_cases("model", POPULATION, first_pose="cactus", prior_size=True)
    for r in rows:
        assert r["F_true_pose_subject_shape"] < 1e-6 and abs(r["size_prior_depth_err_pct"]) < 1e-6, r
    # every case within the issue's targets: segment lengths within 5 %, elbows and wrists
    # within 30 mm relative to the shoulders, depth within 5 % of the distance.  Measured
    # over these 9 (2026-12-17): the worst segment 3.4 %, the lengths 0.9 % mean, elbows
    # and wrists 4-13 mm, depth within 3.2 %; over the README's 6 x 5, all 30 within
    bad = [(r["subject_seed"], r["distance_mm"], r["length_err_pct"], r["arm_err_rel_shoulders_mm"],
            r["depth_err_pct"]) for r in rows if not _within_the_issue_tolerances(r)]
    assert not bad, bad
    lengths = np.abs([list(r["length_err_pct"].values()) for r in rows])
    assert lengths.mean() <= 2.0, lengths.round(1)
    # it fits the frame far better than the simplex steps did (their F ended at 0.11-0.36)
    assert max(r["residual"] for r in rows) <= 0.05, [round(r["residual"], 3) for r in rows]
