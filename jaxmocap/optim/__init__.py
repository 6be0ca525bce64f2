"""Optimisers: bounded downhill simplex and the cross-entropy method (population search)."""

from .population import CrossEntropyConfig, PopulationSolution, cross_entropy_minimise
from .simplex import BoundedNelderMead, SimplexSolution, SimplexState, initial_simplex, minimise, nelder_mead
