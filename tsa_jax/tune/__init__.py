"""Batched controller tuning (`python -m tsa_jax.tune`).

`build` makes the problem (design, sampled plants, reference, objective) from
identified parameters; `tune` searches many gain sets at once (vmapped closed
loops over gains and plants, sharded over devices) and refines the best by
gradient through the closed loop. Loaded lazily: `python -m tsa_jax.tune
--devices N` must set XLA's device count before JAX starts.
"""

from __future__ import annotations

import importlib

_API = {
    "Problem": "_problem",
    "build": "_problem",
    "batched_evaluator": "_problem",
    "default_reference": "_problem",
    "sample_values": "_problem",
    "SPACES": "_problem",
    "WEIGHTS": "_problem",
    "TuneResult": "_search",
    "tune": "_search",
    "candidates": "_search",
    "evaluate_gain_sets": "_search",
    "refine": "_search",
    "Progress": "_progress",
}
__all__ = sorted(_API)


def __getattr__(name):
    if name in _API:
        value = getattr(importlib.import_module(f"{__name__}.{_API[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
