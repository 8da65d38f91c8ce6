"""The host's conversation with the device: handshake, limits, arm, and the
per-tick SAMPLE -> TELEMETRY, COMMAND exchange, in SI units."""

from __future__ import annotations

import dataclasses
import math
import time

from . import protocol as P
from .link import LinkError


class HandshakeError(LinkError):
    """No READY, or a device that speaks another protocol version."""


class RequestError(LinkError):
    """The device did not acknowledge a request, or answered it with an error."""

    def __init__(self, message: str, result: int | None = None, status: int = 0):
        super().__init__(message)
        self.result, self.status = result, status


@dataclasses.dataclass(frozen=True)
class DeviceInfo:
    """What READY says about the device, and the SI scales it implies."""

    version: int
    counts_per_rev: int
    linear_nm_per_count: int
    current_lsb_uA: int
    force_lsb_mN: int
    supply_mV: int
    pwm_top: int
    watchdog_ms: int
    firmware_id: str

    @classmethod
    def from_ready(cls, r: P.Ready) -> DeviceInfo:
        return cls(**dataclasses.asdict(r))

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / self.counts_per_rev

    @property
    def m_per_count(self) -> float:
        return self.linear_nm_per_count * 1e-9

    @property
    def supply_v(self) -> float:
        return self.supply_mV / 1000.0

    def sensors(self) -> dict:
        """The sidecar's `sensors` block: the quantisation of each channel."""
        return {
            "theta_rad": {"quantum": self.rad_per_count},
            "i_A": {"quantum": self.current_lsb_uA * 1e-6},
            "x_m": {"quantum": self.m_per_count},
            "f_N": {"quantum": self.force_lsb_mN * 1e-3},
        }


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One TELEMETRY frame in SI units: theta [rad], i [A], x [m], f [N], the
    applied voltage u_dev [V], device time [s] (unwrapped), and the raw frame."""

    theta: float
    i: float
    x: float
    f: float
    u_dev: float
    dev_t: float
    status: int
    cmd_seq: int
    rx_errors: int


class DeviceSession:
    """Drives a `SerialLink` (or anything with `send`, `recv`, `resync`)."""

    def __init__(self, link, request_timeout_s: float = 0.2, retries: int = 3):
        self.link = link
        self.info: DeviceInfo | None = None
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self._wraps = 0
        self._last_us: int | None = None
        self.stale = 0  # frames that arrived but answered nothing we waited for

    # --- handshake and requests --------------------------------------------------------

    def handshake(self, timeout_s: float = 2.0, version: int = P.VERSION) -> DeviceInfo:
        """HELLO until READY (every 0.2 s, up to `timeout_s`); refuse a device that
        speaks another version."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.link.resync()
            self.link.send(P.Hello(version))
            wait_until = min(deadline, time.monotonic() + 0.2)
            while (left := wait_until - time.monotonic()) > 0:
                frame = self.link.recv(left)
                if frame is None:
                    break
                msg = frame.msg
                if isinstance(msg, P.Refused):
                    raise HandshakeError(
                        f"the device refused the handshake: it speaks protocol version {msg.version}, "
                        f"this host speaks {version}"
                    )
                if isinstance(msg, P.Ready):
                    if msg.version != version:
                        raise HandshakeError(
                            f"the device answered with protocol version {msg.version}; this host speaks "
                            f"{version} only, refusing it"
                        )
                    self.info = DeviceInfo.from_ready(msg)
                    return self.info
                self.stale += 1
        raise HandshakeError(f"no answer to HELLO within {timeout_s:g} s (is a device on {self._port()}?)")

    def _port(self) -> str:
        return getattr(self.link, "port", "the port")

    def request(self, msg: P.Message) -> P.Ack:
        """Send a request that the device acknowledges; retry on silence. Raises
        `RequestError` on no answer or a result other than OK."""
        for _ in range(self.retries):
            seq = self.link.send(msg)
            deadline = time.monotonic() + self.request_timeout_s
            while (left := deadline - time.monotonic()) > 0:
                frame = self.link.recv(left)
                if frame is None:
                    break
                ack = frame.msg
                if isinstance(ack, P.Ack) and ack.acked_seq == seq and ack.acked_type == msg.TYPE:
                    if ack.result != P.Result.OK:
                        raise RequestError(
                            f"the device answered {msg.TYPE.name} with {P.Result(ack.result).name}"
                            + _faults_text(ack.status),
                            ack.result,
                            ack.status,
                        )
                    return ack
                self.stale += 1
        raise RequestError(f"no answer to {msg.TYPE.name} after {self.retries} tries")

    def configure(self, twist_max_rad: float, i_max_A: float, f_max_N: float) -> None:
        info = self._need_info()
        self.request(
            P.Config(
                int(math.floor(twist_max_rad / info.rad_per_count)),
                int(min(65535, math.ceil(i_max_A * 1000))),
                int(min(2**32 - 1, math.ceil(f_max_N * 1000))),
            )
        )

    def home(self, theta_rad: float, x_m: float) -> None:
        info = self._need_info()
        self.request(P.Home(int(round(theta_rad / info.rad_per_count)), int(round(x_m / info.m_per_count))))

    def arm(self) -> None:
        self.request(P.Arm())

    def disarm(self) -> None:
        self.request(P.Disarm())

    def _need_info(self) -> DeviceInfo:
        if self.info is None:
            raise LinkError("no handshake yet")
        return self.info

    # --- the loop's exchange -----------------------------------------------------------

    def send_sample(self) -> int:
        return self.link.send(P.Sample())

    def await_telemetry(self, seq: int, timeout_s: float, spin_s: float = 0.0) -> Measurement | None:
        """The TELEMETRY answering SAMPLE `seq`, or None after `timeout_s`;
        answers to earlier samples (late) are discarded. The last `spin_s` of
        the wait polls the link instead of sleeping in it, so that the wait ends
        on time: on the development VM a select's wake-up came 40-350 us late,
        and at 500 Hz that pushed a tick's work past the next tick."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            frame = self.link.recv(left - spin_s if left > spin_s else 0.0)
            if frame is None:
                if time.monotonic() < deadline:
                    continue
                return None
            msg = frame.msg
            if isinstance(msg, P.Telemetry) and msg.sample_seq == seq:
                return self._measurement(msg, frame.time_us)
            self.stale += 1

    def sample(self, timeout_s: float = 0.1) -> Measurement | None:
        return self.await_telemetry(self.send_sample(), timeout_s)

    def command(self, u_V: float) -> int:
        """Send an armature voltage [V] (clipped to the supply, rounded to mV)."""
        info = self._need_info()
        u = max(-info.supply_v, min(info.supply_v, float(u_V)))
        return self.link.send(P.Command(int(round(u * 1000))))

    def _measurement(self, t: P.Telemetry, time_us: int) -> Measurement:
        info = self._need_info()
        if self._last_us is not None and time_us < self._last_us:
            self._wraps += 1
        self._last_us = time_us
        return Measurement(
            theta=t.motor_counts * info.rad_per_count,
            i=t.current_uA * 1e-6,
            x=t.linear_counts * info.m_per_count,
            f=t.force_mN * 1e-3,
            u_dev=t.u_mV / 1000.0,
            dev_t=(self._wraps * 2**32 + time_us) * 1e-6,
            status=t.status,
            cmd_seq=t.cmd_seq,
            rx_errors=t.rx_errors,
        )


def _faults_text(status: int) -> str:
    names = P.fault_names(status)
    return f" (faults: {', '.join(names)})" if names else ""
