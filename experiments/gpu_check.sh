#!/usr/bin/env bash
# The GPU check: the batched evaluator at 10,000 and 100,000 poses and the tracker
# benchmark on a machine with an NVIDIA GPU, within 5 minutes; the figures go to
# OUT (default results/gpu) as JSON and are printed with the card's name.
#
#   pip install -e . "jax[cuda13]"     # or the machine's own JAX for CUDA
#   bash experiments/gpu_check.sh
#
# Packages the machine lacks can be put on PYTHONPATH beforehand (e.g. trimesh).
# Nothing here is a dependency of the package: the CPU is its platform.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-results/gpu}
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/card.txt" || true
python3 - <<'PY'
import jax
d = jax.devices()[0]
print(f"jax {jax.__version__}: {d.platform} {d.device_kind}")
if d.platform != "gpu":
    raise SystemExit("JAX sees no GPU here: install JAX for CUDA (pip install 'jax[cuda13]') and run again")
PY
# the evaluator: large batches in large chunks; the loops timed on a few poses only
timeout 180 python3 experiments/bench_render.py --batches 1000,10000,100000 --sizes "" --triangles "" \
    --chunk-size 1024 --ref-poses 200 --repeats 3 --out "$OUT/bench_render.json" 2>&1 | tee "$OUT/bench_render.txt"
# the trackers on 320x240 frames (front end on the CPU, as on a user's machine)
timeout 120 python3 experiments/bench_tracker.py --frames 40 --out "$OUT/bench_tracker.json" 2>&1 | tee "$OUT/bench_tracker.txt"
