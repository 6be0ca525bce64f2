"""The arm keypoint network (jaxmocap.armnet): its pieces against direct computations,
the file round trip and its errors, the shipped network's positions and depths on label
maps of the model's own rendering (poses it was not trained on), its fit's reproducibility under a seed,
the training set's arm-pose augmentation, the evaluation on a front end's labels, and the
tracker's options (the network on or off, another network's file)."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap import armnet
from jaxmocap.keypoints import KEYPOINT_ROWS

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))


def test_soft_argmax_finds_a_peak_and_the_mean_of_two():
    logits = jnp.full((2, 30, 40), -50.0)
    logits = logits.at[0, 3, 7].set(50.0)
    logits = logits.at[1, 10, 20].set(50.0).at[1, 20, 30].set(50.0)
    xy = np.asarray(armnet.soft_argmax(logits))
    np.testing.assert_allclose(xy[0], [7, 3], atol=1e-4)
    np.testing.assert_allclose(xy[1], [25, 15], atol=1e-4)


def test_encode_gives_one_plane_per_label_and_the_coordinates():
    lab = np.zeros((120, 160), np.int32)
    lab[10:20, 30:40] = 2
    lab[50, 60] = 4
    x = np.asarray(armnet.encode(lab))
    assert x.shape == (armnet.N_LABELS + 2, 120, 160)
    assert x[1].sum() == 100 and x[1, 15, 35] == 1 and x[3, 50, 60] == 1 and x[0].sum() == 0
    np.testing.assert_allclose(x[4, 0, [0, -1]], [-1, 1])
    np.testing.assert_allclose(x[5, [0, -1], 0], [-1, 1])


def test_input_labels_marks_the_unlabelled_silhouette_and_resizes():
    lab = np.zeros((240, 320), np.int32)
    fg = np.zeros((240, 320), bool)
    lab[100:120, 100:140] = 3
    fg[100:140, 100:140] = True
    x = armnet.input_labels(lab, fg)
    assert x.shape == (120, 160)
    assert (x == 3).sum() == 200 and (x == 4).sum() == 200 and set(np.unique(x)) == {0, 3, 4}


def test_each_depth_is_its_map_read_out_under_its_joints_heatmap():
    """With the depth maps made constant (zero weights, a bias per joint) the read-out
    gives each bias back whatever the heatmap; with a depth map equal to one input
    feature plane it gives that plane's mean under the joint's heatmap, computed here
    directly from the network's own layers."""
    import equinox as eqx

    net = armnet.ArmNet(jax.random.PRNGKey(5), width=8)
    lab = np.random.default_rng(1).integers(0, 5, (120, 160)).astype(np.int32)
    bias = jnp.array([0.3, -0.2, 0.1, 0.5])
    const = eqx.tree_at(lambda n: (n.depth.weight, n.depth.bias), net,
                        (jnp.zeros_like(net.depth.weight), bias[:, None, None]))
    np.testing.assert_allclose(np.asarray(armnet.predict(const, lab).depths), np.asarray(bias), atol=1e-6)
    # depth map j = feature plane j of the last layer: the expectation under heatmap DEPTH_ROWS[j]
    w = jnp.zeros_like(net.depth.weight).at[jnp.arange(4), jnp.arange(4)].set(1.0)
    picked = eqx.tree_at(lambda n: (n.depth.weight, n.depth.bias), net, (w, jnp.zeros((4, 1, 1))))
    x = armnet.encode(lab)
    for i in range(3):
        x = jax.nn.relu(net.convs[i](x))
    skip = x
    x = jax.nn.relu(net.convs[3](skip))
    x = jax.nn.relu(net.convs[4](x)) + x
    x = jax.nn.relu(net.convs[5](x)) + x
    x = jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)[:, :skip.shape[1], :skip.shape[2]]
    feat = np.asarray(jax.nn.relu(net.up(jnp.concatenate([x, skip], axis=0))), np.float64)
    logits = np.asarray(net.head(jnp.asarray(feat, jnp.float32)), np.float64)
    for j, row in enumerate(armnet.DEPTH_ROWS):
        p = np.exp(logits[row] - logits[row].max())
        p /= p.sum()
        assert np.isclose(float(armnet.predict(picked, lab).depths[j]), float((p * feat[j]).sum()), rtol=1e-4,
                          atol=1e-5)


def test_the_mirror_augmentation_swaps_the_sides_of_positions_and_depths():
    import fit_armnet

    class Mirror:  # an rng that always mirrors and makes the similarity transform the identity
        def uniform(self, lo=0.0, hi=1.0, size=None):
            if size is not None:
                return np.zeros(size)
            return 0.0 if (lo, hi) == (0.0, 1.0) else (1.0 if (lo, hi) == (0.85, 1.15) else 0.0)

    lab = np.zeros((120, 160), np.int32)
    lab[10, 20] = 2
    kp = np.arange(12, dtype=np.float32).reshape(6, 2)
    depths = np.array([0.1, 0.2, 0.3, 0.4], np.float32)
    out, kp2, d2 = fit_armnet.augment(Mirror(), lab, kp, depths)
    assert out[10, 159 - 20] == 2 and out.sum() == 2
    np.testing.assert_allclose(kp2[:, 0], 159 - kp[list(fit_armnet.MIRROR), 0], atol=1e-4)
    np.testing.assert_allclose(kp2[:, 1], kp[list(fit_armnet.MIRROR), 1], atol=1e-4)
    np.testing.assert_array_equal(d2, depths[[2, 3, 0, 1]])  # left and right elbow/wrist swapped


def test_a_saved_network_loads_and_predicts_the_same(tmp_path):
    net = armnet.ArmNet(jax.random.PRNGKey(3), width=8)
    path = tmp_path / "net.npz"
    armnet.save(path, net, dict(median_scale_px=2.0, note="test"))
    back = armnet.load(path)
    lab = np.random.default_rng(0).integers(0, 5, (120, 160)).astype(np.int32)
    for a, b in zip(armnet.predict(net, lab), armnet.predict(back, lab)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert armnet.load_info(path)["note"] == "test"
    with pytest.raises(ValueError, match="no file"):
        armnet.load(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, width=np.array(8), p00=np.zeros(3), info=np.array("{}"))
    with pytest.raises(ValueError, match="do not fit"):
        armnet.load(other)


def _model_label_maps(gesture, frames, with_depths=False):
    """Label maps (T, 120, 160) of the model's own rendering of a gesture, and the true
    keypoints (T, 6, 2) px at that size (and with ``with_depths`` the true relative
    depths (T, 4) of the elbows and wrists)."""
    from jaxmocap.lifting import lift_targets

    from jaxmocap.render.reference import render_labels_reference
    from jaxmocap.synth import gesture_trajectory

    cam = jm.Camera.default()
    wc = jm.camera.working_camera(cam, armnet.INPUT_SIZE)
    model = jm.default_model()
    angles, trans = gesture_trajectory(gesture, 165, 0)
    labels, truth, depths = [], [], []
    for t in frames:
        labels.append(np.asarray(render_labels_reference(angles[t], trans[t], model=model, camera=wc)))
        j = np.asarray(jm.joints_cam_mm(jnp.asarray(angles[t], jnp.float32), jnp.asarray(trans[t], jnp.float32)))
        truth.append(wc.project_np(j[list(KEYPOINT_ROWS)])[0])
        depths.append(np.asarray(lift_targets(j)))
    out = np.stack(labels).astype(np.int32), np.stack(truth)
    return out + (np.stack(depths),) if with_depths else out


def test_the_shipped_network_finds_the_arms_of_the_models_rendering():
    """The network was trained on the front end's segmentation of another renderer's
    avatar playing motion capture; the model's own hard label maps of the four gestures
    are another renderer and other motion."""
    info = armnet.load_info()
    assert info["takes"] > TRAINING_TAKES and info["median_scale_px"] > 0
    net = armnet.load()
    errors, truths, depth_errors, depths = [], [], [], []
    for g in ("raising_arms", "joy", "exclaiming", "asking"):
        labels, truth, true_depths = _model_label_maps(g, range(0, 165, 15), with_depths=True)
        out = armnet.predict_batch(net, labels)
        errors.append(np.linalg.norm(np.asarray(out.positions) - truth, axis=-1))
        truths.append(truth)
        depth_errors.append(np.abs(np.asarray(out.depths) - true_depths))
        depths.append(true_depths)
        assert np.all(np.asarray(out.scales) > 0) and np.all(np.asarray(out.depth_scales) > 0)
    err = np.concatenate(errors)  # (frames, 6) px at 160x120
    truth = np.concatenate(truths)
    print("mean error per joint (px):", err.mean(0).round(2))
    assert err[:, [0, 3]].mean() < SHOULDER_PX
    assert err[:, [1, 2, 4, 5]].mean() < ARM_PX
    # a network that ignores its input would be wherever the arms usually are
    mean_pose_error = np.linalg.norm(truth - truth.mean(0), axis=-1)
    print("the mean pose's wrists (px):", mean_pose_error[:, [2, 5]].mean().round(2))
    assert err[:, [2, 5]].mean() < 0.5 * mean_pose_error[:, [2, 5]].mean()
    # the depths (arm lengths): nearer than the truths' own mean depths (what a network
    # that ignores its input could at best give)
    depth_err, depths = np.concatenate(depth_errors), np.concatenate(depths)
    mean_depth_error = np.abs(depths - depths.mean(0)).mean()
    print("depth error (arm lengths):", depth_err.mean().round(3), "the mean depths':", mean_depth_error.round(3))
    assert depth_err.mean() < DEPTH_SHARE * mean_depth_error


def test_the_shipped_network_was_trained_on_allowed_takes_apart_from_the_development_set():
    from motion_data import check_allowed

    info = armnet.load_info()
    assert len(info["sources"]) == info["takes"] + info["held_out_takes"]
    assert len(info["left_out"]) >= 30 and not set(info["sources"]) & set(info["left_out"])
    for source in info["sources"]:
        check_allowed(source)  # raises on a reserved content
    assert "CC BY-NC 4.0" in info["credit"]


def test_the_fit_is_reproducible_under_a_seed(tmp_path):
    pytest.importorskip("optax")
    import fit_armnet

    rng = np.random.default_rng(0)
    d = tmp_path / "set"
    d.mkdir()
    labels, truth, depths = _model_label_maps("joy", range(0, 165, 20), with_depths=True)
    takes = []
    for i in range(3):
        np.savez(d / f"{i}.npz", labels=labels, true_labels=labels, keypoints=truth + rng.normal(0, 1, truth.shape),
                 depths=depths)
        takes.append(dict(source=f"t{i}.bvh", index=i, started=True, file=f"{i}.npz"))
    import json

    (d / "index.json").write_text(json.dumps(dict(credit="test", takes=takes)))
    outs = []
    for k in range(2):
        out = tmp_path / f"net{k}.npz"
        fit_armnet.main(["--set", str(d), "--out", str(out), "--steps", "3", "--batch", "4", "--width", "8"])
        outs.append(np.load(out))
    for name in outs[0].files:
        if name.startswith("p"):
            np.testing.assert_array_equal(outs[0][name], outs[1][name])
    assert not np.array_equal(outs[0]["p00"], np.asarray(armnet.ArmNet(jax.random.PRNGKey(0), 8).convs[0].weight))


def test_a_positions_only_set_leaves_the_depth_head_as_it_started(tmp_path):
    pytest.importorskip("optax")
    import json

    import fit_armnet

    labels, truth, depths = _model_label_maps("joy", range(0, 165, 40), with_depths=True)
    sets = []
    for name in ("plain", "arms"):
        d = tmp_path / name
        d.mkdir()
        np.savez(d / "0.npz", labels=labels, true_labels=labels, keypoints=truth, depths=depths)
        (d / "index.json").write_text(json.dumps(dict(credit="test", takes=[
            dict(source=f"{name}.bvh", index=0, started=True, file="0.npz")])))
        sets.append(str(d))
    start = armnet.ArmNet(jax.random.PRNGKey(0), 8)
    out = tmp_path / "net.npz"
    fit_armnet.main(["--set", *sets, "--positions-only", *sets, "--out", str(out), "--steps", "3", "--batch", "4",
                     "--width", "8"])
    net = armnet.load(out)
    assert armnet.load_info(out)["positions_only"] == sets
    for a, b in ((net.depth.weight, start.depth.weight), (net.depth_scale.weight, start.depth_scale.weight)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # no depth was learned
    assert not np.array_equal(np.asarray(net.convs[0].weight), np.asarray(start.convs[0].weight))
    # the loss leaves out the depths of frames whose depths are not learned, and only those
    L = jnp.asarray(labels[:2], jnp.int32)
    K, W = jnp.asarray(truth[:2]), jnp.ones((2, 6))
    D = jnp.asarray(depths[:2])
    off, on = jnp.zeros(2), jnp.ones(2)
    assert fit_armnet.loss_fn(start, L, K, W, D, off) == fit_armnet.loss_fn(start, L, K, W, D + 1.0, off)
    assert fit_armnet.loss_fn(start, L, K, W, D, on) != fit_armnet.loss_fn(start, L, K, W, D + 1.0, on)


def test_the_tracker_option_gives_every_observation_the_networks_keypoints():
    from jaxmocap.observation import observation_from_class_map

    labels, truth = _model_label_maps("raising_arms", [60])
    detector = armnet.ArmKeypoints()
    kp = detector(observation_from_class_map(labels[0]))
    assert kp.shape == (6, 3) and np.all((kp[:, 2] > 0) & (kp[:, 2] <= 1))
    # at twice the size the positions double (pixel centres kept)
    big = np.repeat(np.repeat(labels[0], 2, 0), 2, 1)
    kp2 = detector(observation_from_class_map(big))
    np.testing.assert_allclose(kp2[:, :2], (kp[:, :2] + 0.5) * 2 - 0.5, atol=1e-3)
    # the depths (arm lengths) do not depend on the resolution
    r1, r2 = detector.read(observation_from_class_map(labels[0])), detector.read(observation_from_class_map(big))
    np.testing.assert_array_equal(r1.keypoints, kp)
    assert r1.depths.shape == (4,) and np.isfinite(r1.depths).all() and np.all(r1.depth_scales > 0)
    np.testing.assert_allclose(r2.depths, r1.depths, atol=1e-6)
    assert jm.TrackerConfig().arm_keypoints == ARM_KEYPOINTS_DEFAULT


SHOULDER_PX = 4.0
DEPTH_SHARE = 0.85
ARM_PX = 8.0
ARM_KEYPOINTS_DEFAULT = True
TRAINING_TAKES = 100


def test_the_arm_pose_augmentation_moves_only_the_arms_smoothly_inside_table_2_1():
    import keypoint_set
    from jaxmocap.body import ANGLE_MAX_RAD, ANGLE_MIN_RAD
    from jaxmocap.synth import gesture_trajectory

    angles, _ = gesture_trajectory("joy", 120, 0)
    angles = np.asarray(angles, np.float64)
    arms = sorted(sum(keypoint_set.ARM_ANGLE_ROWS, ()))
    rest = [k for k in range(angles.shape[1]) if k not in arms]
    out = keypoint_set.drawn_arm_poses(angles, np.random.default_rng(1))
    np.testing.assert_array_equal(out, keypoint_set.drawn_arm_poses(angles, np.random.default_rng(1)))
    np.testing.assert_array_equal(out[:, rest], angles[:, rest])
    assert np.all(out >= ANGLE_MIN_RAD - 1e-12) and np.all(out <= ANGLE_MAX_RAD + 1e-12)
    assert np.degrees(np.abs(out[:, arms] - angles[:, arms]).mean()) > 10.0
    # smooth: no step larger than a smoothstep's steepest over the shortest gap, beyond the take's own
    span = ANGLE_MAX_RAD[arms] - ANGLE_MIN_RAD[arms]
    bound = 1.5 * 2 * span / keypoint_set.ARM_POSE_GAP_FRAMES[0] + np.abs(np.diff(angles[:, arms], axis=0)).max(0)
    assert np.all(np.abs(np.diff(out[:, arms], axis=0)) <= bound + 1e-9)
    # over many windows the shoulders reach most of their range, which the takes' walks do not
    flexion = np.concatenate([keypoint_set.drawn_arm_poses(angles, np.random.default_rng(s))[:, 6]
                              for s in range(20)])
    lo, hi = np.percentile(flexion, [5, 95])
    assert hi - lo > 0.6 * (ANGLE_MAX_RAD[6] - ANGLE_MIN_RAD[6])


def test_smoothstep_path_passes_its_keyframes_at_rest():
    import keypoint_set

    times = np.array([0.0, 4.0, 10.0])
    values = np.array([[0.0, 1.0], [2.0, -1.0], [1.0, 0.0]])
    path = keypoint_set.smoothstep_path(times, values, 11)
    np.testing.assert_allclose(path[[0, 4, 10]], values)
    np.testing.assert_allclose(path[2], values[:2].mean(0))  # halfway between two keys, halfway between the values
    step = np.diff(path, axis=0)
    assert np.all(np.abs(step[[0, 3, 4, 9]]) < np.abs(step[[1, 2, 6, 7]]).max(0))  # slow near the keys


def test_the_tracker_reads_a_given_network_file(tmp_path):
    from jaxmocap.observation import observation_from_class_map

    with pytest.raises(ValueError, match="arm_network: no file"):
        jm.TrackerConfig(arm_network=str(tmp_path / "missing.npz"))
    other = tmp_path / "other.npz"
    armnet.save(other, armnet.ArmNet(jax.random.PRNGKey(5), width=8), dict(median_scale_px=2.0))
    labels, _ = _model_label_maps("raising_arms", [60])
    obs = observation_from_class_map(labels[0])
    shipped = jm.Session(camera=jm.Camera.default(), config=jm.TrackerConfig(progress=False))._arm_keypoints
    given = jm.Session(camera=jm.Camera.default(),
                       config=jm.TrackerConfig(arm_network=str(other), progress=False))._arm_keypoints
    np.testing.assert_array_equal(given(obs), armnet.ArmKeypoints(other)(obs))
    assert not np.allclose(given(obs), shipped(obs))


def test_the_evaluation_scores_the_networks_positions_and_depths_against_the_truth():
    import fit_armnet
    from keypoint_set import frontend_labels
    from jaxmocap.keypoints import KEYPOINT_ROWS, scale_keypoints
    from jaxmocap.lifting import lift_targets
    from jaxmocap.synth import make_sequence

    seq = make_sequence("asking", seed=3, first_frames=5)
    net = armnet.load()
    r = fit_armnet.clip_errors(net, seq)
    assert r["started"] and len(r["error_px"]) == 6 and len(r["depth_error"]) == 4
    labels, _, start = frontend_labels(seq)
    out = armnet.predict_batch(net, labels.astype(np.int32))
    joints = np.asarray(seq.joints)[start:]
    true_px, _ = seq.camera.project_np(joints[:, list(KEYPOINT_ROWS)])
    pos = scale_keypoints(np.asarray(out.positions), armnet.INPUT_SIZE, seq.camera.size)
    np.testing.assert_allclose(r["error_px"], np.linalg.norm(pos - true_px, axis=-1).mean(0), rtol=1e-6)
    truth = np.asarray(lift_targets(np.asarray(joints, np.float32)))
    np.testing.assert_allclose(r["depth_error"], np.abs(np.asarray(out.depths) - truth).mean(0), rtol=1e-6)
    assert r["mean_depth_error"] == pytest.approx(np.mean(r["depth_error"]))
