"""Controllers in JAX: the seed-faithful ARC, the corrected ARC and the LQR
with force feedback, as pure step functions `(state, measurement, reference)
-> (state, voltage)`, and the closed loop that runs them against the plant.

- `Controller`, `make`, `from_document`: a controller of a `tsa-controller/1`
  document (or of constants and gains, batched under `jax.vmap`).
- `arc`, `arc_seed`, `lqr`: the laws' JAX step functions (`init`, `step`).
- `simulate`, `evaluate`, `Metrics`, `ClosedLoop`: the closed loop.
- `design`: controller documents from identified parameters.
- `references`, `scenario`: reference trajectories and closed-loop scenarios.
"""

from __future__ import annotations

from . import arc, arc_seed, design, lqr, references, scenario
from ._law import KINDS, Controller, as_arrays, base_config, from_document, gain_names, make
from .closed_loop import ClosedLoop, Metrics, evaluate, simulate

__all__ = [
    "KINDS",
    "ClosedLoop",
    "Controller",
    "Metrics",
    "arc",
    "arc_seed",
    "as_arrays",
    "base_config",
    "design",
    "evaluate",
    "from_document",
    "gain_names",
    "lqr",
    "make",
    "references",
    "scenario",
    "simulate",
]
