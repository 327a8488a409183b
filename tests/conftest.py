"""Shared fixtures: free loopback ports and the project's console scripts."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def loopback_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture(scope="session")
def graspd_bin() -> Path:
    path = BIN / "graspd"
    assert path.exists(), f"console script missing: {path} (is graspd installed in the venv?)"
    return path


@pytest.fixture(scope="session")
def graspctl_bin() -> Path:
    path = BIN / "graspctl"
    assert path.exists(), f"console script missing: {path}"
    return path


# Tests that start daemons or the real-time simulator (several processes each, on the wall
# clock). `make test` runs them on their own, one after another, after the lock-step tests
# have run on two pytest-xdist workers: beside a busy worker on a 2-core machine a daemon's
# hand state went stale for 251 ms (its fault bound is 250 ms) in one run of three.
LIVE_MODULES = frozenset(
    {
        "tests.service.test_cli",
        "tests.service.test_daemon",
        "tests.service.test_daemon_events",
        "tests.service.test_daemon_faults",
        "tests.service.test_daemon_restart",
        "tests.service.test_daemon_systemd",
        "tests.service.test_graspctl",
        "tests.service.test_sim_server",
    }
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = getattr(item, "module", None)
        if module is not None and module.__name__ in LIVE_MODULES:
            item.add_marker(pytest.mark.live)
