"""What a plant is, for the simulator and for `identification`.

A plant is an `equinox.Module` that says *what* the dynamics are (vector field,
output map, parameter metadata); `_integrate` says *how* they are integrated. The
default substep is classical RK4 with the input held; stiff plants override
`substep` with a scheme that suits their stiffness (see `TSAPlant`).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jax import Array


class AbstractPlant(eqx.Module):
    """Interface of a plant simulated with a zero-order-hold input.

    States and outputs are flat arrays of shapes `(n_states,)` and `(n_outputs,)`;
    `params` is any pytree of arrays (for the TSA rig, `tsa_jax.Params`).
    """

    state_names: eqx.AbstractClassVar[tuple[str, ...]]
    output_names: eqx.AbstractClassVar[tuple[str, ...]]

    @abc.abstractmethod
    def vector_field(self, y: Array, u: Array, params) -> Array:
        """dy/dt at state `y` under input `u`."""

    @abc.abstractmethod
    def output(self, y: Array, params) -> Array:
        """Noise-free measurement at state `y`."""

    def param_specs(self):
        """Parameter metadata (a sequence of `tsa_jax.ParamSpec`), for fitting."""
        return ()

    def prepare(self, params, h):
        """Quantities constant over a simulation (computed once, outside the loop)."""
        return None

    def to_internal(self, y, h):
        """Physical state -> the integrator's own (a staggered grid, say). Identity."""
        return tuple(y)

    def to_physical(self, y, h):
        """Inverse of `to_internal`."""
        return tuple(y)

    def substep(self, y: Array, u: Array, params, consts, h) -> Array:
        """Advance `y` by `h` seconds with `u` held (classical RK4)."""
        y = jnp.stack(y)
        f = lambda z: self.vector_field(z, u, params)  # noqa: E731
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def sample(self, y, u: Array, params) -> tuple:
        """Per-sample sensor quantities, evaluated inside the simulation loop at
        each sample time (state `y`, held input `u`). Default: `output(y)`."""
        return tuple(self.output(jnp.stack(y), params))

    def observe(self, samples: tuple, params, dt) -> Array:
        """Outputs `(N, n_outputs)` from the sequences `sample` produced. Plants
        with sensor dynamics (delays) override this; the default stacks them."""
        return jnp.stack(samples, axis=-1)
