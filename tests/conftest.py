import os
from pathlib import Path

# The suite is mostly XLA compilation: LLVM's optimisation level 1 instead of 2 compiles
# the tracker's step in about 30 s instead of 44 s on 2 cores with the same results
# (bitwise, on a tracked clip) and the same run time (CONTRIBUTING.md). Read when JAX's
# backend starts, so set before any test runs; a level the caller set is kept.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=1").strip()

import jax  # noqa: E402
import numpy as np
import pytest

# Persistent compilation cache: the suite compiles the same kernels run after run.
_CACHE = Path(os.environ.get("JAXMOCAP_JAX_CACHE", Path(__file__).resolve().parents[1] / ".jax_cache"))
_CACHE.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def random_valid_angles(rng, n, margin_frac=0.0):
    """Uniform poses inside Table 2-1 (optionally shrunk by a fraction of each range)."""
    import jaxmocap as jm

    lo, hi = jm.ANGLE_MIN_RAD, jm.ANGLE_MAX_RAD
    span = hi - lo
    return rng.uniform(lo + margin_frac * span, hi - margin_frac * span, size=(n, len(lo)))


#: the test files that take longest (each about half a minute or more of one core on a
#: cold cache, longest first), run first: pytest-xdist's loadfile hands files to the two
#: workers in collection order (pyproject: --no-loadscope-reorder), so long files last
#: leave one worker idle at the end
_LONGEST_FIRST = ("test_cli_track.py", "test_track.py", "test_calibrate.py", "test_costs.py", "test_devset.py",
                  "test_render_soft.py", "test_register.py", "test_notebooks.py", "test_sharding.py",
                  "test_studies.py", "test_filter.py", "test_render.py", "test_jumps.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's tests keep their order
