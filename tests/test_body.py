import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

import jaxmocap as jm
from jaxmocap import body
from conftest import random_valid_angles

T0 = np.array([0.0, 200.0, 1400.0])


def J(angles, t=T0, shape=None):
    return np.asarray(jm.joints_cam_mm(jnp.asarray(angles, jnp.float32), jnp.asarray(t, jnp.float32), shape))


def idx(name):
    return jm.JOINT_NAMES.index(name)


def test_tables_are_consistent():
    assert len(jm.ANGLE_NAMES) == 20 and len(jm.BAP_IDS) == 20 and len(set(jm.BAP_IDS)) == 20
    assert np.all(jm.ANGLE_MIN_RAD < jm.ANGLE_MAX_RAD)
    assert np.allclose(np.rad2deg(jm.ANGLE_MIN_RAD[[8, 11]]), [-20, -100])
    for n in ("l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist", "vl5", "skullbase"):
        assert n in jm.JOINT_NAMES
    for j, p in enumerate(jm.JOINT_PARENTS):
        assert p < j  # topological order


def test_zero_pose_is_rest_skeleton():
    joints = J(np.zeros(20))
    offsets = jm.Proportions().joint_offsets_mm()
    # walk the tree with R_CAM_BODY only
    expect = np.zeros_like(offsets)
    for j, p in enumerate(jm.JOINT_PARENTS):
        expect[j] = T0 if p < 0 else expect[p] + body.R_CAM_BODY @ offsets[j]
    np.testing.assert_allclose(joints, expect, atol=1e-3)
    # upright: head above (smaller y) shoulders above elbows above wrists; left on +x
    assert joints[idx("skullbase"), 1] < joints[idx("l_shoulder"), 1] < joints[idx("l_elbow"), 1] < joints[idx("l_wrist"), 1]
    assert joints[idx("l_shoulder"), 0] > 0 > joints[idx("r_shoulder"), 0]
    d = np.linalg.norm(joints[idx("l_shoulder")] - joints[idx("r_shoulder")])
    assert 360 < d < 400


def test_bone_lengths_kept_under_any_pose(rng):
    a = random_valid_angles(rng, 64)
    f = jax.jit(jax.vmap(lambda q: jm.joints_cam_mm(q, jnp.asarray(T0, jnp.float32))))
    joints = np.asarray(f(jnp.asarray(a, jnp.float32)))
    rest = np.asarray(body.bone_lengths_mm(jnp.asarray(J(np.zeros(20)))))
    lengths = np.asarray(body.bone_lengths_mm(jnp.asarray(joints)))
    np.testing.assert_allclose(lengths, np.broadcast_to(rest, lengths.shape), atol=1e-2)


def test_vmap_equals_loop(rng):
    a = random_valid_angles(rng, 8)
    t = rng.normal(size=(8, 3)) * 50 + T0
    batched = np.asarray(jax.vmap(jm.joints_cam_mm)(jnp.asarray(a), jnp.asarray(t)))
    looped = np.stack([J(a[i], t[i]) for i in range(8)])
    np.testing.assert_allclose(batched, looped, atol=1e-3)


def test_gradients_match_finite_differences(rng):
    with jax.enable_x64(True):
        a = jnp.asarray(random_valid_angles(rng, 1, 0.1)[0], jnp.float64)
        t = jnp.asarray(T0, jnp.float64)
        w = jnp.asarray(rng.normal(size=(9, 3)))

        def f(q, tt):
            return jnp.sum(w * jm.joints_cam_mm(q, tt))

        ga, gt = jax.grad(f, argnums=(0, 1))(a, t)
        eps = 1e-6
        for k in range(20):
            e = jnp.zeros(20).at[k].set(eps)
            fd = (f(a + e, t) - f(a - e, t)) / (2 * eps)
            assert abs(float(fd) - float(ga[k])) < 1e-4 * (1 + abs(float(fd))), k
        np.testing.assert_allclose(np.asarray(gt), np.asarray(w.sum(0)), rtol=1e-9)


def test_shape_scales_bones():
    shape = np.ones((8, 3))
    shape[2, 0] = 1.2  # left upper arm length
    shape[3, 0] = 0.9  # left forearm length
    joints = J(np.zeros(20), shape=jnp.asarray(shape, jnp.float32))
    ua = np.linalg.norm(joints[idx("l_elbow")] - joints[idx("l_shoulder")])
    fa = np.linalg.norm(joints[idx("l_wrist")] - joints[idx("l_elbow")])
    assert ua == pytest.approx(1.2 * 300, abs=1e-2) and fa == pytest.approx(0.9 * 250, abs=1e-2)
    rua = np.linalg.norm(joints[idx("r_elbow")] - joints[idx("r_shoulder")])
    assert rua == pytest.approx(300, abs=1e-2)


# --- angle conventions (documented in jaxmocap/body.py) -------------------------------

def test_elbow_flexion_folds_forearm_forward():
    j = J(jm.degrees(l_elbow_flexion=-90, r_elbow_flexion=-90))
    for s in "lr":
        fore = j[idx(f"{s}_wrist")] - j[idx(f"{s}_elbow")]
        assert fore[2] < -240  # towards the camera = the subject's front


def test_left_abduct_raises_left_arm_sideways_right_is_mirrored():
    j = J(jm.degrees(l_shoulder_abduct=90, r_shoulder_abduct=-90))
    l = j[idx("l_elbow")] - j[idx("l_shoulder")]
    r = j[idx("r_elbow")] - j[idx("r_shoulder")]
    assert l[0] > 290 and abs(l[1]) < 1  # left arm out to the camera's +x (subject's left)
    assert r[0] < -290 and abs(r[1]) < 1


def test_shoulder_flexion_negative_raises_arm_forward():
    j = J(jm.degrees(l_shoulder_flexion=-90))
    u = j[idx("l_elbow")] - j[idx("l_shoulder")]
    assert u[2] < -290


def test_root_torsion_turns_about_vertical():
    j0, j = J(np.zeros(20)), J(jm.degrees(vl5_torsion=30))
    # heights unchanged, left shoulder moves away from the camera
    np.testing.assert_allclose(j[:, 1], j0[:, 1], atol=1e-3)
    assert j[idx("l_shoulder"), 2] > j0[idx("l_shoulder"), 2] + 50
    assert j[idx("r_shoulder"), 2] < j0[idx("r_shoulder"), 2] - 50


def test_root_tilt_leans_forward_and_roll_leans_right():
    j0 = J(np.zeros(20))
    jt = J(jm.degrees(vl5_tilt=30))
    assert jt[idx("skullbase"), 2] < j0[idx("skullbase"), 2] - 100
    jr = J(jm.degrees(vl5_roll=30))
    assert jr[idx("skullbase"), 0] < -100  # subject's right = camera -x


def test_shoulder_twist_positive_turns_forearm_to_the_left():
    j = J(jm.degrees(l_elbow_flexion=-90, l_shoulder_twisting=30, r_elbow_flexion=-90, r_shoulder_twisting=30))
    for s in "lr":
        fore = j[idx(f"{s}_wrist")] - j[idx(f"{s}_elbow")]
        assert fore[0] > 100  # external for the left arm, internal for the right


def test_limits_clip_and_validate():
    a = np.zeros(20)
    a[12] = 0.5  # elbow hyper-extension
    assert not jm.within_limits(a)
    assert jm.within_limits(np.asarray(jm.clip_angles(a)))
    with pytest.raises(ValueError, match="l_elbow_flexion"):
        jm.validate_angles(a)
    a[12] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        jm.validate_angles(a)
    with pytest.raises(ValueError, match="20 joint angles"):
        jm.validate_angles(np.zeros(19))
    with pytest.raises(KeyError):
        jm.degrees(elbow=3)


@pytest.mark.parametrize("tps", [32, 64, 200])
def test_meshes_watertight_outward(tps):
    model = jm.BodyModel.build(config=jm.MeshConfig(triangles_per_segment=tps))
    for s in range(8):
        m = model.segment_trimesh(s)
        assert m.is_watertight and m.is_winding_consistent, jm.SEGMENT_NAMES[s]
        assert m.volume > 0  # outward normals
    assert model.n_faces > 8 * tps * 0.6
    classes = set(np.unique(model.face_class).tolist())
    assert classes == {jm.HEAD, jm.ARMS, jm.CLOTHES}
    # sleeves: part of each upper arm is clothes
    for s in (2, 5):
        f0, f1 = model.segment_face_slices[s]
        fc = model.face_class[f0:f1]
        assert (fc == jm.CLOTHES).any() and (fc == jm.ARMS).any()


def test_posed_vertices_follow_segments(rng):
    model = jm.default_model()
    a = jnp.asarray(random_valid_angles(rng, 1)[0], jnp.float32)
    t = jnp.asarray(T0, jnp.float32)
    v = np.asarray(jax.jit(lambda a, t: model.posed_vertices(a, t))(a, t))
    kin = jm.forward_kinematics(a, t)
    for s in range(8):
        v0, v1 = model.segment_vertex_slices[s]
        R, p = np.asarray(kin.R_cam_segment[s]), np.asarray(kin.t_cam_segment_mm[s])
        local = (v[v0:v1] - p) @ R  # back to the segment frame
        np.testing.assert_allclose(local, np.asarray(model.vertices_local_mm[v0:v1]), atol=1e-2)


def test_camera_projection_roundtrip():
    cam = jm.Camera.default()
    assert (cam.width, cam.height) == (160, 120)
    assert 150 < float(cam.fx) < 158
    p = np.array([[100.0, -50.0, 1400.0], [0, 0, 1000.0]])
    uv, z = cam.project_np(p)
    np.testing.assert_allclose(cam.backproject(uv, z), p, atol=1e-9)
    uvj, zj = cam.project(jnp.asarray(p))
    np.testing.assert_allclose(np.asarray(uvj), uv, atol=1e-3)
    np.testing.assert_allclose(uv[1], [cam.cx, cam.cy])
    big = cam.scaled(640, 480)
    uv2, _ = big.project_np(p)
    np.testing.assert_allclose((uv2 + 0.5) / 4 - 0.5, uv, atol=1e-9)
    with pytest.raises(ValueError):
        jm.Camera(0, 10, 1, 1, 0, 0)


def test_sequence_roundtrip(tmp_path):
    cam = jm.Camera.default()
    rng = np.random.default_rng(1)
    seq = jm.Sequence(
        frames=rng.integers(0, 255, (3, 120, 160, 3), dtype=np.uint8),
        background=rng.integers(0, 255, (2, 120, 160, 3), dtype=np.uint8),
        camera=cam, fps=25.0, angles=np.zeros((3, 20)), translation=np.zeros((3, 3)),
        joints=np.zeros((3, 9, 3)), joint_names=jm.JOINT_NAMES,
        class_maps=np.zeros((3, 120, 160), np.uint8), meta={"name": "x", "seed": 3},
    )
    p = jm.save_sequence(tmp_path / "s.npz", seq)
    back = jm.load_sequence(p)
    np.testing.assert_array_equal(back.frames, seq.frames)
    np.testing.assert_array_equal(back.background, seq.background)
    assert back.camera.to_dict() == cam.to_dict() and back.fps == 25.0
    assert back.joint_names == jm.JOINT_NAMES and back.meta == seq.meta
    with pytest.raises(FileNotFoundError, match="does not exist"):
        jm.load_sequence(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(p.read_bytes()[:100])
    with pytest.raises(ValueError, match="truncated"):
        jm.load_sequence(bad)
    with pytest.raises(ValueError, match="camera is"):
        jm.Sequence(frames=seq.frames, background=seq.background, camera=jm.Camera.from_fov(80, 60), fps=25)


def test_camera_cache_key_is_the_intrinsics():
    a, b = jm.Camera.default(), jm.Camera.from_fov(160, 120, 55.0)
    assert a.cache_key() == b.cache_key() and hash(a.cache_key()) == hash(b.cache_key())
    assert a.cache_key() != a.scaled(320, 240).cache_key()
    assert a.cache_key() == (160, 120, float(a.fx), float(a.fy), float(a.cx), float(a.cy))
