"""jaxmocap.track end to end on a short synthetic sequence, and its input checks."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.synth import make_sequence
from jaxmocap.filter import ParticleFilterConfig
from jaxmocap.track import Session, TrackerConfig, TrackingError, check_frames, track

FAST = TrackerConfig(registration=jm.RegistrationConfig(region_iters=40, edge_iters=20), progress=False)
PF = dataclasses.replace(FAST, particle_filter=ParticleFilterConfig(n_particles=48))
#: the front end the golden tracks were recorded with (before FrontendConfig.new_edge_gradient
#: and luminance_threshold)
THESIS_FRONTEND = jm.FrontendConfig(new_edge_gradient=0.0, luminance_threshold=0.0)
#: and the registration (before RegistrationConfig.pose_prior_weight), its estimates as
#: they are (before TrackerConfig.depth_lifting, output_smoothing, offline_smoothing_frames and arm_keypoints)
GOLDEN_FAST = dataclasses.replace(FAST, frontend=THESIS_FRONTEND, output_smoothing=0.0, offline_smoothing_frames=0.0,
                                  depth_lifting=None, arm_keypoints=False,
                                  registration=dataclasses.replace(FAST.registration, pose_prior_weight=0.0))
#: and the filter (before the ablation's defaults: partitioned sampling on, no moves, no prior)
GOLDEN_FILTER = ParticleFilterConfig.thesis(n_particles=48)
GOLDEN_PF = dataclasses.replace(PF, particle_filter=GOLDEN_FILTER, frontend=THESIS_FRONTEND,
                                registration=GOLDEN_FAST.registration, output_smoothing=0.0,
                                offline_smoothing_frames=0.0, depth_lifting=None, arm_keypoints=False)
GOLDEN = Path(__file__).parent / "data" / "golden_tracks.npz"


@pytest.fixture(scope="module")
def seq():
    return make_sequence("raising_arms", seed=1, first_frames=6)


@pytest.fixture(scope="module")
def tracked(seq):
    return track(seq.frames, camera=seq.camera, background=seq.background, config=GOLDEN_FAST,
                 initial_pose=(seq.angles[0], seq.translation[0]))


def test_track_end_to_end_from_given_pose(seq, tracked):
    T = seq.n_frames
    assert tracked.angles.shape == (T, 20) and tracked.translation.shape == (T, 3)
    assert tracked.joints.shape == (T, len(jm.JOINT_NAMES), 3)
    assert tracked.region_residual.shape == (T,) and np.isfinite(tracked.edge_residual).all()
    assert jm.within_limits(tracked.angles).all()
    err = tracked.errors(seq)
    # a different body (the avatar, uncalibrated) and the real front end: the image
    # projection is followed within a few pixels; depth drifts (see the README's results)
    assert err.mean_2d_px < 5, err.summary()
    assert err.mean_3d_mm < 200, err.summary()
    assert np.all(tracked.region_residual < 1.2)


def test_track_with_ideal_observations_is_accurate(seq):
    obs = [jm.observation_from_class_map(c) for c in seq.class_maps]
    tr = track(seq.frames, camera=seq.camera, config=FAST, initial_pose=(seq.angles[0], seq.translation[0]),
               observations=obs)
    err = tr.errors(seq)
    assert err.mean_3d_mm < 60 and err.mean_2d_px < 2.5, err.summary()


def test_time_budget_takes_the_iterations_from_the_shipped_curve(seq):
    from jaxmocap.allocation import AllocationCurve

    curve = AllocationCurve.load_default()
    obs = [jm.observation_from_class_map(c) for c in seq.class_maps[:2]]
    for budget_ms in (20.0, 150.0):
        cfg = dataclasses.replace(FAST, time_budget_ms=budget_ms)
        tr = track(seq.frames[:2], camera=seq.camera, config=cfg, initial_pose=(seq.angles[0], seq.translation[0]),
                   observations=obs)
        x, y = curve.allocate(budget_ms)
        reg = tr.config.registration
        assert (reg.region_iters, reg.edge_iters) == (int(round(x)), int(round(y)))
        assert tr.config.time_budget_ms == budget_ms
        # the split spends the budget: rho_R x + rho_E y = budget (up to rounding)
        spent = reg.region_iters * curve.rho_region_ms + reg.edge_iters * curve.rho_edge_ms
        assert abs(spent - budget_ms) <= curve.rho_region_ms + curve.rho_edge_ms


def test_track_at_another_frame_size_returns_camera_frame_mm(seq, tracked):
    big = make_sequence("raising_arms", seed=1, first_frames=3, width=320, height=240)
    tr = track(big.frames, camera=big.camera, background=big.background, config=FAST,
               initial_pose=(big.angles[0], big.translation[0]))
    err = tr.errors(big)
    assert err.mean_3d_mm < 200, err.summary()
    # 2-D error is measured in the given (320x240) camera: twice the working pixels
    assert err.mean_2d_px < 10, err.summary()


def test_bad_inputs(seq):
    cam = seq.camera
    with pytest.raises(ValueError, match="zero frames"):
        track(np.zeros((0, 120, 160, 3), np.uint8), camera=cam)
    with pytest.raises(ValueError, match="grey"):
        check_frames(np.zeros((2, 120, 160), np.uint8))
    with pytest.raises(ValueError, match="camera is"):
        check_frames(np.zeros((2, 60, 80, 3), np.uint8), cam)
    with pytest.raises(ValueError, match="different sizes"):
        check_frames([np.zeros((120, 160, 3), np.uint8), np.zeros((60, 80, 3), np.uint8)])
    with pytest.raises(ValueError, match="uint8"):
        check_frames(np.zeros((2, 120, 160, 3), np.float32))
    bad = seq.angles[0].copy()
    bad[12] = 0.5  # elbow hyper-extended
    with pytest.raises(ValueError, match="l_elbow_flexion"):
        track(seq.frames, camera=cam, background=seq.background, config=FAST, initial_pose=(bad, seq.translation[0]))
    bad[12] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        track(seq.frames, camera=cam, background=seq.background, config=FAST, initial_pose=(bad, seq.translation[0]))
    with pytest.raises(ValueError, match="calibration is off"):
        track(seq.frames, camera=cam, background=seq.background, config=dataclasses.replace(FAST, calibrate=False))


def test_failure_midway_keeps_what_was_tracked(seq):
    obs = [jm.observation_from_class_map(c) for c in seq.class_maps[:3]]

    class Flaky(list):
        def __getitem__(self, i):
            if i == 2:
                raise RuntimeError("camera unplugged")
            return list.__getitem__(self, i)

    with pytest.raises(TrackingError, match="frame 2") as ei:
        track(seq.frames[:3], camera=seq.camera, config=FAST, initial_pose=(seq.angles[0], seq.translation[0]),
              observations=Flaky(obs))
    assert ei.value.partial.n_frames == 2 and np.isfinite(ei.value.partial.joints).all()
    assert ei.value.frame == 2 and not ei.value.interrupted


@pytest.fixture(scope="module")
def pf_tracked(seq):
    return track(seq.frames[:4], camera=seq.camera, background=seq.background, config=GOLDEN_PF,
                 initial_pose=(seq.angles[0], seq.translation[0]))


def test_particle_filter_tracker(seq, pf_tracked, tracked, tmp_path):
    err = pf_tracked.errors(seq)
    assert pf_tracked.angles.shape == (4, 20) and err.mean_3d_mm < 100, err.summary()
    # the per-joint uncertainty: a covariance per joint and frame, symmetric, PSD, in track.json
    from jaxmocap.io.trackfile import read_track_json, write_track_json

    cov = pf_tracked.joints_cov_mm2
    assert cov.shape == (4, len(jm.JOINT_NAMES), 3, 3) and tracked.joints_cov_mm2 is None
    np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-5, atol=1e-4)
    assert np.linalg.eigvalsh(cov).min() > -1e-3 and pf_tracked.joints_std_mm[:, jm.JOINT_NAMES.index("l_wrist")].max() > 0
    write_track_json(tmp_path / "track.json", pf_tracked, np.arange(4), np.arange(4) / 25.0, meta={})
    np.testing.assert_allclose(read_track_json(tmp_path)["joints_cov_mm2"], cov, atol=0.006)


def _same_as_golden(tr, name):
    g = np.load(GOLDEN)
    n = len(g[f"{name}_angles"])
    assert tr.n_frames == n
    np.testing.assert_allclose(tr.angles, g[f"{name}_angles"], atol=1e-5, err_msg=name)
    np.testing.assert_allclose(tr.translation, g[f"{name}_translation"], atol=1e-3, err_msg=name)
    np.testing.assert_allclose(tr.region_residual, g[f"{name}_F"], atol=1e-5, err_msg=name)
    np.testing.assert_allclose(tr.edge_residual, g[f"{name}_D"], atol=1e-4, err_msg=name)
    np.testing.assert_allclose(tr.shape, g[f"{name}_shape"], atol=1e-6, err_msg=name)


def test_the_step_loop_gives_the_tracks_recorded_before_it(tracked, pf_tracked):
    # tests/data/golden_tracks.npz: recorded by tests/data/record_golden_tracks.py with the
    # per-frame loop track() had before the trackers became init/step objects (and its
    # front end: THESIS_FRONTEND), which the step loop reproduced; recorded again with the
    # step loop when the renderer's structure and its spans changed (tests/data/README.md)
    _same_as_golden(tracked, "registration")
    _same_as_golden(pf_tracked, "particle_filter")


@pytest.mark.parametrize("config", [GOLDEN_FAST, GOLDEN_PF], ids=["registration", "particle_filter"])
def test_a_session_fed_frame_by_frame_is_track(seq, tracked, pf_tracked, config):
    whole = tracked if config is GOLDEN_FAST else pf_tracked
    session = Session(camera=seq.camera, background=seq.background, config=config,
                      initial_pose=(seq.angles[0], seq.translation[0]))
    for k in range(whole.n_frames):
        est = session.push(seq.frames[k])
        np.testing.assert_array_equal(est.angles, whole.angles[k])
        assert est.seconds > 0
    part = session.track()
    np.testing.assert_array_equal(part.joints, whole.joints)
    np.testing.assert_array_equal(part.edge_residual, whole.edge_residual)


def test_one_compiled_program_per_distinct_program(seq, tracked):
    """Configs that differ only in what a program does not compile in (iteration counts,
    progress, mistrack criteria) share its compilation; a second run compiles nothing."""
    from jaxmocap.trackers import particle, registration

    init = (seq.angles[0], seq.translation[0])
    n_reg = registration._register_program._cache_size()
    n_pf = particle._filter_program._cache_size()
    other = dataclasses.replace(FAST, registration=dataclasses.replace(FAST.registration, region_iters=7, edge_iters=3),
                                mistrack=jm.MistrackCriteria(lost_mm=50.0))
    for cfg in (GOLDEN_FAST, other, FAST):
        track(seq.frames[:2], camera=seq.camera, background=seq.background, config=cfg, initial_pose=init)
    assert registration._register_program._cache_size() == n_reg  # the module's run compiled it already
    assert particle._filter_program._cache_size() == n_pf
    assert n_reg >= 1 and n_pf >= 1
    # what keys the program: the compiled part of the config (a setting it compiles in
    # makes another key, an iteration count does not)
    moved = dataclasses.replace(FAST.registration, simplex_factor=2.0)
    assert moved.compiled() != FAST.registration.compiled() and hash(moved.compiled()) is not None
    assert other.registration.compiled() == FAST.registration.compiled()


def test_track_calibrates_with_the_configs_calibration_settings(seq, monkeypatch):
    import importlib

    from jaxmocap.calibrate import CalibrationConfig

    calib_module = importlib.import_module("jaxmocap.calibrate")
    seen = {}

    class Stop(Exception):
        pass

    def fake_calibrate(obs, *, camera, model, shape=None, config=CalibrationConfig()):
        seen["config"] = config
        raise Stop

    monkeypatch.setattr(calib_module, "calibrate", fake_calibrate)
    wanted = CalibrationConfig(start_pose="cactus")
    with pytest.raises(Stop):
        track(seq.frames[:2], camera=seq.camera, background=seq.background,
              config=dataclasses.replace(FAST, calibration=wanted))
    assert seen["config"] == wanted


@pytest.mark.parametrize("source, searches", [("silhouette", 3), ("detector", 1)])
def test_a_start_whose_silhouette_head_has_no_head_in_it_searches_the_face_again(seq, monkeypatch, source,
                                                                                  searches):
    """Where the calibration finds no head in the segmentation learned from a head the
    silhouette suggested, the next frame searches for the face again; a detector's face
    is kept (the next frames may show the head)."""
    import importlib

    from jaxmocap.calibrate import CalibrationError
    from jaxmocap.frontend import Frontend

    calib_module = importlib.import_module("jaxmocap.calibrate")
    (u, v), _ = seq.camera.project_np(seq.joints[0, jm.JOINT_NAMES.index("skullbase")])
    box = (int(u) - 8, int(v) - 22, 16, 16)
    searched = []

    def fake_find_face(self, frame, full_resolution=None):
        searched.append(1)
        self._search.source = source
        return box

    def no_head(obs, **kw):
        raise CalibrationError("no head found in the first frame's segmentation")

    monkeypatch.setattr(Frontend, "find_face", fake_find_face)
    monkeypatch.setattr(calib_module, "calibrate", no_head)
    session = Session(camera=seq.camera, background=seq.background, config=FAST)
    assert [session.push(f) for f in seq.frames[:3]] == [None] * 3
    assert len(searched) == searches
    assert "no head found" in session._start_problem


def test_a_given_initial_pose_starts_on_the_first_frame_without_a_detected_face(seq, tracked, monkeypatch):
    """The initial pose is the first frame's: where the face detector finds nothing there,
    the posed head's projection stands in for the face box, and tracking starts on frame 0
    (not on a later frame with the first frame's pose)."""
    from jaxmocap.frontend import Frontend

    monkeypatch.setattr(Frontend, "find_face", lambda self, frame, full_resolution=None: None)
    session = Session(camera=seq.camera, background=seq.background, config=GOLDEN_FAST,
                      initial_pose=(seq.angles[0], seq.translation[0]))
    assert session.push(seq.frames[0]) is not None and session.frame_index == [0]
    x, y, w, h = session.frontend.learned.face_box
    assert session.working_camera == seq.camera  # (so the box and the projection share pixels)
    (u, v), _ = seq.camera.project_np(seq.joints[0, jm.JOINT_NAMES.index("skullbase")])
    assert w > 3 and h > 3 and x <= u <= x + w and y < v <= y + 1.5 * h  # the head, above the skull base
    # without a pose the search goes on
    session = Session(camera=seq.camera, background=seq.background, config=GOLDEN_FAST)
    assert session.push(seq.frames[0]) is None


def test_output_smoothing_reports_the_smoothed_estimates_and_tracks_as_before(seq, tracked):
    # the tracker goes on from its own estimates: the smoothed track is the exponential
    # smoothing of the unsmoothed one, frame by frame, its joints by forward kinematics
    s = 0.5
    smooth = track(seq.frames, camera=seq.camera, background=seq.background,
                   config=dataclasses.replace(GOLDEN_FAST, output_smoothing=s),
                   initial_pose=(seq.angles[0], seq.translation[0]))
    expect = tracked.angles.copy()
    for k in range(1, len(expect)):
        expect[k] = (1 - s) * tracked.angles[k] + s * expect[k - 1]
    np.testing.assert_allclose(smooth.angles, expect, atol=1e-9)
    np.testing.assert_array_equal(smooth.region_residual, tracked.region_residual)
    fk = np.stack([np.asarray(jm.joints_cam_mm(a.astype(np.float32), t.astype(np.float32), smooth.shape.astype(np.float32)))
                   for a, t in zip(smooth.angles, smooth.translation)])
    np.testing.assert_allclose(smooth.joints, fk, atol=1e-3)
    jitter = lambda j: np.linalg.norm(np.diff(j, 2, axis=0), axis=-1).mean()  # noqa: E731
    assert jitter(smooth.joints) < 0.8 * jitter(tracked.joints)
    for bad in (-0.1, 1.0, True, "0.5"):
        with pytest.raises(ValueError, match="output_smoothing"):
            TrackerConfig(output_smoothing=bad)


def test_offline_smoothing_reports_the_estimates_smoothed_over_the_sequence(seq, tracked):
    # track() has every frame: it reports the tracker's own estimates (the unsmoothed
    # track) smoothed by the local line, whatever the causal setting; a Session fed
    # frame by frame still reports the causal output
    from jaxmocap.smooth import local_linear

    sigma = 1.0
    cfg = dataclasses.replace(GOLDEN_FAST, output_smoothing=0.5, offline_smoothing_frames=sigma)
    init = (seq.angles[0], seq.translation[0])
    offline = track(seq.frames, camera=seq.camera, background=seq.background, config=cfg, initial_pose=init)
    expect = np.clip(local_linear(tracked.angles, tracked.frame_index, sigma), jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD)
    np.testing.assert_allclose(offline.angles, expect, atol=1e-9)
    np.testing.assert_allclose(offline.translation, local_linear(tracked.translation, tracked.frame_index, sigma),
                               atol=1e-9)
    np.testing.assert_array_equal(offline.region_residual, tracked.region_residual)
    fk = np.stack([np.asarray(jm.joints_cam_mm(a.astype(np.float32), t.astype(np.float32),
                                               offline.shape.astype(np.float32)))
                   for a, t in zip(offline.angles, offline.translation)])
    np.testing.assert_allclose(offline.joints, fk, atol=1e-3)
    jitter = lambda j: np.linalg.norm(np.diff(j, 2, axis=0), axis=-1).mean()  # noqa: E731
    assert jitter(offline.joints) < 0.8 * jitter(tracked.joints)
    session = Session(camera=seq.camera, background=seq.background, config=cfg, initial_pose=init)
    for frame in seq.frames:
        session.push(frame)
    causal = tracked.angles.copy()
    for k in range(1, len(causal)):
        causal[k] = 0.5 * tracked.angles[k] + 0.5 * causal[k - 1]
    np.testing.assert_allclose(session.track().angles, causal, atol=1e-9)
    np.testing.assert_allclose(session.track(sigma).angles, offline.angles, atol=1e-12)
    for bad in (-1.0, float("nan"), True, "1"):
        with pytest.raises(ValueError, match="offline_smoothing_frames"):
            TrackerConfig(offline_smoothing_frames=bad)
