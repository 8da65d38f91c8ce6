"""Fast fixed-step simulation in `lax.scan` with a zero-order-hold input.

The input `u[k]` is held over `[t_k, t_k + dt)`; each sample interval is split
into `substeps` steps of the plant's own `substep` scheme. Outputs are taken at
the sample times, `outputs[k]` from the state at `t_k`, so `outputs[0]` is the
initial state's. Batch with `jax.vmap` over parameters, inputs or initial states.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array


class Simulation(eqx.Module):
    """States `(N, n_states)` and outputs `(N, n_outputs)` at the sample times."""

    states: Array
    outputs: Array


def advance(plant, y, u, params, dt, substeps: int, consts=None, unroll: int | bool = 1):
    """State after one sample interval `dt` with `u` held (`substeps` steps).

    `y` is a state vector or a tuple of its components; a tuple comes back. The
    plant's integrator may use its own variables inside (`to_internal`); what
    goes in and comes out is the physical state at the sample times.
    """
    h = dt / substeps
    if consts is None:
        consts = plant.prepare(params, h)
    body = lambda _, z: tuple(plant.substep(z, u, params, consts, h))  # noqa: E731
    z = jax.lax.fori_loop(0, substeps, body, plant.to_internal(tuple(y), h), unroll=unroll)
    return plant.to_physical(z, h)


def _scan(plant, params, u, y0, dt, substeps, checkpoint, sample: bool, unroll):
    dtype = jnp.result_type(y0)
    u = jnp.asarray(u, dtype)
    dt = jnp.asarray(dt, dtype)
    h = dt / substeps
    consts = plant.prepare(params, h)

    # The state travels as a tuple of its components, never stacked inside the
    # loop: under vmap each component is then a contiguous (B,) array, which XLA
    # vectorises about 3x better than the columns of a (B, n) block. The sensor
    # quantities are taken inside the loop too, while the state is in cache.
    def step(y, u_k):
        out = (y, plant.sample(y, u_k, params)) if sample else (y, ())
        return advance(plant, y, u_k, params, dt, substeps, consts, unroll), out

    if checkpoint:
        step = jax.checkpoint(step)
    _, (ys, samples) = jax.lax.scan(step, tuple(jnp.asarray(y0, dtype)), u)
    return jnp.stack(ys, axis=-1), samples, dt


def simulate_states(plant, params, u, y0, dt, substeps: int = 10, checkpoint: bool = True, unroll=1):
    """States at the sample times, shape `(len(u), n_states)`.

    `checkpoint` rematerialises the substeps of each sample in reverse mode, so a
    gradient stores one state per sample instead of one per substep. `unroll`
    unrolls the substep loop: on CPU a rolled loop is ~10x faster for a single
    trajectory, an unrolled one ~10 % faster for batches of thousands.
    """
    return _scan(plant, params, u, y0, dt, substeps, checkpoint, False, unroll)[0]


def simulate(
    plant, params, u, y0, dt, substeps: int = 10, checkpoint: bool = True, unroll: int | bool = 1
) -> Simulation:
    """Simulate `plant` from `y0` under the held input `u` (shape `(N,)`), with
    sample period `dt` [s]; outputs include the plant's sensor model. See
    `simulate_states` for `checkpoint` and `unroll`."""
    ys, samples, dt = _scan(plant, params, u, y0, dt, substeps, checkpoint, True, unroll)
    return Simulation(states=ys, outputs=plant.observe(samples, params, dt))
