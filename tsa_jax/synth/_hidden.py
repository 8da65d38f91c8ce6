"""Mechanisms outside the catalogue, for blind tests of the diagnosis.

Each is a hashable callable for `TSAPlant(extra=...)`: `(theta, omega, x, v, w)
-> (force on the load [N], torque on the shaft [N m])`, its size in `w`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .._effects import V_EPS


@dataclasses.dataclass(frozen=True)
class StickySpot:
    """A rough stretch of the guide, `lo < x < hi` [m]: extra friction
    `w[0] tanh(v / v_eps)` [N] there (edges smoothed over `edge` metres)."""

    lo: float
    hi: float
    edge: float = 5e-4

    def __call__(self, theta, omega, x, v, w):
        gate = jax.nn.sigmoid((x - self.lo) / self.edge) * jax.nn.sigmoid((self.hi - x) / self.edge)
        return -w[0] * gate * jnp.tanh(v / V_EPS), jnp.zeros_like(omega)


@dataclasses.dataclass(frozen=True)
class CableDrag:
    """A cable or hose that starts to pull the load down once it rises above
    `x_h` [m]: `-w[0] (x - x_h)` for x > x_h, w[0] in N/m (knee smoothed)."""

    x_h: float
    width: float = 5e-4

    def __call__(self, theta, omega, x, v, w):
        return -w[0] * self.width * jax.nn.softplus((x - self.x_h) / self.width), jnp.zeros_like(omega)


HIDDEN = {"sticky": (StickySpot, ("lo", "hi"), "f"), "cable": (CableDrag, ("x_h",), "k")}


def parse_hidden(text: str):
    """'sticky:lo=0.01,hi=0.016,f=0.6' or 'cable:x_h=0.015,k=300' -> (mechanism, weights, description)."""
    name, _, rest = text.partition(":")
    if name not in HIDDEN:
        raise ValueError(f"unknown hidden mechanism {name!r}; known: {', '.join(HIDDEN)}")
    cls, fields, weight = HIDDEN[name]
    kv = {}
    for item in filter(None, rest.split(",")):
        k, sep, v = item.partition("=")
        if not sep:
            raise ValueError(f"--hidden {name}: expected key=value, got {item!r}")
        kv[k.strip()] = float(v)
    missing = [k for k in (*fields, weight) if k not in kv]
    extra = [k for k in kv if k not in (*fields, weight)]
    if missing or extra:
        raise ValueError(f"--hidden {name} takes {', '.join((*fields, weight))}")
    return cls(**{k: kv[k] for k in fields}), (kv[weight],), {"kind": name, **kv}
