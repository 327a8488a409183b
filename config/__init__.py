"""graspd's configuration: the shipped `graspd.toml`, its typed loader, and the O7 URDFs.

from config import load_settings
settings = load_settings()              # shipped defaults (+ GRASPD_* environment)
settings = load_settings("site.toml", overrides=["hand.side=right"])
"""

from config.loader import ConfigError
from config.paths import DEFAULT_CONFIG, URDF_DIR, urdf_path
from config.schema import GraspdSettings, load_settings

__all__ = [
    "DEFAULT_CONFIG",
    "URDF_DIR",
    "ConfigError",
    "GraspdSettings",
    "load_settings",
    "urdf_path",
]
