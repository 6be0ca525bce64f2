"""BVH reading and retargeting onto the H-Anim model (jaxmocap.io.bvh_read, jaxmocap.retarget)."""

from pathlib import Path

import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.io import write_bvh
from jaxmocap.io.bvh_read import read_bvh, world_transforms
from jaxmocap.retarget import (RetargetConfig, euler_from_matrix, find_roles, matrix_from_euler, resample_motion,
                               retarget)

DATA = Path(__file__).parent / "data"
EXCERPT = DATA / "bandai_punch_excerpt.bvh"  # an allowed content (punch); credit in tests/data/README.md
CMU_NAMES = {"Hips": "Hips", "Spine": "LowerBack", "Chest": "Spine", "Neck": "Neck", "Head": "Head",
             "Shoulder_L": "LeftShoulder", "UpperArm_L": "LeftArm", "LowerArm_L": "LeftForeArm", "Hand_L": "LeftHand",
             "Shoulder_R": "RightShoulder", "UpperArm_R": "RightArm", "LowerArm_R": "RightForeArm",
             "Hand_R": "RightHand"}


@pytest.mark.parametrize("axes", [(1, 2, 0), (0, 2, 1), (1, 0, 2), (0, 1, 2), (2, 1, 0)])
def test_euler_round_trip_and_composition(axes):
    rng = np.random.default_rng(0)
    a = rng.uniform(-1.4, 1.4, (200, 3))
    R = matrix_from_euler(a, axes)
    np.testing.assert_allclose(euler_from_matrix(R, axes), a, atol=1e-9)
    # the composition is the model's: R = R_i(a) R_j(b) R_k(c) with body.axis_rotation
    from jaxmocap.body import axis_rotation

    ref = np.asarray(axis_rotation(a[0, 0], axes[0]) @ axis_rotation(a[0, 1], axes[1]) @ axis_rotation(a[0, 2], axes[2]))
    np.testing.assert_allclose(R[0], ref, atol=1e-6)


def _motion(T=40, seed=0):
    """Poses inside Table 2-1 (elbows bent or straight), the trunk turning less than 20 deg."""
    rng = np.random.default_rng(seed)
    lo, hi = jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD
    a = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), (T, 20))
    a[:, 0] = rng.uniform(-0.3, 0.3, T)  # vl5 torsion
    t = np.stack([rng.uniform(-50, 50, T), rng.uniform(150, 250, T), rng.uniform(1600, 2000, T)], 1)
    return a, t


def test_the_models_own_bvh_retargets_to_its_angles(tmp_path):
    a, t = _motion()
    p = write_bvh(tmp_path / "m.bvh", a, t, fps=30.0)
    r = retarget(read_bvh(p))
    got = r.angles
    # every relative joint rotation exactly; the root's torsion up to the camera's yaw (it
    # faces the first half second's mean facing)
    np.testing.assert_allclose(got[:, 1:], a[:, 1:], atol=2e-3)
    d = got[:, 0] - a[:, 0]
    assert np.ptp(d) < 2e-3 and abs(d.mean()) < 0.3
    assert r.report["mean_error_mm"] < 1.0 and r.report["frames_with_a_clipped_angle"] == 0.0
    assert r.report["unit_mm"] == 1.0
    # the fitted proportions are the model's
    P = jm.Proportions()
    assert abs(r.proportions.upper_arm_length - P.upper_arm_length) < 0.5
    assert abs(r.proportions.shoulder_half_width - P.shoulder_half_width) < 0.5


def test_angles_beyond_table_2_1_are_clipped_and_counted(tmp_path):
    a, t = _motion(T=30, seed=1)
    a[:, jm.ANGLE_NAMES.index("l_elbow_flexion")] = np.radians(-60)
    b = a.copy()
    b[10:20, jm.ANGLE_NAMES.index("l_shoulder_abduct")] = np.radians(130)  # beyond its 100 deg
    r = retarget(read_bvh(write_bvh(tmp_path / "m.bvh", b, t, fps=30.0)))
    frac = r.report["clipped_fraction"]
    assert frac["l_shoulder_abduct"] == pytest.approx(10 / 30) and frac["r_elbow_flexion"] == 0.0
    assert jm.within_limits(r.angles).all()
    assert r.report["max_error_mm"] > 50  # the clipped arm is off


def test_bandai_excerpt_retargets_close_to_its_joints():
    m = read_bvh(EXCERPT)
    assert m.n_frames >= 40 and abs(m.fps - 30.0) < 0.01
    r = retarget(m, RetargetConfig(camera_distance_mm=2000.0))
    assert r.angles.shape == (m.n_frames, 20) and jm.within_limits(r.angles).all()
    assert r.report["unit_mm"] == 10.0  # centimetres
    assert r.report["mean_error_mm"] < 25.0, r.report
    # the camera sees the subject from 2 m, upright: the head above the root
    assert abs(r.translation[0, 2] - 2000.0) < 1.0
    j = r.bvh_joints_cam_mm[0]
    assert j[jm.JOINT_NAMES.index("skullbase"), 1] < j[jm.JOINT_NAMES.index("vl5"), 1]
    assert j[jm.JOINT_NAMES.index("l_shoulder"), 0] > j[jm.JOINT_NAMES.index("r_shoulder"), 0]  # left = camera +x


def test_cmu_style_names_give_the_same_motion():
    text = EXCERPT.read_text()
    for old, new in CMU_NAMES.items():
        text = text.replace(f"JOINT {old}\n", f"JOINT {new}\n").replace(f"ROOT {old}\n", f"ROOT {new}\n")
    a = retarget(read_bvh(EXCERPT))
    b = retarget(read_bvh(text))
    assert "LeftForeArm" in read_bvh(text).names
    np.testing.assert_allclose(b.angles, a.angles, atol=1e-9)


def test_bad_bvh_files_give_clear_errors(tmp_path):
    text = EXCERPT.read_text()
    with pytest.raises(ValueError, match="truncated"):
        read_bvh(text[: int(len(text) * 0.8)])
    with pytest.raises(ValueError, match="not a BVH"):
        read_bvh(tmp_path / "x.bvh") if (tmp_path / "x.bvh").write_text("hello") else None
    with pytest.raises(FileNotFoundError):
        read_bvh(tmp_path / "missing.bvh")
    no_arms = text.replace("JOINT LowerArm_L\n", "JOINT Thing_L\n")
    with pytest.raises(ValueError, match="l_elbow"):
        find_roles(read_bvh(no_arms).names)


def test_world_transforms_compose_offsets_and_rotations():
    text = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT B
  {
    OFFSET 10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 5 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 90 0 0
"""
    m = read_bvh(text)
    R, p = world_transforms(m)
    np.testing.assert_allclose(p[0, 1], [11, 2, 3])
    np.testing.assert_allclose(p[1, 1], [0, 10, 0], atol=1e-9)  # the root turned 90 deg about z
    np.testing.assert_allclose(R[1, 1] @ [1, 0, 0], [-1, 0, 0], atol=1e-9)  # and B another 90


def test_resample_keeps_the_ends_and_wraps_the_torsion():
    T = 31
    a = np.zeros((T, 20))
    a[:, 0] = np.linspace(np.radians(170), np.radians(190), T)  # across +-180
    a[:, 0] = (a[:, 0] + np.pi) % (2 * np.pi) - np.pi
    t = np.stack([np.linspace(0, 300, T)] * 3, 1)
    b, u = resample_motion(a, t, 30.0, 25.0)
    assert len(b) == 26 and u[-1, 0] == pytest.approx(300.0) and u[0, 0] == 0.0
    assert np.all(np.abs(np.degrees(b[:, 0])) >= 169.9)  # no sweep through 0 deg


def test_the_euler_solution_nearer_table_2_1_is_chosen():
    from jaxmocap.retarget import euler_within

    lo, hi = np.radians([-110, -20, -60]), np.radians([25, 100, 30])  # left shoulder: flexion, abduct, twisting
    a = np.radians([[-20.0, 130.0, 10.0], [-20.0, 60.0, 10.0]])  # an arm raised sideways above the shoulder
    R = matrix_from_euler(a, (0, 2, 1))
    np.testing.assert_allclose(euler_within(R, (0, 2, 1), lo, hi), a, atol=1e-9)
    assert abs(np.degrees(euler_from_matrix(R, (0, 2, 1))[0, 1])) <= 90.0  # the principal solution is the other


def test_the_travel_is_taken_out_as_a_webcam_sees_a_walk(tmp_path):
    """A subject walking 1.5 m/s sideways for 4 s with a 30 mm sway stays in place (its
    sway kept); without the removal the root travels the whole 6 m."""
    T, fps = 120, 30.0
    a = np.zeros((T, 20))
    a[:, jm.ANGLE_NAMES.index("l_elbow_flexion")] = a[:, jm.ANGLE_NAMES.index("r_elbow_flexion")] = -0.6
    time_s = np.arange(T) / fps
    sway = 30.0 * np.sin(2 * np.pi * 1.0 * time_s)
    t = np.stack([1500.0 * time_s + sway, np.full(T, 200.0), np.full(T, 1800.0)], 1)
    p = write_bvh(tmp_path / "walk.bvh", a, t, fps=fps)
    kept = retarget(read_bvh(p)).translation
    moved = retarget(read_bvh(p), RetargetConfig(remove_travel=False)).translation
    assert np.ptp(moved[:, 0]) > 5000
    assert np.ptp(kept[:, 0]) < 120 and np.ptp(kept[:, 2]) < 1.0
    assert np.ptp(kept[:, 0]) > 30  # the sway stays


def test_synth_renders_a_bvh_with_its_ground_truth(tmp_path, capsys):
    from jaxmocap import cli

    rc = cli.main(["synth", "--bvh", str(EXCERPT), "--out", str(tmp_path), "--frames", "4", "--size", "160x120",
                   "--background", "skin", "--yaw-deg", "10"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "retargeted joints" in out and "Table 2-1" in out
    seq = jm.load_sequence(tmp_path / "bandai_punch_excerpt.npz")
    assert seq.n_frames == 4 and seq.fps == 25.0 and seq.camera.size == (160, 120)
    assert seq.joints.shape == (4, 9, 3) and jm.within_limits(seq.angles).all()
    assert (seq.class_maps == jm.HEAD).any() and (tmp_path / "bandai_punch_excerpt.mp4").exists()
    assert cli.main(["synth", "--bvh", str(tmp_path / "missing.bvh"), "--out", str(tmp_path)]) == 2
