"""The emulator's real-time loop: frames in, device logic, plant, frames out.

Device time is wall time since the emulator started. Every event (a frame whose
last byte has arrived, the 1 ms housekeeping tick, the watchdog deadline) is
handled in time order, with the plant first integrated up to the event's time,
so commands take effect when they arrive and samples are taken when asked for.
"""

from __future__ import annotations

import json
import select
import sys
import time

from tsa_jax.hil import protocol as P

from .device import Device
from .port import PtyPort
from .rig import RigModel

TICK_S = 1e-3  # the firmware's housekeeping period
STALL_S = 0.005  # woke this much later than asked: the emulator was descheduled
MAX_LAG_S = 0.05  # behind by more than this (descheduled), skip ticks rather than replay them


class Emulator:
    """Rig + device + port. `run` serves until `stop()` (or a signal handler
    calling it), `duration_s`, or the injected disconnect."""

    def __init__(self, rig: RigModel, device: Device, port: PtyPort, events=None, verbose=False):
        self.rig, self.device, self.port = rig, device, port
        self._events = events  # file object for JSON lines, or None
        self._verbose = verbose
        self._seq = 0
        self._inbox: list[tuple[float, bytes]] = []  # (due time, bytes ending at a delimiter)
        self._decoder = P.Decoder(on_error=self._frame_error)
        self._stop = False
        self._first_hello_t: float | None = None
        self._t0 = time.monotonic()
        self._now_event = 0.0
        self._last_event_flush = 0.0
        self._dirty = False
        self.stalls = 0
        self.stalled_s = 0.0

    def stop(self) -> None:
        self._stop = True

    def now(self) -> float:
        return time.monotonic() - self._t0

    # --- output ----------------------------------------------------------------------

    def _send(self, msg: P.Message, t: float) -> None:
        frame = P.encode(msg, self._seq, int(t * 1e6))
        self._seq = (self._seq + 1) & 0xFFFF
        self.port.send(frame, t)

    def _log_events(self, t: float, force: bool = False) -> None:
        events = self.device.events
        self.device.events = []
        for te, name, info in events:
            if self._events is not None:
                self._events.write(json.dumps({"t": round(te, 6), "event": name, **info}) + "\n")
            if name not in ("command", "rx_error") and (self._verbose or name in ("fault", "refused")):
                detail = " ".join(f"{k}={v}" for k, v in info.items())
                print(f"hil.emulator: t={te:.4f} s {name} {detail}".rstrip(), file=sys.stderr, flush=True)
        self._dirty = self._dirty or bool(events)
        if self._events is not None and self._dirty and (force or t - self._last_event_flush >= 0.1):
            self._events.flush()
            self._last_event_flush = t
            self._dirty = False

    def _note(self, t: float, name: str, **info) -> None:
        self.device.events.append((t, name, info))
        self._log_events(t, force=True)

    # --- input -----------------------------------------------------------------------

    def _frame_error(self, err: P.FrameError) -> None:
        t = self._now_event
        if err.header is not None:  # a good CRC: the sender meant this frame
            type_byte, seq, _ = err.header
            if isinstance(err, P.UnknownTypeError):
                self._send(self.device.type_error(type_byte, seq), t)
            else:
                self._send(self.device.length_error(type_byte, seq), t)
            return
        self.device.rx_error(t, type(err).__name__)

    def _reading(self):
        return self.device.reading(self.rig.measure())

    def _deliver(self, t: float, data: bytes) -> None:
        self._now_event = t
        frames = self._decoder.feed(data)
        for frame in frames:
            if self.port.drop("rx"):
                continue
            if isinstance(frame.msg, P.Hello) and self._first_hello_t is None:
                self._first_hello_t = t
            was = self.device.u_mV
            for reply in self.device.handle(frame, t, self._reading()):
                self._send(reply, t)
            if self.device.u_mV != was:
                self.rig.set_voltage(self.device.voltage)

    def _tick(self, t: float) -> None:
        was = self.device.u_mV
        self.device.tick(t, self._reading())
        if self.device.u_mV != was:
            self.rig.set_voltage(self.device.voltage)

    def _watchdog(self, t: float) -> None:
        self.device.watchdog(t)
        if self.device.u_mV == 0:
            self.rig.set_voltage(0.0)

    # --- the loop --------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> str:
        """Serve; returns why it ended ('stopped', 'duration', 'disconnect')."""
        next_tick = TICK_S
        fd = self.port.master
        disconnect = self.port.faults.disconnect_at_s
        while not self._stop:
            now = self.now()
            if duration_s is not None and now >= duration_s:
                return "duration"
            if disconnect is not None and self._first_hello_t is not None:
                if now >= self._first_hello_t + disconnect:
                    self._note(now, "disconnect")
                    self.port.close()
                    return "disconnect"
            if now - next_tick > MAX_LAG_S:
                self._note(now, "lag", behind_s=round(now - next_tick, 4))
                next_tick = now
            # Events due by now, in time order.
            while True:
                due_frame = self._inbox[0][0] if self._inbox else None
                wd = self.device.watchdog_deadline()
                candidates = [(next_tick, 0)]
                if due_frame is not None:
                    candidates.append((due_frame, 1))
                if wd is not None:
                    candidates.append((wd, 2))
                te, kind = min(candidates)
                # A frame whose last byte is still on the wire is already known:
                # everything up to its arrival is determined (later frames arrive
                # later), so it is handled now, in device time, saving a wake-up.
                if te > (now if due_frame is None else max(now, due_frame)):
                    break
                self.rig.advance_to(te)
                if kind == 0:
                    self._tick(te)
                    next_tick += TICK_S
                elif kind == 1:
                    self._deliver(*self._inbox.pop(0))
                else:
                    self._watchdog(te)
            self.port.release(now)
            self._log_events(now)
            # Sleep until the next thing to do, or input.
            wake = [next_tick]
            wd = self.device.watchdog_deadline()
            if wd is not None:
                wake.append(wd)
            rel = self.port.next_release()
            if rel is not None:
                wake.append(rel)
            timeout = max(0.0, min(wake) - self.now())
            expected = self.now() + timeout
            try:
                ready, _, _ = select.select([fd], [], [], timeout)
            except InterruptedError:
                continue
            stall = self.now() - expected
            if stall > STALL_S:
                # The emulator itself was not running (a shared machine, a paused
                # VM): a real device does not share the host's CPU, so device time
                # stands still over the emulator's own stalls.
                self._t0 += stall
                self.stalls += 1
                self.stalled_s += stall
            if ready:
                pieces = self.port.receive(self.now())
                if pieces:
                    self._inbox.extend(pieces)
        return "stopped"

    def close(self) -> None:
        self._log_events(self.now(), force=True)
        self.port.close()
        if self._events is not None:
            self._events.flush()
