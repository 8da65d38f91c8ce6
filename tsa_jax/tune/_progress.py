"""A progress bar on stderr (no dependencies): redrawn in place on a terminal,
a line per 10 % otherwise (logs stay readable)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, label: str, stream=None, width: int = 30):
        self.total, self.label, self.width = max(int(total), 1), label, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done, self.t0, self._last_decile = 0, time.perf_counter(), -1
        self._draw("")

    def update(self, n: int = 1, note: str = "") -> None:
        self.done = min(self.done + n, self.total)
        self._draw(note)

    def _draw(self, note: str) -> None:
        frac = self.done / self.total
        decile = int(frac * 10)
        if not self.tty and decile == self._last_decile and self.done < self.total:
            return
        self._last_decile = decile
        bar = "#" * int(round(frac * self.width))
        elapsed = time.perf_counter() - self.t0
        text = f"{self.label} [{bar:<{self.width}}] {self.done}/{self.total} {elapsed:5.1f}s {note}"
        if self.tty:
            self.stream.write("\r" + text.ljust(100)[:100])
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self, note: str = "") -> None:
        if self.done < self.total:
            self.done = self.total
            self._draw(note)
