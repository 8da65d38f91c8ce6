"""A serial port that carries protocol frames (POSIX; pyserial opens the port).

`SerialLink.send` encodes and writes one message; `recv` returns the next valid
frame within a timeout, or None. Anything the operating system reports as a
failure (the port vanishing, a write that cannot complete) becomes a
`LinkError` with a one-line reason.
"""

from __future__ import annotations

import collections
import os
import select
import time

from . import protocol as P


class LinkError(RuntimeError):
    """The serial link failed (open, read, write, disconnect, handshake)."""


class SerialLink:
    """One open port. `seq` counts the frames sent (u16, wraps)."""

    def __init__(self, port: str, baud: int = 1_000_000, write_timeout_s: float = 0.1):
        try:
            import serial
        except ImportError as e:  # pragma: no cover - pyserial is a dependency
            raise LinkError("pyserial is not installed (pip install pyserial)") from e
        try:
            self._ser = serial.Serial(port, baud, timeout=0, write_timeout=write_timeout_s, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkError(f"cannot open {port}: {_reason(e)}") from None
        self.port = port
        self._write_timeout_s = write_timeout_s
        self._fd = self._ser.fileno()
        os.set_blocking(self._fd, False)
        self._ser.reset_input_buffer()  # what an earlier session left behind
        self.decoder = P.Decoder()
        self._frames: collections.deque[P.Frame] = collections.deque()
        self.seq = 0
        self._t0 = time.monotonic()
        self.bytes_in = 0
        self.bytes_out = 0

    def _write(self, data: bytes) -> None:
        # Straight to the (non-blocking) descriptor: pyserial's write adds a
        # select per call, tens of microseconds of a 1 ms period.
        view = memoryview(data)
        deadline = None
        while view:
            try:
                n = os.write(self._fd, view)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as e:
                raise LinkError(f"{self.port}: {_failure('write', e)}") from None
            view = view[n:]
            if view:  # the driver's buffer is full: wait for room, not forever
                now = time.monotonic()
                deadline = deadline or now + self._write_timeout_s
                if now >= deadline:
                    raise LinkError(f"{self.port}: write timed out (device not reading)")
                try:
                    select.select([], [self._fd], [], deadline - now)
                except (OSError, ValueError) as e:
                    raise LinkError(f"{self.port}: {_failure('write', e)}") from None
        self.bytes_out += len(data)

    def send(self, msg: P.Message) -> int:
        """Encode and write `msg`; returns the seq it was sent with."""
        seq = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        host_us = int((time.monotonic() - self._t0) * 1e6)
        self._write(P.encode(msg, seq, host_us))
        return seq

    def resync(self) -> None:
        """A lone delimiter: ends whatever partial frame the device holds."""
        self._write(b"\0")

    def _read_ready(self, timeout: float) -> bool:
        try:
            ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout))
        except InterruptedError:
            return False
        except (OSError, ValueError) as e:
            raise LinkError(f"{self.port}: {_reason(e)}") from None
        if not ready:
            return False
        try:
            data = os.read(self._fd, 4096)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as e:
            raise LinkError(f"{self.port}: {_failure('read', e)}") from None
        if not data:
            raise LinkError(f"{self.port}: device disconnected (end of file)")
        self.bytes_in += len(data)
        self._frames.extend(self.decoder.feed(data))
        return True

    def recv(self, timeout: float) -> P.Frame | None:
        """The next valid frame, waiting up to `timeout` [s]; None if none came."""
        deadline = time.monotonic() + timeout
        while not self._frames:
            left = deadline - time.monotonic()
            if left <= 0:
                self._read_ready(0.0)
                break
            self._read_ready(left)
        return self._frames.popleft() if self._frames else None

    def close(self) -> None:
        try:
            self._ser.close()
        except Exception:  # closing a port that has vanished: nothing left to do
            pass


def _reason(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _failure(what: str, e: BaseException) -> str:
    """'device disconnected' for the errors a vanished port gives, else the reason."""
    errno_ = getattr(e, "errno", None)
    text = str(e)
    if errno_ in (5, 6, 19) or "Errno 5]" in text or "Errno 6]" in text or "Input/output error" in text:
        return f"device disconnected ({what}: input/output error)"
    return f"{what} failed: {_reason(e)}"
