"""The accuracy studies' configuration: the ablation's variants and the benchmark's
command-line trackers (no tracking here: the studies themselves run from
experiments/)."""

import dataclasses
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))


def test_the_ablation_adds_and_removes_one_heuristic_at_a_time():
    import ablation

    v = ablation.variants(200)
    none, full = v["condensation"], v["full@200"]
    for name, on in ablation.HEURISTICS.items():
        for field, value in on.items():
            assert getattr(none, field) != value and getattr(full, field) == value, (name, field)
    keys = list(ablation.HEURISTICS)
    for i, name in enumerate(keys):  # cumulative: "+name" has this heuristic and all before it
        cfg = v[f"+{name}"]
        for j, other in enumerate(keys):
            for field, value in ablation.HEURISTICS[other].items():
                assert (getattr(cfg, field) == value) == (j <= i), (name, other)
        # "full-name" differs from the full set in this heuristic's fields only
        diff = {f.name for f in dataclasses.fields(full) if getattr(full, f.name) != getattr(v[f"full-{name}"], f.name)}
        assert diff == set(ablation.OFF[name]), (name, diff)
    assert [v[f"full@{n}"].n_particles for n in ablation.PARTICLES] == [100, 200, 500, 1000]
    assert v["+prior"] == full


def test_the_ablation_smooths_the_filters_defaults_and_reports_both():
    import ablation

    from jaxmocap.filter import ParticleFilterConfig

    assert ablation.variants(200)[ablation.SMOOTHED] == ParticleFilterConfig(n_particles=200)
    row = dict(clip="c", split="validation", status="complete", particles=200)
    smoothed = dict(row, tracker=ablation.SMOOTHED, before=dict(row, tracker="default"))
    results, names = ablation.with_unrefined([smoothed, dict(row, tracker="+local")], ["+local", ablation.SMOOTHED])
    assert names == ["+local", "default", ablation.SMOOTHED]
    assert [r["tracker"] for r in results] == [ablation.SMOOTHED, "+local", "default"]
    assert ablation.with_unrefined([row], ["+local"]) == ([row], ["+local"])


def test_accuracy_variants_replace_nested_fields():
    import accuracy

    base = accuracy.tracker_configs(200)
    got = accuracy.add_variants(base, ["pfj=particle:particle_filter.jump_fraction=0.2,particle_filter.estimate=mean",
                                       "reg=registration:frontend.open_px=1,registration.pose_prior_weight=0.01"])
    assert got["pfj"].particle_filter.jump_fraction == 0.2 and got["pfj"].particle_filter.estimate == "mean"
    assert got["pfj"].particle_filter.n_particles == 200 and got["particle"] == base["particle"]
    assert got["reg"].frontend.open_px == 1 and got["reg"].registration.pose_prior_weight == 0.01
    # a field that is None by default takes its annotation's type (a file name stays a string)
    net = str(Path(__file__).resolve().parents[1] / "jaxmocap" / "data" / "armnet.npz")
    assert accuracy.add_variants(base, [f"n=registration:arm_network={net}"])["n"].arm_network == net
    with pytest.raises(SystemExit, match="no field"):
        accuracy.add_variants(base, ["x=particle:particle_filter.jumps=1"])
    with pytest.raises(SystemExit, match="BASE"):
        accuracy.add_variants(base, ["x=nothing:frontend.open_px=1"])


# --- the runner (jaxmocap.studies) ---------------------------------------------------------

TOY = '''
import os, time
from pathlib import Path

def work(x, log, fail=False, die_marker=None):
    """Appends its x to the log (so a test sees which jobs ran) and returns x squared."""
    if die_marker is not None and not Path(die_marker).exists():
        Path(die_marker).write_text("died once")
        os._exit(3)  # the process dies midway, as a killed study would
    with open(log, "a") as f:
        f.write(f"{x}\\n")
    if fail:
        raise ValueError(f"job {x} failed on purpose")
    return {"x": x, "square": x * x, "pid": os.getpid(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cwd": os.getcwd(), "cores": sorted(os.sched_getaffinity(0))}
'''


@pytest.fixture
def toy(tmp_path):
    (tmp_path / "toy_jobs.py").write_text(TOY)
    log = tmp_path / "log.txt"
    log.write_text("")

    def make(n, extra=None):
        from jaxmocap.studies import Job

        return [Job(f"toy/{x:02d}", "toy_jobs:work", dict(x=x, log=str(log), **(extra or {}).get(x, {})), path=(str(tmp_path),))
                for x in range(n)]

    return make, log, tmp_path


def _ran(log):
    return sorted(int(v) for v in log.read_text().split())


def test_results_are_stored_and_a_rerun_skips_finished_jobs(toy):
    from jaxmocap.studies import load_results, pending, run_study

    make, log, tmp = toy
    out = tmp / "study"
    jobs = make(4, {2: dict(fail=True)})
    recs = run_study(jobs, out, workers=0)
    assert [r["result"]["square"] for r in recs] == [0, 1, 9]  # the failed job has no result
    assert _ran(log) == [0, 1, 2, 3]
    err = load_results(out, status="error")
    assert [r["name"] for r in err] == ["toy/02"] and "failed on purpose" in err[0]["error"]
    assert "Traceback" in err[0]["traceback"]
    rec = json.loads((out / "runs" / "toy" / "00.json").read_text())
    assert rec["params"]["x"] == 0 and rec["status"] == "done" and rec["seconds"] >= 0
    assert "jax" in rec["environment"]["versions"] and rec["environment"]["machine"]["cpus"] >= 1
    assert [j.name for j in pending(jobs, out)] == ["toy/02"]
    log.write_text("")
    fixed = make(4)  # the error mended: a rerun runs the failed job only
    assert len(run_study(fixed, out, workers=0)) == 4 and _ran(log) == [2]
    log.write_text("")
    run_study(fixed, out, workers=0)
    assert _ran(log) == []
    run_study(fixed[:2], out, workers=0, force=True)
    assert _ran(log) == [0, 1]


def test_a_study_killed_midway_loses_nothing_and_its_rerun_does_only_the_rest(toy):
    import subprocess

    make, log, tmp = toy
    out = tmp / "study"
    marker = tmp / "died"
    jobs = make(5, {3: dict(die_marker=str(marker))})
    driver = tmp / "driver.py"
    driver.write_text("import json, sys\nfrom jaxmocap.studies import Job, run_study\n"
                      f"jobs = [Job(**j) for j in json.loads({json.dumps(json.dumps([dict(name=j.name, fn=j.fn, params=dict(j.params), path=j.path) for j in jobs]))})]\n"
                      f"recs = run_study(jobs, {str(out)!r}, workers=0)\nprint(len(recs))\n")
    first = subprocess.run([sys.executable, str(driver)], capture_output=True, text=True, timeout=120)
    assert first.returncode == 3, first.stderr  # killed while running job 3
    assert _ran(log) == [0, 1, 2]
    assert sorted(p.name for p in (out / "runs" / "toy").iterdir()) == ["00.json", "01.json", "02.json"]
    log.write_text("")
    second = subprocess.run([sys.executable, str(driver)], capture_output=True, text=True, timeout=120)
    assert second.returncode == 0, second.stderr
    assert second.stdout.split()[-1] == "5" and _ran(log) == [3, 4]


def test_the_process_pool_runs_jobs_in_workers_with_one_xla_thread(toy):
    import os

    from jaxmocap.studies import run_study

    make, log, tmp = toy
    seen = []
    recs = run_study(make(4), tmp / "study", workers=2, on_result=lambda r: seen.append(r["name"]))
    assert sorted(seen) == [f"toy/{x:02d}" for x in range(4)]
    pids = {r["result"]["pid"] for r in recs}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert all("--xla_cpu_multi_thread_eigen=false" in r["result"]["xla_flags"] for r in recs)
    if len(os.sched_getaffinity(0)) >= 2:  # each worker pinned to one core of its own
        assert all(len(r["result"]["cores"]) == 1 for r in recs)
        by_pid = {r["result"]["pid"]: r["result"]["cores"][0] for r in recs}
        assert len(set(by_pid.values())) == len(by_pid)
    assert [r["result"]["square"] for r in recs] == [0, 1, 4, 9]


def test_a_worker_that_dies_costs_only_the_jobs_it_held(toy):
    from jaxmocap.studies import load_results, run_study

    make, log, tmp = toy
    out = tmp / "study"
    jobs = make(3, {1: dict(die_marker=str(tmp / "died"))})
    run_study(jobs, out, workers=1)
    lost = load_results(out, status="error")
    assert "toy/01" in [r["name"] for r in lost] and all("worker lost" in r["error"] for r in lost)
    assert "toy/00" in [r["name"] for r in load_results(out)]
    log.write_text("")
    assert len(run_study(jobs, out, workers=1)) == 3
    assert 0 not in _ran(log)  # finished before the worker died: not redone


def test_job_names_and_params_are_checked():
    from jaxmocap.studies import Job, run_study

    with pytest.raises(ValueError, match="letters"):
        Job("../escape", "m:f")
    with pytest.raises(ValueError, match="module:function"):
        Job("a", "nofunction")
    with pytest.raises(ValueError, match="JSON"):
        Job("a", "m:f", dict(x=object()))
    with pytest.raises(ValueError, match="unique"):
        run_study([Job("a", "m:f"), Job("a", "m:f")], "/nonexistent")


@pytest.mark.slow
def test_the_study_runs_on_a_local_ray_cluster(toy):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'jaxmocap[cluster]')")
    from jaxmocap.studies import run_study

    make, log, tmp = toy
    out = tmp / "study"
    try:
        recs = run_study(make(3), out, ray_address="local")
    except Exception as e:  # a sandbox without the sockets Ray needs
        if "ray" in type(e).__module__.lower() or "Ray" in str(e):
            pytest.skip(f"a local Ray cluster could not start here: {type(e).__name__}: {e}")
        raise
    assert not ray.is_initialized()  # the cluster it started is shut down
    assert [r["result"]["square"] for r in recs] == [0, 1, 4]
    assert all(r["environment"]["machine"]["pid"] != __import__("os").getpid() for r in recs)
    log.write_text("")
    assert len(run_study(make(3), out, ray_address="local")) == 3 and _ran(log) == []  # nothing redone


# slow: `ray start` brings up a cluster of its own processes (about 24 s of the default
# suite's 2 cores); the local cluster test above runs the same jobs through Ray
@pytest.mark.slow
def test_the_study_joins_a_running_ray_cluster_and_ships_the_jobs_module(toy):
    """`ray start --head` (a cluster of its own processes), then ``ray_address="auto"``:
    the jobs' module folder reaches the workers as Ray's working_dir."""
    import os
    import subprocess

    pytest.importorskip("ray", reason="Ray is not installed (pip install 'jaxmocap[cluster]')")
    from jaxmocap.studies import run_study

    make, log, tmp = toy
    ray_cli = Path(sys.executable).with_name("ray")
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    start = subprocess.run([str(ray_cli), "start", "--head", "--num-cpus=2", "--include-dashboard=false"],
                           capture_output=True, text=True, timeout=120, env=env)
    if start.returncode != 0:
        pytest.skip(f"`ray start --head` failed here: {start.stderr.strip()[-300:]}")
    try:
        recs = run_study(make(3), tmp / "study", ray_address="auto")
    finally:
        subprocess.run([str(ray_cli), "stop", "--force"], capture_output=True, timeout=120, env=env)
    assert [r["result"]["square"] for r in recs] == [0, 1, 4]
    assert _ran(log) == [0, 1, 2]
    cwd = Path(recs[0]["result"]["cwd"])  # the workers run in Ray's copy of the module folder
    assert cwd != tmp and (cwd / "toy_jobs.py").read_text() == TOY


def test_a_study_command_line_reports_what_it_runs(toy, capsys):
    import argparse

    from jaxmocap import studies

    make, log, tmp = toy
    ap = argparse.ArgumentParser()
    studies.add_arguments(ap)
    args = ap.parse_args(["--workers", "0"])
    jobs = make(3, {1: dict(fail=True)})
    recs = studies.run_from_args(jobs, tmp / "study", args)
    out = capsys.readouterr().out
    assert len(recs) == 2 and "3 jobs, 0 already done, 3 to run" in out
    assert "ERROR toy/01: ValueError: job 1 failed on purpose" in out and "1 of 3 jobs have no result" in out
    studies.run_from_args(make(3), tmp / "study", args)
    assert "3 jobs, 2 already done, 1 to run" in capsys.readouterr().out


def test_the_benchmarks_oracles_hand_over_the_truth_at_the_working_size():
    import accuracy
    import cv2
    import numpy as np

    import jaxmocap as jm
    from jaxmocap.keypoints import KEYPOINT_JOINTS
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=0, width=320, height=240, n_frames=4, n_background=2)
    kp = accuracy.true_keypoints(seq, 3)
    assert kp.shape == (3, len(KEYPOINT_JOINTS), 3) and (kp[..., 2] == 1).all()
    j = list(seq.joint_names).index("l_wrist")
    uv, _ = seq.camera.project_np(seq.joints[2, j])
    assert np.allclose(kp[2, KEYPOINT_JOINTS.index("l_wrist"), :2], uv, atol=1e-3)

    obs = accuracy.true_observations(seq, 3, jm.TrackerConfig(), kp)
    assert len(obs) == 3 and obs[0].shape == (120, 160)
    want = cv2.resize(seq.class_maps[1], (160, 120), interpolation=cv2.INTER_NEAREST)
    assert (np.asarray(obs[1].labels) == want).all()
    # the keypoints moved to the working size: half the pixel coordinates (pixel centres kept)
    assert np.allclose(np.asarray(obs[2].keypoints)[:, :2], (kp[2, :, :2] + 0.5) / 2 - 0.5, atol=1e-4)
    # the avatar's shape: its longer forearm is the model's forearm length scale
    base = accuracy.true_shape(dict(subject_scales={}))
    longer = accuracy.true_shape(dict(subject_scales=dict(forearm_length=1.1)))
    assert base.shape == (8, 3) and np.allclose(longer[[3, 6], 0], 1.1 * base[[3, 6], 0])
    assert np.allclose(np.delete(longer, [3, 6], 0), np.delete(base, [3, 6], 0))
    # only some joints: the others keep their positions with confidence 0
    wrists = accuracy.true_keypoints(seq, 3, accuracy.oracle_keypoint_joints(("wrists", "pose")))
    assert np.allclose(wrists[..., :2], kp[..., :2])
    assert [KEYPOINT_JOINTS[k] for k in np.flatnonzero(wrists[0, :, 2])] == ["l_wrist", "r_wrist"]
    assert set(accuracy.oracle_keypoint_joints(("elbows", "wrists"))) == {"l_elbow", "r_elbow", "l_wrist", "r_wrist"}
    assert accuracy.oracle_keypoint_joints(("keypoints", "elbows")) == tuple(KEYPOINT_JOINTS)
    assert accuracy.oracle_keypoint_joints(("observation", "pose")) is None
    with pytest.raises(SystemExit, match="unknown"):
        accuracy.main(["--devset", "", "--no-greta", "--oracle", "segmentation"])


def test_the_benchmark_saves_tracks_that_load_back(tmp_path):
    import accuracy
    import numpy as np

    import jaxmocap as jm

    T = 3
    tr = jm.Track(angles=np.zeros((T, jm.N_ANGLES)), translation=np.ones((T, 3)),
                  joints=np.arange(T * len(jm.JOINT_NAMES) * 3, dtype=float).reshape(T, -1, 3),
                  region_residual=np.zeros(T), edge_residual=np.zeros(T), seconds=np.zeros(T),
                  shape=np.ones((8, 3)), camera=jm.Camera(160, 120, 200, 200, 80, 60), frame_index=np.arange(2, 5))
    path = tmp_path / "tracks" / "registration" / "clip.npz"
    accuracy.save_track(path, tr)
    back = np.load(path)
    assert np.array_equal(back["joints"], tr.joints) and np.array_equal(back["frame_index"], [2, 3, 4])
    assert tuple(back["joint_names"]) == tuple(jm.JOINT_NAMES) and back["shape"].shape == (8, 3)
    assert np.array_equal(back["region_residual"], tr.region_residual) and back["edge_residual"].shape == (T,)
    assert "calibration_depth_mm" not in back  # a track given its first pose was not calibrated
    calibrated = jm.Track(**{**vars(tr), "calibration": dict(depth_mm=1834.5)})
    accuracy.save_track(path, calibrated)
    assert float(np.load(path)["calibration_depth_mm"]) == 1834.5
    assert "depth_sd_mm" not in np.load(path)  # tracked without the depth lifting
    sd = np.full((T, len(jm.JOINT_NAMES)), np.nan)
    sd[:, jm.JOINT_NAMES.index("l_wrist")] = 80.0
    accuracy.save_track(path, jm.Track(**{**vars(tr), "depth_sd_mm": sd}))
    np.testing.assert_array_equal(np.load(path)["depth_sd_mm"], sd)


def test_error_anatomy_viterbi_finds_the_cheapest_path():
    import itertools

    import error_anatomy
    import numpy as np

    rng = np.random.default_rng(3)
    unary, pair = rng.random((5, 3)), rng.random((4, 3, 3))
    cost = lambda p: unary[np.arange(5), p].sum() + sum(pair[t, p[t], p[t + 1]] for t in range(4))  # noqa: E731
    best = min(itertools.product(range(3), repeat=5), key=lambda p: cost(np.array(p)))
    assert tuple(error_anatomy.viterbi(unary, pair)) == best


# slow: it renders and scores a synthetic clip through every column of the study (about 26 s)
@pytest.mark.slow
def test_error_anatomy_of_a_perfect_track_is_zero():
    import error_anatomy
    import jax.numpy as jnp
    import numpy as np

    import jaxmocap as jm
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=0, width=160, height=120, n_frames=5, n_background=1)
    shape = np.asarray(jm.default_shape())
    joints = np.stack([np.asarray(jm.forward_kinematics(jnp.asarray(a, jnp.float32), jnp.asarray(t, jnp.float32),
                                                        jnp.asarray(shape)).joints_cam_mm)
                       for a, t in zip(seq.angles, seq.translation)])
    track = dict(angles=seq.angles, translation=seq.translation, joints=joints, shape=shape,
                 joint_names=np.array(jm.JOINT_NAMES), frame_index=np.arange(5))
    r = error_anatomy.clip_anatomy(track, joints, jm.JOINT_NAMES, grid=[(1.0, 50.0)], true_angles=seq.angles,
                                   true_translation=seq.translation)
    assert r["tracker"] < 1e-3 and r["less bias"] < 1e-3 and r["sides oracle"] < 1e-3
    assert r["hold first"] > 1.0 and r["true mean"] <= r["hold first"]  # joy moves its arms
    assert r["corr x"] > 0.999 and r["resolved"]["1,50"] >= r["sides oracle"]
    assert 0.0 <= r["prior picks truth"] <= 1.0 and 0.0 <= r["prior flat"] <= 1.0
    # the cost or the search: the track is the truth, so it scores the truth's F, never below it
    c = error_anatomy.cost_or_search(track, seq, shape, every=2)
    assert c["F track"] == pytest.approx(c["F truth"]) == pytest.approx(c["F truth, its shape"])
    assert c["track < truth"] == 0.0 and c["F track"] < 1.0
    # the arms in the image and the size: exact for the truth itself, with a calibrated
    # depth 10 % too far costing 10 % of the arms' distance from the shoulders
    depth = float(seq.translation[0, 2])
    im = error_anatomy.image_and_size(dict(track, calibration_depth_mm=1.1 * depth), seq.camera, joints,
                                      jm.JOINT_NAMES, depth, subject_size=1.25)
    rel = np.stack([error_anatomy._rel(joints, jm.JOINT_NAMES, s) for s in "lr"], 1).reshape(5, 4, 3)
    assert im["forearm 2-D"] == pytest.approx(1.0) and im["wrist along forearm"] == pytest.approx(0.0, abs=1e-6)
    assert im["depth"] == pytest.approx(0.1) and im["by size"] == pytest.approx(-0.2)
    assert im["size floor"] == pytest.approx(0.1 * np.linalg.norm(rel, axis=-1).mean())
    assert error_anatomy.image_and_size(track, seq.camera, joints, jm.JOINT_NAMES, depth)["depth"] is None
    # wrists moved a fifth of the way back to the elbows: the forearms short in the image
    short = joints.copy()
    for s in "lr":
        el, wr = jm.JOINT_NAMES.index(f"{s}_elbow"), jm.JOINT_NAMES.index(f"{s}_wrist")
        short[:, wr] = short[:, el] + 0.8 * (short[:, wr] - short[:, el])
    im = error_anatomy.image_and_size(dict(track, joints=short), seq.camera, joints, jm.JOINT_NAMES)
    assert im["forearm 2-D"] == pytest.approx(0.8, abs=0.02) and im["wrist along forearm"] < -0.5
    # the table's mean row: the depths' magnitudes unsigned, the wrists' signed mean kept
    rows = {"a": {"image": {**im, "wrist along forearm": 2.0, "depth": -0.1, "by size": 0.02}},
            "b": {"image": {**im, "wrist along forearm": 1.0, "depth": 0.05, "by size": None}}}
    assert error_anatomy.image_table(rows).splitlines()[-1].split(" | ")[2:5] == ["+1.5", "7.5%", "2.0%"]


def test_offline_smoothing_scores_saved_tracks_under_each_setting(tmp_path, capsys):
    import json

    import numpy as np
    import offline_smoothing

    import jaxmocap as jm
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=0, width=160, height=120, n_frames=24, n_background=1)
    (tmp_path / "devset" / "clips").mkdir(parents=True)
    jm.save_sequence(tmp_path / "devset" / "clips" / "c.npz", seq)
    # the truth's poses with noise, as a tracker's saved estimates
    rng = np.random.default_rng(0)
    noisy = np.clip(seq.angles + 0.05 * rng.standard_normal(seq.angles.shape), jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD)
    tracks = tmp_path / "tracks"
    tracks.mkdir()
    np.savez(tracks / "c.npz", angles=noisy, translation=seq.translation, shape=np.asarray(jm.default_shape()),
             frame_index=np.arange(24))
    out = tmp_path / "r.json"
    assert offline_smoothing.main(["--devset", str(tmp_path / "devset"), "--tracks", str(tracks), "--sigmas", "1,2",
                                   "--causal", "0.5", "--out", str(out)]) == 0
    rows = {(r["kind"], r["value"]): r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {("none", 0.0), ("causal", 0.5), ("offline", 1.0), ("offline", 2.0)}
    # the model is the avatar's stand-in here, so the error is not zero; smoothing white
    # noise lowers the jitter, the offline one without the causal one's lag
    jit = {k: r["jitter_mm"] for k, r in rows.items()}
    assert jit[("offline", 2.0)] < jit[("offline", 1.0)] < jit[("none", 0.0)]
    assert jit[("causal", 0.5)] < jit[("none", 0.0)]
    assert rows[("offline", 1.0)]["root_relative_mm"] < rows[("causal", 0.5)]["root_relative_mm"]
    # the causal setting is the Session's recursion
    ref = offline_smoothing.causal(noisy, 0.5)
    assert np.allclose(ref[1], 0.5 * noisy[1] + 0.5 * noisy[0]) and np.allclose(ref[0], noisy[0])
    printed = capsys.readouterr().out
    assert "| offline sigma = 1 frames |" in printed and "| causal s = 0.5 |" in printed


def test_mediapipe_keypoints_writes_a_file_that_track_reads(tmp_path):
    import numpy as np

    sys.path.insert(0, str(ROOT / "experiments" / "peers"))
    import mediapipe_keypoints

    from jaxmocap.keypoints import KEYPOINT_JOINTS, MEDIAPIPE_LANDMARKS, load_keypoints

    rng = np.random.default_rng(0)
    lm = dict(image=rng.uniform(0, 160, (3, 33, 2)), visibility=rng.uniform(0, 1, (3, 33)),
              detected=np.array([True, False, True]), world=rng.normal(size=(3, 33, 3)))
    out = tmp_path / "kp.npz"
    kp = mediapipe_keypoints.write_keypoints(out, lm)
    back = load_keypoints(out)  # as jaxmocap track --keypoints reads it
    assert back.shape == (3, len(KEYPOINT_JOINTS), 3) and np.allclose(back, kp)
    # pixel centres at integers (MediaPipe puts the image corner at 0)
    assert np.allclose(back[0, :, :2], lm["image"][0, list(MEDIAPIPE_LANDMARKS)] - 0.5) and (back[1, :, 2] == 0).all()
    assert np.array_equal(np.load(out)["world"], lm["world"])


def test_the_benchmark_scores_the_depth_uncertainty():
    """Per clip the counts of depth errors within one and two reported sds, pooled per set
    and tracker below the summary table."""
    import accuracy
    import numpy as np

    import jaxmocap as jm
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=0, first_frames=4)
    names = list(jm.JOINT_NAMES)
    joints = np.asarray(seq.joints, float).copy()
    joints[:, names.index("l_wrist"), 2] += 50.0  # 50 mm off in depth; the other lifted joints exact
    sd = np.full((len(joints), len(names)), np.nan)
    sd[:, [names.index(j) for j in ("l_elbow", "r_elbow", "r_wrist")]] = 1.0
    sd[:, names.index("l_wrist")] = 30.0  # 50 mm is within two of these, not one
    tr = jm.Track(angles=np.asarray(seq.angles), translation=np.asarray(seq.translation), joints=joints,
                  region_residual=np.zeros(len(joints)), edge_residual=np.zeros(len(joints)),
                  seconds=np.zeros(len(joints)), shape=np.ones((8, 3)), camera=seq.camera, depth_sd_mm=sd)
    from jaxmocap.evaluate import motion_errors

    c = accuracy.depth_uncertainty_counts(motion_errors(tr.joints, seq.joints, camera=seq.camera), tr)
    T = len(joints)
    assert c == dict(n=4 * T, within_1sd=3 * T, within_2sd=4 * T)
    rows = [dict(tracker="registration", split="validation", depth_uncertainty=c),
            dict(tracker="registration", split="validation", depth_uncertainty=dict(n=4, within_1sd=0, within_2sd=4)),
            dict(tracker="mediapipe", split="validation")]
    lines = accuracy.depth_uncertainty_lines(rows, ["registration", "mediapipe"])
    share = 100 * 3 * T / (4 * T + 4)
    assert lines[-1] == (f"- validation / registration: {share:.1f}% within one reported sd, 100.0% within two "
                         f"({4 * T + 4} joint-frames)") and not any("mediapipe" in x for x in lines)
    assert accuracy.depth_uncertainty_lines(rows[2:], ["mediapipe"]) == []
