"""Reference solution through diffrax: adaptive, stiff-capable, tight tolerances.

Slow on purpose; tests and benchmarks use it to bound the error of the fast
integrator. Each sample interval is its own solve (the input jumps at the sample
times), chained in a `lax.scan`.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp

from ._integrate import Simulation


def simulate_reference(
    plant,
    params,
    u,
    y0,
    dt,
    rtol: float = 1e-9,
    atol: float = 1e-11,
    solver=None,
    max_steps: int = 100_000,
) -> Simulation:
    """States and outputs at the sample times from an adaptive implicit solve
    (default `diffrax.Kvaerno5`, PID step control)."""
    solver = diffrax.Kvaerno5() if solver is None else solver
    dtype = jnp.result_type(y0)
    u = jnp.asarray(u, dtype)
    dt = jnp.asarray(dt, dtype)
    term = diffrax.ODETerm(lambda t, y, args: plant.vector_field(y, args, params))
    controller = diffrax.PIDController(rtol=rtol, atol=atol)

    def step(carry, u_k):
        y, t0 = carry
        sol = diffrax.diffeqsolve(
            term,
            solver,
            t0,
            t0 + dt,
            dt0=None,
            y0=y,
            args=u_k,
            stepsize_controller=controller,
            max_steps=max_steps,
            saveat=diffrax.SaveAt(t1=True),
        )
        return (sol.ys[-1], t0 + dt), y

    _, ys = jax.lax.scan(step, (y0, jnp.zeros((), dtype)), u)
    samples = jax.vmap(lambda y, u_k: plant.sample(tuple(y), u_k, params))(ys, u)
    return Simulation(states=ys, outputs=plant.observe(samples, params, dt))
