"""The daemon's own events from the control loop, on a `Daemon` that is built but not started
(no zenoh, no children): what it publishes for the loop's reports."""

from __future__ import annotations

from typing import Any

from config import load_settings
from service.control.loop import ControlEvent, EventKind
from service.daemon.core import Daemon

SETTINGS = load_settings(env={})


def _daemon() -> tuple[Daemon, list[dict[str, Any]]]:
    daemon = Daemon(SETTINGS, sim="spawn")
    published: list[dict[str, Any]] = []
    daemon._event = published.append  # type: ignore[method-assign]
    return daemon, published


def test_a_request_reports_its_first_command_once_though_a_replan_moves_again() -> None:
    daemon, published = _daemon()
    arrived = 1_000_000_000
    daemon._requests["g1"] = arrived
    # The plan's motion starts 40 ms after the request; a replan's motion under the same id
    # starts 2 s later. Only the first is the request's latency to the hand.
    daemon._on_control(ControlEvent(EventKind.MOTION_STARTED, arrived + 40_000_000, "g1"))
    daemon._on_control(ControlEvent(EventKind.MOTION_STARTED, arrived + 2_000_000_000, "g1"))
    firsts = [e for e in published if e["event"] == "first_command"]
    assert [(e["id"], e["latency_ms"]) for e in firsts] == [("g1", 40.0)]
    assert list(daemon._stages["request_to_command_ms"]) == [40.0]


def test_a_motion_of_no_request_reports_nothing() -> None:
    daemon, published = _daemon()
    daemon._requests["g1"] = 0
    daemon._on_control(ControlEvent(EventKind.MOTION_STARTED, 5_000_000, "other"))
    assert published == [] and "g1" in daemon._requests
