"""The depth lifted from the image (jaxmocap.lifting): the nearest-neighbour lookup and
its spread against the NumPy reference, the spread as the image's ambiguity, the
features' invariances, the pose it gives (bone lengths, image positions, the tracker's
depth at weight 0, only the image at weight 1), the shipped file and its checks, and the
tracker's output stage with its depth uncertainty."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.body import JOINT_INDEX, bone_lengths_mm, degrees, joints_cam_mm
from jaxmocap.jumps import kinematic_jumps
from jaxmocap.lifting import (DEPTH_JOINTS, DepthLifter, DepthLiftingConfig, arm_length_mm, lift_depths,
                              lift_depths_reference, lift_distribution, lift_features, lift_pose,
                              lift_pose_and_spread, lift_targets, load, load_info, save, typicality, with_depths)

PROPORTIONS = jm.default_model().key[0]
SHAPE = jnp.ones((8, 3))
TRANSLATION = jnp.array([30.0, 250.0, 1900.0])
#: an everyday pose: the left arm forward and bent, the right hanging a little out
POSE = degrees(l_shoulder_flexion=-50, l_shoulder_abduct=20, l_elbow_flexion=-60,
               r_shoulder_abduct=-25, r_elbow_flexion=-20)
EVAL_IDX = [JOINT_INDEX[j] for j in DEPTH_JOINTS]
assert jm.body.within_limits(POSE).all()


def test_the_lookup_is_its_numpy_reference():
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(600, 12)), rng.normal(size=(600, 4))
    q = rng.normal(size=(2, 5, 12))
    lifter = DepthLifter(X, Y, [0.5, 1.0])
    for k in (1, 17, 600, 5000):  # more neighbours than frames: all of them
        depths, distance = lift_depths(lifter, q, k, return_distance=True)
        ref = lift_depths_reference(X, Y, q, k)
        np.testing.assert_allclose(np.asarray(depths), ref.depths, atol=2e-5, err_msg=f"k={k}")
        np.testing.assert_allclose(np.asarray(distance), ref.distance, rtol=1e-5, err_msg=f"k={k}")
        np.testing.assert_array_equal(np.asarray(lift_depths(lifter, q, k)), np.asarray(depths))
        dist = lift_distribution(lifter, q, k)
        np.testing.assert_array_equal(np.asarray(dist.depths), np.asarray(depths))
        np.testing.assert_allclose(np.asarray(dist.spread), ref.spread, atol=2e-5, err_msg=f"k={k}")
        assert dist.spread.shape == (2, 5, 4) and dist.distance.shape == (2, 5)
    # a query on a training frame with one neighbour gives that frame's depths
    np.testing.assert_allclose(np.asarray(lift_depths(lifter, X[7], 1)), Y[7], atol=1e-6)


def test_the_spread_is_the_ambiguity_of_the_image():
    """Two training images: one whose frames take the depths +-0.3 (an image that does
    not tell the side), one whose frames all take 0.2.  Between the sides the lifted
    depth is their mean and the spread half their gap; the unambiguous image spreads
    nothing."""
    X = np.zeros((40, 12))
    X[20:, 0] = 1.0
    Y = np.zeros((40, 4))
    Y[:20] = np.where(np.arange(20)[:, None] % 2, 0.3, -0.3)
    Y[20:] = 0.2
    lifter = DepthLifter(X, Y, [0.5, 1.0])
    q = np.zeros((2, 12))
    q[1, 0] = 1.0
    out = lift_distribution(lifter, q, 20)
    np.testing.assert_allclose(np.asarray(out.depths), [[0.0] * 4, [0.2] * 4], atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.spread), [[0.3] * 4, [0.0] * 4], atol=1e-4)


def test_the_pose_and_its_spread(open_lifter):
    """lift_pose_and_spread is lift_pose and, in mm, the spread in the estimate's arm
    lengths."""
    a, spread_mm = lift_pose_and_spread(open_lifter, POSE, TRANSLATION, SHAPE, 0.75, proportions=PROPORTIONS,
                                        neighbours=50)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(lift_pose(open_lifter, POSE, TRANSLATION, SHAPE, 0.75,
                                                                       proportions=PROPORTIONS, neighbours=50)))
    j = joints_cam_mm(POSE, TRANSLATION, SHAPE)
    rel = lift_distribution(open_lifter, lift_features(j), 50).spread
    np.testing.assert_allclose(np.asarray(spread_mm), np.asarray(rel * arm_length_mm(j)), rtol=1e-5)
    assert spread_mm.shape == (4,) and np.all(np.asarray(spread_mm) > 0)


def test_typicality_is_one_up_to_the_gate_and_none_beyond():
    lifter = DepthLifter(np.zeros((3, 12)), np.zeros((3, 4)), [0.2, 0.6])
    np.testing.assert_allclose(np.asarray(typicality(lifter, jnp.array([0.0, 0.2, 0.4, 0.6, 5.0]))),
                               [1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-6)


def test_features_and_targets_do_not_depend_on_size_or_distance():
    j = np.asarray(joints_cam_mm(jnp.asarray(POSE, jnp.float32), TRANSLATION, SHAPE, PROPORTIONS), np.float64)
    f, t = np.asarray(lift_features(j)), np.asarray(lift_targets(j))
    # the scene scaled about the camera (a larger subject farther away) looks the same
    np.testing.assert_allclose(np.asarray(lift_features(1.7 * j)), f, atol=1e-5)
    np.testing.assert_allclose(np.asarray(lift_targets(1.7 * j)), t, atol=1e-5)
    # the targets are the relative depths in arm lengths; the left wrist is in front
    mid_z = j[[JOINT_INDEX["l_shoulder"], JOINT_INDEX["r_shoulder"]], 2].mean()
    np.testing.assert_allclose(t, (j[EVAL_IDX, 2] - mid_z) / float(arm_length_mm(j)), atol=1e-6)
    assert t[DEPTH_JOINTS.index("l_wrist")] < -0.3
    # with_depths is lift_targets' inverse: a pose's own relative depths give it back; other
    # depths keep the image positions
    np.testing.assert_allclose(np.asarray(with_depths(j, t)), j, atol=1e-6)
    moved = np.asarray(with_depths(j, t + 0.2))
    np.testing.assert_allclose(np.asarray(lift_targets(moved)), t + 0.2, atol=1e-2)  # the arm lengths change a little
    np.testing.assert_allclose(moved[EVAL_IDX, :2] / moved[EVAL_IDX, 2:], j[EVAL_IDX, :2] / j[EVAL_IDX, 2:], atol=1e-9)
    # the features are the image offsets from the shoulders' midpoint, in arm lengths
    n = j[JOINT_INDEX["l_wrist"], :2] / j[JOINT_INDEX["l_wrist"], 2]
    m = j[[JOINT_INDEX["l_shoulder"], JOINT_INDEX["r_shoulder"]]].mean(0)
    np.testing.assert_allclose(f[6:8], (n - m[:2] / m[2]) * m[2] / float(arm_length_mm(j)), atol=1e-6)


@pytest.fixture(scope="module")
def lifter():
    return DepthLifter.load_default()


@pytest.fixture(scope="module")
def open_lifter(lifter):
    """The shipped training frames with the gate wide open (every frame lifted fully)."""
    return DepthLifter(lifter.features, lifter.depths, [1e3, 2e3])


def _joints(angles):
    return np.asarray(joints_cam_mm(jnp.asarray(angles, jnp.float32), TRANSLATION, SHAPE, PROPORTIONS))


def _lift(lifter, angles, weight, neighbours=170):
    return np.asarray(lift_pose(lifter, angles, TRANSLATION, SHAPE, weight, proportions=PROPORTIONS,
                                neighbours=neighbours))


def test_the_lifted_pose_keeps_bones_and_limits_and_moves_the_arms_in_depth(open_lifter):
    lifter = open_lifter
    before = _joints(POSE)
    rays = before[EVAL_IDX] / np.linalg.norm(before[EVAL_IDX], axis=1, keepdims=True)
    for w in (0.5, 1.0):
        a = _lift(lifter, POSE, w)
        after = _joints(a)
        assert jm.body.within_limits(a).all()
        np.testing.assert_allclose(np.asarray(bone_lengths_mm(jnp.asarray(after))),
                                   np.asarray(bone_lengths_mm(jnp.asarray(before))), atol=1e-2)
        np.testing.assert_allclose(after[:4], before[:4], atol=1e-3)  # root, trunk, head, left shoulder
        np.testing.assert_allclose(after[JOINT_INDEX["r_shoulder"]], before[JOINT_INDEX["r_shoulder"]], atol=1e-3)
        # each elbow and wrist moves along its camera ray (in depth) more than across it
        # (in the image): the targets lie on the rays, and where the bone lengths cannot
        # reach them all the fit misses by less across than along
        move = after[EVAL_IDX] - before[EVAL_IDX]
        along = (move * rays).sum(-1)
        across = np.linalg.norm(move - along[:, None] * rays, axis=-1)
        assert (across < np.abs(along)).all(), (w, along, across)
        assert np.abs(along).max() > 50.0  # the bent arm forward is moved: the data hold it nearer the body
    # weight 0: the tracker's own pose
    np.testing.assert_allclose(_lift(lifter, POSE, 0.0), POSE, atol=2e-4)


def test_an_image_unlike_the_motion_capture_keeps_the_trackers_depth():
    """Training frames that hold the pose's image with the right arm's depths reflected
    (a kinematic jump): near them the pose is lifted onto those depths; the same frames
    moved 3 arm lengths away in the image lie beyond the gate and the pose stays."""
    jumped = np.asarray(kinematic_jumps(jnp.asarray(POSE, jnp.float32), TRANSLATION, SHAPE, PROPORTIONS)[5])
    f = np.asarray(lift_features(_joints(POSE)))
    depths = np.tile(np.asarray(lift_targets(_joints(jumped))), (20, 1))
    near = DepthLifter(np.tile(f, (20, 1)), depths, [0.2, 0.6])
    far = DepthLifter(np.tile(f + 3.0, (20, 1)), depths, [0.2, 0.6])
    np.testing.assert_allclose(_joints(_lift(near, POSE, 1.0, 5))[EVAL_IDX], _joints(jumped)[EVAL_IDX], atol=1.0)
    np.testing.assert_allclose(_lift(far, POSE, 1.0, 5), POSE, atol=2e-4)


def test_at_weight_one_only_the_image_counts(open_lifter):
    """A kinematic jump (the right arm's elbow and wrist reflected in depth, its image
    kept) is lifted to the same pose as the pose it came from: the lifting sees only the
    image."""
    lifter = open_lifter
    jumped = np.asarray(kinematic_jumps(jnp.asarray(POSE, jnp.float32), TRANSLATION, SHAPE, PROPORTIONS)[5])
    j0, j1 = _joints(POSE), _joints(jumped)
    cam = jm.Camera.default()
    assert np.abs(cam.project_np(j1[EVAL_IDX])[0] - cam.project_np(j0[EVAL_IDX])[0]).max() < 0.1
    assert np.abs(j1[EVAL_IDX, 2] - j0[EVAL_IDX, 2]).max() > 100.0  # the jump changed a depth
    a0, a1 = _lift(lifter, POSE, 1.0), _lift(lifter, jumped, 1.0)
    np.testing.assert_allclose(_joints(a1)[EVAL_IDX], _joints(a0)[EVAL_IDX], atol=1.0)
    # at weight 0.5 they meet halfway: the depths' gap is halved
    h0, h1 = _joints(_lift(lifter, POSE, 0.5)), _joints(_lift(lifter, jumped, 0.5))
    gap, half = np.abs(j1[EVAL_IDX, 2] - j0[EVAL_IDX, 2]), np.abs(h1[EVAL_IDX, 2] - h0[EVAL_IDX, 2])
    np.testing.assert_allclose(half, gap / 2, atol=8.0)


def test_observed_depths_are_mixed_in_at_their_weight(open_lifter):
    """Depths read from the frame (the arm keypoint network's): at observed weight 1 and
    lifting weight 0 the arms go to them (a kinematic jump's depths, which the bones can
    reach, the image kept); at 0.5 halfway; None is the lifting alone."""
    jumped = np.asarray(kinematic_jumps(jnp.asarray(POSE, jnp.float32), TRANSLATION, SHAPE, PROPORTIONS)[5])
    target = np.asarray(lift_targets(_joints(jumped)))
    own = np.asarray(lift_targets(_joints(POSE)))

    def lifted(weight, observed, v):
        a, _ = lift_pose_and_spread(open_lifter, POSE, TRANSLATION, SHAPE, weight, proportions=PROPORTIONS,
                                    neighbours=170, observed_depths=observed, observed_weight=v)
        return np.asarray(a)

    full = _joints(lifted(0.0, target, 1.0))
    np.testing.assert_allclose(full[EVAL_IDX], _joints(jumped)[EVAL_IDX], atol=1.0)
    half = np.asarray(lift_targets(_joints(lifted(0.0, target, 0.5))))
    np.testing.assert_allclose(half, (own + target) / 2, atol=0.01)
    # after the lifting: (1 - v) ((1 - w) own + w lifted) + v observed (the gate open)
    w, v = 0.75, 0.5
    lifted_depths = np.asarray(lift_distribution(open_lifter, lift_features(_joints(POSE)), 170).depths)
    mixed = np.asarray(lift_targets(_joints(lifted(w, target, v))))
    alone = (1 - w) * own + w * lifted_depths
    # the lifted depths are not all within the bones' reach: the refit misses them a little
    np.testing.assert_allclose(mixed, (1 - v) * alone + v * target, atol=0.03)
    assert np.abs(mixed - alone).max() > 0.1  # the observed depths moved it
    np.testing.assert_array_equal(lifted(0.75, None, 0.5), _lift(open_lifter, POSE, 0.75))


def test_the_shipped_lifter_was_made_from_allowed_motion_and_checked(lifter):
    info = load_info()
    assert lifter.n_frames == info["frames"] > 5000
    assert info["takes"] > 300 and info["script"] == "experiments/fit_lifter.py"
    assert "CC BY-NC 4.0" in info["credit"]
    check = info["held_out_check"]
    # from the true image, the held-out takes' depths are better than the baselines'
    assert check["lifted_mm"] < 0.6 * min(check["shoulder_plane_mm"], check["training_mean_mm"])
    # the gate: the held-out frames' median and 90th-percentile neighbour distance
    q = check["neighbour_distance"]
    np.testing.assert_allclose(np.asarray(lifter.gate), [q["q50"], q["q90"]], rtol=1e-6)
    assert info["gate_neighbours"] == DepthLiftingConfig().neighbours
    assert np.isfinite(np.asarray(lifter.features)).all()


def test_files_round_trip_and_bad_ones_are_refused(tmp_path):
    rng = np.random.default_rng(1)
    X, Y = rng.normal(size=(50, 12)), rng.normal(size=(50, 4))
    p = tmp_path / "l.npz"
    save(p, X, Y, [0.1, 0.3], dict(seed=3))
    back = load(p)
    np.testing.assert_allclose(np.asarray(back.features), X, atol=5e-3)  # stored as float16
    np.testing.assert_allclose(np.asarray(back.gate), [0.1, 0.3], atol=1e-7)
    assert load_info(p) == dict(seed=3)
    with pytest.raises(FileNotFoundError, match="fit_lifter"):
        load(tmp_path / "missing.npz")
    (tmp_path / "cut.npz").write_bytes(p.read_bytes()[:100])
    with pytest.raises(ValueError, match="not a readable depth lifter file.*fit_lifter"):
        load(tmp_path / "cut.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a depth lifter"):
        load(tmp_path / "other.npz")
    meta = json.dumps(dict(format="jaxmocap.depth_lifter/1", lift_joints=["x"], depth_joints=list(DEPTH_JOINTS)))
    np.savez(tmp_path / "joints.npz", features=X, depths=Y, gate=np.array([0.1, 0.3]), meta_json=np.array(meta))
    with pytest.raises(ValueError, match="LIFT_JOINTS"):
        load(tmp_path / "joints.npz")
    save(p, X, Y, [0.3, 0.1])
    with pytest.raises(ValueError, match="typical < rare"):
        load(p)
    with pytest.raises(ValueError, match=r"features \(N, 12\)"):
        DepthLifter(X[:, :5], Y, [0.1, 0.3])
    with pytest.raises(ValueError, match=r"gate \(2,\)"):
        DepthLifter(X, Y, [0.1])


@pytest.mark.parametrize("kw, match", [(dict(weight=1.5), "weight"), (dict(weight=float("nan")), "weight"),
                                       (dict(weight=True), "weight"), (dict(neighbours=0), "neighbours"),
                                       (dict(neighbours=2.5), "neighbours"), (dict(spread_scale=0), "spread_scale"),
                                       (dict(spread_scale=float("inf")), "spread_scale"),
                                       (dict(sd_floor_mm=-0.5), "sd_floor_mm"), (dict(sd_floor_mm="1"), "sd_floor_mm"),
                                       (dict(network_weight=-0.1), "network_weight"),
                                       (dict(network_weight=1.5), "network_weight")])
def test_bad_settings_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        DepthLiftingConfig(**kw)


def test_the_tracker_goes_on_from_its_own_estimates(tmp_path):
    """The lifting is an output stage: the residuals (the tracker's search) are the same
    with it and without; the reported arms move in depth far more than in the image."""
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=2, first_frames=3)
    fast = jm.TrackerConfig(registration=jm.RegistrationConfig(region_iters=10, edge_iters=5), progress=False,
                            output_smoothing=0.0, offline_smoothing_frames=0.0)
    init = (seq.angles[0], seq.translation[0])
    off = jm.track(seq.frames, camera=seq.camera, background=seq.background, initial_pose=init,
                   config=dataclasses.replace(fast, depth_lifting=None))
    on = jm.track(seq.frames, camera=seq.camera, background=seq.background, initial_pose=init, config=fast)
    np.testing.assert_array_equal(on.region_residual, off.region_residual)
    np.testing.assert_array_equal(on.edge_residual, off.edge_residual)
    assert np.abs(on.joints[:, EVAL_IDX, 2] - off.joints[:, EVAL_IDX, 2]).max() > 1.0
    uv_on = seq.camera.project_np(on.joints[:, EVAL_IDX])[0]
    uv_off = seq.camera.project_np(off.joints[:, EVAL_IDX])[0]
    # each elbow and wrist moves along its ray; where the bones cannot reach both targets
    # the refit misses them by the least distance, so the image moves a little (more with
    # the arm keypoint network's depths, which move the arms farther)
    moved_px = np.linalg.norm(uv_on - uv_off, axis=-1)
    move = on.joints[:, EVAL_IDX] - off.joints[:, EVAL_IDX]
    rays = off.joints[:, EVAL_IDX] / np.linalg.norm(off.joints[:, EVAL_IDX], axis=-1, keepdims=True)
    along = np.abs((move * rays).sum(-1))
    across = np.linalg.norm(move - (move * rays).sum(-1)[..., None] * rays, axis=-1)
    print("image moves (px):", moved_px.mean().round(2), moved_px.max().round(2), "across / along the rays (mm):",
          across.mean().round(1), along.mean().round(1))
    assert moved_px.max() < 2.5 and moved_px.mean() < 1.5 and across.mean() < along.mean() / 3
    assert on.config.depth_lifting == DepthLiftingConfig()
    # the depth uncertainty: the lifted joints' (the floor and the neighbours' spread,
    # scaled), NaN for the others; none with the lifting off
    assert off.depth_sd_mm is None and on.depth_sd_mm.shape == (len(seq.frames), len(jm.JOINT_NAMES))
    lifted = np.isin(np.arange(len(jm.JOINT_NAMES)), EVAL_IDX)
    assert np.all(on.depth_sd_mm[:, lifted] > 0) and np.isnan(on.depth_sd_mm[:, ~lifted]).all()
    assert np.all(on.depth_sd_mm[:, lifted] >= DepthLiftingConfig().sd_floor_mm)
    raw_config = DepthLiftingConfig(spread_scale=1.0, sd_floor_mm=0.0)
    raw = jm.track(seq.frames, camera=seq.camera, background=seq.background, initial_pose=init,
                   config=dataclasses.replace(fast, depth_lifting=raw_config)).depth_sd_mm[:, lifted]
    c = DepthLiftingConfig()
    np.testing.assert_allclose(on.depth_sd_mm[:, lifted], np.sqrt(c.sd_floor_mm ** 2 + (c.spread_scale * raw) ** 2),
                               rtol=1e-6)
    # in track.json, the lifted joints' only; read back with NaN for the others
    from jaxmocap.io.trackfile import read_track_json, write_track_json

    T = len(seq.frames)
    (tmp_path / "on").mkdir()
    (tmp_path / "off").mkdir()
    write_track_json(tmp_path / "on" / "track.json", on, np.arange(T), np.arange(T) / 25.0, meta={})
    record = json.loads((tmp_path / "on" / "track.json").read_text())["frames"][0]
    assert set(record["depth_sd_mm"]) == set(DEPTH_JOINTS)
    np.testing.assert_allclose(read_track_json(tmp_path / "on")["depth_sd_mm"], on.depth_sd_mm, atol=0.006)
    write_track_json(tmp_path / "off" / "track.json", off, np.arange(T), np.arange(T) / 25.0, meta={})
    assert "depth_sd_mm" not in read_track_json(tmp_path / "off")
    assert jax.tree_util.tree_structure(on.angles) == jax.tree_util.tree_structure(off.angles)
