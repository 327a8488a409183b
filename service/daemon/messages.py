"""What the daemon publishes, shaped from its parts: pure functions to JSON-ready dicts.

Joint vectors leave the process keyed by joint name, per-finger values by finger name (the
house rule). Every message carries `"v": 1` (docs/api.md).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers.types import HandState
from service.api import API_VERSION


@dataclass(frozen=True)
class TargetRef:
    centre_hand: np.ndarray
    centre_world: np.ndarray | None


@dataclass(frozen=True, eq=False)
class SceneRef:
    """A scene the perception worker made, as the daemon holds it: the supervisor's summary
    (`target.centre_hand`, `stamp_ns`, `seed_pixel`) and the pickled `SceneModel` for the
    planner, which the daemon never unpickles."""

    stamp_ns: int
    done_ns: int
    target: TargetRef | None
    seed_pixel: tuple[int, int] | None
    failure: str | None
    reason: str
    perceive_ms: float
    payload: bytes

    @classmethod
    def from_worker(cls, meta: dict[str, Any], payload: bytes) -> SceneRef:
        target = None
        if meta.get("found") and meta.get("centre_hand") is not None:
            world = meta.get("centre_world")
            target = TargetRef(
                np.asarray(meta["centre_hand"], dtype=float),
                None if world is None else np.asarray(world, dtype=float),
            )
        seed = meta.get("seed_pixel")
        return cls(
            stamp_ns=int(meta["stamp_ns"]),
            done_ns=int(meta.get("done_ns", meta["stamp_ns"])),
            target=target,
            seed_pixel=None if seed is None else (int(seed[0]), int(seed[1])),
            failure=meta.get("failure"),
            reason=str(meta.get("reason", "")),
            perceive_ms=float(meta.get("perceive_ms", math.nan)),
            payload=payload,
        )


def _finite(x: float) -> float | None:
    return round(float(x), 5) if math.isfinite(float(x)) else None


def joints(values: np.ndarray | None) -> dict[str, float | None] | None:
    if values is None:
        return None
    return {n: _finite(v) for n, v in zip(ACTUATED_JOINTS, np.asarray(values), strict=True)}


def state_message(
    mode: str,
    state: HandState | None,
    targets: np.ndarray | None,
    fault: str | None,
    stamp_ns: int,
) -> dict[str, Any]:
    return {
        "v": API_VERSION,
        "mode": mode,
        "positions_rad": None if state is None else joints(state.positions_rad),
        "targets_rad": joints(targets),
        "contacts": None
        if state is None
        else {f: _finite(c) for f, c in zip(FINGERS, state.contact_n, strict=True)},
        "stamp_ns": stamp_ns,
        "hand_stamp_ns": None if state is None else int(state.stamp_ns),
        "fault": fault or None,
    }


def event_message(fields: dict[str, Any], stamp_ns: int) -> dict[str, Any]:
    return {"v": API_VERSION, "stamp_ns": stamp_ns, **fields}


def clean(value: Any) -> Any:
    """A JSON-ready copy: numpy arrays become lists, numpy scalars numbers, NaN and infinite
    numbers null, tuples lists."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return clean(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(message: dict[str, Any]) -> bytes:
    """JSON bytes; numpy values become lists and numbers, NaN becomes null."""
    return json.dumps(clean(message), allow_nan=False).encode()


def percentiles(values: list[float]) -> dict[str, float | int | None]:
    """Median, p95, p99 and max of a recent window (None when empty)."""
    if not values:
        return {"n": 0, "median": None, "p95": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {
        "n": len(values),
        "median": round(float(p50), 2),
        "p95": round(float(p95), 2),
        "p99": round(float(p99), 2),
        "max": round(float(a.max()), 2),
    }
