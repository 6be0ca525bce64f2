"""The particle batch split over several devices (jaxmocap.sharding, evaluate_poses(mesh=),
ParticleFilterConfig.shard_particles) equals the unsplit run.

JAX reads ``XLA_FLAGS`` once, when it starts, so the comparisons run in a subprocess
with 4 host devices (``tests/sharding_run.py``; the compilation cache of conftest.py is
shared through ``JAXMOCAP_JAX_CACHE`` or its default path).  Its cold run compiles the
renderer twice (about 35 s each on 2 cores), a warm one takes about 15 s."""

import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import sharding

N_DEVICES = 4


def _run(mode: str, out: Path, timeout: float):
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={N_DEVICES}"
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags.strip())
    proc = subprocess.run([sys.executable, str(Path(__file__).with_name("sharding_run.py")), mode, str(out)],
                          env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"sharding_run.py {mode} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-6000:]}"
    return dict(np.load(out))


def _moved_arrays(collectives) -> list[str]:
    """The collectives of a compiled program other than scalar all-reduces (loop
    conditions) and all-gathers of 1-D arrays (costs)."""
    scalar = re.compile(r"^all-reduce: pred\[\]$")
    costs_1d = re.compile(r"^all-gather: (f32|pred)\[\d+\]\{0\}$")
    return [c for c in collectives.tolist() if c and not scalar.match(c) and not costs_1d.match(c)]


@pytest.fixture(scope="module")
def costs_run(tmp_path_factory):
    return _run("costs", tmp_path_factory.mktemp("sharding") / "costs.npz", timeout=900)


def test_the_subprocess_has_four_devices_and_a_batch_mesh_over_them(costs_run):
    assert int(costs_run["n_devices"]) == N_DEVICES and int(costs_run["mesh_devices"]) == N_DEVICES


def test_evaluate_poses_with_a_mesh_equals_without(costs_run):
    """37 random valid poses (not a multiple of 4: padded to 40, then each block of 10
    to 3 trips of 4) against a rendered observation.  Exact equality: F is a ratio of
    pixel counts, and D_C's sums run over the same rows in the same vmap width (the
    per-device chunk is the unsplit chunk, 4 poses), so nothing rounds differently.  A
    pose's costs differ from its neighbours' (checked), so a row put in the wrong place
    or padding left in would show."""
    F, D = costs_run["F_plain"], costs_run["D_plain"]
    assert F.shape == D.shape == (37,) and np.isfinite(F).all() and np.isfinite(D).all()
    assert np.unique(F).size > 30 and np.unique(D).size > 30  # distinct rows: a permutation would show
    np.testing.assert_array_equal(costs_run["F_mesh"], F)
    np.testing.assert_array_equal(costs_run["D_mesh"], D)
    assert int(costs_run["mesh_result_devices"]) == N_DEVICES  # the cut result lives on the mesh


def test_the_split_program_renders_each_devices_own_block(costs_run):
    """The program evaluate_poses ran returns the padded costs split over the mesh:
    device k holds rows 10k..10k+9 (the unsplit costs of those rows; the 3 padding rows
    copy the last pose), and no array but a scalar crosses between devices (the
    scalars: the renderer's loop conditions over the vmapped batch).  A program that
    gathered the poses or the render buffers onto every device would show a
    collective over them; one left on one device would show one shard."""
    F, D = costs_run["F_plain"], costs_run["D_plain"]
    np.testing.assert_array_equal(costs_run["output_shard_shapes"], [[10]] * N_DEVICES)
    assert sorted(costs_run["output_shard_devices"].tolist()) == list(range(N_DEVICES))
    padded = costs_run["F_padded"]
    np.testing.assert_array_equal(padded, np.concatenate([F, np.repeat(F[-1], 3)]))
    np.testing.assert_array_equal(costs_run["D_padded"], np.concatenate([D, np.repeat(D[-1], 3)]))
    np.testing.assert_array_equal(costs_run["output_shards"][np.argsort(costs_run["output_shard_devices"])].ravel(),
                                  padded)
    collectives = costs_run["collectives"].tolist()
    assert [c for c in collectives if c and not c.endswith("[]")] == [], collectives
    assert int(costs_run["programs"]) == 2  # evaluate_poses with and without the mesh; the call above compiled nothing


def test_a_sharded_filter_step_equals_the_unsharded_one(costs_run):
    """Three filter steps (deterministic resampling, diffusion, local optimisation in the
    families of >= 24 children, weighing) of 50 particles with a row-wise cost: with
    ``shard_particles`` every cost call got its points split over the 4 devices (52
    rows, 13 each; the simplices' trips 4 rows, 1 each) and the particles, weights,
    estimates and costs are bit-identical (the cost's rows are computed alike; any
    rounding difference in the weights could change the resampling)."""
    plain, split = costs_run["filter_plain"], costs_run["filter_sharded"]
    assert plain.shape[0] == 3 and plain[:, -1].max() >= 1  # a simplex ran
    assert not np.array_equal(plain[0], plain[-1])  # the particles moved
    np.testing.assert_array_equal(split, plain)
    calls = sorted(map(tuple, costs_run["filter_sharded_calls"].tolist()))  # (devices, replicated, rows, per device)
    assert calls == [(4, 0, 4, 1), (4, 0, 4, 1), (4, 0, 52, 13)], calls
    assert (costs_run["filter_plain_calls"][:, 0] == 1).all()
    # the state comes back placed as init_state placed it: one compilation for every frame
    assert int(costs_run["filter_sharded_programs"]) == 1 and int(costs_run["filter_plain_programs"]) == 1
    # the split stays inside the cost calls: what crosses devices is their 1-D costs, gathered
    assert _moved_arrays(costs_run["filter_sharded_collectives"]) == [], costs_run["filter_sharded_collectives"]
    assert costs_run["filter_plain_collectives"].tolist() == [""]


@pytest.mark.slow
def test_the_particle_filter_tracker_sharded_equals_unsharded(tmp_path):
    """Two frames of the tracker (renderer costs, local optimisation, partitioned
    sampling), 50 particles: the same particles and estimates, and the residuals and log
    weights equal within float rounding (bit-equal when measured, but the render chunk
    is 32 poses unsplit and 13 per device split, so D_C's sums may vectorise
    differently).  One compiled program per config."""
    run = _run("tracker", tmp_path / "tracker.npz", timeout=1800)
    plain, split = run["tracker_plain"], run["tracker_sharded"]
    n_w = 50
    particles = slice(25 + n_w, None)
    np.testing.assert_array_equal(split[:, :23], plain[:, :23])  # angles, translation
    np.testing.assert_array_equal(split[:, particles], plain[:, particles])
    np.testing.assert_allclose(split[:, 23:25 + n_w], plain[:, 23:25 + n_w], rtol=1e-6, atol=1e-6)
    assert int(run["tracker_programs"]) == 2
    # the renderer ran split: only loop conditions and 1-D costs cross devices (had the
    # renderer been left unsplit, the partitioner would gather the particles to it)
    assert _moved_arrays(run["tracker_sharded_collectives"]) == [], run["tracker_sharded_collectives"]
    assert len(run["tracker_sharded_collectives"]) > 0 and run["tracker_plain_collectives"].tolist() == [""]


def test_pad_batch_and_padded_length():
    mesh = sharding.batch_mesh()
    d = mesh.size
    assert sharding.padded_length(0, mesh) == d and sharding.padded_length(5 * d + 1, mesh) == 6 * d
    x = jnp.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(sharding.pad_batch(x, 5), [[0, 1], [2, 3], [4, 5], [4, 5], [4, 5]])
    np.testing.assert_array_equal(sharding.pad_batch(x, 3), x)
    with pytest.raises(ValueError, match="cannot pad"):
        sharding.pad_batch(x, 2)
    with pytest.raises(ValueError, match="batch"):
        sharding.batch_sharding(jax.sharding.Mesh(np.asarray(jax.devices()), ("particles",)))


def test_over_batch_cuts_the_padding_off_what_it_returns():
    mesh = sharding.batch_mesh()
    seen = []

    def fn(x, scale):
        seen.append(x.shape)
        return x.sum(-1) * scale, x[:, :1]

    x = jnp.arange(15.0).reshape(5, 3)
    s, first = jax.jit(sharding.over_batch(fn, mesh))(x, 2.0)
    np.testing.assert_array_equal(s, x.sum(-1) * 2.0)
    np.testing.assert_array_equal(first, x[:, :1])
    assert seen == [(sharding.padded_length(5, mesh), 3)]
