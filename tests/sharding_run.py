"""Run by tests/test_sharding.py in a subprocess whose JAX has 4 host devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4`` must be set before JAX starts):
the same work with and without a batch mesh, the results saved to an .npz for the test
to compare.  ``python tests/sharding_run.py costs|tracker OUT.npz``."""

import os
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

_CACHE = Path(os.environ.get("JAXMOCAP_JAX_CACHE", Path(__file__).resolve().parents[1] / ".jax_cache"))
_CACHE.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import jaxmocap as jm  # noqa: E402
from jaxmocap import costs, render, sharding  # noqa: E402
from jaxmocap.observation import observation_from_class_map  # noqa: E402
from jaxmocap.render import reference as R  # noqa: E402

T0 = np.array([0.0, 170.0, 1400.0])
N_POSES = 37  # not a multiple of 4: the mesh path pads
COLLECTIVE = re.compile(r"=\s*(.*?)\s+(all-gather|all-reduce|all-to-all|collective-permute|reduce-scatter"
                        r"|collective-broadcast|ragged-all-to-all)(-start)?\(")


def _collectives(hlo_text: str) -> list[str]:
    """'op: result shapes' of every collective of a compiled (partitioned) module."""
    out = []
    for line in hlo_text.splitlines():
        m = COLLECTIVE.search(line)
        if m:
            out.append(f"{m.group(2)}: {m.group(1)}")
    return out


def _scene(width=80, height=60, seed=0):
    model = jm.default_model()
    cam = jm.Camera.default().scaled(width, height)
    rng = np.random.default_rng(seed)
    a_true = R.random_gesture_angles(rng)
    obs = observation_from_class_map(R.render_labels_reference(a_true, T0, model=model, camera=cam))
    return model, cam, rng, a_true, obs


def run_costs(out: dict):
    """evaluate_poses with and without the mesh on 37 random valid poses; the split
    program's output shards and collectives; filter steps with a toy cost."""
    out["n_devices"] = len(jax.devices())
    model, cam, rng, a_true, obs = _scene()
    prepared = costs.prepare_observation(obs)
    lo, hi = jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD
    # half random valid poses anywhere in Table 2-1, half near the observed one
    A = np.concatenate([rng.uniform(lo, hi, (N_POSES // 2, 20)),
                        np.clip(a_true + np.deg2rad(rng.normal(0, 8, (N_POSES - N_POSES // 2, 20))), lo, hi)])
    T = T0 + rng.normal(0, 15, (N_POSES, 3))
    cfg = render.RenderConfig(chunk_size=4)  # 37 -> 4 blocks of 10 -> 3 trips of 4 per device (padded)
    mesh = sharding.batch_mesh()
    out["mesh_devices"] = mesh.size
    F0, D0 = costs.evaluate_poses(A, T, prepared, model=model, camera=cam, config=cfg)
    F1, D1 = costs.evaluate_poses(A, T, prepared, model=model, camera=cam, config=cfg, mesh=mesh)
    out.update(F_plain=np.asarray(F0), D_plain=np.asarray(D0), F_mesh=np.asarray(F1), D_mesh=np.asarray(D1),
               mesh_result_devices=len(F1.sharding.device_set))
    # the program evaluate_poses ran: the padded costs, split over the mesh (evaluate_poses cuts them)
    args = (jnp.asarray(A, jnp.float32), T, prepared, None)
    kw = dict(model_key=model.key, camera_key=cam.cache_key(), config=cfg, mesh=mesh)
    compiled = costs._evaluate_program.lower(*args, **kw).compile()
    Fp, Dp = costs._evaluate_program(*args, **kw)
    out.update(F_padded=np.asarray(Fp), D_padded=np.asarray(Dp), programs=costs._evaluate_program._cache_size(),
               output_shard_shapes=np.array([s.data.shape for s in Fp.addressable_shards]),
               output_shard_devices=np.array([s.device.id for s in Fp.addressable_shards]),
               output_shards=np.stack([np.asarray(s.data) for s in Fp.addressable_shards]),
               collectives=np.array(_collectives(compiled.as_text()) or [""]))
    run_toy_filter(out)


def run_toy_filter(out: dict):
    """A few filter steps (resampling, diffusion, local optimisation, weighing) with a
    cheap row-wise cost, with and without ParticleFilterConfig.shard_particles."""
    import dataclasses

    from jaxmocap.filter import ParticleFilterConfig, filter_step, init_state
    from jaxmocap.register import RegistrationConfig, search_box

    q0 = jnp.concatenate([jnp.zeros(20), jnp.array([0.0, 200.0, 1500.0])])
    target = q0.at[jm.ANGLE_NAMES.index("l_shoulder_abduct")].set(0.6)
    target = target.at[jm.ANGLE_NAMES.index("l_elbow_flexion")].set(-0.5)
    base = jnp.asarray(RegistrationConfig().base_step)
    lower, upper = search_box(q0[20:], RegistrationConfig())
    seen = []
    # the partitioner reports the shardings (inspect_array_sharding) when it runs: not
    # from a program loaded from the disk cache (these compile in a few seconds)
    jax.config.update("jax_enable_compilation_cache", False)

    def cost(points, obs):
        jax.debug.inspect_array_sharding(points, callback=lambda s: seen.append((s, points.shape)))
        d = (points - target) / base
        return jnp.sqrt(jnp.mean(d ** 2, -1)) * 0.1, jnp.abs(d).max(-1)

    # 50 particles (padded to 52 over 4 devices), two families of 24 for the simplices
    cfg = ParticleFilterConfig.thesis(n_particles=50, partitioned_sampling=False, sigma_F=0.02, seed=3)
    for name, c in (("plain", cfg), ("sharded", dataclasses.replace(cfg, shard_particles=True))):
        step = jax.jit(lambda s, c=c: filter_step(s, None, np.ones(4, bool), lower, upper, cost_fn=cost, cfg=c))
        state, rows = init_state(q0, c), []
        for _ in range(3):
            state, info = step(state)
            rows.append(np.concatenate([np.asarray(state.particles).ravel(), np.asarray(state.log_weights),
                                        np.asarray(info.estimate), np.asarray(info.F), np.asarray(info.D),
                                        np.asarray(info.n_simplices)[None]]))
        out[f"filter_{name}"] = np.stack(rows)
        out[f"filter_{name}_programs"] = step._cache_size()  # the state's placement is the same every frame
        # the shardings the cost function's points had, as the compiler placed them
        out[f"filter_{name}_calls"] = np.array([(s.num_devices, s.is_fully_replicated, shp[0], s.shard_shape(shp)[0])
                                                for s, shp in seen])
        seen.clear()
        out[f"filter_{name}_collectives"] = np.array(_collectives(step.lower(state).compile().as_text()) or [""])


def run_tracker(out: dict):
    """Two frames of the particle filter tracker (the renderer's costs, local
    optimisation, partitioned sampling) with and without shard_particles."""
    import dataclasses

    from jaxmocap.filter import ParticleFilterConfig
    from jaxmocap.trackers.particle import ParticleFilterTracker, _filter_program

    model, cam, rng, a_true, obs0 = _scene(seed=1)
    frames = [obs0]
    for k in range(2):
        a = np.clip(a_true + np.deg2rad(rng.normal(0, 3, 20)), jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD)
        frames.append(observation_from_class_map(R.render_labels_reference(a, T0 + [5.0 * k, 0, 0], model=model,
                                                                           camera=cam)))
    cfg = ParticleFilterConfig.thesis(n_particles=50, seed=2)
    last = {}
    for name, c in (("plain", cfg), ("sharded", dataclasses.replace(cfg, shard_particles=True))):
        tracker = ParticleFilterTracker(model_key=model.key, filter=c, calibrate=False)
        state, rows = tracker.init(frames[0], camera=cam, initial_pose=(a_true, T0)), []
        for obs in frames[1:]:
            state, est = tracker.step(state, obs)
            f = state.filter
            rows.append(np.concatenate([est.angles, est.translation, [est.region_residual, est.edge_residual],
                                        np.asarray(f.log_weights), np.asarray(f.particles).ravel()]))
        out[f"tracker_{name}"] = np.stack(rows)
        last[name] = (tracker, state)
    out["tracker_programs"] = _filter_program._cache_size()  # one per config, whatever the frame
    for name, (tracker, state) in last.items():  # the step's program again (compiled already): its collectives
        compiled = _filter_program.lower(state.filter, frames[-1], jnp.ones(4, bool), state.translation, state.shape,
                                         model_key=model.key, camera_key=cam.cache_key(),
                                         config=tracker.filter.compiled(), box_mm=float(tracker.box_mm),
                                         render=tracker.render).compile()
        out[f"tracker_{name}_collectives"] = np.array(_collectives(compiled.as_text()) or [""])


if __name__ == "__main__":
    mode, path = sys.argv[1], sys.argv[2]
    result: dict = {}
    {"costs": run_costs, "tracker": run_tracker}[mode](result)
    np.savez(path, **result)
