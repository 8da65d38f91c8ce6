"""Arithmetic backend of the control laws for plain Python floats.

The laws in `_law_*.py` are written once against a small namespace of
operations (`tanh, exp, sqrt, abs, where, clip, maximum, minimum,
stop_gradient`). This one evaluates them on floats with `math` (the NumPy
runtime: a step costs microseconds); `tsa_jax.control` supplies the same names
from `jax.numpy`, so the JAX controllers that are tuned and the runtime that
drives the rig are one set of equations.
"""

from __future__ import annotations

import math


def _where(c, a, b):
    return a if c else b


def _clip(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


def _project(est, rate, lo, hi, dt):
    # `_law_common.project_generic` on floats, branch by branch (the same
    # arithmetic, so the same bits): an outward rate at a bound is zero.
    out = []
    for e, r, a, b in zip(est, rate, lo, hi, strict=True):
        if not ((r > 0.0 and e >= b) or (r < 0.0 and e <= a)):
            e = e + dt * r  # else e + dt * 0 = e
        out.append(a if e < a else (b if e > b else e))
    return tuple(out)


def _exp(x):
    # jnp.exp overflows to inf; math.exp raises. Saturate instead (never reached
    # by the laws' arguments, which are bounded, but a runtime must not raise).
    return math.exp(x) if x < 700.0 else math.inf


class FloatOps:
    """Operations on Python floats (the NumPy runtime's backend)."""

    tanh = staticmethod(math.tanh)
    exp = staticmethod(_exp)
    sqrt = staticmethod(math.sqrt)
    abs = staticmethod(abs)
    where = staticmethod(_where)
    clip = staticmethod(_clip)
    maximum = staticmethod(max)
    minimum = staticmethod(min)
    project = staticmethod(_project)

    @staticmethod
    def stop_gradient(x):
        return x


FLOAT_OPS = FloatOps()
