"""The notebooks under notebooks/ run from top to bottom and are stored without outputs.

Each notebook named in :data:`NOTEBOOKS` is executed with nbclient in a kernel of this
test's own interpreter (ipykernel's kernel spec written for ``sys.executable`` into a
temporary folder, so a ``python3`` kernel installed for another Python is never picked),
with notebooks/ as its working directory and :data:`CELL_TIMEOUT_S` per cell.  A cell
that raises fails the test with that cell's source and traceback.  The executed copy is
thrown away: nothing is written back to notebooks/.

Parameters.  A notebook reads whatever the test may change from environment variables,
with the default for an interactive run, e.g. ``int(os.environ.get("JAXMOCAP_NB_FRAMES",
"0")) or None`` (the test's smaller frame count, a results folder, ...).  The value of a
notebook's entry in :data:`NOTEBOOKS` holds the variables the test sets for it.  Every
kernel also gets ``JAXMOCAP_COMPILE_CACHE_DIR`` (read by
``jaxmocap.cli.enable_compile_cache()``) and JAX's own ``JAX_COMPILATION_CACHE_DIR`` set
to the suite's compile cache (tests/conftest.py: ``$JAXMOCAP_JAX_CACHE`` or
``<repo>/.jax_cache``), so the notebooks reuse the programs the suite compiled, and the
kernel imports the same ``jaxmocap`` as this process.

To add a notebook: put it in notebooks/, stripped (``nbstripout notebooks/*.ipynb``),
and add its line to :data:`NOTEBOOKS`.
"""

import os
import re
import sys
from pathlib import Path

import jax
import nbformat
import pytest

import jaxmocap

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"

#: notebook file name -> the environment variables the test sets for its kernel
NOTEBOOKS: dict[str, dict[str, str]] = {
    # the first 6 of its 40 frames, from the true first pose (the calibration's programs
    # take minutes to compile on 2 cores and are tested in test_calibrate/test_track)
    "quickstart.ipynb": {"JAXMOCAP_NB_FRAMES": "6", "JAXMOCAP_NB_FROM_TRUTH": "1"},
    "tour.ipynb": {},  # small by default: 6 frames at 160x120
    # drawn from stored study results: tiny runs committed under tests/data (their README)
    "results.ipynb": {"JAXMOCAP_RESULTS": str(Path(__file__).resolve().parent / "data" / "study_results")},
}

#: seconds one cell may run (the slowest, quickstart's tracking with the first frame's
#: calibration, took 4.5 min on 2 busy cores with a cold compile cache)
CELL_TIMEOUT_S = 600

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


@pytest.fixture(scope="module")
def kernel_dir(tmp_path_factory):
    """A kernel-spec folder holding one ``python3`` kernel: this interpreter's ipykernel."""
    from ipykernel.kernelspec import write_kernel_spec

    kernels = tmp_path_factory.mktemp("kernels")
    write_kernel_spec(kernels / "python3")
    return kernels


def _kernel_env(extra: dict[str, str]) -> dict[str, str]:
    cache = jax.config.jax_compilation_cache_dir  # set by tests/conftest.py
    env = dict(os.environ)
    if cache:
        env.update(JAXMOCAP_COMPILE_CACHE_DIR=str(cache), JAX_COMPILATION_CACHE_DIR=str(cache),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=str(jax.config.jax_persistent_cache_min_compile_time_secs))
    package_root = str(Path(jaxmocap.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    env.update(extra)
    return env


def _execute(nb, kernel_dir, env: dict[str, str]) -> None:
    """Run ``nb`` in place in a kernel of this interpreter, in notebooks/."""
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import AsyncKernelManager
    from nbclient import NotebookClient

    specs = KernelSpecManager(kernel_dirs=[str(kernel_dir)], ensure_native_kernel=False)
    client = NotebookClient(
        nb, km=AsyncKernelManager(kernel_name="python3", kernel_spec_manager=specs), timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    # cleanup_kc: shut the kernel down and close its sockets (a kernel manager passed in
    # is otherwise left running for the caller)
    client.execute(env=_kernel_env(env), cleanup_kc=True)


def test_kernel_is_this_python(kernel_dir):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "import os, sys; print(sys.executable); print(os.getcwd()); print(os.environ['JAXMOCAP_NB_PROBE'])")])
    _execute(nb, kernel_dir, {"JAXMOCAP_NB_PROBE": "probe"})
    printed = "".join(o.get("text", "") for o in nb.cells[0].outputs).splitlines()
    assert printed == [sys.executable, str(NOTEBOOK_DIR), "probe"]


@pytest.mark.parametrize("name", sorted(NOTEBOOKS))
def test_notebook_runs(name, kernel_dir):
    from nbclient.exceptions import CellExecutionError

    nb = nbformat.read(NOTEBOOK_DIR / name, as_version=4)
    failed = None
    try:
        _execute(nb, kernel_dir, NOTEBOOKS[name])
    except CellExecutionError as e:
        failed = _ANSI.sub("", str(e))  # the cell's source and its traceback
    if failed:
        pytest.fail(f"{name}: a cell failed:\n{failed}", pytrace=False)


def test_every_notebook_is_tested():
    stored = sorted(p.name for p in NOTEBOOK_DIR.glob("*.ipynb"))
    assert stored == sorted(NOTEBOOKS), (
        f"notebooks/ holds {stored}, tests/test_notebooks.py runs {sorted(NOTEBOOKS)}: add each new notebook to "
        "NOTEBOOKS (with the environment variables it needs)")


@pytest.mark.parametrize("path", sorted(NOTEBOOK_DIR.glob("*.ipynb")), ids=lambda p: p.name)
def test_notebook_is_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    dirty = [i for i, cell in enumerate(nb.cells)
             if cell.cell_type == "code" and (cell.outputs or cell.execution_count is not None)]
    assert not dirty, (f"{path.name}: code cells {dirty} carry outputs or execution counts; strip them with "
                       f"`nbstripout notebooks/{path.name}`")


def test_results_notebook_draws_every_study_from_its_stored_results(kernel_dir):
    """Each section of results.ipynb finds its study's records (none is skipped for
    missing results) and draws its table or figure."""
    nb = nbformat.read(NOTEBOOK_DIR / "results.ipynb", as_version=4)
    _execute(nb, kernel_dir, NOTEBOOKS["results.ipynb"])
    text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "no stored results" not in text, text
    for study in ("allocation", "tracker_table", "calibration", "accuracy", "ablation"):
        assert f"{study}: " in text, study
    kinds = [k for c in nb.cells if c.cell_type == "code" for o in c.outputs for k in o.get("data", {})]
    assert kinds.count("image/png") >= 3 and kinds.count("text/markdown") >= 4


@pytest.mark.slow
def test_the_committed_study_results_are_what_the_studies_write_now(tmp_path, kernel_dir):
    """The tiny runs behind tests/data/study_results (their README), remade by the studies
    themselves: the same jobs, the same result fields, and results.ipynb draws them."""
    import subprocess

    from jaxmocap.studies import load_results

    root = Path(__file__).resolve().parents[1]
    exp = root / "experiments"
    runs = {
        "tracker_table": ["tracker_table.py", "--frames", "3", "--gestures", "joy", "--trackers", "region,region+edge",
                          "--out", str(tmp_path)],
        "allocation": ["iteration_allocation.py", "--frames", "2", "--region", "0,10,25", "--edge", "0,10,25",
                       "--gestures", "joy,asking", "--out", str(tmp_path / "allocation")],
        "calibration": ["calibration.py", "--subjects", "1", "--distances", "1500,2000",
                        "--out", str(tmp_path / "calibration")],
        "accuracy": ["accuracy.py", "--devset", "", "--frames", "3", "--trackers", "registration",
                     "--out", str(tmp_path / "accuracy")],
    }
    committed = root / "tests" / "data" / "study_results"
    for study, cmd in runs.items():
        subprocess.run([sys.executable, str(exp / cmd[0]), *cmd[1:], "--workers", "0"], check=True, cwd=root,
                       timeout=1800)
        new = {r["name"]: r for r in load_results(tmp_path / study)}
        old = {r["name"]: r for r in load_results(committed / study)}
        assert set(new) == set(old), study
        for name in old:
            assert set(new[name]["result"]) == set(old[name]["result"]), (study, name)
    (tmp_path / "ablation").symlink_to(committed / "ablation")  # needs the development set's clip
    nb = nbformat.read(NOTEBOOK_DIR / "results.ipynb", as_version=4)
    _execute(nb, kernel_dir, {"JAXMOCAP_RESULTS": str(tmp_path)})
