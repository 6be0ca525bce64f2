"""The 2-D keypoint term (jaxmocap.keypoints): the cost against its NumPy reference, the
MediaPipe mapping, the checks, the resolution change, and the term in the registration."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.keypoints import (KEYPOINT_JOINTS, KEYPOINT_ROWS, MEDIAPIPE_LANDMARKS, check_keypoints,
                                from_mediapipe, keypoint_cost, keypoint_cost_reference, model_keypoints_px,
                                scale_keypoints)
from jaxmocap.observation import observation_from_class_map
from jaxmocap.register import RegistrationConfig, register_frame
from jaxmocap.render import RenderConfig
from jaxmocap.render.reference import render_labels_reference
from test_register import CAM, MODEL, T0, pose  # the registration tests' camera, model and pose


def true_keypoints(a, t, conf=1.0):
    j = np.asarray(jm.joints_cam_mm(jnp.asarray(a, jnp.float32), jnp.asarray(t, jnp.float32)))
    uv, _ = CAM.project_np(j[list(KEYPOINT_ROWS)])
    return np.concatenate([uv, np.full((len(uv), 1), conf)], -1).astype(np.float32)


def test_keypoint_joints_are_the_arms_of_joint_names():
    assert [jm.JOINT_NAMES[r] for r in KEYPOINT_ROWS] == list(KEYPOINT_JOINTS)
    assert KEYPOINT_JOINTS == ("l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")


def test_keypoint_cost_matches_the_reference(rng):
    from conftest import random_valid_angles

    angles = random_valid_angles(rng, 5, margin_frac=0.1)
    trans = T0 + rng.normal(0, 30, (5, 3))
    kp = true_keypoints(pose(), T0)
    kp[:, :2] += rng.normal(0, 6.0, (len(kp), 2))
    kp[:, 2] = [1.0, 0.5, 0.0, 0.9, 0.2, 1.0]  # one joint missed
    points = jnp.asarray(np.concatenate([angles, trans], -1), jnp.float32)
    fast = np.asarray(keypoint_cost(model_keypoints_px(points, CAM, None, MODEL.proportions), jnp.asarray(kp), 4.0))
    ref = [keypoint_cost_reference(a, t, kp, camera=CAM, proportions=MODEL.proportions, scale_px=4.0)
           for a, t in zip(angles, trans)]
    np.testing.assert_allclose(fast, ref, rtol=1e-4, atol=1e-6)
    assert np.all((fast > 0) & (fast < 1))
    # the true pose costs (almost) nothing; a frame without detections costs nothing
    exact = jnp.asarray(true_keypoints(pose(), T0))
    q = jnp.asarray(np.concatenate([pose(), T0]), jnp.float32)
    assert float(keypoint_cost(model_keypoints_px(q, CAM, None, MODEL.proportions), exact, 4.0)) < 1e-3
    assert float(keypoint_cost(model_keypoints_px(points, CAM, None, MODEL.proportions)[0],
                               exact.at[:, 2].set(0.0), 4.0)) == 0.0


def test_from_mediapipe_picks_the_arm_landmarks_and_the_subjects_left():
    T = 3
    img = np.zeros((T, 33, 2))
    img[..., 0] = np.arange(33)  # x = the landmark's index (+ 0.5: MediaPipe's corner origin)
    img[..., 0] += 0.5
    img[..., 1] = 10 * np.arange(T)[:, None]
    vis = np.full((T, 33), 0.8)
    vis[:, 15] = 1.7  # MediaPipe's visibilities are logits squashed to [0, 1]; clipped
    k = from_mediapipe(img, vis, detected=np.array([True, False, True]))
    assert k.shape == (T, len(KEYPOINT_JOINTS), 3)
    np.testing.assert_allclose(k[0, :, 0], [11, 13, 15, 12, 14, 16])  # left (11, 13, 15) first
    assert MEDIAPIPE_LANDMARKS == (11, 13, 15, 12, 14, 16)
    np.testing.assert_allclose(k[2, :, 1], 19.5)
    np.testing.assert_allclose(k[[0, 2], :, 2], [[0.8, 0.8, 1.0, 0.8, 0.8, 0.8]] * 2)
    assert np.all(k[1, :, 2] == 0)  # no person found in frame 1
    with pytest.raises(ValueError, match=r"\(T, 33, 2\)"):
        from_mediapipe(img[:, :17], vis[:, :17])


def test_check_keypoints_says_what_is_wrong():
    good = np.tile(true_keypoints(pose(), T0), (4, 1, 1))
    assert check_keypoints(good, 4).shape == (4, 6, 3)
    assert check_keypoints(good[0]).shape == (1, 6, 3)  # one frame's (K, 3)
    with pytest.raises(ValueError, match=r"expected \(T, 6, 3\).*l_shoulder"):
        check_keypoints(good[:, :4])
    with pytest.raises(ValueError, match="4 frames of keypoints for 5 frames"):
        check_keypoints(good, 5)
    bad = good.copy()
    bad[2, 4, 2] = 1.5
    with pytest.raises(ValueError, match=r"confidences must be .* \[0, 1\]"):
        check_keypoints(bad)
    bad = good.copy()
    bad[2, 4, 0] = np.nan
    with pytest.raises(ValueError, match="frame 2, r_elbow: a NaN.*set its confidence to 0"):
        check_keypoints(bad)
    bad[2, 4, 2] = 0.0  # missed: its position does not matter
    out = check_keypoints(bad)
    assert np.isfinite(out).all() and out[2, 4, 0] == 0.0


def test_scale_keypoints_follows_the_scaled_camera():
    big = CAM.scaled(320, 240)
    j = np.asarray(jm.joints_cam_mm(jnp.asarray(pose(), jnp.float32), jnp.asarray(T0, jnp.float32)))
    uv_big, _ = big.project_np(j[list(KEYPOINT_ROWS)])
    full = np.concatenate([uv_big, np.full((6, 1), 0.7)], -1)
    moved = scale_keypoints(full, big.size, CAM.size)
    np.testing.assert_allclose(moved[:, :2], true_keypoints(pose(), T0)[:, :2], atol=1e-3)
    np.testing.assert_allclose(moved[:, 2], full[:, 2], atol=1e-6)
    np.testing.assert_allclose(scale_keypoints(moved, CAM.size, big.size), full, atol=1e-3)


@pytest.fixture(scope="module")
def ideal_obs():
    return observation_from_class_map(render_labels_reference(pose(), T0, model=MODEL, camera=CAM))


def test_registration_with_keypoints_recovers_an_arm_better_and_ignores_missed_ones(ideal_obs):
    # the silhouette of pose() and its true keypoints; the left arm starts off (elbow 35
    # degrees more flexed, 8 and 22 px off in the image; or 30 degrees less flexed and the
    # shoulder 20 degrees forward): the short registration brings it nearer with the
    # keypoints than without, over the two starts; with every confidence 0 the result is
    # the one without keypoints
    kp = true_keypoints(pose(), T0)
    starts = [np.asarray(jm.clip_angles(pose() + jm.degrees(**d)))
              for d in (dict(l_elbow_flexion=35, l_shoulder_abduct=-15),
                        dict(l_elbow_flexion=-30, l_shoulder_flexion=20))]
    cfg = RegistrationConfig(region_iters=120, edge_iters=40, arm_proposals=0, pose_prior_weight=0.0,
                             keypoint_weight=1.0, keypoint_scale_px=8.0)
    run = jax.jit(lambda a, t, o: register_frame(a, t, o, model=MODEL, camera=CAM, cfg=cfg,
                                                 render_config=RenderConfig()))

    def arm_px(res):  # l_elbow, l_wrist
        k = model_keypoints_px(jnp.concatenate([res.angles, res.translation]), CAM, None, MODEL.proportions)
        return float(np.linalg.norm(np.asarray(k)[1:3] - kp[1:3, :2], axis=-1).mean())

    plain = [run(a0, T0, ideal_obs) for a0 in starts]
    keyed = [run(a0, T0, ideal_obs.with_keypoints(kp)) for a0 in starts]
    missed = run(starts[0], T0, ideal_obs.with_keypoints(kp * np.array([1.0, 1.0, 0.0], np.float32)))
    np.testing.assert_allclose(np.asarray(missed.angles), np.asarray(plain[0].angles), atol=1e-5)
    p_px, k_px = [arm_px(r) for r in plain], [arm_px(r) for r in keyed]
    assert min(p_px) > 2.5  # from 15 px and more
    assert sum(k_px) < 0.7 * sum(p_px) and all(k < p for k, p in zip(k_px, p_px)), (p_px, k_px)


def test_load_keypoints_reads_both_forms_and_names_what_is_wrong(tmp_path):
    from jaxmocap.keypoints import load_keypoints

    kp = np.tile(true_keypoints(pose(), T0), (3, 1, 1))
    np.savez(tmp_path / "kp.npz", keypoints=kp)
    np.testing.assert_allclose(load_keypoints(tmp_path / "kp.npz"), kp)
    img = np.zeros((3, 33, 2))
    img[..., 0] = np.arange(33) + 0.5
    np.savez(tmp_path / "mp.npz", **{"0_image": img, "0_visibility": np.ones((3, 33)),
                                     "0_detected": np.array([True, True, False])})
    k = load_keypoints(tmp_path / "mp.npz")
    np.testing.assert_allclose(k[0, :, 0], MEDIAPIPE_LANDMARKS)
    assert np.all(k[2, :, 2] == 0)
    with pytest.raises(ValueError, match="no file"):
        load_keypoints(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_keypoints(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", frames=np.zeros(3))
    with pytest.raises(ValueError, match="neither a 'keypoints' array.*it has frames"):
        load_keypoints(tmp_path / "other.npz")
    np.savez(tmp_path / "bad.npz", keypoints=kp[:, :5])
    with pytest.raises(ValueError, match=r"expected \(T, 6, 3\)"):
        load_keypoints(tmp_path / "bad.npz")


class _RecordingSession:
    """Records what track_source pushes; tracks nothing."""

    def __init__(self):
        self.pushed = []
        self.config = jm.TrackerConfig()

    def push(self, image, keypoints=None):
        self.pushed.append(None if keypoints is None else np.asarray(keypoints))
        return None  # "no face yet": track_source goes on to the next frame

    def track(self, offline_smoothing_frames=0.0):
        return None


def test_track_source_pushes_each_frame_with_its_keypoints_row(tmp_path):
    from jaxmocap.io import open_source, track_source
    from jaxmocap.synth import make_sequence

    path = tmp_path / "seq.npz"
    jm.save_sequence(path, make_sequence("joy", seed=0, n_frames=4))
    kp = np.tile(true_keypoints(pose(), T0), (4, 1, 1))
    kp[:, :, 0] += np.arange(4)[:, None]  # each frame's row told apart
    source = open_source(path, note=lambda m: None)
    source.prepare()
    session = _RecordingSession()
    track_source(source, session, progress=False, note=lambda m: None, keypoints=kp)
    assert len(session.pushed) == 4
    np.testing.assert_allclose(np.stack(session.pushed), kp)
    source = open_source(path, note=lambda m: None)
    source.prepare()
    with pytest.raises(RuntimeError, match="the keypoints have 2 rows.*frame 2 has none"):
        track_source(source, _RecordingSession(), progress=False, note=lambda m: None, keypoints=kp[:2])


def test_track_checks_the_keypoints_before_tracking():
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=0, n_frames=3)
    kp = np.tile(true_keypoints(pose(), T0), (3, 1, 1))
    with pytest.raises(ValueError, match="2 frames of keypoints for 3 frames"):
        jm.track(seq.frames, camera=seq.camera, background=seq.background, keypoints=kp[:2])
    obs = [observation_from_class_map(render_labels_reference(pose(), T0, model=MODEL, camera=CAM))] * 3
    with pytest.raises(ValueError, match="Observation.with_keypoints"):
        jm.track(seq.frames, camera=seq.camera, observations=obs, keypoints=kp)


@pytest.mark.parametrize("make, match", [
    (lambda: RegistrationConfig(keypoint_weight=-1.0), "RegistrationConfig.keypoint_weight"),
    (lambda: RegistrationConfig(keypoint_weight=float("nan")), "RegistrationConfig.keypoint_weight"),
    (lambda: RegistrationConfig(keypoint_scale_px=0.0), "RegistrationConfig.keypoint_scale_px"),
    (lambda: jm.ParticleFilterConfig(keypoint_weight=True), "ParticleFilterConfig.keypoint_weight"),
    (lambda: jm.ParticleFilterConfig(keypoint_scale_px=-2.0), "ParticleFilterConfig.keypoint_scale_px"),
])
def test_keypoint_settings_are_checked(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_session_that_had_keypoints_gives_later_frames_zero_confidence_ones(ideal_obs):
    # so that its compiled step keeps one structure (an observation with keypoints)
    big = CAM.scaled(320, 240)
    session = jm.Session(camera=big, config=jm.TrackerConfig(working_size=(160, 120), progress=False))
    assert session._with_keypoints(ideal_obs, None).keypoints is None  # none given yet: as before
    full = np.concatenate([big.project_np(np.asarray(jm.joints_cam_mm(
        jnp.asarray(pose(), jnp.float32), jnp.asarray(T0, jnp.float32)))[list(KEYPOINT_ROWS)])[0],
        np.ones((6, 1))], -1)
    keyed = session._with_keypoints(ideal_obs, full)
    np.testing.assert_allclose(np.asarray(keyed.keypoints)[:, :2], true_keypoints(pose(), T0)[:, :2], atol=1e-3)
    later = session._with_keypoints(ideal_obs, None)
    assert later.keypoints is not None and np.all(np.asarray(later.keypoints)[:, 2] == 0)
    assert jax.tree_util.tree_structure(later) == jax.tree_util.tree_structure(keyed)
