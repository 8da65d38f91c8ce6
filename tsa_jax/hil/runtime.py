"""The host's control loop: handshake, limits, arm, a fixed-rate loop, safe stop.

Each tick k (at t_k = k / rate): send SAMPLE, wait for its TELEMETRY (sampled by
the device on receipt), check it (host limits, device faults), step the NumPy
controller on it, send the COMMAND, log the row. The command therefore lags its
measurement by the round trip and the controller's step (well under a period),
not by a whole tick. A tick without telemetry repeats the previous command
(feeding the device's watchdog), logs the previous measurement with
`tlm_ok = 0`, and after `max_missing` such ticks in a row the run stops. A
tick the loop wakes too late for is skipped (no exchange; the device holds the
previous command) and logged as such (`skipped = 1`), so the log stays on its
uniform grid.

However the run ends (completed, a limit, a device fault, a link failure, a
signal), the stop is the same: zero command, DISARM, the log closed with fsync,
the port closed.
"""

from __future__ import annotations

import ctypes
import dataclasses
import gc
import math
import os
import time

from .clock import Ticker
from .link import LinkError
from .safety import DEVICE_MARGIN, HostLimits, MissingTelemetry, SafetyMonitor, SafetyStop
from .session import DeviceInfo, DeviceSession

_TWO_PI = 2.0 * math.pi
RESERVE_S = 3e-4  # of each period, kept for the controller, the command and the log row


class Interrupted(RuntimeError):
    """A signal asked the run to stop."""


class StopFlag:
    """Set from a signal handler; the loop checks it every tick."""

    def __init__(self):
        self.signal: int | None = None

    def set(self, signum: int) -> None:
        self.signal = signum

    def __bool__(self) -> bool:
        return self.signal is not None


@dataclasses.dataclass(frozen=True)
class RunConfig:
    rate_hz: float = 100.0
    duration_s: float = 60.0
    telemetry_timeout_s: float | None = None  # default: 80 % of the period
    spin_s: float = 2e-4  # busy-waited before each tick and at the end of each telemetry wait
    handshake_timeout_s: float = 2.0
    home: tuple[float, float] | None = None  # (theta [rad], x [m]) to declare before arming
    realtime: bool = False
    progress_s: float = 5.0  # seconds between progress reports (0: none)

    def __post_init__(self):
        if not 0 < self.rate_hz <= 1000:
            raise ValueError(f"rate must be in (0, 1000] Hz, got {self.rate_hz:g}")
        if self.duration_s <= 0:
            raise ValueError("duration must be positive")
        if self.telemetry_timeout_s is not None and self.telemetry_timeout_s <= 0:
            raise ValueError(f"telemetry timeout must be positive, got {1e3 * self.telemetry_timeout_s:g} ms")
        if self.spin_s < 0:
            raise ValueError(f"spin must not be negative, got {1e6 * self.spin_s:g} us")


@dataclasses.dataclass
class RunResult:
    """How the run ended: `reason` is completed | interrupted | safety | link."""

    reason: str
    message: str
    samples: int = 0
    missing: int = 0
    timing: dict = dataclasses.field(default_factory=dict)
    tracking: dict = dataclasses.field(default_factory=dict)
    device: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def meas_dict(t: float, m) -> dict:
    return {"t": t, "theta": m.theta, "i": m.i, "x": m.x, "f": m.f}


def try_realtime(priority: int = 50) -> str:
    """Ask for SCHED_FIFO and locked memory; returns what was obtained."""
    got = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got.append(f"SCHED_FIFO {priority}")
    except (AttributeError, PermissionError, OSError) as e:
        got.append(f"no SCHED_FIFO ({e.__class__.__name__})")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(3) == 0:  # MCL_CURRENT | MCL_FUTURE
            got.append("memory locked")
        else:
            got.append("no mlockall")
    except (OSError, AttributeError):
        got.append("no mlockall")
    return ", ".join(got)


def run(
    link,
    controller,
    trajectory,
    limits: HostLimits,
    config: RunConfig,
    open_log,
    stop: StopFlag | None = None,
    report=None,
) -> RunResult:
    """Drive the device on `link` (a `SerialLink`) with `controller` tracking
    `trajectory`. `open_log(info: DeviceInfo) -> RunLog` is called after the
    handshake; `report(text)` gets progress lines. Never raises for what the
    rig or the link does: the result says how the run ended."""
    stop = stop if stop is not None else StopFlag()
    report = report or (lambda text: None)
    session = DeviceSession(link)
    ticker = Ticker(1.0 / config.rate_hz, config.spin_s)
    period = ticker.period
    tlm_timeout = config.telemetry_timeout_s or 0.8 * period
    monitor = SafetyMonitor(limits)
    log = None
    info: DeviceInfo | None = None
    armed = False
    result = RunResult("completed", "")
    errs, err_hold = [], getattr(trajectory, "hold", 0.0)
    missing_total = 0
    last_meas = None
    u = 0.0
    n_ticks = int(round(config.duration_s * config.rate_hz))
    gc_was = gc.isenabled()
    try:
        info = session.handshake(config.handshake_timeout_s)
        log = open_log(info)
        session.configure(limits.theta_max * DEVICE_MARGIN, limits.i_max * DEVICE_MARGIN, limits.f_max * DEVICE_MARGIN)
        if config.home is not None:
            session.home(*config.home)
        m0 = session.sample(0.2)
        if m0 is None:
            raise LinkError("no telemetry after the handshake")
        if not limits.theta_min <= m0.theta <= limits.theta_max:
            raise SafetyStop(
                f"twist {m0.theta / _TWO_PI:.2f} rev is outside the limits "
                f"[{limits.theta_min / _TWO_PI:.2f}, {limits.theta_max / _TWO_PI:.2f}] rev; not arming"
            )
        if m0.f > limits.f_max:
            raise SafetyStop(f"force {m0.f:.2f} N is above the limit {limits.f_max:.2f} N; not arming")
        supply = min(limits.supply_v, info.supply_v)
        trajectory.start(m0.x)
        try:
            controller.reset(meas_dict(0.0, m0))
        except Exception as e:  # nothing is armed yet, but say what failed in one line
            raise SafetyStop(f"the controller failed to reset: {type(e).__name__}: {e}") from None
        last_meas = m0
        next_report = config.progress_s
        report(f"arming {info.firmware_id}: {config.rate_hz:g} Hz for {config.duration_s:g} s")
        if stop:
            raise Interrupted(f"interrupted by signal {stop.signal} before arming")
        gc.collect()
        gc.disable()  # no collector pauses inside the loop (its garbage is acyclic)
        session.arm()
        armed = True
        session.command(0.0)  # the watchdog runs from ARM: feed it before the first tick
        ticker.start()
        last_k = -1
        while ticker.next_index < n_ticks:
            tick = ticker.wait()
            for k in range(last_k + 1, min(tick.k, n_ticks)):  # skipped: hold, and say so
                lm, tk = last_meas, k * period
                xr, dxr, _ = trajectory(tk)
                log.write(
                    (
                        tk, u, lm.i, lm.theta, lm.x, lm.f, xr, dxr, tick.t_wake, (tick.t_wake - tk) * 1e6,
                        0.0, 0.0, 0.0, ticker.overruns, 0.0, 1.0, lm.dev_t, lm.u_dev, lm.status, lm.rx_errors,
                    )
                )  # fmt: skip
            last_k = tick.k
            if tick.k >= n_ticks:  # ticks were skipped past the end
                break
            if stop:
                raise Interrupted(f"interrupted by signal {stop.signal}")
            t = tick.k * period
            t_send = time.perf_counter()
            seq = session.send_sample()
            # leave time for the controller, the command and the log row
            budget = min(tlm_timeout, ticker.deadline() - ticker.now() - RESERVE_S)
            m = session.await_telemetry(seq, max(budget, 0.0), config.spin_s)
            rtt = time.perf_counter() - t_send
            monitor.telemetry(m is not None, t, period)
            x_ref, dx_ref, ddx_ref = trajectory(t)
            ctrl_us = 0.0
            if m is not None:
                monitor.check(m, t)
                last_meas = m
                c0 = time.perf_counter()
                try:
                    u = float(controller.step(meas_dict(t, m), {"x": x_ref, "dx": dx_ref, "ddx": ddx_ref}))
                except Exception as e:  # a controller bug must still end in a safe stop
                    raise SafetyStop(f"the controller failed at t={t:.3f} s: {type(e).__name__}: {e}") from None
                ctrl_us = (time.perf_counter() - c0) * 1e6
                if not math.isfinite(u):
                    raise SafetyStop(f"the controller returned {u!r} at t={t:.3f} s")
                u = max(-supply, min(supply, u))
                if t >= err_hold:
                    errs.append(x_ref - m.x)
            else:
                missing_total += 1
            session.command(u)
            lm = last_meas
            log.write(
                (
                    t, u, lm.i, lm.theta, lm.x, lm.f, x_ref, dx_ref,
                    tick.t_wake, tick.late * 1e6, rtt * 1e6, ctrl_us,
                    ticker.busy[-1] * 1e6 if ticker.busy else 0.0, ticker.overruns,
                    1.0 if m is not None else 0.0, 0.0, lm.dev_t, lm.u_dev, lm.status, lm.rx_errors,
                )
            )  # fmt: skip
            if config.progress_s and t >= next_report:
                next_report += config.progress_s
                err = f", tracking RMS {1e3 * _rms(errs):.2f} mm" if errs else ""
                report(f"t={t:.0f}/{config.duration_s:g} s{err}, overruns {ticker.overruns}, missing {missing_total}")
        ticker.done()
        result.message = f"completed {config.duration_s:g} s"
    except Interrupted as e:
        result = RunResult("interrupted", str(e))
    except MissingTelemetry as e:  # the link has failed, whatever the device does
        result = RunResult("link", str(e))
    except SafetyStop as e:
        result = RunResult("safety", str(e))
    except LinkError as e:
        result = RunResult("link", str(e))
    finally:
        if gc_was:
            gc.enable()
        stop_note = _safe_stop(session, armed)
        if stop_note:
            result.message += f" ({stop_note})"
        result.samples = log.rows if log is not None else 0
        result.missing = missing_total
        result.timing = {
            **ticker.stats(),
            "rate_hz": config.rate_hz,
            "telemetry_timeout_ms": tlm_timeout * 1e3,
        }
        if errs:
            result.tracking = {
                "rms_mm": 1e3 * _rms(errs),
                "max_mm": 1e3 * max(abs(e) for e in errs),
                "from_s": err_hold,
            }
        if info is not None:
            result.device = {
                "firmware_id": info.firmware_id,
                "protocol_version": info.version,
                "frames_dropped_by_host": link.decoder.dropped if hasattr(link, "decoder") else None,
                "stale_frames": session.stale,
            }
        if log is not None:
            log.finish(result.to_json())
        link.close()
    return result


def _safe_stop(session: DeviceSession, armed: bool) -> str:
    """Zero command and DISARM, best effort (the link may be gone)."""
    if session.info is None:
        return ""
    try:
        session.command(0.0)
        if armed:
            session.command(0.0)
        session.disarm()
        return ""
    except LinkError as e:
        return f"safe stop incomplete: {e}; the device's watchdog zeroes the motor within 50 ms"


def _rms(errs) -> float:
    return math.sqrt(sum(e * e for e in errs) / len(errs))
