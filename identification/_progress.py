"""A one-line progress bar on stderr."""

from __future__ import annotations

import sys
import time


class Progress:
    """`update(step, loss)` redraws `label [####....] step/total loss`; `close()`
    ends the line. Silent when `enabled` is False or stderr is not wanted."""

    def __init__(self, label: str, total: int, enabled: bool = True, stream=None):
        self.label, self.total, self.enabled = label, total, enabled
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.last = None

    def update(self, step, loss) -> None:
        if not self.enabled:
            return
        step, loss = int(step), float(loss)
        self.last = (step, loss)
        width = 24
        done = min(width, int(width * (step + 1) / max(self.total, 1)))
        bar = "#" * done + "." * (width - done)
        elapsed = time.perf_counter() - self.t0
        self.stream.write(f"\r{self.label} [{bar}] step {step + 1}/{self.total} loss {loss:.5g} ({elapsed:.0f} s)")
        self.stream.flush()

    def close(self, message: str = "") -> None:
        if self.enabled:
            self.stream.write(("\r" + message if message else "") + "\n")
            self.stream.flush()
