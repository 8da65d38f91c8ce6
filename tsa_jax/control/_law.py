"""JAX controllers: pure step functions `(state, measurement, reference) ->
(state, voltage)` built from the laws of `tsa_jax.hil` (one implementation for
the tuner and for the NumPy runtime)."""

from __future__ import annotations

from collections.abc import Mapping

import equinox as eqx
import jax.numpy as jnp

from ..hil import controllers as _hc
from ._ops import JAX_OPS

KINDS = _hc.KINDS


def law(kind: str):
    if kind not in _hc.LAWS:
        raise ValueError(f"unknown controller kind {kind!r}; known: {', '.join(KINDS)}")
    return _hc.LAWS[kind]


def gain_names(kind: str) -> tuple[str, ...]:
    return law(kind).GAINS


def as_arrays(tree, dtype=None):
    """Floats and tuples of floats -> JAX arrays (tuples stay tuples)."""
    if isinstance(tree, Mapping):
        return {k: as_arrays(v, dtype) for k, v in tree.items()}
    if isinstance(tree, tuple):
        return tuple(as_arrays(v, dtype) for v in tree)
    return jnp.asarray(tree, dtype)


class Controller(eqx.Module):
    """A controller of kind `kind` with its full configuration `cfg` (a dict of
    arrays: batch it with `jax.vmap` over `cfg`, e.g. over gains).

    `init(meas)` gives the state at the first measurement; `step(state, meas,
    ref)` returns `(state, u)`. `meas` maps theta [rad], i [A], x [m], f [N];
    `ref` maps x [m], dx [m/s], ddx [m/s^2].
    """

    kind: str = eqx.field(static=True)
    cfg: dict

    def init(self, meas):
        return law(self.kind).init(JAX_OPS, self.cfg, meas)

    def step(self, state, meas, ref):
        return law(self.kind).step(JAX_OPS, self.cfg, state, meas, ref)

    __call__ = step


def base_config(doc, dtype=None) -> dict:
    """Gain-independent constants of a controller document, as arrays."""
    return as_arrays(_hc.base_config(doc), dtype)


def make(kind: str, base: dict, gains: Mapping) -> Controller:
    """A controller from its constants and gains (arrays, traceable: this is
    what the tuner vmaps and differentiates)."""
    return Controller(kind, _hc.with_gains(JAX_OPS, kind, base, gains))


def from_document(doc, dtype=None) -> Controller:
    """The JAX controller of a `tsa-controller/1` document."""
    gains = {k: jnp.asarray(float(doc["gains"][k]), dtype) for k in gain_names(doc["kind"])}
    return make(doc["kind"], base_config(doc, dtype), gains)
