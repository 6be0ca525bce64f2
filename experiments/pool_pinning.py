"""The study runner's pool with its workers pinned to a core each (the default) against
unpinned workers: evaluations per second of the batched evaluator, summed over two
workers, in alternating runs (experiments/README.md, "Iteration allocation on the
runner").

    python experiments/pool_pinning.py              # 2 rounds of 6 jobs each way, about 2 minutes

``run_study(threads=1)`` pins each of several workers to a core of its own, which sizes
XLA's CPU thread pool to one thread; ``threads=None`` leaves every worker XLA's threads
on every core.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def evaluate(seed: int, poses: int = 1000, repeats: int = 8) -> dict:
    """A job: seconds for ``repeats`` evaluations of ``poses`` random poses (after one
    that compiles), and the cores this worker may run on."""
    import os

    import jax
    import numpy as np

    import jaxmocap as jm
    from jaxmocap.render import reference as R

    model, cam = jm.default_model(), jm.Camera.default()
    rng = np.random.default_rng(seed)
    a, t = R.random_gesture_poses(rng, 1)
    obs = jm.observation_from_class_map(R.render_labels_reference(a[0], t[0], model=model, camera=cam))
    A, T = R.random_gesture_poses(rng, poses)
    jax.block_until_ready(jm.evaluate_poses(A, T, obs, model=model, camera=cam))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(jm.evaluate_poses(A, T, obs, model=model, camera=cam))
    return {"seconds": time.perf_counter() - t0, "evaluations": poses * repeats,
            "cores": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None}


def main(argv=None) -> dict:
    from jaxmocap.studies import Job, run_study

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=6)
    args = ap.parse_args(argv)
    here = str(Path(__file__).resolve().parent)
    out = {"pinned": [], "unpinned": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for name, threads in (("pinned", 1), ("unpinned", None)):
                study = Path(tmp) / f"{name}{r}"
                jobs = [Job(f"pin/{i:02d}", "pool_pinning:evaluate", {"seed": i}, path=(here,))
                        for i in range(args.jobs)]
                recs = run_study(jobs, study, workers=2, threads=threads)
                # two workers at a time: the pool's rate is twice one job's mean rate
                rate = 2 * sum(x["result"]["evaluations"] for x in recs) / sum(x["result"]["seconds"] for x in recs)
                out[name].append(rate)
                cores = sorted({tuple(x["result"]["cores"] or ()) for x in recs})
                print(f"round {r}: {name:>8} {rate:,.0f} evaluations/s over two workers (cores {cores})", flush=True)
                shutil.rmtree(study)
    return out


if __name__ == "__main__":
    main()
