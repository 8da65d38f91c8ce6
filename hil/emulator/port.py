"""The emulator's end of the cable: a pseudo-terminal paced like a UART, with
fault injection (corrupted bytes, dropped frames, added latency, disconnect).

Bytes are timed as a UART at `baud` would carry them (10 bits a byte): what the
host writes is received at the pace of the wire, and what the device sends is
released to the host no faster than the wire allows (in chunks of at least
0.5 ms, so that slow baud rates do not busy the loop). The emulator keeps the
terminal's slave side open itself, so a host may come and go.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tty
from collections import deque

import numpy as np


@dataclasses.dataclass(frozen=True)
class Faults:
    """Injected faults: `corrupt_rate` per byte (both directions: a random bit
    pattern is xor-ed in), `drop_rate` per frame (both directions), `latency_s`
    added to every frame in each direction, `disconnect_at_s` (device time
    after the first handshake) at which the cable is pulled."""

    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    latency_s: float = 0.0
    disconnect_at_s: float | None = None


class PtyPort:
    """A pty pair; `path` is the slave for the host. All times are device times [s]."""

    CHUNK_S = 5e-4

    def __init__(self, baud: int, faults: Faults, rng: np.random.Generator):
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline, before anyone opens it
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.byte_s = 10.0 / baud
        self.faults = faults
        self.rng = rng
        self._rx_free = 0.0  # when the inbound wire is next idle
        self._tx_free = 0.0
        self._tx: deque[tuple[float, bytes]] = deque()  # (release time, bytes)
        self.tx_dropped_bytes = 0
        self.corrupted = {"rx": 0, "tx": 0}
        self.dropped_frames = {"rx": 0, "tx": 0}
        self.closed = False

    # --- faults --------------------------------------------------------------------

    def _corrupt(self, data: bytes, direction: str) -> bytes:
        rate = self.faults.corrupt_rate
        if rate <= 0 or not data:
            return data
        hit = self.rng.random(len(data)) < rate
        if not hit.any():
            return data
        arr = np.frombuffer(data, np.uint8).copy()
        arr[hit] ^= self.rng.integers(1, 256, int(hit.sum()), dtype=np.uint8)
        self.corrupted[direction] += int(hit.sum())
        return arr.tobytes()

    def drop(self, direction: str) -> bool:
        """Whether to lose the next frame in `direction` ('rx' or 'tx')."""
        if self.faults.drop_rate > 0 and self.rng.random() < self.faults.drop_rate:
            self.dropped_frames[direction] += 1
            return True
        return False

    # --- inbound ---------------------------------------------------------------------

    def receive(self, now: float) -> list[tuple[float, bytes]] | None:
        """Bytes waiting from the host, split after each delimiter and stamped
        with the time their last byte arrives over the wire (plus latency).
        None when nothing could be read."""
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # no slave open at all (cannot happen while we hold it)
            return None
        if not data:
            return None
        data = self._corrupt(data, "rx")
        start = max(self._rx_free, now)
        self._rx_free = start + len(data) * self.byte_s
        pieces, pos = [], 0
        while pos < len(data):
            end = data.find(b"\0", pos)
            end = len(data) - 1 if end < 0 else end
            pieces.append((start + (end + 1) * self.byte_s + self.faults.latency_s, data[pos : end + 1]))
            pos = end + 1
        return pieces

    # --- outbound --------------------------------------------------------------------

    def send(self, frame: bytes, now: float) -> None:
        """Queue one encoded frame for the host, paced by the wire."""
        if self.drop("tx"):
            return
        frame = self._corrupt(frame, "tx")
        start = max(self._tx_free, now)
        self._tx_free = start + len(frame) * self.byte_s
        per = max(1, math.ceil(self.CHUNK_S / self.byte_s))
        for k in range(0, len(frame), per):
            chunk = frame[k : k + per]
            done = start + (k + len(chunk)) * self.byte_s + self.faults.latency_s
            self._tx.append((done, chunk))

    def next_release(self) -> float | None:
        return self._tx[0][0] if self._tx else None

    def release(self, now: float) -> None:
        """Write to the host every chunk whose last byte has crossed the wire."""
        while self._tx and self._tx[0][0] <= now:
            _, chunk = self._tx.popleft()
            try:
                os.write(self.master, chunk)
            except (BlockingIOError, InterruptedError):
                self.tx_dropped_bytes += len(chunk)  # nobody reading: the bytes fall on the floor
            except OSError:
                self.tx_dropped_bytes += len(chunk)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
