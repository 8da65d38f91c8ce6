"""The JAX backend of the control laws (`tsa_jax.hil._law_*`): the same names
as `tsa_jax.hil._law_ops.FloatOps`, from `jax.numpy`."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..hil._law_common import project_generic


class JaxOps:
    tanh = staticmethod(jnp.tanh)
    exp = staticmethod(jnp.exp)
    sqrt = staticmethod(jnp.sqrt)
    abs = staticmethod(jnp.abs)
    where = staticmethod(jnp.where)
    clip = staticmethod(jnp.clip)
    maximum = staticmethod(jnp.maximum)
    minimum = staticmethod(jnp.minimum)
    stop_gradient = staticmethod(jax.lax.stop_gradient)

    def project(self, est, rate, lo, hi, dt):
        return project_generic(self, est, rate, lo, hi, dt)


JAX_OPS = JaxOps()
