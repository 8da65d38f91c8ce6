"""Test doubles for the hardware-in-the-loop tests (not product code).

`PDOnXTestDouble` stands in for the controllers of `tsa_jax.hil.controllers`
(written elsewhere) with the same duck-typed interface: `kind`, `rate_hz`,
`limits`, `reset(meas)`, `step(meas, ref) -> volts`. It is a PD loop on the load
position, mapped to twist through the rigid-string kinematics with nominal
values, plus back-EMF feedforward: enough to move the emulated rig along a
reference, nothing more.

Run as a script, it is `python -m tsa_jax.hil` with this double as the
controller loader, so the tests can drive the real command line in a separate
process (`--controller` then names a JSON file of the double's settings).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

TWO_PI = 2.0 * math.pi


class PDOnXTestDouble:
    kind = "test-double-pd-on-x"

    def __init__(self, kp=3.0, kd=0.05, rate_hz=100.0, r=8e-4, l0=0.5, K_b=0.0611, limits=None):
        self.kp, self.kd, self.rate_hz = float(kp), float(kd), float(rate_hz)
        self.r, self.l0, self.K_b = float(r), float(l0), float(K_b)
        # 8 V keeps the current of a full reversal (8 V against the back-EMF of
        # ~100 rad/s) under 1.5 A.
        self.limits = limits or {
            "supply_v": 8.0,
            "theta_min_rad": 2.0 * TWO_PI,
            "theta_max_rad": 38.0 * TWO_PI,
            "f_max_N": 60.0,
            "i_max_A": 2.0,
        }
        self.steps = 0

    def reset(self, meas):
        self._theta_prev = meas["theta"]
        self._t_prev = meas["t"]
        self._omega = 0.0
        self.steps = 0

    def _dx_dtheta(self, theta):
        q = theta * self.r
        p = math.sqrt(max(self.l0 * self.l0 - q * q, 1e-6))
        return max(theta * self.r * self.r / p, 1e-6)

    def step(self, meas, ref):
        theta = meas["theta"]
        dt = meas["t"] - self._t_prev
        if dt > 0:
            self._omega = 0.7 * self._omega + 0.3 * (theta - self._theta_prev) / dt
        self._theta_prev, self._t_prev = theta, meas["t"]
        J = self._dx_dtheta(theta)
        e_theta = (ref["x"] - meas["x"]) / J
        w_ref = ref["dx"] / J
        u = self.K_b * w_ref + self.kp * e_theta + self.kd * (w_ref - self._omega)
        self.steps += 1
        s = self.limits["supply_v"]
        return max(-s, min(s, u))


def load_test_double(path):
    """The double from a JSON file of its keyword arguments."""
    doc = json.loads(Path(path).read_text())
    if doc.get("schema") != "test-double/1":
        raise ValueError(f"not a test-double file (schema {doc.get('schema')!r})")
    return PDOnXTestDouble(**doc.get("kwargs", {}))


def write_test_double(path, rig=None, **kwargs):
    """A double's JSON file (with a model.rig block for the log's sidecar)."""
    doc = {"schema": "test-double/1", "kwargs": kwargs, "model": {"rig": rig or {}}}
    Path(path).write_text(json.dumps(doc))
    return path


if __name__ == "__main__":
    from tsa_jax.hil.__main__ import main

    sys.exit(main(sys.argv[1:], load_controller=load_test_double))
