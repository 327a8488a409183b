"""pybullet and its EGL plugin print to the C-level stdout; graspd's commands print JSON there.
Route those writes to stderr while a pybullet call runs."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def stdout_to_stderr() -> Iterator[None]:
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


with stdout_to_stderr():
    import pybullet  # noqa: F401  (its import prints the build time)
