"""`graspd run`: the daemon's command line."""

from __future__ import annotations

import argparse
import asyncio
import sys

from config import GraspdSettings
from service.cli_common import EXIT_CONFIG


def add_parser(sub, add_config_args, func) -> None:
    p = sub.add_parser(
        "run",
        help="the daemon: control loop, supervisor, zenoh API",
        description="Run the grasp controller. It listens on zenoh.listen (loopback by "
        "default) and serves commands on <key_prefix>/<hand>/cmd/<verb> (docs/api.md). "
        "SIGTERM stops it with the hand holding its grip; SIGHUP reloads the live settings.",
    )
    p.add_argument(
        "--sim",
        nargs="?",
        const="spawn",
        choices=["spawn", "external"],
        help="simulated hardware: start the simulator in its own process (default), or "
        "'external': a simulator started separately (`graspd sim run`) connects to the daemon",
    )
    add_config_args(p)
    p.set_defaults(func=func)


def run(args: argparse.Namespace, settings: GraspdSettings) -> int:
    from service.daemon.core import StartError, run_daemon

    try:
        return asyncio.run(run_daemon(settings, args.sim, args.config, args.overrides))
    except StartError as exc:
        print(f"graspd run: {exc}", file=sys.stderr)
        return EXIT_CONFIG
