"""Running graspd's console scripts as a user would, without the caller's GRASPD_* settings."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

ENV = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}


def run(bin_: Path, *args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(bin_), *args], capture_output=True, text=True, env=ENV, timeout=timeout, check=False
    )
