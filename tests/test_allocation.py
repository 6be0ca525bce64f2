import dataclasses
import json

import numpy as np
import pytest

from jaxmocap.allocation import AllocationCurve, fit_quadratic, quadratic
from jaxmocap.register import RegistrationConfig


def test_fit_recovers_coefficients():
    rng = np.random.default_rng(0)
    coef = np.array([5.0, -0.02, -0.01, 3e-5, 2e-5, 1e-5])
    x, y = rng.uniform(0, 400, 50), rng.uniform(0, 400, 50)
    np.testing.assert_allclose(fit_quadratic(x, y, quadratic(coef, x, y)), coef, rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match="at least 6"):
        fit_quadratic([1, 2], [1, 2], [1, 2])


def test_allocation_is_the_minimum_along_the_budget_line():
    coef = (5.0, -0.02, -0.004, 3e-5, 2e-5, 1e-5)
    curve = AllocationCurve(coef, rho_region_ms=0.5, rho_edge_ms=0.6)
    for budget in (20.0, 60.0, 150.0, 400.0):
        x, y = curve.allocate(budget)
        assert 0.5 * x + 0.6 * y == pytest.approx(budget, rel=1e-9)
        ys = np.linspace(0, budget / 0.6, 2001)
        xs = (budget - 0.6 * ys) / 0.5
        best = quadratic(coef, xs, ys).min()
        assert quadratic(coef, x, y) <= best + 1e-9


def test_small_budgets_go_to_regions_then_edges_get_a_share():
    # the thesis's finding: below some budget everything goes to the region step
    coef = (5.0, -0.03, -0.001, 4e-5, 2e-5, 1e-5)
    curve = AllocationCurve(coef, 1.0, 1.0)
    x_small, y_small = curve.allocate(20.0)
    x_big, y_big = curve.allocate(600.0)
    assert y_small == 0.0 and x_small == pytest.approx(20.0)
    assert y_big > 0


def test_config_for_budget_and_roundtrip(tmp_path):
    curve = AllocationCurve((5.0, -0.02, -0.004, 3e-5, 2e-5, 1e-5), 0.5, 0.6, {"machine": "test"})
    cfg = curve.config_for_budget(100.0, RegistrationConfig())
    x, y = curve.allocate(100.0)
    assert cfg.region_iters == round(x) and cfg.edge_iters == round(y)
    back = AllocationCurve.load(curve.save(tmp_path / "c.json"))
    assert back == curve and back.meta == {"machine": "test"}
    with pytest.raises(ValueError):
        curve.allocate(0.0)


def test_allocation_outside_the_measured_grid_warns():
    # z falls along y: the optimum of a large budget is all edge iterations, beyond the grid
    curve = AllocationCurve((5.0, 0.0, -0.01, 0.0, 0.0, 0.0), 2.0, 2.0, meta=dict(grid=[[0, 50], [50, 0], [50, 50]]))
    with pytest.warns(RuntimeWarning, match="outside the measured grid"):
        cfg = curve.config_for_budget(400.0, RegistrationConfig())
    assert (cfg.region_iters, cfg.edge_iters) == (0, 200)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cfg = curve.config_for_budget(60.0, RegistrationConfig())  # inside: no warning
    assert (cfg.region_iters, cfg.edge_iters) == (0, 30)


@pytest.mark.slow
def test_experiment_runs_from_one_command_and_refits(tmp_path):
    """experiments/iteration_allocation.py end to end on a tiny grid (compiles the batched
    tracker step: a few minutes), then the --from-grid refit of its grid.json."""
    import runpy
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "experiments" / "iteration_allocation.py"
    out = tmp_path / "alloc"
    argv = sys.argv
    try:
        sys.argv = [str(script), "--frames", "2", "--region", "0,1,2", "--edge", "0,1,2", "--gestures", "raising_arms",
                    "--frontend", "ideal", "--out", str(out)]
        with pytest.raises(SystemExit) as e:
            runpy.run_path(str(script), run_name="__main__")
        assert e.value.code == 0
        for f in ("grid.json", "allocation.json", "surfaces.png", "curve.png"):
            assert (out / f).stat().st_size > 0, f
        grid = json.loads((out / "grid.json").read_text())
        assert len(grid["grid"]) == 8 and len(grid["sequences"]["raising_arms"]) == 8
        assert grid["rho_region_ms"] > 0 and grid["rho_edge_ms"] > 0
        curve = AllocationCurve.load(out / "allocation.json")
        x, y = curve.allocate(5.0)
        assert x >= 0 and y >= 0

        out2 = tmp_path / "refit"
        sys.argv = [str(script), "--from-grid", str(out / "grid.json"), "--out", str(out2)]
        with pytest.raises(SystemExit) as e:
            runpy.run_path(str(script), run_name="__main__")
        assert e.value.code == 0
        refit = json.loads((out2 / "grid.json").read_text())
        assert refit["sequences"] == grid["sequences"]  # the sweep is kept, only rho and the fit are redone
        assert (out2 / "curve.png").stat().st_size > 0
    finally:
        sys.argv = argv
