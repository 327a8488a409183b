"""What `graspd` and `graspctl` share: the settings arguments and the dispatch with exit codes."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from config import ConfigError, GraspdSettings, load_settings

EXIT_CONFIG = 2  # a bad setting or argument: nothing was done
EXIT_UNREACHABLE = 3  # no daemon answered


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="FILE",
        type=Path,
        help="site config merged over the shipped graspd.toml",
    )
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="overrides",
        help="override one setting, e.g. --set hand.side=right (TOML value); repeatable",
    )


def settings_of(args: argparse.Namespace) -> GraspdSettings:
    return load_settings(args.config, args.overrides)


def dispatch(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse, run the chosen subcommand, and turn a config error into a message and exit 2."""
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"{parser.prog}: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
