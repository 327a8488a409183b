"""Opening zenoh sessions from settings: loopback endpoints, no scouting, always closed."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import zenoh


class UnreachableError(ConnectionError):
    """No zenoh peer answered at the endpoint."""


@contextmanager
def session(conf: dict[str, Any]) -> Iterator[zenoh.Session]:
    """A zenoh session for `conf` (a dict from ZenohSettings), closed on every exit path."""
    endpoints = conf.get("connect", {}).get("endpoints", [])
    try:
        s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError as exc:
        where = ", ".join(endpoints) or "(no endpoint)"
        # zenoh appends the Rust source location (" at path:line"); a person needs the reason.
        reason = str(exc).split(" at ")[0]
        raise UnreachableError(f"nothing answers at {where} ({reason})") from None
    try:
        yield s
    finally:
        s.close()
