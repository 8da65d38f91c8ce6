"""The host's own safety checks, independent of the device's: twist, force and
current limits on every measurement, device faults, and missing telemetry.

The device is configured with the same limits widened by `DEVICE_MARGIN`, so the
host stops first and the device is the backstop (it also stops a host that has
died: its watchdog).
"""

from __future__ import annotations

import dataclasses
import math

from . import protocol as P

DEVICE_MARGIN = 1.1  # device limits = host limits x this
TWO_PI = 2.0 * math.pi


class SafetyStop(RuntimeError):
    """A limit, a device fault or the device's state stopped the run."""


@dataclasses.dataclass(frozen=True)
class HostLimits:
    """Twist range [rad], force and current limits [N, A], supply [V], and the
    number of consecutive ticks without telemetry that stops the run."""

    theta_min: float
    theta_max: float
    f_max: float
    i_max: float
    supply_v: float = 12.0
    max_missing: int = 5
    current_samples: int = 3  # consecutive samples over i_max (the sensor is noisy)

    def __post_init__(self):
        if not (self.theta_min >= 0 and self.theta_max > self.theta_min):
            raise ValueError(
                f"twist limits must satisfy 0 <= min < max, got [{self.theta_min:g}, {self.theta_max:g}] rad"
            )
        if not (self.f_max > 0 and self.i_max > 0 and self.supply_v > 0):
            raise ValueError("force, current and supply limits must be positive")
        if self.max_missing < 1:
            raise ValueError("max_missing must be at least 1")

    @classmethod
    def from_controller(cls, limits, **overrides) -> HostLimits:
        """From a controller's `limits` (a mapping or an object with `supply_v,
        theta_min_rad, theta_max_rad, f_max_N, i_max_A`), with overrides (None
        values are ignored). A limit missing from both is an error."""
        get = (lambda k: limits.get(k)) if hasattr(limits, "get") else (lambda k: getattr(limits, k, None))
        names = {
            "theta_min": "theta_min_rad",
            "theta_max": "theta_max_rad",
            "f_max": "f_max_N",
            "i_max": "i_max_A",
            "supply_v": "supply_v",
        }
        kw = {}
        for field, key in names.items():
            v = overrides.get(field)
            if v is None and limits is not None:
                v = get(key)
            if v is None:
                if field == "supply_v":
                    continue
                raise ValueError(f"no {key} limit: the controller has none and none was given")
            kw[field] = float(v)
        for k in ("max_missing", "current_samples"):
            if overrides.get(k) is not None:
                kw[k] = int(overrides[k])
        return cls(**kw)


class SafetyMonitor:
    """`check(meas)` raises `SafetyStop` with a one-line reason, or returns."""

    def __init__(self, limits: HostLimits):
        self.limits = limits
        self._over_i = 0
        self.missing = 0

    def check(self, meas, t: float) -> None:
        L = self.limits
        faults = P.fault_names(meas.status)
        if faults:
            raise SafetyStop(f"device fault at t={t:.3f} s: {', '.join(faults)}")
        if not meas.status & P.Status.ARMED:
            raise SafetyStop(f"the device disarmed itself at t={t:.3f} s (status 0x{meas.status:04x})")
        if meas.theta > L.theta_max:
            raise SafetyStop(
                f"twist {meas.theta / TWO_PI:.2f} rev above the limit {L.theta_max / TWO_PI:.2f} rev at t={t:.3f} s"
            )
        if meas.theta < L.theta_min:
            raise SafetyStop(
                f"twist {meas.theta / TWO_PI:.2f} rev below the limit {L.theta_min / TWO_PI:.2f} rev at t={t:.3f} s"
            )
        if meas.f > L.f_max:
            raise SafetyStop(f"force {meas.f:.2f} N above the limit {L.f_max:.2f} N at t={t:.3f} s")
        self._over_i = self._over_i + 1 if abs(meas.i) > L.i_max else 0
        if self._over_i >= L.current_samples:
            raise SafetyStop(
                f"current {meas.i:.3f} A beyond the limit {L.i_max:.3f} A for {self._over_i} samples at t={t:.3f} s"
            )

    def telemetry(self, got: bool, t: float, period: float) -> None:
        """Count consecutive ticks without telemetry; stop at `max_missing`."""
        self.missing = 0 if got else self.missing + 1
        if self.missing >= self.limits.max_missing:
            raise MissingTelemetry(
                f"no telemetry for {self.missing} consecutive ticks ({self.missing * period * 1e3:.0f} ms) "
                f"at t={t:.3f} s"
            )


class MissingTelemetry(SafetyStop):
    """Repeated ticks without an answer from the device (a link failure)."""
