"""`graspctl`: the command-line client of a running graspd daemon, over zenoh."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from service.cli_common import EXIT_UNREACHABLE, add_config_args, dispatch, settings_of


def cmd_status(args: argparse.Namespace) -> int:
    from service.zenoh_io import UnreachableError, session

    settings = settings_of(args).zenoh
    endpoint = args.endpoint or settings.listen
    key = f"{settings.key_prefix}/status"
    try:
        with session(settings.client_config(endpoint, int(args.timeout * 1000))) as s:
            replies = list(s.get(key, timeout=args.timeout))
    except UnreachableError as exc:
        print(f"graspctl: no graspd daemon reachable: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    answers = []
    for reply in replies:
        if reply.ok is None:
            continue
        text = reply.ok.payload.to_string()
        try:
            answers.append(json.loads(text))
        except json.JSONDecodeError:
            answers.append({"unparsed": text})
    if not answers:
        print(
            f"graspctl: {endpoint} is up but no graspd answered on {key} within {args.timeout} s",
            file=sys.stderr,
        )
        return EXIT_UNREACHABLE
    for a in answers:
        print(json.dumps(a) if args.json else json.dumps(a, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspctl",
        description="Command and watch a running graspd daemon over zenoh. The daemon's "
        "endpoint comes from its config (zenoh.listen, loopback by default) or --endpoint.",
    )
    add_config_args(parser)
    parser.add_argument(
        "--endpoint", metavar="LOCATOR", help="the daemon's zenoh endpoint, e.g. tcp/127.0.0.1:7447"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="seconds to wait for the daemon (default 2)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser(
        "status",
        help="the daemon's state, as JSON",
        description="Ask the daemon for its status. Exit 3 when none answers.",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.set_defaults(func=cmd_status)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
