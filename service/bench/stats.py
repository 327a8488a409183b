"""Latency summaries for benchmark tables: the machines pause now and then, so quote medians and
tail percentiles, never a single maximum."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Summary:
    name: str
    n: int
    median_us: float
    p95_us: float
    p99_us: float
    mean_us: float

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def summarize(name: str, samples_s: Sequence[float]) -> Summary:
    a = np.asarray(samples_s, dtype=float) * 1e6
    if a.size == 0:
        raise ValueError(f"{name}: no samples")
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return Summary(name, int(a.size), float(p50), float(p95), float(p99), float(a.mean()))


def time_calls(fn: Callable[[], object], n: int, warmup: int = 50) -> list[float]:
    """Per-call wall times (seconds) of `fn`, after a warm-up."""
    for _ in range(warmup):
        fn()
    out = []
    clock = time.perf_counter
    for _ in range(n):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return out


def table(rows: Sequence[Summary], unit: str = "us") -> str:
    """A plain-text table in microseconds ("us") or milliseconds ("ms")."""
    scale = {"us": 1.0, "ms": 1e-3}[unit]
    head = (
        f"{'case':<40} {'n':>7} {'median ' + unit:>10} {'p95 ' + unit:>9}"
        f" {'p99 ' + unit:>9} {'mean ' + unit:>9}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r.name:<40} {r.n:>7} {r.median_us * scale:>10.2f} {r.p95_us * scale:>9.2f}"
            f" {r.p99_us * scale:>9.2f} {r.mean_us * scale:>9.2f}"
        )
    return "\n".join(lines)
