"""Where the shipped configuration files live (inside the installed `config` package)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

PACKAGE_DIR = Path(__file__).resolve().parent
DEFAULT_CONFIG = PACKAGE_DIR / "graspd.toml"
URDF_DIR = PACKAGE_DIR / "urdf"

Side = Literal["left", "right"]


def urdf_path(side: Side) -> Path:
    """The project's own O7 URDF for one hand side."""
    if side not in ("left", "right"):
        raise ValueError(f"hand side must be 'left' or 'right', got {side!r}")
    return URDF_DIR / f"linkerhand_o7_{side}.urdf"
