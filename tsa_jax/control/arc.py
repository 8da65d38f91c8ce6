"""Corrected ARC with force feedback, as JAX step functions (the equations and
their derivation are in `tsa_jax.hil._law_arc`, shared with the NumPy runtime)."""

from __future__ import annotations

from ..hil import _law_arc
from ..hil._law_arc import PARAMS, PARAMS2  # noqa: F401
from ..hil._law_common import project, robust_bound, robust_term, transmission  # noqa: F401
from ._law import JAX_OPS

GAINS = _law_arc.GAINS
ArcState = _law_arc.ArcState


def init(cfg, meas):
    return _law_arc.init(JAX_OPS, cfg, meas)


def step(cfg, state, meas, ref):
    """`(state, measurement, reference) -> (state, voltage)` in JAX."""
    return _law_arc.step(JAX_OPS, cfg, state, meas, ref)


def regressor(cfg, state, meas, ref):
    """Step-1 regressor `W` and the sliding variable `Z` at `state` (for tests
    and plots): as inside `step`, with the state's velocity estimates."""
    g, p = transmission(JAX_OPS, cfg, state.p0, meas["theta"], meas["x"])
    de = ref["dx"] - state.v
    Z = de + cfg["k1"] * (ref["x"] - meas["x"])
    return _law_arc.regressor(JAX_OPS, cfg, g, p, meas["f"], state.omega, state.v, ref, de, Z), Z, g
