"""Tests of the GRETA-style synthetic sequences (jaxmocap.synth)."""

from __future__ import annotations

import argparse
import dataclasses

import cv2
import jax
import numpy as np
import pytest

import jaxmocap
from jaxmocap.body import (
    ANGLE_INDEX,
    ANGLE_MAX_RAD,
    ANGLE_MIN_RAD,
    ARMS,
    BACKGROUND,
    CLOTHES,
    HEAD,
    JOINT_INDEX,
    JOINT_NAMES,
    Proportions,
    bone_lengths_mm,
    forward_kinematics,
)
from jaxmocap.camera import Camera
from jaxmocap.synth import (
    AVATAR_PROPORTIONS,
    GESTURES,
    AvatarSubject,
    gesture_trajectory,
    make_sequence,
    write_previews,
)
from jaxmocap.synth.avatar import build_avatar_mesh, rasterize, render_frame, room_background, Lighting

T_SMALL = 6  # frames of the rendered test sequences (one jit shape for all of them)


def _fk_joints(angles, translation, proportions):
    f = jax.vmap(lambda a, t: forward_kinematics(a, t, None, proportions).joints_cam_mm)
    return np.asarray(f(np.asarray(angles), np.asarray(translation)), np.float64)


@pytest.fixture(scope="module")
def joy():
    return make_sequence("joy", seed=0, n_frames=T_SMALL)


# ---------------------------------------------------------------------------
# Trajectories (no rendering)
# ---------------------------------------------------------------------------

def test_gesture_names_and_bad_name():
    assert GESTURES == ("raising_arms", "joy", "exclaiming", "asking")
    with pytest.raises(ValueError, match="raising_arms"):
        gesture_trajectory("waving", 10, 0)
    with pytest.raises(ValueError, match="n_frames"):
        gesture_trajectory("joy", 0, 0)


@pytest.mark.parametrize("gesture", GESTURES)
def test_full_length_trajectories_strictly_inside_limits_and_smooth(gesture):
    for seed in range(4):
        a, t = gesture_trajectory(gesture, 165, seed)
        assert a.shape == (165, 20) and t.shape == (165, 3)
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(t))
        margin = np.deg2rad(0.4)
        assert np.all(a > ANGLE_MIN_RAD + margin) and np.all(a < ANGLE_MAX_RAD - margin)
        step = np.rad2deg(np.abs(np.diff(a, axis=0)))
        acc = np.rad2deg(np.abs(np.diff(a, 2, axis=0)))
        assert step.max() < 30.0, f"{gesture} seed {seed}: {step.max():.1f} deg in one frame"
        assert acc.max() < 12.0, f"{gesture} seed {seed}: acceleration {acc.max():.1f} deg/frame^2"
        assert np.abs(np.diff(t, axis=0)).max() < 30.0
        # root depth 1.2 - 1.8 m throughout
        assert 1200 < t[:, 2].min() and t[:, 2].max() < 1800


def test_trajectory_reproducible_and_seeded():
    a0, t0 = gesture_trajectory("exclaiming", 165, 7)
    a1, t1 = gesture_trajectory("exclaiming", 165, 7)
    np.testing.assert_array_equal(a0, a1)
    np.testing.assert_array_equal(t0, t1)
    a2, t2 = gesture_trajectory("exclaiming", 165, 8)
    assert np.rad2deg(np.abs(a2 - a0)).max() > 1.0
    assert np.abs(t2 - t0).max() > 1.0
    # small variations of the same gesture: extremes within a few degrees, mean pose close
    assert np.rad2deg(np.abs(a2.max(0) - a0.max(0))).max() < 15.0
    assert np.rad2deg(np.abs(a2.min(0) - a0.min(0))).max() < 15.0
    assert np.rad2deg(np.abs(a2.mean(0) - a0.mean(0))).max() < 8.0


def test_first_frame_pose_is_fronto_parallel():
    for g in GESTURES:
        a, _ = gesture_trajectory(g, 165, 3)
        deg = np.rad2deg(a[0])
        for name in ("vl5_torsion", "vl5_roll", "vl5_tilt", "skullbase_roll", "skullbase_torsion", "skullbase_tilt"):
            assert abs(deg[ANGLE_INDEX[name]]) < 0.5, name
        assert 15 < deg[ANGLE_INDEX["l_shoulder_abduct"]] < 32
        assert -32 < deg[ANGLE_INDEX["r_shoulder_abduct"]] < -15
        for name in ("l_shoulder_flexion", "r_shoulder_flexion", "l_shoulder_twisting", "r_shoulder_twisting"):
            assert abs(deg[ANGLE_INDEX[name]]) < 10, name


def test_n_frames_resamples_the_same_motion():
    a_full, _ = gesture_trajectory("asking", 165, 0)
    a_half, _ = gesture_trajectory("asking", 83, 0)
    assert a_half.shape == (83, 20)
    np.testing.assert_allclose(a_half[0], a_full[0], atol=1e-9)
    np.testing.assert_allclose(a_half[-1], a_full[-1], atol=np.deg2rad(2.0))
    # the middle frame of the half-length sequence is the middle of the gesture
    assert np.rad2deg(np.abs(a_half[41] - a_full[82])).max() < 6.0


def test_gestures_have_their_characteristics():
    cam = Camera.default()
    ev = [JOINT_INDEX[n] for n in ("l_elbow", "l_wrist", "r_elbow", "r_wrist")]
    stats = {}
    for g in GESTURES:
        a, t = gesture_trajectory(g, 165, 0)
        J = _fk_joints(a, t, AVATAR_PROPORTIONS)
        rel_depth = J[:, ev, 2] - J[:, [JOINT_INDEX["vl5"]], 2]
        speed = np.linalg.norm(np.diff(J[:, ev], axis=0), axis=-1).max()
        uv, _ = cam.project_np(J[:, ev])
        in_frame = np.mean((uv[..., 0] >= 0) & (uv[..., 0] <= cam.width - 1) & (uv[..., 1] >= 0)
                           & (uv[..., 1] <= cam.height - 1))
        stats[g] = dict(depth=np.ptp(rel_depth, axis=0).max(), speed=speed, in_frame=in_frame,
                        head_depth=np.ptp(J[:, JOINT_INDEX["skullbase"], 2]),
                        tz=np.ptp(t[:, 2]), tilt=np.rad2deg(np.ptp(a[:, ANGLE_INDEX["vl5_tilt"]])),
                        twist=np.rad2deg(min(np.ptp(a[:, ANGLE_INDEX["l_shoulder_twisting"]]),
                                             np.ptp(a[:, ANGLE_INDEX["r_shoulder_twisting"]]))))
    s = stats
    assert s["raising_arms"]["depth"] < 100.0  # fronto-parallel
    for g in ("joy", "exclaiming", "asking"):
        assert s[g]["depth"] > 3 * s["raising_arms"]["depth"] and s[g]["depth"] > 250.0, g
    assert s["exclaiming"]["twist"] > 40.0  # arm rotations
    assert s["asking"]["tz"] > 120.0 and s["asking"]["tilt"] > 15.0  # forward / backward
    assert s["asking"]["head_depth"] > 1.5 * max(s[g]["head_depth"] for g in ("raising_arms", "joy", "exclaiming"))
    for g in ("joy", "asking"):  # a fast movement (> 1.5 m/s at 25 fps)
        assert s[g]["speed"] > 2.0 * s["raising_arms"]["speed"] and s[g]["speed"] > 60.0, g
    for g in GESTURES:  # elbows and wrists in the picture
        assert s[g]["in_frame"] > 0.97, g


def test_distance_and_framing():
    _, t = gesture_trajectory("joy", 20, 0, distance_mm=1800)
    assert t[0, 2] == pytest.approx(1800.0)
    with pytest.raises(ValueError, match="1000-2000"):
        gesture_trajectory("joy", 20, 0, distance_mm=900)
    # the head stays at the top of the image whatever the distance and frame size
    for d in (1100.0, 1500.0, 2000.0):
        for cam in (Camera.default(), Camera.from_fov(320, 240, 55.0)):
            a, t = gesture_trajectory("joy", 2, 0, distance_mm=d, camera=cam)
            J = _fk_joints(a, t, AVATAR_PROPORTIONS)
            uv, _ = cam.project_np(J[0])
            v_skull = uv[JOINT_INDEX["skullbase"], 1] / cam.height
            v_root = uv[JOINT_INDEX["vl5"], 1] / cam.height
            assert 0.12 < v_skull < 0.4
            assert v_root > v_skull + 0.2


# ---------------------------------------------------------------------------
# Subject
# ---------------------------------------------------------------------------

def test_avatar_proportions_differ_from_the_tracker_default():
    d, a = dataclasses.asdict(Proportions()), dataclasses.asdict(AVATAR_PROPORTIONS)
    rel = {k: abs(a[k] / d[k] - 1.0) for k in d if d[k] != 0}
    for k in ("shoulder_half_width", "upper_arm_length", "forearm_length", "chest_half_width"):
        assert 0.03 <= rel[k] <= 0.1, (k, rel[k])
    assert max(rel.values()) <= 0.5


def test_subject_scales():
    s = AvatarSubject(upper_arm_length=1.1, torso_width=0.9)
    p = s.proportions_mm()
    assert p.upper_arm_length == pytest.approx(1.1 * AVATAR_PROPORTIONS.upper_arm_length)
    assert p.shoulder_half_width == pytest.approx(0.9 * AVATAR_PROPORTIONS.shoulder_half_width)
    with pytest.raises(ValueError, match="forearm_length"):
        AvatarSubject(forearm_length=1.2)
    r1, r2 = AvatarSubject.random(3), AvatarSubject.random(3)
    assert r1 == r2 and r1 != AvatarSubject.random(4)
    assert all(abs(v - 1) <= 0.15 for v in r1.scales().values())


def test_scaled_subject_gives_scaled_ground_truth_and_silhouette():
    wide = AvatarSubject(torso_width=1.15, upper_arm_length=1.12)
    narrow = AvatarSubject(torso_width=0.85, upper_arm_length=0.9)
    seqs = [make_sequence("raising_arms", n_frames=T_SMALL, n_background=0, subject=s) for s in (wide, narrow)]
    for seq, s in zip(seqs, (wide, narrow)):
        bones = np.asarray(bone_lengths_mm(seq.joints))
        np.testing.assert_allclose(bones[:, JOINT_INDEX["l_elbow"]], s.proportions_mm().upper_arm_length, rtol=1e-5)
        assert seq.meta["avatar"]["proportions_mm"]["upper_arm_length"] == pytest.approx(
            s.proportions_mm().upper_arm_length)
    clothes = [(seq.class_maps[0] == CLOTHES).sum() for seq in seqs]
    assert clothes[0] > 1.15 * clothes[1]


# ---------------------------------------------------------------------------
# Renderer
# ---------------------------------------------------------------------------

def _brute_force_zbuffer(v, faces, cam):
    """Reference: every pixel centre against every front-facing triangle, the nearest
    (largest interpolated 1/z) wins."""
    uv, z = cam.project_np(v)
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    p = np.stack([xx, yy], -1).astype(float)
    face = np.full((cam.height, cam.width), -1)
    best = np.zeros((cam.height, cam.width))

    def cross2(a, b):
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

    for f, tri in enumerate(faces):
        n = np.cross(v[tri[1]] - v[tri[0]], v[tri[2]] - v[tri[0]])
        if n @ v[tri[0]] >= 0:
            continue
        a, b, c = uv[tri]
        area = cross2(b - a, c - a)
        l0 = cross2(b - p, c - p) / area
        l1 = cross2(c - p, a - p) / area
        l2 = 1.0 - l0 - l1
        inside = (l0 >= -1e-7) & (l1 >= -1e-7) & (l2 >= -1e-7)
        inv = l0 / z[tri[0]] + l1 / z[tri[1]] + l2 / z[tri[2]]
        win = inside & (inv > best)
        best[win], face[win] = inv[win], f
    return face


def test_rasterizer_matches_brute_force_reference():
    cam = Camera.from_fov(64, 48, 55.0)
    rng = np.random.default_rng(0)
    # a few random front-facing triangles at different depths, overlapping
    tris = []
    for _ in range(12):
        c = np.array([rng.uniform(-150, 150), rng.uniform(-100, 100), rng.uniform(800, 1200)])
        p = c + rng.uniform(-300, 300, (3, 3)) * np.array([1, 1, 0.3])
        if np.cross(p[1] - p[0], p[2] - p[0]) @ p[0] > 0:
            p = p[[0, 2, 1]]
        tris.append(p)
    tris.append(np.array([[0, 0, 900.0], [100, 0, 900.0], [0, 100, 900.0]])[[0, 1, 2]])  # a back face
    v = np.concatenate(tris)
    faces = np.arange(len(v)).reshape(-1, 3)
    frags = rasterize(v, faces, cam)
    fast = np.full(cam.width * cam.height, -1)
    fast[frags.pixel] = frags.face
    ref = _brute_force_zbuffer(v, faces, cam).ravel()
    assert (ref >= 0).sum() > 500 and len(np.unique(ref)) > 8
    # identical except possibly a pixel centre lying exactly on a shared edge
    assert np.mean(fast == ref) > 0.995
    np.testing.assert_allclose(frags.bary.sum(-1), 1.0, atol=1e-9)


def test_avatar_mesh_is_fine_and_not_the_tracker_model():
    mesh = build_avatar_mesh()
    assert mesh.n_faces > 5000
    assert set(np.unique(mesh.face_segment)) == set(range(8))
    tracker = jaxmocap.default_model()
    assert mesh.n_faces > 5 * tracker.n_faces
    np.testing.assert_allclose(np.linalg.norm(mesh.normals_local, axis=-1), 1.0, atol=1e-6)


def test_sequence_arrays_and_meta(joy):
    T, H, W = T_SMALL, 120, 160
    assert joy.frames.shape == (T, H, W, 3) and joy.frames.dtype == np.uint8
    assert joy.background.shape == (20, H, W, 3) and joy.background.dtype == np.uint8
    assert joy.class_maps.shape == (T, H, W) and joy.class_maps.dtype == np.uint8
    assert joy.angles.shape == (T, 20) and joy.translation.shape == (T, 3) and joy.joints.shape == (T, 9, 3)
    assert joy.joint_names == JOINT_NAMES
    assert joy.fps == 25.0 and (joy.camera.width, joy.camera.height) == (W, H)
    assert set(np.unique(joy.class_maps)) <= {BACKGROUND, HEAD, ARMS, CLOTHES}
    assert {HEAD, ARMS, CLOTHES} <= set(np.unique(joy.class_maps[0]))
    for key in ("name", "gesture", "seed", "avatar", "renderer", "illumination", "illumination_change_frame"):
        assert key in joy.meta
    assert joy.meta["gesture"] == "joy" and joy.meta["illumination_change_frame"] is None
    assert 1200 < joy.translation[0, 2] < 1800


def test_joints_are_forward_kinematics_with_the_avatar_proportions(joy):
    p = Proportions(**joy.meta["avatar"]["proportions_mm"])
    for i in range(T_SMALL):
        j = np.asarray(forward_kinematics(joy.angles[i], joy.translation[i], None, p).joints_cam_mm)
        np.testing.assert_allclose(joy.joints[i], j, atol=1e-2)
    # and not with the tracker's default body
    j_default = np.asarray(forward_kinematics(joy.angles[0], joy.translation[0]).joints_cam_mm)
    assert np.abs(j_default - joy.joints[0]).max() > 10.0


def test_class_map_consistent_with_frames(joy):
    bg = joy.background.astype(np.float64).mean(0)
    sigma = float(joy.meta["renderer"]["noise_sigma"])
    for i in range(T_SMALL):
        f = joy.frames[i].astype(np.float64)
        c = joy.class_maps[i]
        diff = np.abs(f - bg).max(-1)
        bgpix = diff[c == BACKGROUND]
        assert bgpix.mean() < 3.0 * sigma and np.quantile(bgpix, 0.999) < 7.0 * sigma
        fgpix = diff[c != BACKGROUND]
        assert np.median(fgpix) > 25.0
        # class colours: shirt is blue (B > R), skin is reddish (R > B)
        shirt = f[c == CLOTHES].mean(0)
        skin = f[c == ARMS].mean(0)
        assert shirt[0] > shirt[2] + 40 and skin[2] > skin[0] + 40
    # the true joints project onto the right classes in the first frame
    uv, _ = joy.camera.project_np(joy.joints[0])
    cls_at = {n: joy.class_maps[0][int(round(uv[JOINT_INDEX[n], 1])), int(round(uv[JOINT_INDEX[n], 0]))]
              for n in JOINT_NAMES[1:]}
    assert cls_at["skullbase"] == HEAD and cls_at["vl5"] == CLOTHES
    assert cls_at["l_shoulder"] == CLOTHES and cls_at["r_shoulder"] == CLOTHES
    for n in ("l_elbow", "r_elbow", "l_wrist", "r_wrist"):
        assert cls_at[n] == ARMS, n


def test_first_frame_arms_stand_apart_from_the_torso():
    for g in GESTURES:
        a, t = gesture_trajectory(g, 2, 0)
        subject = AvatarSubject()
        kin = forward_kinematics(a[0], t[0], None, subject.proportions_mm())
        cam = Camera.default()
        mesh = build_avatar_mesh(subject)
        bg = room_background(2 * cam.width, 2 * cam.height, 0)
        r = render_frame(mesh, subject, np.asarray(kin.R_cam_segment), np.asarray(kin.t_cam_segment_mm), cam, bg,
                         Lighting())
        arm_skin = (r.class_map == ARMS)
        chest = (r.segment_map == 0)
        assert arm_skin.sum() > 100
        near_chest = cv2.dilate(chest.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert not (arm_skin & near_chest).any(), g
        # the two arms are separate blobs left and right of the torso
        n, lab = cv2.connectedComponents(arm_skin.astype(np.uint8))
        assert n - 1 == 2, g


@pytest.mark.parametrize("gesture", GESTURES)
def test_face_detector_fires_on_the_first_frame(gesture):
    seq = make_sequence(gesture, seed=0, n_frames=T_SMALL, n_background=0)
    cascade = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    assert not cascade.empty()
    k = 4
    grey = cv2.cvtColor(cv2.resize(seq.frames[0], None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR),
                        cv2.COLOR_BGR2GRAY)
    faces = cascade.detectMultiScale(grey, scaleFactor=1.1, minNeighbors=3)
    assert len(faces) >= 1
    head = seq.class_maps[0] == HEAD
    best = 0.0
    for x, y, w, h in faces:
        box = head[y // k:(y + h) // k, x // k:(x + w) // k]
        best = max(best, box.mean())
    assert best > 0.6  # the detection is on the avatar's face


def test_background_is_a_textured_room_and_seeded():
    a = room_background(320, 240, 0)
    b = room_background(320, 240, 0)
    c = room_background(320, 240, 1)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 5.0
    grey = cv2.cvtColor(a.astype(np.float32), cv2.COLOR_BGR2GRAY)
    assert grey.std() > 15.0  # furniture, not a flat wall
    # texture everywhere: the plaster varies even in a quiet 20x20 patch of wall
    lap = np.abs(cv2.Laplacian(grey, cv2.CV_32F))
    assert np.median(lap) > 0.3


def test_sensor_noise_differs_per_frame(joy):
    d = joy.background[0].astype(np.float64) - joy.background[1].astype(np.float64)
    sigma = float(joy.meta["renderer"]["noise_sigma"])
    assert d.std() == pytest.approx(np.sqrt(2) * sigma, rel=0.2)


def test_rendering_reproducible_from_seed():
    s1 = make_sequence("asking", seed=5, n_frames=T_SMALL, n_background=2, width=80, height=60)
    s2 = make_sequence("asking", seed=5, n_frames=T_SMALL, n_background=2, width=80, height=60)
    s3 = make_sequence("asking", seed=6, n_frames=T_SMALL, n_background=2, width=80, height=60)
    for k in ("frames", "background", "class_maps", "angles", "translation", "joints"):
        np.testing.assert_array_equal(getattr(s1, k), getattr(s2, k))
    assert np.abs(s1.frames.astype(int) - s3.frames.astype(int)).mean() > 2.0
    assert np.abs(s1.angles - s3.angles).max() > 0.01


def test_other_frame_size_scales_the_camera():
    small = make_sequence("joy", n_frames=T_SMALL, n_background=1)
    big = make_sequence("joy", n_frames=T_SMALL, n_background=1, width=320, height=240)
    assert big.frames.shape[1:3] == (240, 320)
    assert float(big.camera.fx) == pytest.approx(2 * float(small.camera.fx), rel=0.01)
    fg_small = (small.class_maps[0] > 0).mean()
    fg_big = (big.class_maps[0] > 0).mean()
    assert fg_big == pytest.approx(fg_small, rel=0.08)


def test_save_load_roundtrip(joy, tmp_path):
    path = jaxmocap.save_sequence(tmp_path / "joy.npz", joy)
    back = jaxmocap.load_sequence(path)
    for k in ("frames", "background", "class_maps", "angles", "translation", "joints"):
        np.testing.assert_array_equal(getattr(back, k), getattr(joy, k))
    assert back.joint_names == joy.joint_names
    assert back.meta == joy.meta
    assert back.camera.to_dict() == joy.camera.to_dict() and back.fps == joy.fps


def test_illumination_change_variant():
    n = T_SMALL
    seq = make_sequence("joy", seed=0, n_frames=n, illumination_change=True)
    k = seq.meta["illumination_change_frame"]
    assert k == n // 2 and seq.name == "joy_illumination"
    assert seq.meta["illumination"]["after"] is not None
    bg = seq.background.astype(np.float64).mean(0)

    def region_mean(i, fg):
        m = (seq.class_maps[i] != BACKGROUND) if fg else (seq.class_maps[i] == BACKGROUND)
        return seq.frames[i][m].astype(np.float64).mean(0), bg[m].mean(0)

    for i in range(n):
        f_bg, b_bg = region_mean(i, fg=False)
        if i < k:  # before: the empty-scene background frames match
            assert np.abs(f_bg - b_bg).max() < 1.5
        else:  # after: brighter and warmer (more red than blue gained)
            assert f_bg.mean() > b_bg.mean() + 10.0
            assert (f_bg[2] - b_bg[2]) > (f_bg[0] - b_bg[0]) + 5.0
    subj_before, _ = region_mean(k - 1, fg=True)
    subj_after, _ = region_mean(k, fg=True)
    assert subj_after.mean() > subj_before.mean() + 8.0
    assert make_sequence("joy", n_frames=n, n_background=0, illumination_change=2).meta[
        "illumination_change_frame"] == 2
    for bad in (0, n, "noon"):
        with pytest.raises(ValueError, match="illumination_change"):
            make_sequence("joy", n_frames=n, n_background=0, illumination_change=bad)


def test_previews_written(joy, tmp_path):
    paths = write_previews(joy, tmp_path / "prev")
    assert paths["video"].exists() and paths["sheet"].exists()
    cap = cv2.VideoCapture(str(paths["video"]))
    assert cap.isOpened()
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n += 1
        assert frame.shape[1] >= 480 and frame.shape[1] / frame.shape[0] == pytest.approx(160 / 120, rel=0.02)
    cap.release()
    assert n == joy.n_frames
    sheet = cv2.imread(str(paths["sheet"]))
    assert sheet is not None and sheet.shape[1] > 2 * sheet.shape[0]


def test_bad_arguments_are_reported():
    with pytest.raises(ValueError, match="gesture"):
        make_sequence("dance", n_frames=2)
    with pytest.raises(ValueError, match="too small"):
        make_sequence("joy", width=16, height=12, n_frames=2)
    with pytest.raises(ValueError, match="distance_mm"):
        make_sequence("joy", n_frames=2, distance_mm=2500)
    with pytest.raises(TypeError, match="AvatarSubject"):
        make_sequence("joy", n_frames=2, subject=Proportions())


def test_synth_command(tmp_path, capsys):
    from jaxmocap.commands import synth

    parser = argparse.ArgumentParser(prog="jaxmocap")
    synth.register(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "greta"
    args = parser.parse_args(["synth", "--out", str(out), "--size", "80x60", "--frames", str(T_SMALL),
                              "--gestures", "joy", "asking", "--seed", "2"])
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    for g in ("joy", "asking"):
        assert (out / f"{g}.npz").exists() and (out / f"{g}.mp4").exists() and (out / f"{g}_sheet.png").exists()
        assert f"{g}.npz" in printed
        seq = jaxmocap.load_sequence(out / f"{g}.npz")
        assert seq.frames.shape == (T_SMALL, 60, 80, 3) and seq.meta["seed"] == 2
    assert f"{T_SMALL} frames" in printed and "80x60" in printed
    args = parser.parse_args(["synth", "--out", str(out), "--size", "80x60", "--frames", str(T_SMALL),
                              "--gestures", "raising_arms", "--illumination-change", "--no-previews"])
    assert args.func(args) == 0
    seq = jaxmocap.load_sequence(out / "raising_arms_illumination.npz")
    assert seq.meta["illumination_change_frame"] == T_SMALL // 2
    assert not (out / "raising_arms_illumination.mp4").exists()
    with pytest.raises(SystemExit):
        parser.parse_args(["synth", "--size", "160by120"])


def test_synth_command_renders_the_reference_length_by_default(tmp_path, monkeypatch):
    import jaxmocap.synth as synth_module
    from jaxmocap.commands import synth

    seen = {}

    def fake(gesture, **kw):
        seen.update(kw)
        raise KeyboardInterrupt  # stop before rendering

    monkeypatch.setattr(synth_module, "make_sequence", fake)
    parser = argparse.ArgumentParser(prog="jaxmocap")
    synth.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["synth", "--out", str(tmp_path), "--gestures", "joy", "--no-previews"])
    with pytest.raises(KeyboardInterrupt):
        args.func(args)
    assert seen["n_frames"] == synth_module.REFERENCE_FRAMES
