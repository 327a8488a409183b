"""Stand-in trials for tests/service/test_eval_matrix.py's watchdog test.

They live in an importable module because spawned workers unpickle functions by module and
name. `MATRIX_ROWS` (an environment variable the workers inherit) names the run's
trials.jsonl.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

HANGS = 0  # this seed never ends
WAITS = 3  # this seed ends once the hung one has been recorded (or after 120 s)


def stand_in_trial(cell: str, table: str, spec: dict[str, Any], frames: str | None) -> dict:
    seed = int(spec["seed"])
    row: dict[str, Any] = {"key": f"{cell}#{seed}", "cell": cell, "table": table, "spec": spec}
    if seed == HANGS:
        while True:
            time.sleep(1.0)
    saw = False
    if seed == WAITS:
        rows = Path(os.environ["MATRIX_ROWS"])
        end = time.monotonic() + 120.0
        while not saw and time.monotonic() < end:
            saw = rows.is_file() and "worker_died" in rows.read_text()
            time.sleep(0.05)
    return {**row, "success": True, "failure": None, "saw_hung_recorded": saw}
