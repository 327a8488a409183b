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
