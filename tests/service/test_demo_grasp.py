"""The demo's zenoh client side of a grasp (`service.demo._grasp`): when it stops waiting.

Truth: the supervisor's contract (service/supervisor.py): a stale spell of the hand's state
is a fault the daemon recovers from by itself when the state comes back in place (event
`recovered`, then the grasp goes on); any other fault, or a device back elsewhere
(`device_back`), ends the grasp. The demo once took every fault for the end: a 201 ms
machine stall in CI printed NOT HELD although the daemon went on to hold."""

from __future__ import annotations

import pytest

from service.demo import _grasp


class FakeClient:
    """Events as the daemon publishes them, one per wait."""

    def __init__(self, events: list[dict]) -> None:
        self._script = list(events)
        self.events: list[dict] = []
        self.base = "graspd/left"

    def grasp(self, **kw) -> dict:
        return {"ok": True, **kw}

    def wait_event(self, predicate, timeout_s: float, since: int = 0) -> dict:
        while self._script:
            self.events.append(self._script.pop(0))
            for e in self.events[since:]:
                if predicate(e):
                    return e
        raise TimeoutError("no more events")


def stale(ms: int) -> dict:
    return {"event": "fault", "detail": f"stale_state: no new hand state for {ms} ms"}


def test_a_stale_spell_the_daemon_recovers_from_does_not_end_the_grasp(capsys) -> None:
    client = FakeClient(
        [
            {"event": "plan", "id": "g", "fingers": ["thumb"], "timings_ms": {"total": 40.0}},
            stale(201),
            {"event": "recovered", "detail": "the hand's state is back in place"},
            {"event": "holding", "id": "g"},
        ]
    )
    assert _grasp(client, "g", "medium")["event"] == "holding"
    printed = capsys.readouterr().out
    assert "stale_state" in printed and "recovered" in printed


@pytest.mark.parametrize(
    "end",
    [
        {"event": "fault", "detail": "tracking_error: joints [6] off their command"},
        {"event": "device_back", "detail": "elsewhere: a new device"},
    ],
)
def test_another_fault_or_a_device_back_elsewhere_ends_it(end: dict) -> None:
    client = FakeClient([stale(250), end, {"event": "holding", "id": "g"}])
    assert _grasp(client, "g", "medium") == end
