"""Registration and tracking: recover perturbed poses, run track end to end."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.observation import observation_from_class_map
from jaxmocap.register import GradientConfig, RegistrationConfig, register_frame
from jaxmocap.render import RenderConfig
from jaxmocap.render.reference import render_labels_reference

CAM = jm.Camera.default()
MODEL = jm.default_model()
T0 = np.array([0.0, 250.0, 1500.0])


def pose():
    return jm.degrees(l_shoulder_abduct=35, r_shoulder_abduct=-25, l_elbow_flexion=-40, r_elbow_flexion=-20,
                      l_shoulder_flexion=-20, r_shoulder_flexion=-10)


def arm_error_mm(a, t, a_true, t_true, *, image=False):
    j = np.asarray(jm.joints_cam_mm(jnp.asarray(a, jnp.float32), jnp.asarray(t, jnp.float32)))
    jt = np.asarray(jm.joints_cam_mm(jnp.asarray(a_true, jnp.float32), jnp.asarray(t_true, jnp.float32)))
    k = [jm.JOINT_NAMES.index(n) for n in jm.EVAL_JOINTS]
    if image:  # 2-D error in pixels
        return float(np.linalg.norm(CAM.project_np(j[k])[0] - CAM.project_np(jt[k])[0], axis=-1).mean())
    return float(np.linalg.norm(j[k] - jt[k], axis=-1).mean())


@pytest.fixture(scope="module")
def ideal_obs():
    labels = render_labels_reference(pose(), T0, model=MODEL, camera=CAM)
    return observation_from_class_map(labels)


def perturbed():
    d = jm.degrees(l_shoulder_abduct=-8, r_shoulder_abduct=7, l_elbow_flexion=10, r_elbow_flexion=-9,
                   l_shoulder_flexion=6)
    return np.asarray(jm.clip_angles(pose() + d)), T0 + np.array([8.0, -6.0, 0.0])


def test_region_edge_registration_recovers_perturbed_pose(ideal_obs):
    a_p, t_p = perturbed()
    before = arm_error_mm(a_p, t_p, pose(), T0)
    # the thesis's registration (no learned pose prior: with the default prior this pose,
    # which the prior finds unlikely, ends 3.7 px off, the prior's pull against the image)
    cfg = RegistrationConfig(region_iters=250, edge_iters=100, pose_prior_weight=0.0)
    res = jax.jit(lambda a, t, o: register_frame(a, t, o, model=MODEL, camera=CAM, cfg=cfg,
                                                 render_config=RenderConfig()))(a_p, t_p, ideal_obs)
    after = arm_error_mm(res.angles, res.translation, pose(), T0)
    before_px = arm_error_mm(a_p, t_p, pose(), T0, image=True)
    after_px = arm_error_mm(res.angles, res.translation, pose(), T0, image=True)
    assert before > 35 and before_px > 4
    # the image projection is recovered to about a pixel; depth (shoulder flexion) stays
    # partly ambiguous in one view, so the 3-D error drops less
    assert after_px < 1.6, (before_px, after_px)
    assert after < 0.5 * before, (before, after)
    assert float(res.region_residual) < 0.4  # from 1.09
    assert jm.within_limits(np.asarray(res.angles))


def test_gradient_refinement_descends_the_soft_costs(ideal_obs):
    from jaxmocap.costs import evaluate_poses, soft_costs
    from jaxmocap.register import gradient_refine, pack, search_box, unpack

    a_p, t_p = perturbed()
    cfg = GradientConfig(max_steps=25)
    lower, upper = search_box(t_p, RegistrationConfig())
    q0 = pack(jnp.asarray(a_p, jnp.float32), jnp.asarray(t_p, jnp.float32))
    q = jax.jit(lambda q0, o: gradient_refine(q0, o, lower, upper, model=MODEL, camera=CAM, shape=None, cfg=cfg,
                                               render_config=None))(q0, ideal_obs)
    soft = jax.jit(lambda q: sum(w * v for w, v in zip((1.0, cfg.edge_weight), soft_costs(
        *unpack(q), ideal_obs, model=MODEL, camera=CAM, config=RenderConfig(sigma=cfg.sigma_px)))))
    assert float(soft(q)) < 0.6 * float(soft(q0))
    assert np.all(np.asarray(q) >= np.asarray(lower) - 1e-4) and np.all(np.asarray(q) <= np.asarray(upper) + 1e-4)
    (a, t) = unpack(q)
    F0 = float(evaluate_poses(a_p[None], t_p[None], ideal_obs, model=MODEL, camera=CAM)[0][0])
    F1 = float(evaluate_poses(np.asarray(a)[None], np.asarray(t)[None], ideal_obs, model=MODEL, camera=CAM)[0][0])
    assert F1 < 0.6 * F0
    assert arm_error_mm(a, t, pose(), T0, image=True) < 0.6 * arm_error_mm(a_p, t_p, pose(), T0, image=True)
