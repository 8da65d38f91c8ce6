"""Seed-faithful ARC (Jiang 2020, section 5, with only the changes needed to
run; listed in `tsa_jax.hil._law_arc_seed`), as JAX step functions."""

from __future__ import annotations

from ..hil import _law_arc_seed
from ._law import JAX_OPS

GAINS = _law_arc_seed.GAINS
PARAMS = _law_arc_seed.PARAMS
PARAMS2 = _law_arc_seed.PARAMS2


def init(cfg, meas):
    return _law_arc_seed.init(JAX_OPS, cfg, meas)


def step(cfg, state, meas, ref):
    """`(state, measurement, reference) -> (state, voltage)` in JAX."""
    return _law_arc_seed.step(JAX_OPS, cfg, state, meas, ref)
