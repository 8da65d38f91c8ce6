"""Sensor models of the seed's rig: quantisation and noise per channel (no JAX:
the rig emulator uses them too)."""

from __future__ import annotations

import dataclasses

import numpy as np

from ._rigconfig import RigConfig


@dataclasses.dataclass(frozen=True)
class Channel:
    """Additive Gaussian noise of `noise_std`, then rounding to `quantum` (both in
    the channel's SI unit; 0 disables either) on a grid shifted by `phase`
    quanta: reading = q round(v / q + phase) - phase q. A real encoder's grid
    lies anywhere against the true rest position (its reading there is off by
    up to half a quantum); phase 0 puts a grid point on it."""

    quantum: float
    noise_std: float = 0.0
    phase: float = 0.0

    def measure(self, values: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = values + self.noise_std * rng.standard_normal(values.shape) if self.noise_std else values
        if self.quantum:
            out = (np.round(out / self.quantum + self.phase) - self.phase) * self.quantum
        return out


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """Encoder (64 CPR x 19 at the output shaft), 0.04 mm linear encoder, 0.1 N
    force gauge with noise, and a Hall current sensor (ACS712 class, 16-bit
    acquisition: fine steps, a noisy signal)."""

    theta: Channel
    i: Channel = Channel(quantum=1.6e-3, noise_std=0.01)
    x: Channel = Channel(quantum=4e-5)
    f: Channel = Channel(quantum=0.1, noise_std=0.03)

    @classmethod
    def seed_rig(cls, rig: RigConfig, noise_scale: float = 1.0, x_phase: float = 0.0) -> SensorModel:
        """`x_phase`: the linear encoder's grid against the true load position, in quanta."""
        base = cls(theta=Channel(quantum=rig.encoder_rad_per_count))
        base = dataclasses.replace(base, x=dataclasses.replace(base.x, phase=x_phase))
        return base.scaled(noise_scale)

    def scaled(self, k: float) -> SensorModel:
        """The same quantisation with every noise level times `k`."""
        s = lambda c: dataclasses.replace(c, noise_std=c.noise_std * k)  # noqa: E731
        return SensorModel(theta=s(self.theta), i=s(self.i), x=s(self.x), f=s(self.f))

    def measure(self, outputs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy, quantised `(theta, i, x, f)` from true outputs `(N, 4)`."""
        chans = (self.theta, self.i, self.x, self.f)
        return np.stack([c.measure(outputs[:, k], rng) for k, c in enumerate(chans)], axis=1)

    def sidecar(self) -> dict:
        """What a rig owner knows from datasheets: the quantisation steps."""
        return {
            "theta_rad": {"quantum": self.theta.quantum},
            "i_A": {"quantum": self.i.quantum},
            "x_m": {"quantum": self.x.quantum},
            "f_N": {"quantum": self.f.quantum},
        }

    def truth(self) -> dict:
        names = ("theta_rad", "i_A", "x_m", "f_N")
        chans = (self.theta, self.i, self.x, self.f)
        return {n: dataclasses.asdict(c) for n, c in zip(names, chans, strict=True)}
