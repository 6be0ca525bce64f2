"""jaxmocap.calibrate: first-frame calibration (thesis 3.3), its steps, configs, helpers,
compiled programs and input checks."""

import dataclasses
import importlib
from pathlib import Path
import typing
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.calibrate import (
    CalibrationConfig,
    CalibrationError,
    DepthSearchConfig,
    PopulationShapeSearch,
    PoseAlignConfig,
    SimplexShapeSearch,
    calibrate,
    joints_outside_frame,
    normalise_shape,
    parts_at_frame_border,
    size_scale,
)
from jaxmocap.optim.population import CrossEntropyConfig
from jaxmocap.synth import make_sequence

QUICK_ALIGN = PoseAlignConfig(iters=40, restart_factors=(1.0,))
QUICK = CalibrationConfig(depth=DepthSearchConfig(depth_steps=23), align=QUICK_ALIGN,
                          shape=SimplexShapeSearch(iters=40, restart_factors=(1.0,)))
#: the calibration's submodules (``jaxmocap.calibrate`` the attribute of the package
#: ``jaxmocap`` is the function)
CAL = importlib.import_module("jaxmocap.calibrate")
ALIGN = importlib.import_module("jaxmocap.calibrate.align")
SHAPE = importlib.import_module("jaxmocap.calibrate.shape")
DEPTH = importlib.import_module("jaxmocap.calibrate.depth")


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
    s = np.asarray(normalise_shape(lw))
    assert s.shape == (8, 3)
    np.testing.assert_allclose(s[2:5], s[5:8])  # left arm == right arm
    # overall size from the prior: the geometric mean of the eight length scales
    assert np.exp(np.mean(np.log(s[:, 0]))) == pytest.approx(1.0, rel=1e-5)
    assert float(size_scale(s)) == pytest.approx(1.0, rel=1e-5)
    assert float(size_scale(jnp.asarray(s))) == pytest.approx(1.0, rel=1e-5)
    np.testing.assert_allclose(s[:, 1], s[:, 2])  # depth follows width
    np.testing.assert_allclose(s[[0, 1, 2, 3, 4], 1], lw[1::2], rtol=1e-6)  # the widths kept
    # length ratios between segments are kept
    assert s[2, 0] / s[0, 0] == pytest.approx(1.25 / 1.1, rel=1e-5)
    assert s[4, 0] / s[0, 0] == pytest.approx(1.3 / 1.1, rel=1e-5)
    # a larger head shortens every other segment (the size is held)
    big_head = np.asarray(normalise_shape(lw.at[2].set(1.2)))
    assert big_head[1, 0] > s[1, 0] and np.all(big_head[[0, 2, 3, 4], 0] < s[[0, 2, 3, 4], 0])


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


def test_trunk_at_bound_names_the_angles_within_half_a_degree():
    from jaxmocap.calibrate import trunk_at_bound

    trunk = {"vl5_torsion": 9.6, "vl5_roll": -9.4, "vl5_tilt": -9.7}
    assert trunk_at_bound(trunk, 10.0) == ["vl5_torsion", "vl5_tilt"]
    assert trunk_at_bound(trunk, 20.0) == [] and trunk_at_bound(trunk, None) == []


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


def test_experiment_reads_the_config_layout_from_json():
    # experiments/calibration.py --config: the steps' configs as objects, the shape
    # search chosen by its "kind"
    E = _experiment()
    assert E.calibration_config({}) == CalibrationConfig()
    c = E.calibration_config({"start_pose": {"elbow_flexion": -45}, "depth": {"depth_steps": 31},
                              "align": {"upright_trunk_deg": 10, "restart_factors": [1.0]},
                              "shape": {"kind": "population", "planar_arms_weight": 1.0,
                                        "population": {"population": 64, "elite": 8}},
                              "trunk_below_vl5_mm": 550})
    assert c == CalibrationConfig(start_pose={"elbow_flexion": -45.0}, depth=DepthSearchConfig(depth_steps=31),
                                  align=PoseAlignConfig(upright_trunk_deg=10.0, restart_factors=(1.0,)),
                                  shape=PopulationShapeSearch(planar_arms_weight=1.0,
                                                              population=CrossEntropyConfig(population=64, elite=8)),
                                  trunk_below_vl5_mm=550.0)
    from jaxmocap.serialize import to_json

    assert E.calibration_config(to_json(c)) == c and to_json(c)["shape"]["kind"] == "population"
    assert E.calibration_config({"shape": None}).shape is None
    assert E.calibration_config({"shape": {"kind": "simplex", "iters": 7}}).shape == SimplexShapeSearch(iters=7)
    for bad, match in (({"shape": {"kind": "gradient"}}, "shape.kind must be one of"),
                       ({"shape": {"iters": 7}}, "kind"), ({"gradient": {"max_steps": 4}}, "unknown setting"),
                       ({"align": {"iters": 0}}, "PoseAlignConfig.iters")):
        with pytest.raises(ValueError, match=match):
            E.calibration_config(bad)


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


# ---------------------------------------------------------------------------
# Configs: one per step, each validated on its own
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("make, match", [
    (lambda: DepthSearchConfig(depth_min_mm=3000.0), "DepthSearchConfig needs depth_min_mm < depth_max_mm"),
    (lambda: DepthSearchConfig(depth_min_mm=0.0), "DepthSearchConfig.depth_min_mm"),
    (lambda: DepthSearchConfig(depth_max_mm=float("nan")), "DepthSearchConfig.depth_max_mm"),
    (lambda: DepthSearchConfig(depth_steps=1), "DepthSearchConfig.depth_steps"),
    (lambda: DepthSearchConfig(depth_steps=4.5), "DepthSearchConfig.depth_steps"),
    (lambda: PoseAlignConfig(iters=0), "PoseAlignConfig.iters"),
    (lambda: PoseAlignConfig(iters=True), "PoseAlignConfig.iters"),
    (lambda: PoseAlignConfig(restart_factors=()), "PoseAlignConfig.restart_factors"),
    (lambda: PoseAlignConfig(restart_factors=(1.0, -1.0)), "PoseAlignConfig.restart_factors"),
    (lambda: PoseAlignConfig(restart_factors=5), "PoseAlignConfig.restart_factors"),
    (lambda: PoseAlignConfig(upright_trunk_deg=0.0), "PoseAlignConfig.upright_trunk_deg"),
    (lambda: PoseAlignConfig(upright_trunk_deg=True), "PoseAlignConfig.upright_trunk_deg"),
    (lambda: PoseAlignConfig(upright_trunk_deg=float("nan")), "PoseAlignConfig.upright_trunk_deg"),
    (lambda: PoseAlignConfig(upright_trunk_deg="10"), "PoseAlignConfig.upright_trunk_deg"),
    (lambda: SimplexShapeSearch(shape_min=1.1), "SimplexShapeSearch needs 0 < shape_min < 1 < shape_max"),
    (lambda: SimplexShapeSearch(shape_max=float("nan")), "SimplexShapeSearch needs"),
    (lambda: SimplexShapeSearch(iters=0), "SimplexShapeSearch.iters"),
    (lambda: SimplexShapeSearch(restart_factors=()), "SimplexShapeSearch.restart_factors"),
    (lambda: SimplexShapeSearch(kind="population"), "SimplexShapeSearch.kind must be 'simplex'"),
    (lambda: PopulationShapeSearch(kind="simplex"), "PopulationShapeSearch.kind must be 'population'"),
    (lambda: PopulationShapeSearch(population=5), "PopulationShapeSearch.population must be a CrossEntropyConfig"),
    (lambda: PopulationShapeSearch(population={"population": 64}), "PopulationShapeSearch.population"),
    (lambda: PopulationShapeSearch(planar_arms_weight=-1.0), "PopulationShapeSearch.planar_arms_weight"),
    (lambda: PopulationShapeSearch(planar_arms_weight=float("nan")), "PopulationShapeSearch.planar_arms_weight"),
    (lambda: CalibrationConfig(depth={"depth_steps": 3}), "CalibrationConfig.depth must be a DepthSearchConfig"),
    (lambda: CalibrationConfig(align=None), "CalibrationConfig.align must be a PoseAlignConfig"),
    (lambda: CalibrationConfig(shape="population"), "CalibrationConfig.shape must be a SimplexShapeSearch"),
    (lambda: CalibrationConfig(shape=CrossEntropyConfig()), "CalibrationConfig.shape must be"),
    (lambda: CalibrationConfig(trunk_below_vl5_mm=0.0), "CalibrationConfig.trunk_below_vl5_mm"),
    (lambda: CalibrationConfig(trunk_below_vl5_mm=float("nan")), "CalibrationConfig.trunk_below_vl5_mm"),
    (lambda: CalibrationConfig(warn_residual=float("nan")), "CalibrationConfig.warn_residual"),
    (lambda: CalibrationConfig(start_abduct_deg="15"), "CalibrationConfig.start_abduct_deg"),
    (lambda: CalibrationConfig(start_elbow_deg=30.0), "outside its Table 2-1 range"),
])
def test_configs_reject_bad_settings_with_the_field_named(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_configs_are_hashable_values_with_their_defaults():
    assert CalibrationConfig() == CalibrationConfig() and hash(CalibrationConfig()) == hash(CalibrationConfig())
    c = CalibrationConfig()
    assert c.depth == DepthSearchConfig(800.0, 3000.0, 45)
    assert c.align == PoseAlignConfig(200, (2.0, 1.0, 0.5), None)
    assert c.shape == SimplexShapeSearch("simplex", 200, (2.0, 1.0, 0.5), 0.75, 1.30)  # the default: the simplex
    assert PopulationShapeSearch() == PopulationShapeSearch("population", CrossEntropyConfig(), 0.0)
    assert (c.start_pose, c.start_abduct_deg, c.start_elbow_deg, c.trunk_below_vl5_mm, c.warn_residual) == (
        "hanging", 15.0, -10.0, None, 0.35)
    # JSON's lists become tuples, numbers floats: equal configs hash equal (static jit keys)
    a = PoseAlignConfig(restart_factors=[2, 1, 0.5], upright_trunk_deg=10)
    assert a == PoseAlignConfig(upright_trunk_deg=10.0) and hash(a) == hash(PoseAlignConfig(upright_trunk_deg=10.0))
    assert type(a.upright_trunk_deg) is float and CalibrationConfig(trunk_below_vl5_mm=550).trunk_below_vl5_mm == 550.0
    assert dataclasses.replace(c, depth=DepthSearchConfig(depth_max_mm=2500.0)) != c


def test_shape_searches_are_a_union_discriminated_by_kind():
    # what the JSON conversion reads: the union's members and their Literal "kind"s
    hints = typing.get_type_hints(CalibrationConfig)
    assert set(typing.get_args(hints["shape"])) == {SimplexShapeSearch, PopulationShapeSearch, type(None)}
    assert hints["depth"] is DepthSearchConfig and hints["align"] is PoseAlignConfig
    for cls, kind in ((SimplexShapeSearch, "simplex"), (PopulationShapeSearch, "population")):
        assert typing.get_type_hints(cls)["kind"] == typing.Literal[kind] and cls().kind == kind
    assert typing.get_type_hints(PopulationShapeSearch)["population"] is CrossEntropyConfig
    # the retired options are gone
    names = {f.name for f in dataclasses.fields(CalibrationConfig)}
    for cls in (DepthSearchConfig, PoseAlignConfig, SimplexShapeSearch, PopulationShapeSearch):
        names |= {f.name for f in dataclasses.fields(cls)}
    assert not names & {"gradient", "size_prior", "shape_classes", "joint_pose", "arm_proposals", "shape_rounds",
                        "shape_search", "adjust_shape"}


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
    assert PoseAlignConfig(upright_trunk_deg=10).upright_trunk_deg == 10.0
    assert PoseAlignConfig().upright_trunk_deg is None


def test_start_pose_presets_and_their_errors():
    from jaxmocap.body import ANGLE_INDEX
    from jaxmocap.calibrate import START_POSES, start_angles

    def angles(c):
        return start_angles(c.start_pose, c.start_abduct_deg, c.start_elbow_deg)

    # the default: arms slightly abducted (mirrored), elbows a little flexed, the rest 0
    a = np.degrees(angles(CalibrationConfig()))
    assert a[ANGLE_INDEX["l_shoulder_abduct"]] == pytest.approx(15.0)
    assert a[ANGLE_INDEX["r_shoulder_abduct"]] == pytest.approx(-15.0)
    assert a[ANGLE_INDEX["l_elbow_flexion"]] == a[ANGLE_INDEX["r_elbow_flexion"]] == pytest.approx(-10.0)
    assert np.count_nonzero(a) == 4
    # "cactus": upper arms horizontal to the sides, forearms straight up, all in the
    # image plane (camera frame: x right, y down, z forward)
    a = angles(CalibrationConfig(start_pose="cactus"))
    j = np.asarray(jm.joints_cam_mm(jnp.asarray(a, jnp.float32), jnp.asarray([0.0, 0.0, 2000.0])))
    ix = {n: i for i, n in enumerate(jm.JOINT_NAMES)}
    for side, outward in (("l", 1.0), ("r", -1.0)):
        upper = j[ix[f"{side}_elbow"]] - j[ix[f"{side}_shoulder"]]
        fore = j[ix[f"{side}_wrist"]] - j[ix[f"{side}_elbow"]]
        np.testing.assert_allclose(upper / np.linalg.norm(upper), [outward, 0.0, 0.0], atol=1e-3)
        np.testing.assert_allclose(fore / np.linalg.norm(fore), [0.0, -1.0, 0.0], atol=1e-3)
    # the left arm's angles as a dict (from JSON): mirrored, kept as sorted pairs (hashable)
    c = CalibrationConfig(start_pose={"elbow_flexion": -45, "shoulder_abduct": 30})
    assert c.start_pose == (("elbow_flexion", -45.0), ("shoulder_abduct", 30.0)) and hash(c) is not None
    a = np.degrees(angles(c))
    assert a[ANGLE_INDEX["r_shoulder_abduct"]] == pytest.approx(-30.0) and a[ANGLE_INDEX["r_elbow_flexion"]] == -45.0
    assert CalibrationConfig(start_pose=[["elbow_flexion", -45], ["shoulder_abduct", 30]]) == c  # JSON pairs
    assert set(START_POSES) == {"cactus"}
    for bad, match in (("tpose", "start_pose must be"), ({"elbow": -10}, "unknown arm angle 'elbow'"),
                       ({"elbow_flexion": 30}, "outside its Table 2-1 range"), (3, "start_pose must be")):
        with pytest.raises(ValueError, match=match):
            CalibrationConfig(start_pose=bad)


def test_trunk_model_only_lengthens_the_trunk():
    from jaxmocap.calibrate import trunk_model
    from jaxmocap.mesh import body_model

    model = jm.default_model()
    assert trunk_model(model, None) is model and trunk_model(model, 320.0) is model  # its own length
    long = trunk_model(model, 550.0)
    # one model per key and process: the programs keyed by it compile once per length
    assert trunk_model(model, 550.0) is long
    assert long is body_model(dataclasses.replace(model.proportions, chest_below_vl5=550.0), model.config)
    assert long.key != model.key and long.key[0].chest_below_vl5 == 550.0 and long.key[1] == model.config
    assert long.segment_trimesh(0).bounds[0, 1] == pytest.approx(-550.0, abs=1e-3)
    assert model.segment_trimesh(0).bounds[0, 1] == pytest.approx(-320.0, abs=1e-3)
    np.testing.assert_allclose(long.segment_trimesh(0).bounds[1], model.segment_trimesh(0).bounds[1], atol=1e-3)
    for s in range(1, 8):  # every other segment, and so the joints, unchanged
        np.testing.assert_array_equal(long.segment_trimesh(s).vertices, model.segment_trimesh(s).vertices)
    assert long.proportions.joint_offsets_mm().tolist() == model.proportions.joint_offsets_mm().tolist()


@pytest.mark.slow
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


# ---------------------------------------------------------------------------
# The steps' programs: keyed by what each reads
# ---------------------------------------------------------------------------


class _Programs:
    """Stand-ins for the steps' compiled programs that record their static arguments
    (nothing is compiled)."""

    def __init__(self, monkeypatch):
        self.calls = []
        monkeypatch.setattr(DEPTH, "evaluate_poses", self.evaluate_poses)
        monkeypatch.setattr(ALIGN, "align_program", self.align)
        monkeypatch.setattr(SHAPE, "simplex_shape_program", self.simplex)
        monkeypatch.setattr(SHAPE, "population_shape_program", self.population)

    def evaluate_poses(self, angles, translation, prepared, *, model, camera, shape, config):
        self.calls.append(("evaluate", dict(model_key=model.key, camera_key=camera.cache_key(), config=config,
                                            batch=len(angles))))
        z = np.asarray(translation)[:, 2]
        return jnp.asarray(np.abs(z - 1600.0) / 1000.0, jnp.float32), jnp.zeros(len(z))

    def align(self, angles, translation, shape, prepared, **static):
        self.calls.append(("align", static))
        return (angles, translation), jnp.float32(0.2)

    def simplex(self, angles, translation, prepared, **static):
        self.calls.append(("simplex", static))
        return jnp.full(10, 1.05, jnp.float32)

    def population(self, angles, translation, prepared, **static):
        self.calls.append(("population", static))
        return jnp.full(10, 0.95, jnp.float32), angles, translation

    def run(self, config, shape=None, model=None, camera=None):
        seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1600.0)
        self.calls = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            calibrate(jm.observation_from_class_map(seq.class_maps[0]), camera=camera or seq.camera,
                      model=model or jm.default_model(), shape=shape, config=config)
        return self.calls


def test_each_step_reads_only_its_own_config(monkeypatch):
    from jaxmocap.calibrate import trunk_model
    from jaxmocap.render import RenderConfig

    programs = _Programs(monkeypatch)
    model, rc = jm.default_model(), RenderConfig()
    cam = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60).camera
    keys = dict(model_key=model.key, camera_key=cam.cache_key(), render_config=rc)
    calls = programs.run(QUICK)
    assert [c[0] for c in calls] == ["evaluate", "evaluate", "align", "simplex", "align"]
    assert calls[0][1] == calls[1][1] == dict(model_key=model.key, camera_key=cam.cache_key(), config=rc, batch=23)
    assert calls[2][1] == calls[4][1] == dict(keys, config=QUICK.align)
    assert calls[3][1] == dict(keys, config=QUICK.shape)
    # the population search reads the alignment's trunk bound (it searches the pose in its box)
    pop = dataclasses.replace(QUICK, shape=PopulationShapeSearch(planar_arms_weight=1.0),
                              align=dataclasses.replace(QUICK_ALIGN, upright_trunk_deg=10.0))
    calls = programs.run(pop)
    assert [c[0] for c in calls] == ["evaluate", "evaluate", "align", "population", "align"]
    assert calls[3][1] == dict(keys, config=pop.shape, upright_trunk_deg=10.0)
    # no shape search, or a known shape: the depth search and one alignment
    assert [c[0] for c in programs.run(dataclasses.replace(QUICK, shape=None))] == ["evaluate", "evaluate", "align"]
    assert [c[0] for c in programs.run(QUICK, shape=np.ones((8, 3)))] == ["evaluate", "evaluate", "align"]
    # the longer trunk is a model of its own in every step
    calls = programs.run(dataclasses.replace(QUICK, trunk_below_vl5_mm=550.0))
    assert {c[1]["model_key"] for c in calls} == {trunk_model(model, 550.0).key}


def test_configs_share_the_programs_of_the_steps_they_agree_on(monkeypatch):
    # what decides sharing: two configs share a step's program where its static
    # arguments are equal, whatever else differs
    programs = _Programs(monkeypatch)

    def statics(config):
        return {name: static for name, static in programs.run(config)}

    base = statics(QUICK)
    other_depth = statics(dataclasses.replace(QUICK, depth=DepthSearchConfig(1000.0, 2500.0, 23), start_pose="cactus",
                                              warn_residual=0.5))
    assert other_depth == base  # the depth range, the start pose and the threshold are traced or read outside
    population = statics(dataclasses.replace(QUICK, shape=PopulationShapeSearch()))
    assert population["align"] == base["align"] and "simplex" not in population
    other_shape = statics(dataclasses.replace(QUICK, shape=dataclasses.replace(QUICK.shape, iters=41)))
    assert other_shape["align"] == base["align"] and other_shape["simplex"] != base["simplex"]
    other_align = statics(dataclasses.replace(QUICK, align=dataclasses.replace(QUICK_ALIGN, iters=41)))
    assert other_align["simplex"] == base["simplex"] and other_align["align"] != base["align"]
    more_depths = statics(dataclasses.replace(QUICK, depth=DepthSearchConfig(depth_steps=31)))
    assert more_depths["evaluate"]["batch"] == 31 and more_depths["align"] == base["align"]


# ---------------------------------------------------------------------------
# Whole calibrations (few iterations on a small frame; compiled once for the module)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick():
    seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1700.0)
    obs = jm.observation_from_class_map(seq.class_maps[0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)  # few iterations: a high residual
        result = calibrate(obs, camera=seq.camera, model=jm.default_model(), config=QUICK)
    return seq, obs, result, caught


def _program_cache_sizes():
    from jaxmocap.calibrate import align_program, population_shape_program, simplex_shape_program
    from jaxmocap.costs import _evaluate_program

    return {f.__name__: f._cache_size() for f in (_evaluate_program, align_program, simplex_shape_program,
                                                  population_shape_program)}


def test_quick_calibration_finds_the_depth_and_reports(quick):
    # a smoke test of the whole calibration with few iterations on a small frame; its
    # accuracy is measured by the slow tests below and experiments/calibration.py
    seq, _, (shape, (a, t), report), caught = quick
    assert shape.shape == (8, 3) and a.shape == (20,) and t.shape == (3,)
    assert jm.within_limits(a[None]).all()
    np.testing.assert_allclose(shape[2:5], shape[5:8])
    assert float(size_scale(shape)) == pytest.approx(1.0, rel=1e-5)
    assert not np.allclose(shape, 1.0)  # the shape was searched
    depth = float(seq.translation[0, 2])
    assert abs(report["depth_mm"] - depth) < 0.10 * depth  # searched over 0.8-3 m
    assert report["residual_final"] <= report["residual_after_translation"] + 1e-6
    assert report["residual_after_pose"] <= report["residual_after_translation"] + 1e-6
    assert report["joints_outside_frame"] == []
    np.testing.assert_allclose(report["shape"], shape)
    border = parts_at_frame_border(seq.class_maps[0])
    assert report["parts_at_frame_border"] == border
    assert any("reaches the frame's edge" in str(w.message) for w in caught) == bool(border)
    assert any("residual F" in str(w.message) for w in caught) == (report["residual_final"] > QUICK.warn_residual)
    assert set(report) == {"head_centroid_px", "depth_mm", "coarse_depth_mm", "residual_after_translation",
                           "residual_after_pose", "residual_final", "shape", "joints_outside_frame",
                           "parts_at_frame_border", "trunk_angles_deg"}


def test_the_calibration_is_the_one_recorded_before_it_became_a_pipeline(quick):
    # tests/data/golden_calibration.npz: the same frame and settings calibrated by the
    # single-module calibration of commit 34e6c39 (CalibrationConfig(depth_steps=23,
    # pose_iters=40, shape_iters=40, restart_factors=(1.0,)) in its flat layout), which
    # the pipeline reproduced exactly; recorded again by record_golden_calibration.py
    # when the renderer's structure and its spans changed (tests/data/README.md)
    g = np.load(Path(__file__).parent / "data" / "golden_calibration.npz")
    _, _, (shape, (a, t), report), _ = quick
    np.testing.assert_allclose(shape, g["shape"], atol=1e-6)
    np.testing.assert_allclose(a, g["angles"], atol=1e-6)
    np.testing.assert_allclose(t, g["translation"], atol=1e-3)
    assert report["residual_final"] == pytest.approx(float(g["residual_final"]), abs=1e-6)


def test_one_compiled_program_per_distinct_program(quick):
    # a second jit of the same program in one process is read back from the persistent
    # compilation cache, which aborted the process (jaxlib 0.10.2, CPU): each step's
    # program is one module-level jit keyed by what it reads, so the same settings, or
    # settings that differ only where no program's key does, compile nothing new
    seq, obs, (shape, (a, t), report), _ = quick
    sizes = _program_cache_sizes()
    assert sizes["_evaluate_program"] >= 1 and sizes["align_program"] >= 1 and sizes["simplex_shape_program"] >= 1
    model = jm.default_model()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        shape2, (a2, t2), report2 = calibrate(obs, camera=seq.camera, model=model, config=QUICK)
        assert _program_cache_sizes() == sizes
        np.testing.assert_array_equal(shape2, shape)  # and the same result
        np.testing.assert_array_equal(a2, a)
        assert report2 == report
        for other in (dataclasses.replace(QUICK, depth=DepthSearchConfig(1000.0, 2600.0, QUICK.depth.depth_steps)),
                      dataclasses.replace(QUICK, start_pose="cactus", warn_residual=0.5),
                      dataclasses.replace(QUICK, shape=None)):
            calibrate(obs, camera=seq.camera, model=model, config=other)
            assert _program_cache_sizes() == sizes, other
        # another subject's frame (same camera) with a known shape: the same programs
        seq2 = make_sequence("raising_arms", seed=6, n_frames=1, width=80, height=60, distance_mm=1500.0)
        calibrate(jm.observation_from_class_map(seq2.class_maps[0]), camera=seq2.camera, model=model,
                  shape=np.full((8, 3), 0.97), config=QUICK)
    assert _program_cache_sizes() == sizes


def test_known_shape_skips_the_shape_search():
    seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1500.0)
    obs = jm.observation_from_class_map(seq.class_maps[0])
    known = np.full((8, 3), 0.97)
    for shape, config in ((known, QUICK), (None, dataclasses.replace(QUICK, shape=None))):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            out, _, report = calibrate(obs, camera=seq.camera, model=jm.default_model(), shape=shape, config=config)
        np.testing.assert_allclose(out, known if shape is not None else np.ones((8, 3)))
        assert report["residual_final"] == report["residual_after_pose"]
        # the lengths were not searched: nothing to warn about the frame's edges
        assert not any("frame's edge" in str(w.message) or "outside the first frame" in str(w.message) for w in caught)


@pytest.mark.slow
@pytest.mark.parametrize("options", [
    dict(trunk_below_vl5_mm=550.0),
    dict(align=dataclasses.replace(QUICK_ALIGN, upright_trunk_deg=3.0)),
    dict(shape=PopulationShapeSearch(population=CrossEntropyConfig(population=32, elite=4, generations=5))),
    dict(shape=PopulationShapeSearch(population=CrossEntropyConfig(population=32, elite=4, generations=5),
                                     planar_arms_weight=1.0),
         start_pose="cactus", align=dataclasses.replace(QUICK_ALIGN, upright_trunk_deg=3.0)),
])
def test_calibration_options_run_and_keep_the_contract(options):
    seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1700.0)
    obs = jm.observation_from_class_map(seq.class_maps[0])
    config = dataclasses.replace(QUICK, **options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        shape, (a, t), report = calibrate(obs, camera=seq.camera, model=jm.default_model(), config=config)
    assert jm.within_limits(a[None]).all() and np.isfinite(t).all()
    trunk = report["trunk_angles_deg"]
    assert set(trunk) == {"vl5_torsion", "vl5_roll", "vl5_tilt"}
    np.testing.assert_allclose([trunk[n] for n in ("vl5_torsion", "vl5_roll", "vl5_tilt")],
                               np.degrees(a[:3]), atol=1e-4)
    leaning = any("upright bound" in str(w.message) for w in caught)
    u = config.align.upright_trunk_deg
    if u is not None:
        assert max(abs(v) for v in trunk.values()) <= u + 1e-3
        assert leaning == (max(abs(v) for v in trunk.values()) >= u - 0.5)
    else:
        assert not leaning
    np.testing.assert_allclose(shape[2:5], shape[5:8])
    assert float(size_scale(shape)) == pytest.approx(1.0, rel=1e-4)
    border = parts_at_frame_border(seq.class_maps[0])
    assert report["parts_at_frame_border"] == border
    assert any("reaches the frame's edge" in str(w.message) for w in caught) == bool(border)
    assert report["residual_final"] <= report["residual_after_translation"] + 1e-6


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


# ---------------------------------------------------------------------------
# The population search (CalibrationConfig(shape=PopulationShapeSearch(...))): synthetic
# subjects of known shape, the model's own label maps at the subject's proportions (F is
# 0 at the truth), of the prior's overall size, in the cactus pose (slow: ~3 minutes)
# ---------------------------------------------------------------------------

POPULATION = CalibrationConfig(shape=PopulationShapeSearch(planar_arms_weight=1.0))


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


# ---------------------------------------------------------------------------
# The setting for a subject in the cactus pose: the population search with the planar
# prior and a trunk reaching 550 mm below vl5, on the avatar's frames of subjects scaled
# to the size prior's overall size (their proportions still +-15 % per segment): the
# depth/size ambiguity taken away, the model mismatch left (slow: ~3 minutes)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calibrated_prior_size():
    config = dataclasses.replace(POPULATION, trunk_below_vl5_mm=550.0)
    return _run_cases("ideal", config, first_pose="cactus", prior_size=True)


@pytest.mark.slow
def test_prior_size_subjects_on_the_avatar_calibrate_as_measured(calibrated_prior_size):
    rows = calibrated_prior_size
    assert all(abs(r["size_prior_depth_err_pct"]) < 1e-6 for r in rows)
    lengths = np.abs([list(r["length_err_pct"].values()) for r in rows])
    arms = np.array([r["arm_err_rel_shoulders_mm"] for r in rows])
    depth = np.abs([r["depth_err_pct"] for r in rows])
    # measured over these 9 (when the calibration became a package): lengths 5.2 % mean (the forearms 7.0 %, the
    # trunk 9.7 %), elbows and wrists 28.5 mm mean with 6 of 9 within 30 mm, the depth
    # within 5 % for 7 of 9; over the README's 6 x 5: 6.0 %, 28.0 mm, 25 of 30 depths
    assert lengths.mean() <= 6.0, lengths.round(1)
    assert arms.mean() <= 32.0 and sum(arms <= 30.0) >= 5, arms.round(0)
    assert sum(depth <= 5.0) >= 6, depth.round(1)
    # on another renderer's frames F's least value is not at the subject's shape: the
    # search ends below the truth's F (README: in all 30)
    for r in rows:
        assert r["residual"] < r["F_true_pose_subject_shape"], r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="on the avatar's frames (another renderer, whose surfaces the model "
                                       "does not take: F is least away from the subject's shape) single segments "
                                       "stay 8-22 % off (the forearms, the trunk) and some depths 5-8 % even where "
                                       "the subjects' overall size is the prior's")
def test_prior_size_subjects_on_the_avatar_meet_the_issue_tolerances(calibrated_prior_size):
    for r in calibrated_prior_size:
        assert _within_the_issue_tolerances(r), (r["length_err_pct"], r["arm_err_rel_shoulders_mm"],
                                                 r["depth_err_pct"])
