"""The fixed-rate loop's clock, with deadline monitoring.

Ticks are scheduled on an absolute grid `t_k = t_0 + k T` (no drift). `wait`
sleeps until a little before the tick and spins the rest of the way (sleep
alone wakes late by the scheduler's slack). A tick whose work ends after the
next tick's scheduled time has missed its deadline (an overrun); if the loop
wakes after one or more whole ticks have passed, those ticks are skipped, not
run back to back, so the commands keep their spacing.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


@dataclasses.dataclass
class Tick:
    """One tick: index `k`, scheduled and actual start [s since the start]."""

    k: int
    t_sched: float
    t_wake: float

    @property
    def late(self) -> float:
        return self.t_wake - self.t_sched


class Ticker:
    def __init__(self, period_s: float, spin_s: float = 2e-4, clock=time.perf_counter, sleep=time.sleep):
        if period_s <= 0:
            raise ValueError("period must be positive")
        self.period = float(period_s)
        self.spin = float(spin_s)
        self._clock, self._sleep = clock, sleep
        self._t0: float | None = None
        self._next = 0
        self.overruns = 0  # ticks whose work ended after the next tick's time
        self.skipped = 0  # ticks not run because the loop woke too late for them
        self.lateness: list[float] = []  # wake - scheduled, per tick run [s]
        self.busy: list[float] = []  # work time per tick [s]
        self._current: Tick | None = None

    @property
    def next_index(self) -> int:
        """Index of the next tick due."""
        return self._next

    def now(self) -> float:
        """Seconds since `start`."""
        return self._clock() - self._t0

    def start(self) -> None:
        self._t0 = self._clock()
        self._next = 0

    def wait(self) -> Tick:
        """Block until the next tick due; returns it."""
        if self._current is not None:
            self.done()
        target = self._next * self.period
        now = self.now()
        if now > target + self.period:  # woke too late for whole ticks: skip them
            k = int(now / self.period)
            self.skipped += k - self._next
            self._next = k
            target = k * self.period
        ahead = target - now - self.spin
        if ahead > 0:
            self._sleep(ahead)
        while (now := self.now()) < target:
            pass
        tick = Tick(self._next, target, now)
        self.lateness.append(now - target)
        self._next += 1
        self._current = tick
        return tick

    def done(self) -> None:
        """Mark the current tick's work finished (called by `wait` otherwise)."""
        tick = self._current
        if tick is None:
            return
        end = self.now()
        self.busy.append(end - tick.t_wake)
        if end > tick.t_sched + self.period:
            self.overruns += 1
        self._current = None

    def deadline(self) -> float:
        """Time [s since start] by which the current tick's work must end."""
        return self._current.t_sched + self.period if self._current else self.now()

    def stats(self) -> dict:
        """Jitter (|wake - scheduled|) and period error percentiles [us], busy time,
        overruns and skipped ticks."""
        late = np.abs(np.asarray(self.lateness)) * 1e6
        out = {"ticks": len(late), "overruns": self.overruns, "skipped": self.skipped}
        if late.size:
            out.update(
                jitter_p50_us=float(np.percentile(late, 50)),
                jitter_p99_us=float(np.percentile(late, 99)),
                jitter_max_us=float(late.max()),
            )
        if len(self.lateness) > 1:
            wake = np.asarray(self.lateness)
            err = np.abs(np.diff(wake)) * 1e6  # period error, on the absolute grid
            out.update(
                period_err_p50_us=float(np.percentile(err, 50)),
                period_err_p99_us=float(np.percentile(err, 99)),
                period_err_max_us=float(err.max()),
            )
        if self.busy:
            b = np.asarray(self.busy) * 1e6
            out.update(busy_p50_us=float(np.percentile(b, 50)), busy_max_us=float(b.max()))
        return out
