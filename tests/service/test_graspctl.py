"""`graspctl` against a zenoh peer on a free loopback port (a stand-in daemon's status)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import zenoh

from config import load_settings
from service.zenoh_io import session

ENV = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}


def test_status_prints_what_the_daemon_answers(graspctl_bin: Path, loopback_endpoint: str) -> None:
    zs = load_settings(env={}, overrides=[f"zenoh.listen={json.dumps(loopback_endpoint)}"]).zenoh
    status = {"state": "idle", "hand": "left"}

    def answer(query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(status))

    with session(zs.session_config()) as s:
        queryable = s.declare_queryable(f"{zs.key_prefix}/status", answer)
        try:
            out = subprocess.run(
                [
                    str(graspctl_bin),
                    "--endpoint",
                    loopback_endpoint,
                    "--timeout",
                    "10",
                    "status",
                    "--json",
                ],
                capture_output=True,
                text=True,
                env=ENV,
                timeout=60,
                check=False,
            )
        finally:
            queryable.undeclare()
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == status


def test_status_without_a_daemon_says_so(graspctl_bin: Path, loopback_endpoint: str) -> None:
    out = subprocess.run(
        [str(graspctl_bin), "--endpoint", loopback_endpoint, "--timeout", "0.5", "status"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=60,
        check=False,
    )
    assert out.returncode == 3
    assert "no graspd daemon reachable" in out.stderr and loopback_endpoint in out.stderr
    assert "Traceback" not in out.stderr


def test_help(graspctl_bin: Path) -> None:
    out = subprocess.run(
        [str(graspctl_bin), "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0 and "status" in out.stdout
