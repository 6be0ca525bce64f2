"""Studies: many independent jobs (a configuration and a sequence each), every result
stored as it finishes, so that an interrupted study loses nothing and a rerun does only
what is missing.

A study is a list of :class:`Job`.  A job names a function by import path
(``"module:function"``) and its keyword arguments as JSON values; the function returns a
JSON-serialisable dict.  :func:`run_study` runs the jobs that have no stored result

* in this process (``workers=0``),
* on a local process pool (the default: one JAX process per core, each pinned to a
  core of its own, so that XLA runs it on one thread, and the persistent compilation
  cache shared), or
* on a Ray cluster (``ray_address="auto"``, ``"local"`` or ``"ray://host:port"``;
  ``pip install 'jaxmocap[cluster]'``): scheduling, retries of lost workers and the
  cluster itself are Ray's; this module only submits and stores.  On a cluster,
  ``jaxmocap`` must be installed on every node and the files the jobs read must be
  readable there; the jobs' own module folder is shipped (:func:`_runtime_env`).

Each result is written to ``OUT/runs/NAME.json`` (written to a temporary file, then
renamed: a killed run leaves no half-written result) with the job, its status, the
seconds it took, the package versions and the machine beside it.  A job that raised is
stored with ``status: "error"`` and its traceback and is run again by the next call;
:func:`load_results` reads what is stored, and the studies' tables and plots are made
from that alone.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import datetime
import importlib
import json
import multiprocessing
import os
import platform
import re
import socket
import sys
import time
import traceback
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

__all__ = ["Job", "run_study", "load_results", "pending", "result_path", "environment", "add_arguments",
           "run_from_args"]

_NAME = re.compile(r"^[A-Za-z0-9_.+@=-]+(/[A-Za-z0-9_.+@=-]+)*$")


@dataclasses.dataclass(frozen=True)
class Job:
    """One unit of a study.

    ``name``: its result's path under ``OUT/runs/`` (letters, digits, ``_.+@=-``, parts
    separated by ``/``; e.g. ``"registration/01_walk"``), unique within the study.
    ``fn``: ``"module:function"``, called as ``function(**params)``.
    ``params``: JSON values only (configs as :func:`jaxmocap.serialize.to_json` writes them).
    ``path``: folders put on ``sys.path`` before ``module`` is imported (e.g. ``experiments/``).
    """

    name: str
    fn: str
    params: Mapping = dataclasses.field(default_factory=dict)
    path: tuple[str, ...] = ()

    def __post_init__(self):
        if not _NAME.match(self.name) or ".." in self.name.split("/"):
            raise ValueError(f"job name {self.name!r}: use letters, digits and _.+@=- in parts separated by '/'")
        if ":" not in self.fn:
            raise ValueError(f"job {self.name}: fn {self.fn!r} must be 'module:function'")
        try:
            json.dumps(dict(self.params))
        except TypeError as e:
            raise ValueError(f"job {self.name}: params must be JSON values ({e}); write configs with "
                             "jaxmocap.serialize.to_json") from None
        object.__setattr__(self, "path", tuple(str(p) for p in self.path))

    def describe(self) -> dict:
        return dict(name=self.name, fn=self.fn, params=dict(self.params))


def result_path(out, job: Job | str) -> Path:
    return Path(out) / "runs" / f"{job.name if isinstance(job, Job) else job}.json"


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # missing, or not a whole JSON document: not finished
        return None


def pending(jobs: Iterable[Job], out) -> list[Job]:
    """The jobs without a finished result under ``out`` (missing, unreadable or an error)."""
    todo = []
    for job in jobs:
        r = _read(result_path(out, job))
        if r is None or r.get("status") != "done":
            todo.append(job)
    return todo


def load_results(out, jobs: Iterable[Job | str] | None = None, *, status: str | None = "done") -> list[dict]:
    """The stored records (each: ``name``, ``fn``, ``params``, ``status``, ``result``,
    ``seconds``, ``finished``, ``environment``): those of ``jobs`` in their order if
    given, else every one stored, sorted by name; only those with ``status`` (None:
    every record)."""
    runs = Path(out) / "runs"
    if jobs is not None:
        paths = [result_path(out, j) for j in jobs]
    else:
        paths = sorted(runs.rglob("*.json")) if runs.exists() else []
    recs = [r for r in (_read(p) for p in paths) if r is not None]
    if status is not None:
        recs = [r for r in recs if r.get("status") == status]
    return recs if jobs is not None else sorted(recs, key=lambda r: r["name"])


def environment() -> dict:
    """Package versions and the machine, stored beside every result."""
    from importlib import metadata

    versions = {}
    for pkg in ("jaxmocap", "jax", "jaxlib", "numpy", "optimistix", "equinox", "opencv-python-headless", "scipy",
                "scikit-learn"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    machine = dict(host=socket.gethostname(), platform=platform.platform(), processor=platform.processor(),
                   python=platform.python_version(), cpus=os.cpu_count(), pid=os.getpid(),
                   xla_flags=os.environ.get("XLA_FLAGS", ""))
    if "jax" in sys.modules:
        import jax

        machine["jax_devices"] = [str(d) for d in jax.devices()]
    return dict(versions=versions, machine=machine)


def _call(job: Job) -> dict:
    """Run one job here; returns its record (never raises for the job's own errors)."""
    t0 = time.perf_counter()
    rec = dict(job.describe())
    try:
        for p in job.path:
            if p not in sys.path:
                sys.path.insert(0, p)
        module, _, qual = job.fn.partition(":")
        fn = importlib.import_module(module)
        for part in qual.split("."):
            fn = getattr(fn, part)
        result = fn(**job.params)
        json.dumps(result)  # a result that cannot be stored is the job's error, found here
        rec.update(status="done", result=result)
    except Exception as e:
        rec.update(status="error", error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc())
    rec.update(seconds=time.perf_counter() - t0,
               finished=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               environment=environment())
    return rec


def _lost(job: Job, why: str) -> dict:
    """The record of a job whose process was lost before it could return one."""
    return dict(job.describe(), status="error", error=why, seconds=None, finished=None, environment=None)


def _store(out: Path, rec: dict) -> Path:
    path = result_path(out, rec["name"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(rec, indent=1) + "\n")
    os.replace(tmp, path)  # atomic: a reader sees the old file or the whole new one
    return path


def _pin(index: int, threads: int) -> None:
    """Pin this process to ``threads`` of the cores it may run on, the ``index``-th such
    set (round robin).  XLA's CPU client sizes its thread pool by the cores the process
    may use, read when JAX's backend starts, so this is what gives a worker ``threads``
    threads (XLA_FLAGS has no flag for it; ``--xla_cpu_multi_thread_eigen=false`` only
    keeps Eigen's own pool out).  Where the platform cannot pin, nothing changes."""
    if not hasattr(os, "sched_setaffinity"):
        return
    cores = sorted(os.sched_getaffinity(0))
    if threads >= len(cores):
        return
    start = (index * threads) % len(cores)
    os.sched_setaffinity(0, {cores[(start + k) % len(cores)] for k in range(threads)})


def _worker_init(cache_dir: str | None, threads: int | None, counter=None) -> None:
    """A worker: XLA's CPU threads (read when JAX's backend starts, after this) and the
    compilation cache shared with the other workers.  ``counter`` (a shared integer,
    the local pool's): this worker's index, so that each worker gets cores of its own."""
    if threads:
        flags = os.environ.get("XLA_FLAGS", "")
        if "xla_cpu_multi_thread_eigen" not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_multi_thread_eigen=false".strip()
        if counter is not None:
            with counter.get_lock():
                index = counter.value
                counter.value += 1
            _pin(index, threads)
    if cache_dir:
        os.environ["JAXMOCAP_COMPILE_CACHE_DIR"] = cache_dir
    from .cli import enable_compile_cache

    enable_compile_cache()


def _default_cache_dir() -> str | None:
    if "jax" in sys.modules:
        import jax

        if jax.config.jax_compilation_cache_dir:
            return jax.config.jax_compilation_cache_dir
    return os.environ.get("JAXMOCAP_COMPILE_CACHE_DIR")


def _run_pool(todo, out, workers, threads, done):
    ctx = multiprocessing.get_context("spawn")  # JAX's threads do not survive fork

    def record(fut, job):
        try:
            return fut.result()
        except Exception as e:  # the worker died (killed, out of memory): the job is not done
            return _lost(job, f"worker lost: {type(e).__name__}: {e}")

    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                # a lone worker keeps every core; several get cores of their own
                                initargs=(_default_cache_dir(), threads,
                                          ctx.Value("i", 0) if workers > 1 else None)) as pool:
        futures = {pool.submit(_call, job): job for job in todo}
        stored = set()
        try:
            for fut in cf.as_completed(futures):
                done(record(fut, futures[fut]))
                stored.add(fut)
        except KeyboardInterrupt:
            # stop starting jobs; the running (and finished, not yet stored) ones are
            # stored as they end (a second interrupt abandons them)
            running = [f for f in futures if f not in stored and not f.cancel()]
            print(f"interrupted: storing the {len(running)} running jobs as they finish "
                  "(interrupt again to abandon them)", file=sys.stderr, flush=True)
            for fut in cf.as_completed(running):
                done(record(fut, futures[fut]))
            raise


def _runtime_env(todo, address) -> dict | None:
    """On a cluster, the folder the jobs' module lives in (``Job.path``, e.g.
    ``experiments/``) is shipped to the workers as Ray's ``working_dir`` (put on their
    ``sys.path``); ``jaxmocap`` itself must be installed on every node, and the files a
    job reads (clips) must be readable there (a shared file system)."""
    paths = {p for job in todo for p in job.path}
    if address == "local" or len(paths) != 1:
        return None
    return {"working_dir": next(iter(paths))}


def _ray_call(job: Job, threads: int | None) -> dict:
    _worker_init(None, threads)
    return _call(job)


def _run_ray(todo, out, address, threads, done):
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray: pip install 'jaxmocap[cluster]'") from None
    started = False
    if not ray.is_initialized():
        import warnings

        with warnings.catch_warnings():
            # Ray starts its processes with a preexec_fn, which runs JAX's at-fork hook; the
            # child execs at once, so JAX's "os.fork() ... deadlock" warning does not apply
            warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
            ray.init(address=None if address == "local" else address, ignore_reinit_error=True,
                     log_to_driver=False, include_dashboard=False, runtime_env=_runtime_env(todo, address))
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_ray_call)
        refs = {remote.remote(job, threads): job for job in todo}
        waiting = list(refs)
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            for ref in ready:
                try:
                    rec = ray.get(ref)
                except Exception as e:  # the task's worker or node was lost
                    rec = _lost(refs[ref], f"ray: {type(e).__name__}: {e}")
                done(rec)
    finally:
        if started:
            ray.shutdown()


def run_study(jobs: Sequence[Job], out, *, workers: int | None = None, ray_address: str | None = None,
              threads: int | None = 1, force: bool = False,
              on_result: Callable[[dict], None] | None = None) -> list[dict]:
    """Run the jobs without a finished result under ``out`` (all with ``force``) and
    return every job's stored record that is done.

    ``workers``: processes of the local pool (default: one per core, at most one per job);
    0 runs the jobs in this process, one after the other.  ``ray_address``: run on Ray
    instead (``"local"`` starts a cluster on this machine, ``"auto"`` joins a running
    one, or its address).  ``threads``: the cores, and so XLA's CPU threads, of each
    pool worker (each worker pinned to cores of its own; None: every core, XLA's own
    choice); on Ray the cores are Ray's to place, and only Eigen's thread pool is
    turned off.  ``on_result(record)`` is called in this process as each job ends,
    after its record is stored.
    """
    jobs = list(jobs)
    names = [j.name for j in jobs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"job names must be unique in a study; repeated: {', '.join(dup[:5])}")
    out = Path(out)
    todo = jobs if force else pending(jobs, out)
    out.mkdir(parents=True, exist_ok=True)

    def done(rec):
        _store(out, rec)
        if on_result is not None:
            on_result(rec)

    if todo:
        if ray_address:
            _run_ray(todo, out, ray_address, threads, done)
        elif workers == 0 or (workers is None and len(todo) == 1):
            for job in todo:
                done(_call(job))
        else:
            n = min(workers or os.cpu_count() or 1, len(todo))
            _run_pool(todo, out, n, threads, done)
    return load_results(out, jobs)


# --- the studies' command lines -----------------------------------------------------------

def add_arguments(parser) -> None:
    """``--workers``, ``--ray``, ``--force`` for a study's command line."""
    g = parser.add_argument_group("running the study")
    g.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core; 0: in this process)")
    g.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the jobs on a Ray cluster: 'auto' (a running one), 'local' (start one here) or its "
                        "address (pip install 'jaxmocap[cluster]')")
    g.add_argument("--force", action="store_true", help="redo jobs that already have a result")


def print_result(rec: dict) -> None:
    if rec["status"] == "done":
        print(f"done  {rec['name']}  ({rec['seconds']:.0f} s)", flush=True)
    else:
        print(f"ERROR {rec['name']}: {rec['error']}", flush=True)


def run_from_args(jobs: Sequence[Job], out, args) -> list[dict]:
    """:func:`run_study` with a study's command-line arguments (:func:`add_arguments`);
    prints each job as it ends and how many failed.  Turns on the persistent compile
    cache (:func:`jaxmocap.cli.enable_compile_cache`) in this process too."""
    from .cli import enable_compile_cache

    enable_compile_cache()  # as the workers do: this process's jobs (--workers 0) and rho share it
    jobs = list(jobs)
    todo = jobs if args.force else pending(jobs, out)
    print(f"{len(jobs)} jobs, {len(jobs) - len(todo)} already done, {len(todo)} to run"
          + (f" on Ray ({args.ray})" if args.ray and todo else ""), flush=True)
    recs = run_study(jobs, out, workers=args.workers, ray_address=args.ray, force=args.force,
                     on_result=print_result)
    failed = len(jobs) - len(recs)
    if failed:
        print(f"{failed} of {len(jobs)} jobs have no result (their errors are stored under {Path(out) / 'runs'}); "
              "a rerun tries them again", flush=True)
    return recs
