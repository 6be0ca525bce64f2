"""``jaxmocap track`` and ``jaxmocap eval`` (jaxmocap.commands.track / eval).

The end-to-end runs track a 4-frame synthetic sequence with few iterations; the
module-scoped ``run`` tracks it once (with --out and --stream) and most tests read its
outputs.  The bad-input and plumbing tests replace the trackers by ``fake_tracker``
(a :class:`FakeTracker` returned by the patched factory ``jaxmocap.track.make_tracker``:
no JAX registration; the front end and everything after the tracker stay real) where
what they check is the command's handling, not tracking.
"""

import argparse
import contextlib
import dataclasses
import io
import json
import os
import socket
import sys
import threading
import time
import warnings
from typing import NamedTuple

import cv2
import numpy as np
import pytest

with warnings.catch_warnings():
    # bvhio imports PyGLM as "import glm", which PyGLM flags as pending deprecation
    warnings.simplefilter("ignore", PendingDeprecationWarning)
    import bvhio

import jaxmocap as jm
from jaxmocap import cli
from jaxmocap.body import ANGLE_INDEX, ANGLE_NAMES, JOINT_NAMES
from jaxmocap.calibrate import CalibrationConfig
from jaxmocap.camera import working_camera
from jaxmocap.commands import _options
from jaxmocap.commands import track as track_cmd
from jaxmocap.filter import ParticleFilterConfig
from jaxmocap.frontend.config import BackgroundMethod, FrontendConfig, Unmatched
from jaxmocap.io import OUTPUT_FILES, R_BVH_CAM, BapClient, read_bap, sinks, sources
from jaxmocap.io.overlay import joints_of
from jaxmocap.io.trackfile import csv_header
from jaxmocap.render.config import RenderConfig
from jaxmocap.synth import make_sequence
from jaxmocap.trackers import FrameEstimate

FEW = ["--region-iters", "10", "--edge-iters", "5"]
T = 4
N_BG = 6


def main(argv):
    """cli.main with stdout/stderr captured: (rc, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_video(path):
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


def _write_video(path, frames, fourcc="mp4v", fps=25.0):
    h, w = frames.shape[1:3]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert wr.isOpened()
    for f in frames:
        wr.write(f)
    wr.release()
    return path


@pytest.fixture(scope="module")
def seq():
    return make_sequence("raising_arms", n_frames=T, n_background=N_BG)


@pytest.fixture(scope="module")
def seq_path(seq, tmp_path_factory):
    return jm.save_sequence(tmp_path_factory.mktemp("seq") / "raising_arms.npz", seq)


@pytest.fixture(scope="module")
def run(seq_path, tmp_path_factory):
    """One real tracking run of the sequence with --out and --stream (a BapClient receiving),
    its files with the causal smoothing the stream gets (--offline-smoothing 0), so that
    they hold what was streamed."""
    out = tmp_path_factory.mktemp("run") / "out"
    port = _free_port()
    received, errors = [], []

    def listen():
        deadline = time.monotonic() + 120
        while True:
            try:
                client = BapClient("127.0.0.1", port, timeout_s=300)
                break
            except OSError:
                if time.monotonic() > deadline:
                    errors.append("could not connect")
                    return
                time.sleep(0.05)
        with client:
            received.append(client.header)
            received.extend(client)

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    t0 = time.perf_counter()
    rc, stdout, stderr = main(["track", seq_path, "--out", out, "--stream", f"127.0.0.1:{port}",
                               "--stream-wait", "1", "--initial-pose", seq_path, "--offline-smoothing", "0", *FEW])
    wall = time.perf_counter() - t0
    th.join(30)
    return dict(rc=rc, stdout=stdout, stderr=stderr, out=out, header=received[:1], frames=received[1:],
                errors=errors, wall=wall)


def test_track_writes_every_output(run):
    assert run["rc"] == 0, run["stderr"]
    for name in OUTPUT_FILES:
        assert (run["out"] / name).is_file(), name
    assert not list(run["out"].glob("*.part*"))
    assert f"tracked {T} frames" in run["stdout"] and "wrote" in run["stdout"]
    assert "tracking" in run["stderr"]  # the progress bar


def _json(run):
    return json.loads((run["out"] / "track.json").read_text())


def test_json_and_csv_hold_every_frame(run):
    d = _json(run)
    assert d["format"] == "jaxmocap-track" and d["status"] == "complete" and d["n_frames"] == T
    assert d["angle_names"] == list(ANGLE_NAMES) and d["joint_names"] == list(JOINT_NAMES)
    assert np.asarray(d["shape"]).shape == (8, 3)
    assert d["config"]["registration"]["region_iters"] == 10 and d["config"]["registration"]["edge_iters"] == 5
    assert [f["frame"] for f in d["frames"]] == list(range(T))
    for f in d["frames"]:
        assert list(f["angles_deg"]) == list(ANGLE_NAMES)
        assert list(f["joints_mm"]) == list(JOINT_NAMES) and all(len(v) == 3 for v in f["joints_mm"].values())
        assert len(f["translation_mm"]) == 3 and f["F"] >= 0 and f["D_C"] >= 0 and f["seconds"] > 0
        # the joints are the forward kinematics of the pose with the calibrated shape
    a = np.radians([[f["angles_deg"][n] for n in ANGLE_NAMES] for f in d["frames"]])
    t = np.array([f["translation_mm"] for f in d["frames"]])
    j = np.array([[f["joints_mm"][n] for n in JOINT_NAMES] for f in d["frames"]])
    assert np.abs(joints_of(a, t, model=jm.default_model(), shape=np.asarray(d["shape"])) - j).max() < 0.5
    rows = (run["out"] / "track.csv").read_text().strip().split("\n")
    header = rows[0].split(",")
    assert header == csv_header() and len(header) == 2 + 20 + 3 + 27 + 3
    vals = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    assert vals.shape == (T, len(header))
    assert np.allclose(vals[:, 2:22], np.degrees(a), atol=1e-3)
    assert np.allclose(vals[:, 25:52], j.reshape(T, -1), atol=1e-2)
    assert np.allclose(vals[:, header.index("F")], [f["F"] for f in d["frames"]], atol=1e-5)


def test_bap_round_trip_and_bvh_read_by_bvhio(run):
    d = _json(run)
    a = np.radians([[f["angles_deg"][n] for n in ANGLE_NAMES] for f in d["frames"]])
    bap = read_bap(run["out"] / "track.bap")
    assert bap.n_frames == T and bap.fps == 25 and list(bap.frame_indices) == list(range(T))
    assert np.abs(bap.angles() - a).max() < 1e-4  # json has 1e-4 degree resolution
    root = bvhio.readAsHierarchy(str(run["out"] / "track.bvh"))
    joints = {jn.Name: jn for jn, _, _ in root.layout()}
    want = np.array([[f["joints_mm"][n] for n in JOINT_NAMES] for f in d["frames"]])
    for t in range(T):
        root.loadPose(t)
        got = np.array([list(joints[n].PositionWorld) for n in JOINT_NAMES]) @ R_BVH_CAM
        assert np.abs(got - want[t]).max() < 1.0


def test_overlay_has_a_frame_per_tracked_frame(run, seq):
    assert _read_video(run["out"] / "overlay.mp4") == T
    cap = cv2.VideoCapture(str(run["out"] / "overlay.mp4"))
    ok, f = cap.read()
    cap.release()
    assert ok and f.shape == (seq.camera.height * 3, seq.camera.width * 3, 3)


def test_stream_client_received_every_frame(run):
    assert not run["errors"]
    (h,) = run["header"]
    assert h.fps == 25 and h.n_frames == 0
    bap = read_bap(run["out"] / "track.bap")
    assert [fr.frame_index for fr in run["frames"]] == list(range(T))
    assert np.array_equal(np.array([fr.values for fr in run["frames"]]), bap.values)
    assert "streaming BAPs on 127.0.0.1" in run["stderr"]


def _poses(d):
    a = np.radians([[f["angles_deg"][n] for n in ANGLE_NAMES] for f in d["frames"]])
    return a, np.array([f["translation_mm"] for f in d["frames"]])


def test_the_command_gives_the_poses_of_one_track_call(run, seq):
    """The command pushes each frame through a Session; jaxmocap.track() on the same frames
    with the same settings gives the same poses."""
    cfg = _options.config_from_dict(_json(run))
    assert cfg.registration.region_iters == 10
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a high residual with so few iterations
        tr = jm.track(seq.frames, camera=seq.camera, background=seq.background, config=cfg,
                      initial_pose=(seq.angles[0], seq.translation[0]))
    d = _json(run)
    a, t = _poses(d)
    assert np.abs(tr.angles - a).max() < 1e-5 and np.abs(tr.translation - t).max() < 1e-2
    assert np.allclose(tr.shape, d["shape"], atol=1e-6)


# the particle filter of tests/test_track.py (48 particles; the seed is not compiled in): one
# compilation of its step serves both files through the persistent compilation cache
PF_CONFIG = {"region_iters": 10, "edge_iters": 5,
             "particle_filter": {"n_particles": 48, "seed": 3}}


@pytest.mark.slow
def test_particle_filter_runs_live_and_gives_the_poses_of_track(seq, seq_path, tmp_path, monkeypatch):
    """The particle filter keeps state between frames: a live camera run with it gives the
    poses jaxmocap.track() gives for the frames the run took; its track.json is a --config."""
    cfg_path = _text(tmp_path / "pf.json", json.dumps(PF_CONFIG))
    cfg = _options.load_config_file(cfg_path)
    assert cfg.particle_filter.n_particles == 48 and cfg.registration.edge_iters == 5
    frames = np.concatenate([seq.background[:N_BG], seq.frames])
    camera = sources.SourceOptions().camera_for(seq.camera.width, seq.camera.height)  # a camera's default
    start = (seq.angles[0], seq.translation[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # compile the filter's program first, so that the live run takes the frames as they come
        jm.track(frames[N_BG:N_BG + 1], camera=camera, background=frames[:N_BG], config=cfg, initial_pose=start)
    monkeypatch.setattr(sources, "_open_camera", lambda i: FakeCapture(frames, fps=2.0))  # slower than the tracker
    out = tmp_path / "live"
    rc, _, err = main(["track", "--camera", 0, "--background", N_BG, "--delay", 0, "--max-frames", T,
                       "--initial-pose", seq_path, "--config", cfg_path, "--out", out, "--no-progress"])
    assert rc == 0, err
    d = _json(dict(out=out))
    idx = np.array([f["frame"] for f in d["frames"]])
    assert d["status"] == "complete" and len(idx) == T and idx[0] >= N_BG
    assert d["config"]["particle_filter"]["n_particles"] == 48
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # a camera's files get the causal smoothing: track() gives it with the offline one off
        ref = jm.track(frames[np.minimum(idx, len(frames) - 1)], camera=camera, background=frames[:N_BG],
                       config=dataclasses.replace(cfg, offline_smoothing_frames=0.0), initial_pose=start)
    a, t = _poses(d)
    assert np.abs(ref.angles - a).max() < 1e-5 and np.abs(ref.translation - t).max() < 1e-2
    # the track.json holds the settings the run used, and reads back as --config
    assert _options.load_config_file(out / "track.json") == cfg


def test_a_track_json_of_the_particle_filter_is_a_config(seq_path, tmp_path, fake_tracker):
    fake = fake_tracker()
    cfg_path = _text(tmp_path / "pf.json", json.dumps(PF_CONFIG))
    assert main(["track", seq_path, "--config", cfg_path, "--out", tmp_path / "a", "--max-frames", 2])[0] == 0
    rc, _, err = main(["track", seq_path, "--config", tmp_path / "a" / "track.json", "--out", tmp_path / "b",
                       "--max-frames", 2])
    assert rc == 0, err
    assert fake.configs[1] == fake.configs[0] == _options.load_config_file(cfg_path)
    assert fake.configs[1].particle_filter == ParticleFilterConfig(n_particles=48, seed=3)


def test_eval_of_the_written_track(run, seq, seq_path, tmp_path):
    rc, out, err = main(["eval", seq_path, "--track", run["out"], "--json", tmp_path / "e.json"])
    assert rc == 0, err
    d = _json(run)
    j = np.array([[f["joints_mm"][n] for n in JOINT_NAMES] for f in d["frames"]])
    want = jm.joint_errors(j, seq.joints, seq.camera, region_residual=[f["F"] for f in d["frames"]],
                           edge_residual=[f["D_C"] for f in d["frames"]])
    assert want.summary() in out
    for name, e in want.per_joint_3d_mm.items():
        line = next(ln for ln in out.splitlines() if ln.startswith(name + " "))
        assert float(line.split()[1]) == pytest.approx(e, abs=0.06)
    e = json.loads((tmp_path / "e.json").read_text())
    assert e["mean_3d_mm"] == pytest.approx(want.mean_3d_mm) and e["n_frames"] == T
    assert e["lost_frames"] == want.lost_frames and e["mistracked_frames"] == want.mistracked_frames
    assert set(e["per_joint_2d_px"]) == set(jm.EVAL_JOINTS)
    # the track.json file itself works too; a track of other frames does not
    assert main(["eval", seq_path, "--track", run["out"] / "track.json"])[0] == 0
    other = jm.save_sequence(tmp_path / "small.npz", jm.Sequence(
        frames=seq.frames[:, :60, :80], background=seq.background[:, :60, :80], camera=jm.Camera.from_fov(80, 60),
        fps=25, joints=seq.joints))
    rc, _, err = main(["eval", other, "--track", run["out"]])
    assert rc == 2 and "is it the track of this sequence" in err


def test_eval_tracks_the_sequence_without_a_track(seq_path, run):
    rc, out, err = main(["eval", seq_path, "--max-frames", "2", "--initial-pose", seq_path, "--no-progress", *FEW])
    assert rc == 0, err
    assert "tracked now" in out and "3-D error" in out and "l_wrist" in out and "2 frames" in out


def test_eval_passes_every_tracker_option_on(seq_path, tmp_path, fake_tracker):
    fake = fake_tracker()
    rc, _, err = main(["eval", seq_path, "--max-frames", "2", "--no-progress", "--out", tmp_path / "o",
                       "--first-pose", "cactus", "--region-iters", "7", "--working-size", "80x60",
                       "--output-smoothing", "0", "--offline-smoothing", "2", "--depth-lifting", "0.5"])
    assert rc == 0, err
    cfg = fake.configs[0]
    assert cfg.offline_smoothing_frames == 2.0 and cfg.depth_lifting.weight == 0.5
    assert cfg.calibration.start_pose == "cactus" and cfg.registration.region_iters == 7
    assert cfg.working_size == (80, 60) and cfg.output_smoothing == 0.0
    assert json.loads((tmp_path / "o" / "track.json").read_text())["n_frames"] == 2


def test_files_from_a_sequence_get_the_offline_smoothing_and_the_stream_the_causal_one(seq_path, tmp_path,
                                                                                           fake_tracker):
    # the fake tracker raises the left arm steadily (0.05 rad a frame): the local line
    # keeps a steady motion exactly, the causal smoothing lags behind it (the depth
    # lifting off, which would move the arm by what motion capture says of its image)
    from jaxmocap.io.trackfile import read_track_json

    k = ANGLE_INDEX["l_shoulder_abduct"]
    steps = {}
    for offline in ("1.5", "0"):
        fake_tracker()
        out = tmp_path / f"o{offline}"
        rc, _, err = main(["track", seq_path, "--max-frames", "4", "--no-progress", "--no-overlay", "--out", out,
                           "--initial-pose", seq_path, "--output-smoothing", "0.5", "--offline-smoothing", offline,
                           "--depth-lifting", "0"])
        assert rc == 0, err
        steps[offline] = np.diff(read_track_json(out / "track.json")["angles"][:, k])
    np.testing.assert_allclose(steps["1.5"], 0.05, atol=1e-6)
    assert np.all(steps["0"] < 0.05 - 1e-3), steps["0"]  # lagging: (1 - s^k) x 0.05 a frame
    for bad in ("-1", "x", "nan"):
        _assert_refused(seq_path, "--offline-smoothing", bad, "")


def _assert_refused(seq_path, option: str, bad: str, says: str) -> None:
    """``jaxmocap eval SEQ OPTION BAD`` exits on the argument, naming the option and saying ``says``."""
    with pytest.raises(SystemExit):
        with contextlib.redirect_stderr(io.StringIO()) as err:
            cli.main(["eval", str(seq_path), option, bad])
    assert option in err.getvalue() and says in err.getvalue(), (bad, err.getvalue())


def test_a_bad_output_smoothing_is_refused_with_the_configs_range(seq_path):
    for bad, says in (("1.5", "must be a number in [0, 1)"), ("-0.1", "must be a number in [0, 1)"),
                      ("half", "must be a number, got 'half'")):
        _assert_refused(seq_path, "--output-smoothing", bad, says)


def test_depth_lifting_0_turns_it_off_and_a_bad_weight_is_refused(seq_path, tmp_path, fake_tracker):
    fake = fake_tracker()
    rc, _, err = main(["eval", seq_path, "--max-frames", "2", "--no-progress", "--initial-pose", seq_path,
                       "--depth-lifting", "0"])
    assert rc == 0, err
    assert fake.configs[0].depth_lifting is None
    for bad, says in (("1.5", "must be a number in [0, 1]"), ("-0.1", "must be a number in [0, 1]"),
                      ("some", "must be a number, got 'some'")):
        _assert_refused(seq_path, "--depth-lifting", bad, says)


@pytest.mark.slow
def test_track_calibrates_on_the_first_frame(seq_path, tmp_path):
    """Without --initial-pose the first frame is calibrated (compiles the calibration: slow)."""
    out = tmp_path / "o"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        rc, _, err = main(["track", seq_path, "--out", out, "--no-progress", *FEW])
    assert rc == 0, err
    d = _json(dict(out=out))
    assert d["n_frames"] == T and d["calibration"]["depth_mm"] > 0
    assert np.asarray(d["shape"]).shape == (8, 3) and not np.allclose(d["shape"], 1.0)


def test_initial_pose_from_a_track_json_or_a_sequence(run, seq, seq_path, tmp_path, fake_tracker):
    fake = fake_tracker()
    assert main(["track", seq_path, "--out", tmp_path / "a", "--initial-pose", run["out"] / "track.json"])[0] == 0
    (a, t), shape = fake.starts[0]
    d = _json(run)
    assert np.allclose(np.degrees(a), [d["frames"][0]["angles_deg"][n] for n in ANGLE_NAMES], atol=1e-6)
    assert np.allclose(t, d["frames"][0]["translation_mm"]) and np.allclose(shape, d["shape"])
    assert main(["track", seq_path, "--out", tmp_path / "b", "--initial-pose", seq_path])[0] == 0
    (a, t), shape = fake.starts[1]
    assert np.allclose(a, seq.angles[0]) and np.allclose(t, seq.translation[0]) and shape is None
    assert main(["track", seq_path, "--out", tmp_path / "c"])[0] == 0
    assert fake.starts[2] == (None, None)  # calibrate


def _round_trip(cfg):
    return _options.config_from_dict(json.loads(json.dumps(_options.config_to_dict(cfg))))


def test_config_file_and_track_json_as_config(run, tmp_path):
    cfg = _options.load_config_file(run["out"] / "track.json")
    assert (cfg.registration.region_iters, cfg.registration.edge_iters) == (10, 5)
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"region_iters": 7, "working_size": "80x60", "gradient": {"max_steps": 3},
                             "mistrack": {"lost_mm": 50}, "calibration": {"start_pose": "cactus"},
                             "frontend": {"background_method": "mog2"}}))
    parse = track_cmd.register(argparse.ArgumentParser().add_subparsers()).parse_args
    cfg = _options.tracker_config(parse(["x.npz", "--config", str(p), "--edge-iters", "3"]))
    assert cfg.registration.region_iters == 7 and cfg.registration.edge_iters == 3
    assert cfg.working_size == (80, 60) and cfg.registration.gradient.max_steps == 3 and cfg.mistrack.lost_mm == 50
    assert cfg.calibration.start_pose == "cactus" and cfg.frontend.background_method is BackgroundMethod.MOG2
    assert _round_trip(cfg) == cfg
    # the flat registration fields and the registration object are one place
    with pytest.raises(ValueError, match="region_iters given both at the top level and under registration"):
        _options.config_from_dict({"region_iters": 3, "registration": {"region_iters": 4}})
    with pytest.raises(ValueError, match="calibration"):
        _options.config_from_dict({"calibration": {"no_such_setting": 1}})
    with pytest.raises(ValueError, match="particle_filter.n_particles"):
        _options.config_from_dict({"particle_filter": {"n_particles": "many"}})
    with pytest.raises(ValueError, match="working_size"):
        _options.config_from_dict({"working_size": [8, 6]})
    with pytest.raises(ValueError, match="time_budget_ms must be positive"):
        _options.config_from_dict({"time_budget_ms": -3})
    # the first frame's pose: --first-pose overrides the file's; a dict pose round-trips through JSON
    ns = parse(["x.npz", "--config", str(p), "--first-pose", "hanging"])
    cfg = _options.tracker_config(ns)
    assert cfg.calibration.start_pose == "hanging" and cfg.registration.region_iters == 7
    bent = _options.config_from_dict({"calibration": {"start_pose": {"elbow_flexion": -60, "shoulder_abduct": 30}}})
    assert bent.calibration.start_pose == (("elbow_flexion", -60.0), ("shoulder_abduct", 30.0))
    assert _round_trip(bent) == bent
    with pytest.raises(ValueError, match="outside its Table 2-1 range"):
        _options.config_from_dict({"calibration": {"start_pose": {"elbow_flexion": 60}}})
    with pytest.raises(SystemExit):
        parse(["x.npz", "--first-pose", "tpose"])


def test_non_default_configs_round_trip_through_json():
    base = jm.TrackerConfig()
    pf = ParticleFilterConfig(n_particles=30, sigma_F=0.05, diffusion_std=tuple(0.5 * np.asarray(
        ParticleFilterConfig().diffusion_std)), deterministic_resampling=False, seed=7)
    configs = [
        dataclasses.replace(base, particle_filter=pf, working_size=None, time_budget_ms=12.5),
        dataclasses.replace(base, registration=jm.RegistrationConfig(region_iters=7, gradient=jm.GradientConfig(
            max_steps=3), kinematic_jumps=True), calibrate=False,
            calibration=dataclasses.replace(CalibrationConfig(), start_pose=(("elbow_flexion", -60.0),))),
        dataclasses.replace(base, frontend=FrontendConfig(background_method=BackgroundMethod.RGB_DIFFERENCE,
                                                          skin_box=(0.5, 0.6), unmatched=Unmatched.BACKGROUND,
                                                          track_head=False),
                            render=RenderConfig(sigma=0.5, chunk_size=8), mistrack=jm.MistrackCriteria(lost_mm=50)),
    ]
    for cfg in configs:
        assert cfg != base and _round_trip(cfg) == cfg


# ---------------------------------------------------------------------------
# Video and camera input
# ---------------------------------------------------------------------------


def test_video_file_with_background_frames_at_the_start(seq, seq_path, tmp_path, run):
    video = _write_video(tmp_path / "in.mp4", np.concatenate([seq.background[:N_BG], seq.frames]))
    out = tmp_path / "out"
    rc, stdout, err = main(["track", video, "--background", N_BG, "--out", out, "--no-progress",
                            "--initial-pose", seq_path, *FEW])
    assert rc == 0, err
    d = _json(dict(out=out))
    assert d["n_frames"] == T and [f["frame"] for f in d["frames"]] == list(range(N_BG, N_BG + T))
    cam = jm.Camera.from_fov(160, 120, 55.0)
    assert d["camera"] == cam.to_dict()
    assert read_bap(out / "track.bap").n_frames == T and _read_video(out / "overlay.mp4") == T
    # the same motion as from the lossless sequence file, up to the video's compression
    ref = np.array([[f["joints_mm"][n] for n in JOINT_NAMES] for f in _json(run)["frames"]])
    got = np.array([[f["joints_mm"][n] for n in JOINT_NAMES] for f in d["frames"]])
    assert np.median(np.linalg.norm(got - ref, axis=-1)) < 60


def _write_images(folder, frames, ext=".png"):
    folder.mkdir(parents=True, exist_ok=True)
    for k, f in enumerate(frames):
        assert cv2.imwrite(str(folder / f"frame{k + 1}{ext}"), f)
    return folder


def test_image_folder_tracks_like_the_sequence_file(seq, seq_path, tmp_path, run):
    """PNG frames are lossless: the poses of the .npz run; named frame1..frame10, they are
    read in natural order (frame10 last), at --fps."""
    folder = _write_images(tmp_path / "img", np.concatenate([seq.background[:N_BG], seq.frames]))
    (folder / "notes.txt").write_text("not an image")
    out = tmp_path / "out"
    rc, _, err = main(["track", folder, "--background", N_BG, "--fps", 10, "--out", out, "--no-progress",
                       "--initial-pose", seq_path, "--offline-smoothing", "0", *FEW])  # as the run's
    assert rc == 0, err
    d = _json(dict(out=out))
    assert [f["frame"] for f in d["frames"]] == list(range(N_BG, N_BG + T))
    assert [f["time_s"] for f in d["frames"]] == pytest.approx(np.arange(N_BG, N_BG + T) / 10)
    assert d["camera"] == seq.camera.to_dict() and d["input"] == str(folder)
    assert read_bap(out / "track.bap").fps == 10 and _read_video(out / "overlay.mp4") == T
    (a, t), (a0, t0) = _poses(d), _poses(_json(run))
    assert np.abs(a - a0).max() < 1e-5 and np.abs(t - t0).max() < 1e-2


class FakeState(NamedTuple):
    angles: np.ndarray
    translation: np.ndarray
    shape: np.ndarray
    calibration: dict | None


class FakeTracker:
    """Stands in for the trackers (returned by the patched jaxmocap.track.make_tracker): each
    frame the previous pose with the left arm raised a little.  At step number (over all
    runs) ``fail_at`` it raises ValueError("corrupt frame"), at ``interrupt_at``
    KeyboardInterrupt as on Ctrl-C; ``sleep_s`` per frame makes it slow.  Records each run's
    config and start ((initial_pose, shape))."""

    def __init__(self, fail_at=None, interrupt_at=None, sleep_s=0.0):
        self.calls, self.fail_at, self.interrupt_at, self.sleep_s = 0, fail_at, interrupt_at, sleep_s
        self.starts, self.configs = [], []

    def make(self, config, model=None):
        self.configs.append(config)
        self.model = model or jm.default_model()
        return self

    def init(self, observation, *, camera, initial_pose=None, shape=None):
        assert np.asarray(observation.labels).shape == (camera.height, camera.width)  # the working size
        self.starts.append((initial_pose, shape))
        shp = np.ones((8, 3)) if shape is None else np.asarray(shape)
        if initial_pose is None:
            return FakeState(np.zeros(20), np.array([0.0, 300.0, 1800.0]), shp, {"depth_mm": 1800.0})
        return FakeState(np.array(initial_pose[0]), np.array(initial_pose[1]), shp, None)

    def step(self, state, observation):
        i = self.calls
        self.calls += 1
        time.sleep(self.sleep_s)
        if i == self.fail_at:
            raise ValueError("corrupt frame")
        if i == self.interrupt_at:
            raise KeyboardInterrupt
        a = state.angles.copy()
        a[ANGLE_INDEX["l_shoulder_abduct"]] += 0.05
        joints = joints_of(a[None], state.translation[None], model=self.model, shape=state.shape)[0]
        return state._replace(angles=a), FrameEstimate(a, state.translation, joints, 0.1, 1.0)


@pytest.fixture
def fake_tracker(monkeypatch):
    def install(**kw):
        f = FakeTracker(**kw)
        monkeypatch.setattr(sys.modules["jaxmocap.track"], "make_tracker", f.make)  # the module, not jm.track
        return f

    return install


class FakeCapture:
    """A camera delivering ``frames`` (then the last one again) in real time at ``fps``."""

    def __init__(self, frames, fps=200.0, stop_after=None):
        self.frames, self.dt, self.stop_after = frames, 1.0 / fps, stop_after
        self.i, self.next_t, self.released = 0, None, False

    def isOpened(self):
        return True

    def read(self):
        if self.stop_after is not None and self.i >= self.stop_after:
            return False, None
        now = time.monotonic()
        self.next_t = now if self.next_t is None else self.next_t
        if self.next_t > now:
            time.sleep(self.next_t - now)
        self.next_t += self.dt
        f = self.frames[min(self.i, len(self.frames) - 1)]
        self.i += 1
        return True, f.copy()

    def get(self, prop):
        return 1.0 / self.dt if prop == cv2.CAP_PROP_FPS else 0.0

    def release(self):
        self.released = True


def test_live_camera_drops_frames_rather_than_lag(seq, tmp_path, monkeypatch, fake_tracker):
    fake = fake_tracker(sleep_s=0.03)
    frames = np.concatenate([seq.background[:N_BG], seq.frames])
    cap = FakeCapture(frames, fps=200.0)
    monkeypatch.setattr(sources, "_open_camera", lambda i: cap)
    out = tmp_path / "live"
    rc, stdout, err = main(["track", "--camera", 0, "--background", N_BG, "--delay", 0, "--max-frames", 5,
                            "--out", out])
    assert rc == 0, err
    assert fake.calls == 5 and cap.released
    d = _json(dict(out=out))
    idx = [f["frame"] for f in d["frames"]]
    assert len(idx) == 5 and idx[0] >= N_BG and all(b > a for a, b in zip(idx, idx[1:]))
    # at 200 fps and >= 30 ms per frame, several frames come in while one is tracked: they are dropped
    gaps = sum(b - a - 1 for a, b in zip(idx, idx[1:]))
    assert gaps >= 4 * 3 and d["dropped_frames"] >= gaps
    assert "dropped" in stdout
    bap = read_bap(out / "track.bap")
    assert list(bap.frame_indices) == idx  # the BAP frame numbers keep the gaps
    assert bap.fps > 0


def test_live_camera_stops_on_seconds_and_on_a_dead_camera(seq, tmp_path, monkeypatch, fake_tracker):
    fake_tracker(sleep_s=0.01)
    frames = np.concatenate([seq.background[:N_BG], seq.frames])
    monkeypatch.setattr(sources, "_open_camera", lambda i: FakeCapture(frames, fps=100.0))
    t0 = time.monotonic()
    rc, _, err = main(["track", "--camera", 0, "--background", "0.06s", "--delay", 0, "--seconds", 1.5,
                       "--out", tmp_path / "a", "--no-overlay"])
    assert rc == 0, err
    assert time.monotonic() - t0 < 10
    assert not (tmp_path / "a" / "overlay.mp4").exists()
    n = _json(dict(out=tmp_path / "a"))["n_frames"]
    assert 2 <= n <= 200
    # a camera that stops delivering frames ends the run; what was tracked is written
    monkeypatch.setattr(sources, "_open_camera", lambda i: FakeCapture(frames, fps=100.0, stop_after=N_BG + 3))
    rc, _, err = main(["track", "--camera", 0, "--background", N_BG, "--delay", 0, "--out", tmp_path / "b"])
    assert rc == 0 and "stopped delivering frames" in err
    assert 1 <= _json(dict(out=tmp_path / "b"))["n_frames"] <= 3


def test_ctrl_c_ends_a_live_run_and_keeps_its_frames(seq, tmp_path, monkeypatch, fake_tracker):
    fake_tracker(interrupt_at=3)
    frames = np.concatenate([seq.background[:N_BG], seq.frames])
    monkeypatch.setattr(sources, "_open_camera", lambda i: FakeCapture(frames, fps=100.0))
    rc, _, err = main(["track", "--camera", 0, "--background", N_BG, "--delay", 0, "--out", tmp_path / "o",
                       "--no-progress"])
    assert rc == 0, err  # Ctrl-C is how a live run ends
    d = _json(dict(out=tmp_path / "o"))
    assert d["status"] == "interrupted" and d["n_frames"] == 3 and "after 3 frames" in d["error"]


def test_no_camera(tmp_path):
    rc, _, err = main(["track", "--camera", 57, "--background", "2s", "--out", tmp_path / "o"])
    assert rc == 2 and "cannot open camera 57" in err
    assert not list((tmp_path / "o").glob("track.*"))


# ---------------------------------------------------------------------------
# Failures: what was tracked is kept, nothing already written is lost
# ---------------------------------------------------------------------------


def test_failure_mid_way_writes_the_frames_tracked_and_exits_non_zero(seq_path, tmp_path, fake_tracker):
    fake_tracker(fail_at=2)
    out = tmp_path / "o"
    rc, _, err = main(["track", seq_path, "--out", out])
    assert rc == 2
    assert "error: tracking failed at frame 2 (ValueError: corrupt frame)" in err and str(out) in err
    d = _json(dict(out=out))
    assert d["status"] == "failed" and d["n_frames"] == 2 and "corrupt frame" in d["error"]
    assert read_bap(out / "track.bap").n_frames == 2 and _read_video(out / "overlay.mp4") == 2
    assert len((out / "track.csv").read_text().strip().split("\n")) == 3
    assert bvhio.readAsBvh(str(out / "track.bvh")).FrameCount == 2


def test_interrupt_writes_the_frames_tracked(seq_path, tmp_path, fake_tracker):
    fake_tracker(interrupt_at=3)
    out = tmp_path / "o"
    rc, _, err = main(["track", seq_path, "--out", out])
    assert rc == 130 and "interrupted at frame 3, after 3 frames" in err
    d = _json(dict(out=out))
    assert d["status"] == "interrupted" and d["n_frames"] == 3


def test_failure_at_the_first_frame_keeps_earlier_outputs(seq_path, tmp_path, fake_tracker):
    out = tmp_path / "o"
    out.mkdir()
    for name in OUTPUT_FILES:
        (out / name).write_text(f"earlier {name}")
    fake_tracker(fail_at=0)
    rc, _, err = main(["track", seq_path, "--out", out])
    assert rc == 2 and "tracking failed at frame 0 (ValueError: corrupt frame)" in err and "nothing was written" in err
    for name in OUTPUT_FILES:
        assert (out / name).read_text() == f"earlier {name}"
    assert not list(out.glob("*.part*"))


def test_truncated_video_tracks_the_frames_that_can_be_read(seq, tmp_path, fake_tracker):
    fake_tracker()
    frames = np.concatenate([seq.background[:N_BG], seq.frames, seq.frames, seq.frames])
    video = _write_video(tmp_path / "in.avi", frames, fourcc="MJPG")
    data = video.read_bytes()
    video.write_bytes(data[: int(len(data) * 0.7)])
    out = tmp_path / "o"
    rc, _, err = main(["track", video, "--background", N_BG, "--out", out])
    assert rc == 0, err
    n = _json(dict(out=out))["n_frames"]
    assert 1 <= n < len(frames) - N_BG
    assert f"ended after {N_BG + n} of the {len(frames)} frames" in err and "truncated" in err
    assert read_bap(out / "track.bap").n_frames == n


BAD_INPUTS = {
    "missing video": (lambda p, s: ["track", p / "nope.mp4", "--background", "5"], "does not exist"),
    "not a video": (lambda p, s: ["track", _text(p / "x.mp4"), "--background", "5"], "cannot read"),
    "truncated mp4": (lambda p, s: ["track", _truncated_mp4(p, s), "--background", "5"], "cannot read"),
    "empty video": (lambda p, s: ["track", _empty_avi(p), "--background", "5"], "zero readable frames"),
    "video all background": (lambda p, s: ["track", _write_video(p / "v.avi", s.frames[:3], "MJPG"),
                                           "--background", "3"], "nothing would be left"),
    "video without background": (lambda p, s: ["track", _write_video(p / "v.avi", s.frames[:3], "MJPG")],
                                 "--background 2s"),
    "truncated npz": (lambda p, s: ["track", _truncated_npz(p, s)], "truncated"),
    "zero frames": (lambda p, s: ["track", _zero_frames(p, s)], "zero frames"),
    "background too long": (lambda p, s: ["track", _npz(p, s), "--background", "10"], "nothing would be left"),
    "background spec": (lambda p, s: ["track", _npz(p, s), "--background", "nofile"], "neither a frame count"),
    "background size": (lambda p, s: ["track", _npz(p, s), "--background", _small_npz(p, s)], "same size"),
    "input and camera": (lambda p, s: ["track", _npz(p, s), "--camera", "0"], "not both"),
    "no input": (lambda p, s: ["track"], "no input"),
    "bad host:port": (lambda p, s: ["track", _npz(p, s), "--stream", "localhost"], "[HOST:]PORT"),
    "bad port": (lambda p, s: ["track", _npz(p, s), "--stream", "127.0.0.1:99999"], "[HOST:]PORT"),
    "port in use": (lambda p, s: ["track", _npz(p, s), "--stream", f"127.0.0.1:{_busy_port()}"], "cannot listen"),
    "bad intrinsics": (lambda p, s: ["track", _npz(p, s), "--intrinsics", "1,2,3"], "four numbers"),
    "bad working size": (lambda p, s: ["track", _npz(p, s), "--working-size", "big"], "WIDTHxHEIGHT"),
    "config unknown key": (lambda p, s: ["track", _npz(p, s), "--config", _text(p / "c.json", '{"iters": 3}')],
                           "unknown setting"),
    "config not json": (lambda p, s: ["track", _npz(p, s), "--config", _text(p / "c.json", "{")], "not valid JSON"),
    "config missing": (lambda p, s: ["track", _npz(p, s), "--config", p / "none.json"], "does not exist"),
    "out is a file": (lambda p, s: ["track", _npz(p, s), "--out", _text(p / "file")], "not a folder"),
    "out under a file": (lambda p, s: ["track", _npz(p, s), "--out", _text(p / "file") / "sub"],
                         "cannot create the output folder"),
    "initial pose missing": (lambda p, s: ["track", _npz(p, s), "--initial-pose", p / "no.npz"], "does not exist"),
    "initial pose no truth": (lambda p, s: ["track", _npz(p, s), "--initial-pose", _npz(p, s, truth=False)],
                              "no ground-truth pose"),
    "initial pose format": (lambda p, s: ["track", _npz(p, s), "--initial-pose", _text(p / "pose.txt")],
                            "neither a sequence .npz nor a track.json"),
    "initial pose bad json": (lambda p, s: ["track", _npz(p, s), "--initial-pose", _text(p / "t.json", "{}")],
                              "not a track.json"),
    "empty image folder": (lambda p, s: ["track", _images(p, []), "--background", "2"],
                           "without PNG or JPEG images"),
    "images without background": (lambda p, s: ["track", _images(p, s.frames[:3])], "--background 2s"),
    "images all background": (lambda p, s: ["track", _images(p, s.frames[:3]), "--background", "3"],
                              "nothing would be left"),
    "unreadable image": (lambda p, s: ["track", _text(_images(p, []) / "1.png").parent, "--background", "1"],
                         "cannot read"),
    "images of two sizes": (lambda p, s: ["track", _images(p, [s.frames[0], s.frames[1][:60, :80], s.frames[2]]),
                                          "--background", "2"], "the images must have one size"),
    "bad fps": (lambda p, s: ["track", _images(p, s.frames[:3]), "--background", "1", "--fps", "0"],
                "--fps must be"),
    "fps of a sequence": (lambda p, s: ["track", _npz(p, s), "--fps", "10"], "--fps sets the frame rate"),
    "eval without truth": (lambda p, s: ["eval", _npz(p, s, truth=False)], "no ground-truth"),
    "eval missing track": (lambda p, s: ["eval", _npz(p, s), "--track", p], "no track at"),
}

_busy = []


def _busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    _busy.append(s)
    return s.getsockname()[1]


def _images(p, frames):
    folder = _write_images(p / "images", frames)
    (folder / "readme.txt").write_text("not an image")
    return folder


def _text(path, text="hello"):
    path.write_text(text)
    return path


def _npz(p, s, truth=True):
    kw = dict(angles=s.angles, translation=s.translation, joints=s.joints) if truth else {}
    return jm.save_sequence(p / ("s.npz" if truth else "nt.npz"), jm.Sequence(
        frames=s.frames, background=s.background, camera=s.camera, fps=s.fps, **kw))


def _small_npz(p, s):
    return jm.save_sequence(p / "small.npz", jm.Sequence(frames=s.frames[:, :60, :80],
                                                         background=s.background[:, :60, :80],
                                                         camera=jm.Camera.from_fov(80, 60), fps=25))


def _truncated_npz(p, s):
    path = _npz(p, s)
    path.write_bytes(path.read_bytes()[:5000])
    return path


def _truncated_mp4(p, s):
    path = _write_video(p / "t.mp4", np.concatenate([s.background, s.frames]))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


def _empty_avi(p):
    wr = cv2.VideoWriter(str(p / "e.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (160, 120))
    wr.release()
    return p / "e.avi"


def _zero_frames(p, s):
    return jm.save_sequence(p / "z.npz", jm.Sequence(frames=s.frames[:0], background=s.background, camera=s.camera,
                                                     fps=25))


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_gives_a_clear_error_and_writes_nothing(case, seq, tmp_path, fake_tracker):
    fake = fake_tracker()
    argv_fn, message = BAD_INPUTS[case]
    p = tmp_path / "in"
    p.mkdir()
    argv = argv_fn(p, seq)
    out = tmp_path / "out"
    out.mkdir()
    (out / "track.json").write_text("earlier")
    if "--out" not in argv and argv[0] == "track":
        argv += ["--out", out]
    try:
        rc, stdout, err = main(argv)
    finally:
        for s in _busy:
            s.close()
        _busy.clear()
    assert rc == 2, (stdout, err)
    assert f"jaxmocap {argv[0]}: error:" in err and message in err, err
    assert "Traceback" not in err
    assert fake.calls == 0  # failed before tracking started
    assert (out / "track.json").read_text() == "earlier"
    assert sorted(x.name for x in out.iterdir()) == ["track.json"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into read-only folders")
def test_unwritable_output_folder(seq_path, tmp_path, fake_tracker):
    fake = fake_tracker()
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        rc, _, err = main(["track", seq_path, "--out", out])
    finally:
        out.chmod(0o700)
    assert rc == 2 and "cannot write into the output folder" in err and fake.calls == 0


def test_output_folder_without_write_permission(seq_path, tmp_path, fake_tracker, monkeypatch):
    """The write probe fails as it does in a folder without write permission (root may write anywhere)."""
    fake = fake_tracker()

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(sinks.tempfile, "mkstemp", denied)
    rc, _, err = main(["track", seq_path, "--out", tmp_path / "o"])
    assert rc == 2 and "cannot write into the output folder" in err and "Permission denied" in err
    assert fake.calls == 0


# ---------------------------------------------------------------------------
# Small parts
# ---------------------------------------------------------------------------


def test_stream_addresses():
    assert track_cmd.parse_stream_address("5000") == ("127.0.0.1", 5000)
    assert track_cmd.parse_stream_address(":5000") == ("127.0.0.1", 5000)
    assert track_cmd.parse_stream_address("0.0.0.0:5000") == ("0.0.0.0", 5000)
    assert track_cmd.parse_stream_address("127.0.0.1:0") == ("127.0.0.1", 0)
    assert track_cmd.parse_stream_address("[::1]:7") == ("::1", 7)
    for bad in ("localhost", "a:b", "h:70000", "", ":"):
        with pytest.raises(ValueError, match="HOST:.PORT"):
            track_cmd.parse_stream_address(bad)


class _Server:
    def __init__(self):
        self.sent = []

    def send(self, index, angles):
        self.sent.append((index, time.monotonic()))


@pytest.mark.parametrize("live", [False, True])
def test_the_stream_of_a_file_keeps_to_its_frame_rate(live):
    """A file's frames are streamed no faster than its frame rate; a camera's as they are tracked."""
    source = type("S", (), {"live": live, "fps": 20.0})()
    server = _Server()
    sink = sinks.StreamSink(server)
    sink.start(source, None)
    est = FrameEstimate(np.zeros(20), np.zeros(3), np.zeros((9, 3)), 0.1, 1.0)
    for k in range(5):
        sink.add(sources.Frame(k, k / 20, None), est)
    span = server.sent[-1][1] - server.sent[0][1]
    assert [i for i, _ in server.sent] == list(range(5))
    assert (span >= 4 / 20 - 1e-3) if not live else (span < 4 / 20)


def test_frames_or_seconds_and_sizes():
    assert _options.parse_frames_or_seconds("40", "x") == ("frames", 40)
    assert _options.parse_frames_or_seconds("2s", "x") == ("seconds", 2.0)
    assert _options.parse_frames_or_seconds("0.5 sec", "x") == ("seconds", 0.5)
    assert _options.parse_frames_or_seconds("bg.mp4", "x") is None
    with pytest.raises(ValueError):
        _options.parse_frames_or_seconds("0", "x")
    assert sources.parse_background("2s") == sources.Leading(seconds=2.0) and str(sources.Leading(seconds=2.0)) == "2s"
    assert sources.parse_background("2s").count(25.0) == 50 and sources.parse_background("7").count(25.0) == 7
    assert _options.parse_size("320x240") == (320, 240) and _options.parse_size("native") is None
    assert _options.parse_intrinsics("500,510,159.5,119.5") == (500, 510, 159.5, 119.5)
    cam = jm.Camera.from_fov(640, 480)
    assert working_camera(cam, (160, 120)) == cam.scaled(160, 120)
    wide = jm.Camera.from_fov(1280, 720)
    assert working_camera(wide, (160, 120)).size == (160, 90)
    assert working_camera(jm.Camera.default(), (320, 240)) == jm.Camera.default()


def test_compile_cache_is_enabled_once_and_respects_the_caller(tmp_path, monkeypatch):
    import jax

    from jaxmocap.cli import enable_compile_cache

    before = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        monkeypatch.setenv("JAXMOCAP_COMPILE_CACHE", "0")
        assert enable_compile_cache() is None and jax.config.jax_compilation_cache_dir is None
        monkeypatch.setenv("JAXMOCAP_COMPILE_CACHE", "1")
        monkeypatch.setenv("JAXMOCAP_COMPILE_CACHE_DIR", str(tmp_path / "cache"))
        assert enable_compile_cache() == str(tmp_path / "cache") and (tmp_path / "cache").is_dir()
        jax.config.update("jax_compilation_cache_dir", str(tmp_path / "mine"))
        assert enable_compile_cache() == str(tmp_path / "mine")  # the caller's choice stands
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
