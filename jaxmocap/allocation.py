"""Iteration allocation under a per-frame time budget (thesis 3.6, eqs. 3.19-3.24).

The mean residual error over sequences is fitted as a quadratic in the region
iterations x and edge iterations y,
    z(x, y) = A + B x + C y + D x^2 + F y^2 + G x y            (3.19)
and along each budget line rho_R x + rho_E y = rho (rho_R, rho_E the measured time of
one region and one edge iteration) the allocation of least z is taken.  Substituting
x = (rho - rho_E y) / rho_R makes z a quadratic in y whose stationary point y* is
linear in rho (the thesis obtains the same line by rotating the axes by theta,
tan theta = rho_E / rho_R); y* is clipped to the feasible segment [0, rho / rho_E],
and where z is concave along the line the better end point is taken.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from importlib import resources
from pathlib import Path

import numpy as np


def fit_quadratic(x, y, z) -> np.ndarray:
    """Least-squares (A, B, C, D, F, G) of eq. 3.19 from samples x, y, z (1-D arrays)."""
    x, y, z = (np.asarray(v, np.float64).ravel() for v in (x, y, z))
    if len(x) < 6:
        raise ValueError(f"need at least 6 (x, y, z) samples to fit 6 coefficients, got {len(x)}")
    M = np.stack([np.ones_like(x), x, y, x * x, y * y, x * y], axis=1)
    coef, *_ = np.linalg.lstsq(M, z, rcond=None)
    return coef


def quadratic(coef, x, y):
    A, B, C, D, F, G = coef
    return A + B * x + C * y + D * x * x + F * y * y + G * x * y


@dataclasses.dataclass(frozen=True)
class AllocationCurve:
    coef: tuple[float, ...]  # (A, B, C, D, F, G)
    rho_region_ms: float  # time of one region iteration
    rho_edge_ms: float  # time of one edge iteration
    meta: dict = dataclasses.field(default_factory=dict, compare=False, hash=False)

    def allocate(self, budget_ms: float) -> tuple[float, float]:
        """Optimal (x, y) region and edge iterations for a per-frame budget (ms)."""
        if not budget_ms > 0:
            raise ValueError(f"time budget must be positive, got {budget_ms} ms")
        rR, rE = self.rho_region_ms, self.rho_edge_ms
        y_max = budget_ms / rE
        ys = np.array([0.0, y_max])
        A, B, C, D, F, G = self.coef
        # z(y) along the line: x = (rho - rE y) / rR = a0 + a1 y
        a0, a1 = budget_ms / rR, -rE / rR
        q2 = D * a1 * a1 + F + G * a1
        q1 = B * a1 + C + 2 * D * a0 * a1 + G * a0
        if q2 > 0:
            ys = np.append(ys, np.clip(-q1 / (2 * q2), 0.0, y_max))
        xs = a0 + a1 * ys
        zs = quadratic(self.coef, xs, ys)
        k = int(np.argmin(zs))
        return float(max(xs[k], 0.0)), float(ys[k])

    def curve(self, budgets_ms) -> np.ndarray:
        """(len(budgets), 2) optimal (x, y) along a range of budgets."""
        return np.array([self.allocate(b) for b in budgets_ms])

    def config_for_budget(self, budget_ms: float, base):
        """A RegistrationConfig with the iteration counts for ``budget_ms``."""
        x, y = self.allocate(budget_ms)
        grid = self.meta.get("grid")
        if grid:
            gx, gy = max(g[0] for g in grid), max(g[1] for g in grid)
            if x > gx + 0.5 or y > gy + 0.5:
                warnings.warn(
                    f"the allocation for {budget_ms:.0f} ms ({x:.0f} region, {y:.0f} edge iterations) lies outside "
                    f"the measured grid (up to {gx} region and {gy} edge iterations): the quadratic fit is "
                    "extrapolated there; rerun experiments/iteration_allocation.py with larger counts or set the "
                    "iterations yourself", RuntimeWarning, stacklevel=2)
        return dataclasses.replace(base, region_iters=int(round(x)), edge_iters=int(round(y)))

    def save(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(dict(coef=list(self.coef), rho_region_ms=self.rho_region_ms,
                                        rho_edge_ms=self.rho_edge_ms, meta=self.meta), indent=2))
        return path

    @staticmethod
    def load(path) -> "AllocationCurve":
        d = json.loads(Path(path).read_text())
        return AllocationCurve(tuple(d["coef"]), float(d["rho_region_ms"]), float(d["rho_edge_ms"]), d.get("meta", {}))

    @staticmethod
    def load_default() -> "AllocationCurve":
        """The curve measured by ``experiments/iteration_allocation.py`` and shipped
        with the package (``jaxmocap/data/allocation.json``)."""
        p = resources.files("jaxmocap") / "data" / "allocation.json"
        if not p.is_file():
            raise FileNotFoundError(
                "no allocation curve shipped (jaxmocap/data/allocation.json); run "
                "`python experiments/iteration_allocation.py` or pass explicit iteration counts"
            )
        return AllocationCurve.load(p)
