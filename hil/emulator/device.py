"""What the firmware does with frames and time, as plain logic (no I/O, no clock).

This mirrors `hil/firmware/tsa_rig/` rule for rule (hil/PROTOCOL.md, "Device
behaviour"): the handshake gate, arm/disarm, commands applied only while armed,
the 50 ms watchdog, the soft limits on twist, current and force (latched faults,
cleared by the next ARM), and the PWM resolution of the voltage.
"""

from __future__ import annotations

import dataclasses

from tsa_jax.hil import protocol as P

from .rig import Reading


@dataclasses.dataclass(frozen=True)
class DeviceSpec:
    """Fixed properties: scales reported in READY, and the power-on limits."""

    counts_per_rev: int = 1216
    linear_nm_per_count: int = 40000
    current_lsb_uA: int = 1600
    force_lsb_mN: int = 100
    supply_mV: int = 12000
    pwm_top: int = 799  # 20 kHz fast PWM at 16 MHz
    watchdog_s: float = 0.050
    limit_checks: int = 3  # consecutive 1 ms checks over the current or force limit
    version: int = P.VERSION
    firmware_id: str = "tsa-rig-emulator/1"
    twist_max_rev: float = 40.0  # power-on limits until CONFIG
    i_max_mA: int = 2000
    f_max_mN: int = 100_000


class Device:
    """The device's state machine. `handle` takes a decoded frame at device time
    `t` [s] and returns the replies; `tick` runs the watchdog and the limits on a
    sensor reading. `events` collects what happened, for the emulator's log."""

    def __init__(self, spec: DeviceSpec = DeviceSpec()):
        self.spec = spec
        self.handshake = False
        self.armed = False
        self.configured = False
        self.faults = 0
        self.u_mV = 0  # applied, PWM-quantised
        self.cmd_seq = 0
        self.last_cmd_t = 0.0
        self.rx_errors = 0
        self._rx_flag = False
        self.twist_max_counts = int(round(spec.twist_max_rev * spec.counts_per_rev))
        self.i_max_mA = spec.i_max_mA
        self.f_max_mN = spec.f_max_mN
        self.motor_offset = 0
        self.linear_offset = 0
        self._over_i = 0
        self._over_f = 0
        self.events: list[tuple[float, str, dict]] = []

    # --- state -------------------------------------------------------------------

    @property
    def status(self) -> int:
        s = self.faults
        s |= P.Status.ARMED if self.armed else 0
        s |= P.Status.HANDSHAKE if self.handshake else 0
        s |= P.Status.RX_ERROR if self._rx_flag else 0
        s |= P.Status.CONFIGURED if self.configured else 0
        return int(s)

    @property
    def voltage(self) -> float:
        """What the bridge applies [V]."""
        return self.u_mV / 1000.0

    def _quantise(self, u_mV: int) -> int:
        spec = self.spec
        u = max(-spec.supply_mV, min(spec.supply_mV, int(u_mV)))
        duty = round(abs(u) * spec.pwm_top / spec.supply_mV)
        mag = round(duty * spec.supply_mV / spec.pwm_top)
        return mag if u >= 0 else -mag

    def _zero(self) -> None:
        self.armed = False
        self.u_mV = 0

    def _event(self, t: float, name: str, **info) -> None:
        self.events.append((t, name, info))

    def reading(self, raw: Reading) -> Reading:
        """Raw sensor counts -> what the device reports (after HOME offsets)."""
        if not (self.motor_offset or self.linear_offset):
            return raw
        return Reading(
            raw.motor_counts + self.motor_offset,
            raw.linear_counts + self.linear_offset,
            raw.current_uA,
            raw.force_mN,
        )

    def rx_error(self, t: float, reason: str) -> None:
        """A frame was dropped by the decoder."""
        self.rx_errors = (self.rx_errors + 1) & 0xFFFF
        self._rx_flag = True
        self._event(t, "rx_error", reason=reason)

    # --- limits and watchdog -------------------------------------------------------

    def _limit_faults(self, r: Reading, count: bool) -> int:
        """Fault bits for reading `r`; `count` advances the debounce counters."""
        f = 0
        if r.motor_counts > self.twist_max_counts:
            f |= P.Status.FAULT_TWIST_HIGH
        if r.motor_counts < 0:
            f |= P.Status.FAULT_TWIST_LOW
        over_i = abs(r.current_uA) > 1000 * self.i_max_mA
        over_f = r.force_mN > self.f_max_mN
        if count:
            self._over_i = self._over_i + 1 if over_i else 0
            self._over_f = self._over_f + 1 if over_f else 0
            if self._over_i >= self.spec.limit_checks:
                f |= P.Status.FAULT_CURRENT
            if self._over_f >= self.spec.limit_checks:
                f |= P.Status.FAULT_FORCE
        else:
            f |= P.Status.FAULT_CURRENT if over_i else 0
            f |= P.Status.FAULT_FORCE if over_f else 0
        return int(f)

    def watchdog_deadline(self) -> float | None:
        return self.last_cmd_t + self.spec.watchdog_s if self.armed else None

    def watchdog(self, t: float) -> None:
        """Trip if armed and no valid command since `watchdog_s` ago."""
        deadline = self.watchdog_deadline()
        if deadline is not None and t >= deadline:
            self.faults |= P.Status.FAULT_WATCHDOG
            self._zero()
            self._event(t, "fault", fault="FAULT_WATCHDOG", last_command_t=self.last_cmd_t)

    def tick(self, t: float, r: Reading) -> None:
        """The firmware's 1 ms housekeeping: watchdog, then soft limits."""
        self.watchdog(t)
        new = self._limit_faults(r, count=True) & ~self.faults
        if new:
            self.faults |= new
            was_armed = self.armed
            self._zero()
            self._event(t, "fault", fault="|".join(P.fault_names(new)), armed=was_armed, **vars(r))

    # --- frames ----------------------------------------------------------------------

    def handle(self, frame: P.Frame, t: float, r: Reading) -> list[P.Message]:
        """Replies to one valid frame received at `t`, with the present reading."""
        msg = frame.msg
        if isinstance(msg, P.Hello):
            self._zero()
            if msg.version != self.spec.version:
                self.handshake = False
                self._event(t, "refused", requested=msg.version)
                return [P.Refused(self.spec.version, msg.version)]
            self.handshake = True
            self.configured = False
            self._event(t, "hello", version=msg.version)
            s = self.spec
            return [
                P.Ready(
                    s.version,
                    s.counts_per_rev,
                    s.linear_nm_per_count,
                    s.current_lsb_uA,
                    s.force_lsb_mN,
                    s.supply_mV,
                    s.pwm_top,
                    int(round(s.watchdog_s * 1000)),
                    s.firmware_id,
                )
            ]
        if not self.handshake:
            if isinstance(msg, P.Command):
                return []
            return [self._ack(frame, P.Result.E_STATE)]
        if isinstance(msg, P.Command):
            if self.armed:
                self.u_mV = self._quantise(msg.u_mV)
                self.cmd_seq = frame.seq
                self.last_cmd_t = t
                self._event(t, "command", seq=frame.seq, u_mV=msg.u_mV, applied_mV=self.u_mV)
            return []
        if isinstance(msg, P.Sample):
            tlm = P.Telemetry(
                r.motor_counts,
                r.linear_counts,
                r.current_uA,
                r.force_mN,
                self.u_mV,
                self.status,
                self.cmd_seq,
                frame.seq,
                self.rx_errors,
            )
            self._rx_flag = False
            return [tlm]
        if isinstance(msg, P.Arm):
            if self.armed:
                return [self._ack(frame, P.Result.OK)]
            now = self._limit_faults(r, count=False)
            if now:
                self.faults |= now
                self._event(t, "arm_refused", faults="|".join(P.fault_names(now)))
                return [self._ack(frame, P.Result.E_LIMIT)]
            self.faults = 0
            self._over_i = self._over_f = 0
            self.armed = True
            self.u_mV = 0
            self.last_cmd_t = t
            self._event(t, "armed")
            return [self._ack(frame, P.Result.OK)]
        if isinstance(msg, P.Disarm):
            if self.armed:
                self._event(t, "disarmed")
            self._zero()
            return [self._ack(frame, P.Result.OK)]
        if isinstance(msg, P.Config):
            if self.armed:
                return [self._ack(frame, P.Result.E_STATE)]
            if msg.twist_max_counts <= 0 or msg.i_max_mA <= 0 or msg.f_max_mN <= 0:
                return [self._ack(frame, P.Result.E_RANGE)]
            self.twist_max_counts, self.i_max_mA, self.f_max_mN = (
                msg.twist_max_counts,
                msg.i_max_mA,
                msg.f_max_mN,
            )
            self.configured = True
            self._event(t, "config", **dataclasses.asdict(msg))
            return [self._ack(frame, P.Result.OK)]
        if isinstance(msg, P.Home):
            if self.armed:
                return [self._ack(frame, P.Result.E_STATE)]
            raw_motor = r.motor_counts - self.motor_offset
            raw_linear = r.linear_counts - self.linear_offset
            self.motor_offset = msg.motor_counts - raw_motor
            self.linear_offset = msg.linear_counts - raw_linear
            self._event(t, "home", **dataclasses.asdict(msg))
            return [self._ack(frame, P.Result.OK)]
        # A device -> host message sent to the device: not a request it takes.
        return [self._ack(frame, P.Result.E_TYPE)]

    def _ack(self, frame: P.Frame, result: P.Result) -> P.Ack:
        return P.Ack(int(frame.msg.TYPE), frame.seq, int(result), self.status)

    def length_error(self, type_byte: int, seq: int) -> P.Ack:
        """The reply to a frame with a valid CRC whose fields have the wrong length."""
        return P.Ack(type_byte, seq, int(P.Result.E_LENGTH), self.status)

    def type_error(self, type_byte: int, seq: int) -> P.Ack:
        return P.Ack(type_byte, seq, int(P.Result.E_TYPE), self.status)
