"""The real `graspctl` binary against a stand-in daemon: a zenoh peer on a free loopback port
that answers `graspd/left/cmd/*`, records what it got, and publishes events and state."""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from config import load_settings
from service.zenoh_io import session

ENV = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}
BASE = "graspd/left"

# What the stand-in does after replying to a command: (verb, body) -> events to publish.
Script = Callable[[str, dict[str, Any]], list[dict[str, Any]]]


def event(kind: str, cid: str | None, mode: str = "planning", **fields: Any) -> dict[str, Any]:
    return {"v": 1, "event": kind, "mode": mode, "id": cid, "stamp_ns": time.time_ns(), **fields}


def state(mode: str = "idle") -> dict[str, Any]:
    return {
        "v": 1,
        "mode": mode,
        "positions_rad": {"index_mcp_pitch": 0.8, "thumb_cmc_pitch": 0.1},
        "targets_rad": {"index_mcp_pitch": 0.8, "thumb_cmc_pitch": 0.1},
        "contacts": {"index": 1.5, "thumb": 1.2},
        "stamp_ns": time.time_ns(),
        "fault": None,
    }


class StandIn:
    """A stand-in daemon. `reply(verb, body)` shapes each reply (default: accepted with the
    body's id); `script(verb, body)` lists the events published after the reply, from a
    background thread; `stream()` publishes state at 100 Hz until closed."""

    def __init__(self, s: zenoh.Session) -> None:
        self.session = s
        self.received: list[tuple[str, dict[str, Any]]] = []
        self.reply: Callable[[str, dict[str, Any]], dict[str, Any]] = lambda verb, body: {
            "v": 1,
            "id": body.get("id"),
            "ok": True,
            "mode": "idle",
        }
        self.script: Script = lambda verb, body: []
        self._threads: list[threading.Thread] = []
        self._done = threading.Event()

    def answer(self, query: zenoh.Query) -> None:
        verb = str(query.key_expr).rsplit("/", 1)[-1]
        body = json.loads(query.payload.to_string()) if query.payload is not None else {}
        self.received.append((verb, body))
        query.reply(query.key_expr, json.dumps(self.reply(verb, body)))
        self._start(self._publish_events, self.script(verb, body))

    def _start(self, target: Callable[..., None], *args: Any) -> None:
        thread = threading.Thread(target=target, args=args, daemon=True)
        self._threads.append(thread)
        thread.start()

    def _publish_events(self, events: list[dict[str, Any]]) -> None:
        for e in events:
            if self._done.wait(0.02):
                return
            self.session.put(f"{BASE}/events", json.dumps(e))

    def stream(self, every_s: float = 0.01) -> None:
        def run() -> None:
            while not self._done.wait(every_s):
                self.session.put(f"{BASE}/state", json.dumps(state()))

        self._start(run)

    def close(self) -> None:
        self._done.set()
        for thread in self._threads:
            thread.join(timeout=10)


def peer_config(endpoint: str) -> dict[str, Any]:
    overrides = [f"zenoh.listen={json.dumps(endpoint)}"]
    return load_settings(env={}, overrides=overrides).zenoh.session_config()


@pytest.fixture
def daemon(loopback_endpoint: str) -> Iterator[StandIn]:
    """The stand-in, answering and alive (liveliness token) on the loopback endpoint."""
    with session(peer_config(loopback_endpoint)) as s:
        stand_in = StandIn(s)
        queryable = s.declare_queryable(f"{BASE}/cmd/*", stand_in.answer)
        token = s.liveliness().declare_token(f"{BASE}/alive")
        try:
            yield stand_in
        finally:
            stand_in.close()
            token.undeclare()
            queryable.undeclare()


def graspctl(
    graspctl_bin: Path, endpoint: str, *args: str, timeout: str = "10"
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(graspctl_bin), "--endpoint", endpoint, "--timeout", timeout, *args],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=60,
        check=False,
    )


def is_hex_id(cid: Any) -> bool:
    return isinstance(cid, str) and len(cid) == 32 and all(c in "0123456789abcdef" for c in cid)


# --- status -----------------------------------------------------------------------------------


def test_status_prints_what_the_daemon_answers(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    status = {"v": 1, "ok": True, "mode": "idle", "hand": "left"}
    daemon.reply = lambda verb, body: {**status, "id": body["id"]}
    out = graspctl(graspctl_bin, loopback_endpoint, "status", "--json")
    assert out.returncode == 0, out.stderr
    [(verb, body)] = daemon.received
    assert verb == "status" and body["v"] == 1 and is_hex_id(body["id"])
    assert set(body) == {"v", "id"}
    assert json.loads(out.stdout) == {**status, "id": body["id"]}


def test_status_without_a_daemon_says_so(graspctl_bin: Path, loopback_endpoint: str) -> None:
    out = graspctl(graspctl_bin, loopback_endpoint, "status", timeout="0.5")
    assert out.returncode == 3
    assert "no graspd daemon reachable" in out.stderr and loopback_endpoint in out.stderr
    assert f"{BASE}/cmd/status" in out.stderr
    assert "Traceback" not in out.stderr


def test_help(graspctl_bin: Path) -> None:
    out = subprocess.run(
        [str(graspctl_bin), "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0
    for verb in ("grasp", "release", "stop", "preshape", "status", "watch"):
        assert verb in out.stdout


# --- what each verb sends ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "fields"),
    [
        ([], {}),
        (["--force", "12.5"], {"force": 12.5}),
        (["--force", "3"], {"force": 3.0}),
        (["--force", "firm"], {"force": "firm"}),
        (
            ["--force", "light", "--wrist", "planned", "--seed-pixel", "320", "240"],
            {"force": "light", "wrist": "planned", "seed_pixel": [320, 240]},
        ),
    ],
)
def test_grasp_sends_its_fields(
    graspctl_bin: Path,
    loopback_endpoint: str,
    daemon: StandIn,
    args: list[str],
    fields: dict[str, Any],
) -> None:
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", *args, "--json")
    assert out.returncode == 0, out.stderr
    [(verb, body)] = daemon.received
    assert verb == "grasp"
    assert body == {"v": 1, "id": body["id"], **fields} and is_hex_id(body["id"])
    assert isinstance(body.get("force", 1.0), type(fields.get("force", 1.0)))
    assert json.loads(out.stdout)["id"] == body["id"]


def test_grasp_sends_the_given_id(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--id", "cup-1")
    assert out.returncode == 0, out.stderr
    assert daemon.received == [("grasp", {"v": 1, "id": "cup-1"})]


@pytest.mark.parametrize("verb", ["release", "stop"])
def test_release_and_stop_send_no_fields(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn, verb: str
) -> None:
    out = graspctl(graspctl_bin, loopback_endpoint, verb)
    assert out.returncode == 0, out.stderr
    [(got, body)] = daemon.received
    assert got == verb and set(body) == {"v", "id"} and body["v"] == 1 and is_hex_id(body["id"])


def test_preshape_sends_the_joint_map(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    out = graspctl(
        graspctl_bin, loopback_endpoint, "preshape", "index_mcp_pitch=0.8", "thumb_cmc_yaw=-0.1"
    )
    assert out.returncode == 0, out.stderr
    [(verb, body)] = daemon.received
    assert verb == "preshape"
    assert body["actuated_rad"] == {"index_mcp_pitch": 0.8, "thumb_cmc_yaw": -0.1}
    assert set(body) == {"v", "id", "actuated_rad"}


@pytest.mark.parametrize(
    "pairs",
    [
        ["index_mcp_pitch=0.8", "thumb_cmc_yaw"],
        ["index_mcp_pitch=abc"],
        ["=0.3"],
        ["index_mcp_pitch=nan"],
        ["index_mcp_pitch=0.1", "index_mcp_pitch=0.2"],
    ],
)
def test_preshape_with_a_malformed_pair_sends_nothing(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn, pairs: list[str]
) -> None:
    out = graspctl(graspctl_bin, loopback_endpoint, "preshape", *pairs)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert daemon.received == []


def test_a_malformed_endpoint_is_a_usage_error(graspctl_bin: Path) -> None:
    out = graspctl(graspctl_bin, "127.0.0.1:7447", "status")
    assert out.returncode == 2 and "--endpoint" in out.stderr
    assert "Traceback" not in out.stderr


# --- replies: refused, nobody there -----------------------------------------------------------


def test_a_refused_command_exits_1_with_the_code(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.reply = lambda verb, body: {
        "v": 1,
        "id": body["id"],
        "ok": False,
        "error": {"code": "out_of_range", "message": '"force" must be > 0 and <= 20.0 N'},
    }
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--force", "99", "--wait")
    assert out.returncode == 1
    assert 'graspctl: refused (out_of_range): "force" must be > 0' in out.stderr
    assert daemon.received[0][1]["force"] == 99.0


@pytest.mark.parametrize("args", [["grasp", "--wait"], ["release"], ["watch"]])
def test_no_daemon_exits_3_without_a_traceback(
    graspctl_bin: Path, loopback_endpoint: str, args: list[str]
) -> None:
    out = graspctl(graspctl_bin, loopback_endpoint, *args, timeout="0.5")
    assert out.returncode == 3, out.stderr
    assert loopback_endpoint in out.stderr and "Traceback" not in out.stderr


def test_an_endpoint_without_a_graspd_exits_3(graspctl_bin: Path, loopback_endpoint: str) -> None:
    # A zenoh peer listens there, but nothing answers the command keys or publishes.
    with session(peer_config(loopback_endpoint)):
        status = graspctl(graspctl_bin, loopback_endpoint, "status", timeout="0.5")
        watch = graspctl(graspctl_bin, loopback_endpoint, "watch", timeout="0.5")
    assert status.returncode == 3 and f"no graspd answered on {BASE}/cmd/status" in status.stderr
    assert watch.returncode == 3 and "no graspd daemon at" in watch.stderr
    assert f"{BASE}/alive" in watch.stderr
    assert "Traceback" not in status.stderr + watch.stderr


# --- grasp --wait, release --wait -------------------------------------------------------------


def test_grasp_wait_exits_0_on_holding_and_ignores_other_ids(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    def script(verb: str, body: dict[str, Any]) -> list[dict[str, Any]]:
        cid = body["id"]
        return [
            event("out_of_reach", "other", offset_m=[0.1, 0, 0], reason="not ours"),
            event("planning", cid, why="new grasp", relaxation=0),
            event("gave_up", None, reason="not ours either"),
            event("closing", cid, mode="closing"),
            event("holding", cid, mode="holding"),
            event("fault", cid, mode="fault", detail="after the outcome: never read"),
        ]

    daemon.script = script
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--wait", "--json")
    assert out.returncode == 0, out.stderr
    cid = daemon.received[0][1]["id"]
    reply, *events = [json.loads(line) for line in out.stdout.splitlines()]
    assert reply["ok"] is True and reply["id"] == cid
    assert [e["event"] for e in events] == ["planning", "closing", "holding"]
    assert all(e["id"] == cid for e in events)


def test_grasp_wait_prints_progress_lines(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.script = lambda verb, body: [
        event("planning", body["id"], why="new grasp", relaxation=0),
        event("holding", body["id"], mode="holding"),
    ]
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--wait", "--id", "g1")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("{") and json.loads(lines[0])["id"] == "g1"
    assert lines[1].split() == ["planning", "mode=planning", "why=new", "grasp", "relaxation=0"]
    assert lines[2].split() == ["holding", "mode=holding"]


def test_grasp_wait_out_of_reach_exits_1_with_guidance(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.script = lambda verb, body: [
        event("planning", body["id"]),
        event(
            "out_of_reach",
            body["id"],
            mode="idle",
            offset_m=[0.04, -0.012, -0.0003],
            reason="the object is 42 mm from the grasp pose",
        ),
    ]
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--wait")
    assert out.returncode == 1, out.stderr
    assert "grasp failed: out_of_reach" in out.stderr
    assert "the object is 42 mm from the grasp pose" in out.stderr
    # Left hand: +x is where the palm faces, -y toward the thumb; under 1 mm (z) is left out.
    assert (
        "move the hand 40 mm in the direction the palm faces and 12 mm toward the thumb "
        "(42 mm in all), then grasp again" in out.stderr
    )
    assert "out_of_reach" in out.stdout  # the event's own line


def test_out_of_reach_after_the_fingers_moved_says_to_release_first(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.script = lambda verb, body: [
        event(
            "out_of_reach",
            body["id"],
            mode="idle",
            offset_m=[0.0, 0.0, -0.03],
            reason="no grasp from here",
            release_first=True,
        ),
    ]
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--wait")
    assert out.returncode == 1, out.stderr
    assert (
        "release the grip first (graspctl release) and grasp again: the fingers hid the object; "
        "if it is still out of reach, move the hand 30 mm toward the wrist (30 mm in all), "
        "then grasp again" in out.stderr
    )
    assert (
        "-> release first and ask again; if still out of reach, move the hand 30 mm toward "
        "the wrist" in out.stdout
    )


def test_a_grasp_given_up_after_the_fingers_moved_says_to_release_before_moving(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.script = lambda verb, body: [
        event("gave_up", body["id"], mode="idle", reason="no grasp", release_first=True),
    ]
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--wait")
    assert out.returncode == 1, out.stderr
    assert "release the grip first (graspctl release) before moving the hand" in out.stderr
    assert "-> release first before moving the hand" in out.stdout
    daemon.script = lambda verb, body: [
        event("gave_up", body["id"], mode="idle", reason="no grasp", release_first=False),
    ]
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--wait")
    assert out.returncode == 1, out.stderr
    assert "release the grip" not in out.stderr and "-> release" not in out.stdout, out


def test_grasp_wait_times_out_with_exit_4(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.script = lambda verb, body: [event("planning", body["id"])]
    out = graspctl(graspctl_bin, loopback_endpoint, "grasp", "--wait", "--wait-timeout", "0.5")
    assert out.returncode == 4, out.stderr
    assert "no outcome within 0.5 s" in out.stderr and "last event: planning" in out.stderr


def test_release_wait_exits_0_on_released(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.script = lambda verb, body: [
        event("released", "someone else", mode="idle"),
        event("release", body["id"], mode="releasing"),
        event("released", body["id"], mode="idle"),
    ]
    out = graspctl(graspctl_bin, loopback_endpoint, "release", "--wait", "--json")
    assert out.returncode == 0, out.stderr
    events = [json.loads(line) for line in out.stdout.splitlines()[1:]]
    assert [e["event"] for e in events] == ["release", "released"]


# --- watch ------------------------------------------------------------------------------------


def test_watch_count_json_prints_n_samples(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.stream()
    out = graspctl(
        graspctl_bin, loopback_endpoint, "watch", "--json", "--count", "5", "--rate", "50"
    )
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(lines) == 5
    assert all(line["key"] == f"{BASE}/state" for line in lines)
    assert all(line["payload"]["mode"] == "idle" for line in lines)


def test_watch_prints_events_and_rate_limited_state(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    daemon.stream()  # 100 Hz
    daemon.script = lambda verb, body: [event("planning", body["id"])]
    watcher = subprocess.Popen(
        [
            str(graspctl_bin),
            "--endpoint",
            loopback_endpoint,
            "watch",
            "--duration",
            "4",
            "--rate",
            "2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        assert watcher.stderr is not None
        # The liveliness subscriber is declared after the others: once the token is reported,
        # the watcher hears the events too.
        while "daemon alive" not in (line := watcher.stderr.readline()):
            assert line, "the watcher ended before hearing the daemon"
        assert graspctl(graspctl_bin, loopback_endpoint, "grasp", "--id", "w1").returncode == 0
        stdout, stderr = watcher.communicate(timeout=60)
    finally:
        watcher.kill()
        watcher.wait(timeout=60)
    assert watcher.returncode == 0, stderr
    lines = stdout.splitlines()
    states = [line for line in lines if line.startswith("state ")]
    # 4 s at 2 Hz, of a 100 Hz stream (4 s: the grasp's graspctl must start up within it).
    assert 2 <= len(states) <= 9, lines
    assert "mode=idle" in states[0] and "index=0.80" in states[0] and "index=1.5" in states[0]
    assert any(line.startswith("planning") and "id=w1" in line for line in lines), lines


def test_watch_counts_the_liveliness_token_as_a_daemon(
    graspctl_bin: Path, loopback_endpoint: str, daemon: StandIn
) -> None:
    out = graspctl(graspctl_bin, loopback_endpoint, "watch", "--duration", "0.5", timeout="0.3")
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and f"daemon alive ({BASE}/alive)" in out.stderr


@pytest.mark.parametrize(
    ("side", "offset", "words"),
    [
        ("left", [0.0, -0.02, 0.0], "move the hand 20 mm toward the thumb (20 mm in all)"),
        ("right", [0.0, -0.02, 0.0], "move the hand 20 mm toward the little finger (20 mm in all)"),
        (
            "right",
            [-0.01, 0.0, 0.03],
            "move the hand 10 mm toward the back of the hand and 30 mm toward the fingertips",
        ),
        ("left", [0.0002, 0.0, 0.0], "within 1 mm"),
    ],
)
def test_move_guidance_names_directions_a_person_can_follow(
    side: str, offset: list[float], words: str
) -> None:
    from service.ctl import move_guidance

    guidance = move_guidance(offset, side)
    assert guidance is not None and words in guidance
