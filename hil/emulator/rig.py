"""The simulated rig: the core's NumPy plant advanced in real time, seen through
the core's sensor models (no JAX).

The plant is `tsa_jax.numpy_plant.NumpyTSA` (the same integrator as the JAX
core), stepped in substeps of `substep_s` with the H-bridge voltage held; the
catalogue's `sensor_delay` is applied here, with a buffer of past substeps,
because `NumpyTSA` has none. While the bridge is off the armature is shorted
(u = 0) and the string creeps back as the physics says.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from tsa_jax._rigconfig import RigConfig
from tsa_jax.numpy_plant import NumpyTSA
from tsa_jax.sensors import SensorModel

TWO_PI = 2.0 * math.pi


@dataclasses.dataclass(frozen=True)
class Reading:
    """What the device's sensors give, in the protocol's integer units."""

    motor_counts: int
    linear_counts: int
    current_uA: int
    force_mN: int


class RigModel:
    """Plant with parameters `values` (flat `Params` names, SI) on rig `rig`,
    starting at rest at `pretwist_rev` revolutions with the bridge off.

    `p0` is derived from the static equilibrium at the pretwist (x = 0) unless
    `values` gives it, in which case the rest position `x` is solved instead.
    """

    def __init__(
        self,
        values: dict,
        rig: RigConfig,
        *,
        pretwist_rev: float = 5.0,
        substep_s: float = 5e-4,
        noise_scale: float = 1.0,
        seed: int = 0,
    ):
        self.rig = rig
        self.h = float(substep_s)
        self.sensors = SensorModel.seed_rig(rig, noise_scale)
        self._channels = (self.sensors.theta, self.sensors.i, self.sensors.x, self.sensors.f)
        self.rng = np.random.default_rng(seed)
        self._z, self._z_next = [], 0
        q = rig.encoder_rad_per_count
        theta0 = round(pretwist_rev * TWO_PI / q) * q
        vals = {k: float(v) for k, v in values.items()}
        load = rig.load_mass_kg * rig.g_m_per_s2
        if "p0" not in vals:
            probe = NumpyTSA.from_rig({k: v for k, v in vals.items() if k != "p0"}, rig)
            F0 = load + rig.spring_k_n_per_m * (0.0 - rig.spring_free_x_m)
            vals["p0"] = float(probe.equilibrium_length(theta0, F0))
        self.values = vals
        self.plant = NumpyTSA.from_rig(vals, rig)
        x0 = self._rest_x(theta0)
        self._state = (theta0, 0.0, 0.0, x0, 0.0)  # integrator's state; at rest = physical
        self.t = 0.0
        self.u = 0.0
        self._consts = self.plant.prepare(self.h)
        self.delay = float(self.plant.p["d"])
        self._history: deque = deque()  # (t, x, f) at substeps, for the sensor delay
        self._record()

    def _rest_x(self, theta: float) -> float:
        """Load position at rest: F_z(theta, x) = m g + k_ext (x - x_ext)."""
        rig = self.rig

        def balance(x):
            F = float(self.plant.force(theta, 0.0, x, 0.0))
            return F - rig.load_mass_kg * rig.g_m_per_s2 - rig.spring_k_n_per_m * (x - rig.spring_free_x_m)

        x, eps = 0.0, 1e-7
        for _ in range(30):
            g = balance(x)
            slope = (balance(x + eps) - g) / eps
            if slope >= 0:
                raise ValueError("no static equilibrium at the pretwist (the string is slack)")
            step = g / slope
            x -= step
            if abs(step) < 1e-12:
                break
        return x

    # --- time ------------------------------------------------------------------

    def set_voltage(self, u: float) -> None:
        """H-bridge output [V] from now on (zero-order hold)."""
        self.u = float(u)

    def advance_to(self, t: float) -> None:
        """Integrate to the last substep boundary not after `t` [s]."""
        n = int((t - self.t) / self.h + 1e-9)
        for _ in range(n):
            self._state = tuple(float(c) for c in self.plant.substep(self._state, self.u, self.h, self._consts))
            self.t += self.h
            self._record()

    @property
    def y(self) -> tuple:
        """Physical state now (the integrator carries positions half a substep ahead)."""
        return tuple(float(c) for c in self.plant.to_physical(self._state, self.h))

    def _record(self) -> None:
        if self.delay <= 0:
            return
        theta, omega, _, x, v = self.y
        self._history.append((self.t, x, float(self.plant.force(theta, omega, x, v))))
        horizon = self.t - self.delay - 2 * self.h
        while len(self._history) > 2 and self._history[1][0] < horizon:
            self._history.popleft()

    # --- outputs ---------------------------------------------------------------

    def outputs(self) -> tuple[float, float, float, float]:
        """True (theta, i + i_off, x, f) now, with x and f `d` seconds late."""
        theta, i, x, f = (float(c) for c in self.plant.output(self.y))
        if self.delay > 0:
            x, f = self._delayed(self.t - self.delay)
        return theta, i, x, f

    def _delayed(self, t: float) -> tuple[float, float]:
        hist = self._history
        if t <= hist[0][0]:
            return hist[0][1], hist[0][2]
        for k in range(len(hist) - 1, 0, -1):
            t0, x0, f0 = hist[k - 1]
            if t0 <= t:
                t1, x1, f1 = hist[k]
                w = (t - t0) / (t1 - t0)
                return x0 + w * (x1 - x0), f0 + w * (f1 - f0)
        return hist[-1][1], hist[-1][2]

    def _noise(self) -> list[float]:
        if self._z_next >= len(self._z):
            self._z = self.rng.standard_normal((4096, 4)).tolist()
            self._z_next = 0
        z = self._z[self._z_next]
        self._z_next += 1
        return z

    def measure(self) -> Reading:
        """One noisy, quantised reading of the four channels, as integers: each
        channel's `tsa_jax.sensors.Channel` (noise, then rounding to its quantum),
        applied to one sample with noise drawn in blocks (the loop runs at 1 kHz)."""
        z = self._noise()
        values = []
        for value, ch, zk in zip(self.outputs(), self._channels, z, strict=True):
            v = value + ch.noise_std * zk if ch.noise_std else value
            values.append(round(v / ch.quantum) * ch.quantum if ch.quantum else v)
        theta, i, x, f = values
        return Reading(
            motor_counts=int(round(theta / self.sensors.theta.quantum)),
            linear_counts=int(round(x / self.sensors.x.quantum)),
            current_uA=int(round(i * 1e6)),
            force_mN=int(round(f * 1e3)),
        )

    @property
    def counts_per_rev(self) -> int:
        return int(round(TWO_PI / self.sensors.theta.quantum))

    @property
    def linear_nm_per_count(self) -> int:
        return int(round(self.sensors.x.quantum * 1e9))
