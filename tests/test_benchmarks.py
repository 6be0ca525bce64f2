"""The speed benchmarks run from one command each and report what they claim to (slow:
they compile the trackers' programs; `python -m pytest -m slow tests/test_benchmarks.py`)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxmocap as jm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

pytestmark = pytest.mark.slow


def test_bench_render_reports_the_hull_loop_ratio(tmp_path):
    import bench_render

    out = tmp_path / "render.json"
    r = bench_render.main(["--batches", "64", "--sizes", "", "--triangles", "", "--ref-poses", "64",
                           "--repeats", "1", "--out", str(out)])
    row = r["batches"][0]
    assert row["poses"] == 64 and row["timed_on"] == 64
    assert row["hull_eval_per_s"] > 0 and row["reference_eval_per_s"] > 0
    assert row["ratio_to_hull"] == pytest.approx(row["jax_eval_per_s"] / row["hull_eval_per_s"])  # one pair
    assert row["ratio_to_hull_range"] == pytest.approx([row["ratio_to_hull"]] * 2)
    assert row["jax"]["F_within"] >= 0.9 and row["hull"]["F_within"] >= 0.9
    assert json.loads(out.read_text())["batches"][0]["poses"] == 64


def test_bench_tracker_times_both_trackers(tmp_path):
    import bench_tracker

    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", width=320, height=240, first_frames=6, n_background=5)
    path = tmp_path / "joy.npz"
    jm.save_sequence(path, seq)
    out = tmp_path / "tracker.json"
    r = bench_tracker.main(["--sequence", str(path), "--frames", "6", "--particles", "48", "--out", str(out)])
    assert r["frame_size"] == [320, 240] and r["frames"] == 6
    assert r["hull_loop_eval_per_s"] > 0
    assert r["simplex_latency_ms"]["region_ms"] > 0 and r["simplex_latency_ms"]["edge_ms"] > 0
    for name in ("registration", "particle"):
        t = r["trackers"][name]
        assert t["frames_timed"] == 4 and t["fps"] == pytest.approx(1e3 / t["median_ms"])
        assert 0 < t["root_relative_mm"] < 400
    assert json.loads(out.read_text())["trackers"].keys() == {"registration", "particle"}


def test_render_variants_split_times_both_structures():
    import render_variants

    r = render_variants.main(["--split", "--rounds", "1", "--poses", "64"])
    assert set(r["kernels"]) == {"plane split", "band triangles"}
    assert r["kernels"]["plane split"] < r["kernels"]["band triangles"]  # fewer pieces, fewer kernels
    assert all(len(v) == 1 and v[0] > 0 for v in r["throughput"].values())
    assert 0 < r["max_cost_difference"] < 0.5  # a few border pixels: F and D_C differ, a little


def test_render_variants_spans_times_and_checks_both_rules():
    import render_variants

    r = render_variants.main(["--spans", "--rounds", "1", "--poses", "64"])
    assert set(r["kernels"]) == {"half-planes", "exact rule"}
    assert all(len(v) == 1 and v[0] > 0 for v in r["throughput"].values())
    assert 0 < r["max_cost_difference"] < 0.5  # a pixel off on a few rows: F and D_C differ, a little
    assert r["largest_px"] == 1 and 0 < r["rows_differ"] < 0.05
    wrong = r["reference_wrong_px"]
    assert set(wrong) == {"half-planes", "exact rule"} and all(len(w) == 64 for w in wrong.values())
    assert np.median(wrong["half-planes"]) <= 20
