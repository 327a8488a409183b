"""The daemon end to end over zenoh on loopback, simulated hardware (`graspd run --sim`), one
daemon shared by these tests: the API's refusals (hypothesis payloads) change nothing, the
daemon listens on loopback only, SIGHUP reloads, and a grasp of the cylinder holds it through
a 10 cm lift by the simulator's ground truth, then release opens the hand.

The order matters only at the end: the grasp test lifts and releases the cylinder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from config import load_settings
from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers.o7_units import PositionMap
from service.api import VERBS
from tests.service.conftest import grasp_and_hold, release
from tests.service.test_api import CODES as API_CODES

SETTINGS = load_settings(env={})
CODES = API_CODES | {"wrong_state"}


# --- bad commands ------------------------------------------------------------------------

# Events only a command causes (a stalled machine may add control and recovery events).
COMMAND_EVENTS = {"planning", "waiting for a fresh scene", "release", "stopped", "released"}

_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _bad_grasp() -> st.SearchStrategy[dict]:
    bad_force = st.one_of(
        st.booleans(),
        st.text(max_size=6).filter(lambda t: t not in SETTINGS.grip.levels_n),
        st.floats(max_value=0.0),
        st.floats(min_value=max(SETTINGS.grip.levels_n.values()) + 0.01),
        st.just(float("nan")),
        st.lists(st.integers(), max_size=2),
    )
    bad_seed = st.one_of(
        st.lists(st.integers(), min_size=3, max_size=4),
        st.lists(st.integers(max_value=-1), min_size=2, max_size=2),
        st.lists(st.booleans(), min_size=2, max_size=2),
        st.text(max_size=5),
    )
    bad_wrist = st.text(max_size=8).filter(lambda t: t not in ("fixed", "planned"))
    return st.one_of(
        st.fixed_dictionaries({"v": st.just(1), "force": bad_force}),
        st.fixed_dictionaries({"v": st.just(1), "seed_pixel": bad_seed}),
        st.fixed_dictionaries({"v": st.just(1), "wrist": bad_wrist}),
    )


def _bad_preshape() -> st.SearchStrategy[dict]:
    lo, hi = -10.0, 10.0
    unknown = st.text(min_size=1, max_size=10).filter(lambda t: t not in ACTUATED_JOINTS)
    out_of_range = st.tuples(
        st.sampled_from(ACTUATED_JOINTS),
        st.floats(min_value=3.5, max_value=hi) | st.floats(min_value=lo, max_value=-1.0),
    )
    return st.one_of(
        st.fixed_dictionaries(
            {
                "v": st.just(1),
                "actuated_rad": st.dictionaries(unknown, st.floats(0, 0.1), min_size=1, max_size=2),
            }
        ),
        out_of_range.map(lambda jv: {"v": 1, "actuated_rad": {jv[0]: jv[1]}}),
        st.fixed_dictionaries(
            {
                "v": st.just(1),
                "actuated_rad": _json_values.filter(lambda v: not isinstance(v, dict) or not v),
            }
        ),
    )


def _bad_command() -> st.SearchStrategy[tuple[str, bytes]]:
    any_verb = st.sampled_from(VERBS)
    return st.one_of(
        st.tuples(any_verb, st.binary(max_size=64).filter(lambda b: _not_json_object(b))),
        st.tuples(any_verb, _json_values.filter(lambda v: not isinstance(v, dict)).map(_dump)),
        st.tuples(
            any_verb,
            st.dictionaries(st.text(max_size=6), _json_values, max_size=3)
            .filter(lambda d: d.get("v") != 1)
            .map(_dump),
        ),
        st.tuples(
            any_verb,
            st.text(min_size=1, max_size=8)
            .filter(lambda k: k not in ("v", "id"))
            .map(lambda k: _dump({"v": 1, k + "_x": 0})),
        ),
        st.tuples(
            st.text(alphabet="abcdefghijklmnopqrstuvwxyz", min_size=1, max_size=10).filter(
                lambda v: v not in VERBS
            ),
            st.just(_dump({"v": 1})),
        ),
        st.tuples(st.just("grasp"), _bad_grasp().map(_dump)),
        st.tuples(st.just("preshape"), _bad_preshape().map(_dump)),
        st.tuples(
            any_verb, st.just(b'{"v": 1, "pad": "' + b"x" * SETTINGS.api.max_payload_bytes + b'"}')
        ),
    )


def _dump(value: object) -> bytes:
    return json.dumps(value).encode()


def _not_json_object(data: bytes) -> bool:
    try:
        return not isinstance(json.loads(data), dict)
    except ValueError:
        return True


def _targets(client) -> dict:
    return client.wait_for(lambda: (client.latest_state() or {}).get("targets_rad"), 10.0)


@given(command=_bad_command())
@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
def test_a_bad_command_gets_an_error_reply_and_changes_nothing(sim_daemon, command) -> None:
    client = sim_daemon.client
    verb, payload = command
    before = _targets(client)
    events = len(client.events)
    reply = client.raw(verb, payload)
    assert reply["ok"] is False and reply["error"]["code"] in CODES, reply
    assert reply["error"]["message"]
    time.sleep(0.03)  # a state published after the command was handled
    assert _targets(client) == before
    acted = [e["event"] for e in client.events[events:] if e["event"] in COMMAND_EVENTS]
    assert acted == []
    assert client.command("status")["mode"] in ("idle", "fault")  # a stall may fault, not a command


def test_a_bad_command_names_the_field_and_a_repeated_id_is_answered_once(sim_daemon) -> None:
    client = sim_daemon.client
    reply = client.command("grasp", id="bad-1", force=True)
    assert reply == {
        "v": 1,
        "id": "bad-1",
        "ok": False,
        "error": {"code": "bad_field", "message": reply["error"]["message"]},
    }
    assert '"force"' in reply["error"]["message"]
    first = client.command("status", id="st-1")
    time.sleep(0.2)
    assert client.command("status", id="st-1") == first  # the first reply, not a new one
    reply = client.command("preshape", actuated_rad={"index_mcp_pitch": 9.0})
    assert (
        reply["error"]["code"] == "out_of_range" and "index_mcp_pitch" in reply["error"]["message"]
    )


# --- the network -----------------------------------------------------------------------------


def _sockets(pid: int) -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _inet_sockets(inodes: set[str]) -> list[tuple[str, str, str]]:
    """(table, local address hex, state) of the inet sockets with these inodes."""
    out = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{table}") as f:
            next(f)
            for line in f:
                cols = line.split()
                if cols[9] in inodes:
                    out.append((table, cols[1].split(":")[0], cols[3]))
    return out


_LOOPBACK = {"0100007F", "00000000000000000000000001000000"}


def test_the_daemon_and_its_children_listen_on_loopback_only(sim_daemon) -> None:
    for pid in sim_daemon.pids():
        for table, local, state in _inet_sockets(_sockets(pid)):
            listening = table.startswith("udp") or state == "0A"
            assert not listening or local in _LOOPBACK, (pid, table, local, state)
    # No scouting: no UDP socket at all (zenoh's multicast scouting would open one).
    daemon = sim_daemon.status["processes"]["daemon"]
    assert not [s for s in _inet_sockets(_sockets(daemon)) if s[0].startswith("udp")]


def test_liveliness_and_status(sim_daemon) -> None:
    client = sim_daemon.client
    tokens = [
        str(r.ok.key_expr)
        for r in client.z.liveliness().get("graspd/left/alive", timeout=5)
        if r.ok
    ]
    assert tokens == ["graspd/left/alive"]
    assert _mode_becomes(client, "idle")
    status = client.command("status")
    assert status["ok"] and status["ready"]
    assert status["control"]["running"] and not status["control"]["faults"]
    state = client.latest_state()
    assert set(state["positions_rad"]) == set(ACTUATED_JOINTS) and set(state["contacts"]) == set(
        FINGERS
    )


def test_state_is_published_at_50_hz_or_more(sim_daemon) -> None:
    client = sim_daemon.client
    n = len(client.states)
    time.sleep(2.0)
    stamps = [s["stamp_ns"] for s in client.states[n:]]
    assert len(stamps) >= SETTINGS.daemon.state_rate_hz  # half of what 2 s should bring
    # Its own stamps, not wall-clock timing; the median period, as one stall of the shared
    # machine (10-150 ms) would take the mean rate over 2 s below the bound.
    period_s = float(np.median(np.diff(stamps))) / 1e9
    assert period_s <= 1.0 / (0.9 * SETTINGS.daemon.state_rate_hz), period_s
    telemetry = client.wait_for(lambda: client.telemetry[-1] if client.telemetry else None, 10)
    assert telemetry["loop"]["ticks"] > 0 and "p99_us" in telemetry["loop"]


# --- SIGHUP -----------------------------------------------------------------------------------


def test_sighup_applies_live_settings_and_rejects_a_bad_file(sim_daemon) -> None:
    client, config = sim_daemon.client, sim_daemon.config
    original = config.read_text()
    pid = sim_daemon.proc.pid
    try:
        config.write_text(
            '[grip.levels_n]\nlight = 2.5\n\n[hand]\nside = "right"\n\n'
            "[planning]\npool_hang_s = 2.0\n"
        )
        n = len(client.events)
        os.kill(pid, signal.SIGHUP)
        event = client.wait_event(lambda e: e["event"] in ("reloaded", "reload_rejected"), 30, n)
        assert event["event"] == "reloaded", event
        # The planning section is live, but its pool is built at the planning process's start.
        assert sorted(event["applied"]) == ["grip", "planning"], event
        assert event["needs_restart"] == ["hand", "planning.pool_hang_s"], event
        config.write_text("[grip]\ncontact_threshold_n = -1.0\n")
        n = len(client.events)
        os.kill(pid, signal.SIGHUP)
        event = client.wait_event(lambda e: e["event"] in ("reloaded", "reload_rejected"), 30, n)
        assert event["event"] == "reload_rejected" and "grip.contact_threshold_n" in event["detail"]
        assert client.command("status")["ok"]  # still running, on the old settings
    finally:
        config.write_text(original)
        n = len(client.events)
        os.kill(pid, signal.SIGHUP)
        client.wait_event(lambda e: e["event"] == "reloaded", 30, n)


# --- graspctl --------------------------------------------------------------------------------


def _graspctl(graspctl_bin: Path, endpoint: str, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}
    return subprocess.run(
        [str(graspctl_bin), "--endpoint", endpoint, "--timeout", "10", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )


def test_graspctl_talks_to_the_daemon(sim_daemon, graspctl_bin: Path) -> None:
    out = _graspctl(graspctl_bin, sim_daemon.endpoint, "status", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["mode"] == "idle"
    out = _graspctl(graspctl_bin, sim_daemon.endpoint, "preshape", "wrist_roll=0.1")
    assert out.returncode == 1 and "unknown_joint" in out.stderr
    out = _graspctl(graspctl_bin, sim_daemon.endpoint, "watch", "--json", "--count", "3")
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.splitlines()) == 3


# --- a grasp ------------------------------------------------------------------------------------


def _mode_becomes(client, mode: str, timeout_s: float = 10.0) -> bool:
    """The daemon's status says `mode` within timeout_s: a stall of the simulator's state
    (the machine is shared) faults for a moment and recovers by itself."""
    return client.wait_for(lambda: client.command("status")["mode"] == mode or None, timeout_s)


def _object_world(status: dict, wrist: np.ndarray) -> np.ndarray:
    return wrist @ np.asarray(status["objects"][0]["hand_T_obj"])


def test_grasp_the_cylinder_lift_it_hold_it_then_release_opens(sim_daemon) -> None:
    client = sim_daemon.client
    start = client.wrist_pose()
    events = grasp_and_hold(client, "e2e-grasp")
    kinds = [e["event"] for e in events]
    assert (
        kinds.index("planning")
        < kinds.index("plan")
        < kinds.index("closing")
        < kinds.index("holding")
    )
    contacts = [
        e["detail"].split(":")[0]
        for e in events
        if e["event"] == "grip" and "contact" in e["detail"]
    ]
    assert "thumb" in contacts and len(contacts) >= 3  # confirmed contact, thumb opposing
    (first,) = [e for e in events if e["event"] == "first_command"]
    assert first["latency_ms"] > 0
    # Holding: a new grasp and a preshape are refused and change nothing; a repeated id is
    # answered with its first reply.
    assert client.command("grasp", id="e2e-2")["error"]["code"] == "wrong_state"
    assert (
        client.command("preshape", actuated_rad={"index_mcp_pitch": 0.1})["error"]["code"]
        == "wrong_state"
    )
    # The first reply, not a re-run (which holding would refuse): planning, or perceiving when
    # the latest scene was stale at the request (a stalled perception worker).
    again = client.grasp(id="e2e-grasp")
    assert again["ok"] and again["mode"] in ("planning", "perceiving"), again
    assert _mode_becomes(client, "holding")
    # The user lifts the arm 10 cm and holds 5 s: by the simulator's truth the cylinder rises
    # with the hand and stays put in it.
    before = client.next_sim_status()
    lifted = start.copy()
    lifted[2, 3] += 0.10
    client.move_wrist_to(lifted)
    up = client.next_sim_status()
    time.sleep(5.0)
    after = client.next_sim_status()
    rise = _object_world(after, client.wrist_pose())[2, 3] - _object_world(before, start)[2, 3]
    assert rise > 0.08, rise
    slip = np.linalg.norm(
        np.asarray(after["objects"][0]["hand_T_obj"])[:3, 3]
        - np.asarray(up["objects"][0]["hand_T_obj"])[:3, 3]
    )
    assert slip < 0.02, slip
    assert not after["hand_touches_table"]
    state = client.latest_state()
    touching = [f for f, c in state["contacts"].items() if c >= SETTINGS.grip.contact_threshold_n]
    assert "thumb" in touching and len(touching) >= 3
    assert _mode_becomes(client, "holding")
    # Down again, then release: the hand opens (the only command that does).
    client.move_wrist_to(start)
    release(client, "e2e-release")
    state = client.wait_for(
        lambda: s if (s := client.latest_state())["mode"] == "idle" else None, 10.0
    )
    lower = dict(
        zip(ACTUATED_JOINTS, PositionMap.from_urdf(SETTINGS.hand.urdf).lower_rad, strict=True)
    )
    closing = [j for j in ACTUATED_JOINTS if j.endswith("mcp_pitch") or j == "thumb_cmc_yaw"]
    assert all(state["positions_rad"][j] - lower[j] < 0.15 for j in closing), state["positions_rad"]
