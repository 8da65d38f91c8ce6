"""Closed loop in `lax.scan`: sensors -> controller -> zero-order hold -> plant.

At each control instant `t_k = k dt` the sensors read the plant's outputs
`(theta, i, x, f)` (plus `noise[k]`, rounded to the sensor `quanta`), the
controller returns `u_k`, and `tsa_jax.advance` integrates the plant over
`[t_k, t_k + dt)` with `u_k` held (`substeps` steps; 1 kHz for `dt = 10 ms`
with 10). The rounding passes gradients straight through (its derivative is
taken as 1), so that gains can be refined by gradient through the loop.

`simulate` records the trajectories; `evaluate` keeps only running figures of
merit in the scan's carry (no (B, N) arrays: what lets 1e4 closed loops run at
once). Sensor delay (`d`) is not modelled in the loop.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from .._integrate import advance
from ._law import Controller

ERR_SCALE = 1e-3  # m: errors are accumulated in mm (float32-safe powers)
P_NORM = 8  # the smooth maximum is the L8 norm of the error in mm


class ClosedLoop(eqx.Module):
    """Trajectories at the control instants: states `y` (N, 5), sensor readings
    `meas` (N, 4: theta, i, x, f), voltages `u` (N,), references `ref` (N, 3),
    and the controller's states (a pytree with leading axis N)."""

    y: Array
    meas: Array
    u: Array
    ref: Array
    ctrl: object


class Metrics(eqx.Module):
    """Figures of merit of one closed-loop run (true load position, not the
    sensor's): max and RMS tracking error [m], its L8 norm [m] (a smooth
    maximum), RMS voltage [V], twist range [rad], and the mean squared excess
    over the twist limits [rad^2], over 95 % of the supply [V^2] and over the
    current limit [A^2]."""

    max_err: Array
    rms_err: Array
    lp_err: Array
    rms_u: Array
    theta_max: Array
    theta_min: Array
    twist_excess: Array
    supply_excess: Array
    current_excess: Array


def _sense(plant, params, y, noise_k, quanta):
    out = jnp.stack(plant._outputs(y, params)) + noise_k
    q = jnp.asarray(quanta, out.dtype)
    safe = jnp.where(q > 0, q, 1.0)
    rounded = jnp.where(q > 0, jnp.round(out / safe) * safe, out)
    out = out + jax.lax.stop_gradient(rounded - out)
    return {"theta": out[0], "i": out[1], "x": out[2], "f": out[3]}


def _loop(controller: Controller, plant, params, y0, ref, dt, substeps, quanta, noise, record, unroll, limits):
    dtype = jnp.result_type(y0[0]) if isinstance(y0, tuple) else jnp.result_type(y0)
    y0 = tuple(jnp.asarray(c, dtype) for c in y0)
    ref = jnp.asarray(ref, dtype)
    n = ref.shape[0]
    noise = jnp.zeros((n, 4), dtype) if noise is None else jnp.asarray(noise, dtype)
    quanta = jnp.zeros(4, dtype) if quanta is None else jnp.asarray(quanta, dtype)
    dt = jnp.asarray(dt, dtype)
    consts = plant.prepare(params, dt / substeps)
    s0 = controller.init(_sense(plant, params, y0, noise[0], quanta))
    zero = jnp.zeros((), dtype)
    acc0 = dict(
        max_err=zero,
        sq_err=zero,
        p_err=zero,
        sq_u=zero,
        theta_max=y0[0],
        theta_min=y0[0],
        twist=zero,
        supply=zero,
        current=zero,
    )
    supply, th_lo, th_hi, i_max = limits

    def step(carry, xs):
        y, s, acc = carry
        r_k, n_k = xs
        meas = _sense(plant, params, y, n_k, quanta)
        s, u = controller.step(s, meas, {"x": r_k[0], "dx": r_k[1], "ddx": r_k[2]})
        y_next = advance(plant, y, u, params, dt, substeps, consts, unroll)
        e = (y[3] - r_k[0]) / ERR_SCALE
        th = y[0]
        acc = dict(
            max_err=jnp.maximum(acc["max_err"], jnp.abs(e)),
            sq_err=acc["sq_err"] + e * e,
            p_err=acc["p_err"] + e**P_NORM,
            sq_u=acc["sq_u"] + u * u,
            theta_max=jnp.maximum(acc["theta_max"], th),
            theta_min=jnp.minimum(acc["theta_min"], th),
            twist=acc["twist"] + jax.nn.relu(th - th_hi) ** 2 + jax.nn.relu(th_lo - th) ** 2,
            supply=acc["supply"] + jax.nn.relu(jnp.abs(u) - 0.95 * supply) ** 2,
            current=acc["current"] + jax.nn.relu(jnp.abs(y[2]) - i_max) ** 2,
        )
        out = (jnp.stack(y), jnp.stack([meas[k] for k in ("theta", "i", "x", "f")]), u, s) if record else None
        return (y_next, s, acc), out

    (_, _, acc), out = jax.lax.scan(step, (y0, s0, acc0), (ref, noise))
    return acc, out, n


def _metrics(acc, n):
    return Metrics(
        max_err=acc["max_err"] * ERR_SCALE,
        rms_err=jnp.sqrt(acc["sq_err"] / n) * ERR_SCALE,
        lp_err=(acc["p_err"] / n) ** (1.0 / P_NORM) * ERR_SCALE,
        rms_u=jnp.sqrt(acc["sq_u"] / n),
        theta_max=acc["theta_max"],
        theta_min=acc["theta_min"],
        twist_excess=acc["twist"] / n,
        supply_excess=acc["supply"] / n,
        current_excess=acc["current"] / n,
    )


def _limits(controller, limits):
    c = controller.cfg
    if limits is None:
        return (c["supply_v"], c["theta_min"], c["theta_max"], c["i_max"])
    return limits


@eqx.filter_jit
def simulate(
    controller: Controller,
    plant,
    params,
    y0,
    ref,
    dt,
    substeps: int,
    quanta=None,
    noise=None,
    unroll=1,
    limits=None,
) -> tuple[ClosedLoop, Metrics]:
    """Closed loop from state `y0` (rig at rest) tracking `ref` (N, 3) at control
    period `dt` [s]; records every control instant. `limits` (supply, twist
    range, current limit) for the metrics default to the controller's. Compiled
    once per structure (`equinox.filter_jit`: arrays traced, floats static)."""
    acc, (ys, meas, us, states), n = _loop(
        controller,
        plant,
        params,
        y0,
        ref,
        dt,
        substeps,
        quanta,
        noise,
        True,
        unroll,
        _limits(controller, limits),
    )
    return ClosedLoop(y=ys, meas=meas, u=us, ref=jnp.asarray(ref), ctrl=states), _metrics(acc, n)


def evaluate(
    controller: Controller,
    plant,
    params,
    y0,
    ref,
    dt,
    substeps: int,
    quanta=None,
    noise=None,
    unroll=1,
    limits=None,
) -> Metrics:
    """`Metrics` of the closed loop, without recording trajectories (traceable:
    vmap or differentiate it; `evaluate_jit` for single calls)."""
    acc, _, n = _loop(
        controller,
        plant,
        params,
        y0,
        ref,
        dt,
        substeps,
        quanta,
        noise,
        False,
        unroll,
        _limits(controller, limits),
    )
    return _metrics(acc, n)


evaluate_jit = eqx.filter_jit(evaluate)
