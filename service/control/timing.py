"""Keeping a period in Python: sleep until shortly before the deadline, then spin on the clock.

`PeriodicTimer.wait()` returns at (or just after) each deadline t0 + k * period. The sleep covers
all but `spin_s` of the wait (the OS wakes a sleeper late by up to a few hundred microseconds),
and the spin the rest. A tick that starts more than a whole period late is an overrun: the timer
then skips the missed deadlines instead of firing a burst to catch up (the hand wants a steady
stream, not a burst). Every wait records how late it returned (`TimingStats`).

Clock and sleep are injectable so that tests can drive the timer without waiting.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TimingSummary:
    """Lateness of the ticks after their deadlines (us), and the overruns, over a window."""

    ticks: int
    p50_us: float
    p99_us: float
    max_us: float
    overruns: int

    def as_dict(self) -> dict[str, float | int]:
        return {
            "ticks": self.ticks,
            "p50_us": round(self.p50_us, 1),
            "p99_us": round(self.p99_us, 1),
            "max_us": round(self.max_us, 1),
            "overruns": self.overruns,
        }


class TimingStats:
    """A ring of the last `window` ticks' lateness (seconds) and a count of overruns."""

    def __init__(self, window: int = 10000) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self._late = np.zeros(window)
        self._n = 0
        self.overruns = 0
        self.ticks = 0

    def record(self, late_s: float, overrun: bool) -> None:
        self._late[self._n % len(self._late)] = late_s
        self._n += 1
        self.ticks += 1
        self.overruns += int(overrun)

    def summary(self) -> TimingSummary:
        k = min(self._n, len(self._late))
        if k == 0:
            return TimingSummary(0, math.nan, math.nan, math.nan, self.overruns)
        late = self._late[:k] * 1e6
        p50, p99 = np.percentile(late, [50, 99])
        return TimingSummary(self.ticks, float(p50), float(p99), float(late.max()), self.overruns)


class PeriodicTimer:
    """Deadlines every `period_s` from the first `wait()`; see the module docstring."""

    def __init__(
        self,
        period_s: float,
        spin_s: float,
        *,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        stats: TimingStats | None = None,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be finite and > 0, got {period_s}")
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise ValueError(f"spin_s must be finite and >= 0, got {spin_s}")
        self.period_s = float(period_s)
        self.spin_s = float(spin_s)
        self._clock = clock
        self._sleep = sleep
        self.stats = stats if stats is not None else TimingStats()
        self._next: float | None = None

    def wait(self) -> float:
        """Block until the next deadline; returns the deadline (on the timer's clock)."""
        now = self._clock()
        if self._next is None:
            self._next = now  # the first tick is now
        deadline = self._next
        overrun = now - deadline > self.period_s
        if overrun:
            # Late by more than a period: skip the missed deadlines, keep the phase.
            missed = math.floor((now - deadline) / self.period_s)
            deadline += missed * self.period_s
        lead = deadline - now - self.spin_s
        if lead > 0.0:
            self._sleep(lead)
        while (now := self._clock()) < deadline:
            pass
        self.stats.record(now - deadline, overrun)
        self._next = deadline + self.period_s
        return deadline
