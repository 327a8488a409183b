"""`graspctl`: the command-line client of a running graspd daemon, over zenoh.

Commands go to the daemon's queryables `{prefix}/{hand}/cmd/{verb}` as `{"v": 1, "id": ...,
...fields}`; `--wait` follows a command's events on `{prefix}/{hand}/events` (subscribed before
the command is sent) until a terminal one with the command's id; `watch` prints the events and
the rate-limited state `{prefix}/{hand}/state`. See docs/graspctl.md and docs/api.md.

Exit codes: 0 ok; 1 refused by the daemon or a waited-for command failed; 2 usage or config
error; 3 no daemon reachable or no answer; 4 `--wait` timed out; 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import queue
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import zenoh

from service.api import API_VERSION
from service.cli_common import EXIT_CONFIG, EXIT_UNREACHABLE, add_config_args, dispatch, settings_of
from service.zenoh_io import UnreachableError, session

EXIT_FAILED = 1  # the daemon refused, or a waited-for command ended in failure
EXIT_WAIT_TIMEOUT = 4  # --wait saw no terminal event in time
EXIT_INTERRUPTED = 130  # Ctrl-C

# A waited-for command's terminal events: True means success, False failure.
GRASP_OUTCOMES: Mapping[str, bool] = {
    "holding": True,
    "gave_up": False,
    "out_of_reach": False,
    "fault": False,
    "stopped": False,
    "released": False,
}
RELEASE_OUTCOMES: Mapping[str, bool] = {"released": True, "fault": False, "stopped": False}

# The fields of an event that every line shows anyway (or never needs).
_EVENT_META = ("v", "event", "mode", "id", "stamp_ns")
# The joints a compact state line shows: each finger's flexion.
_SHOWN_JOINTS = (
    ("thumb", "thumb_cmc_pitch"),
    ("index", "index_mcp_pitch"),
    ("middle", "middle_mcp_pitch"),
    ("ring", "ring_mcp_pitch"),
    ("pinky", "pinky_mcp_pitch"),
)


class CtlError(Exception):
    """What ends a command early: the message for people and the exit code."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class Target:
    """Where the daemon is and what its keys are."""

    endpoint: str
    base: str  # "{prefix}/{hand}"
    side: str
    conf: dict[str, Any]  # the client session's zenoh config

    def key(self, *parts: str) -> str:
        return "/".join((self.base, *parts))


@dataclass(frozen=True)
class Heard:
    """One sample from a subscriber: its key, its text, and whether it was a delete (for a
    liveliness token: withdrawn)."""

    key: str
    text: str
    liveliness: bool = False
    deleted: bool = False


# --- settings, session, subscriptions ---------------------------------------------------------


def target_of(args: argparse.Namespace) -> Target:
    settings = settings_of(args)
    zs = settings.zenoh
    if args.endpoint:
        zs = dataclasses.replace(zs, listen=args.endpoint)
        for key, why in zs.check():
            if key == "listen":
                raise CtlError(EXIT_CONFIG, f"--endpoint {args.endpoint}: {why}")
    timeout_ms = max(1, int(args.timeout * 1000))
    base = f"{zs.key_prefix}/{settings.hand.side}"
    return Target(zs.listen, base, settings.hand.side, zs.client_config(zs.listen, timeout_ms))


@contextmanager
def connected(target: Target, key: str) -> Iterator[zenoh.Session]:
    """A client session to the daemon's endpoint, closed on every path; exit 3 when nothing
    answers there (`key`: what the caller wanted, for the message)."""
    try:
        with session(target.conf) as s:
            yield s
    except UnreachableError as exc:  # raised only when opening: the body never raises it
        raise CtlError(EXIT_UNREACHABLE, f"no graspd daemon reachable for {key}: {exc}") from None


def _enqueue(inbox: queue.Queue[Heard], liveliness: bool) -> Callable[[zenoh.Sample], None]:
    def put(sample: zenoh.Sample) -> None:
        text = sample.payload.to_bytes().decode("utf-8", errors="replace")
        deleted = sample.kind == zenoh.SampleKind.DELETE
        inbox.put(Heard(str(sample.key_expr), text, liveliness, deleted))

    return put


@contextmanager
def listening(
    s: zenoh.Session, keys: Sequence[str], inbox: queue.Queue[Heard], alive: str | None = None
) -> Iterator[None]:
    """Subscribers on `keys` (and on the liveliness token `alive`, its current state included)
    feeding `inbox`; all undeclared on every path."""
    subs: list[Any] = []
    try:
        for key in keys:
            subs.append(s.declare_subscriber(key, _enqueue(inbox, liveliness=False)))
        if alive is not None:
            subs.append(
                s.liveliness().declare_subscriber(
                    alive, _enqueue(inbox, liveliness=True), history=True
                )
            )
        yield
    finally:
        for sub in reversed(subs):
            sub.undeclare()


# --- commands and replies ---------------------------------------------------------------------


def ask(
    s: zenoh.Session, target: Target, key: str, body: Mapping[str, Any], timeout: float
) -> dict:
    """The daemon's accepted reply to `body` on `key`; CtlError when it refuses (1) or nothing
    answers (3)."""
    for reply in s.get(key, payload=json.dumps(body), timeout=timeout):
        if reply.ok is not None:
            return accepted(key, reply.ok.payload.to_bytes())
        if reply.err is not None:
            text = reply.err.payload.to_bytes().decode("utf-8", errors="replace")
            raise CtlError(EXIT_FAILED, f"{key} answered with an error: {text}")
    raise CtlError(
        EXIT_UNREACHABLE,
        f"{target.endpoint} is up but no graspd answered on {key} within {timeout:g} s",
    )


def accepted(key: str, raw: bytes) -> dict:
    """A reply's object when it says ok; CtlError(1) for a refusal or an unreadable reply."""
    try:
        reply = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError):
        reply = None
    if not isinstance(reply, dict):
        raise CtlError(EXIT_FAILED, f"unreadable reply on {key}: {raw[:200]!r}")
    if reply.get("ok") is False:
        error = reply.get("error") if isinstance(reply.get("error"), dict) else {}
        code = error.get("code", "unknown")
        raise CtlError(EXIT_FAILED, f"refused ({code}): {error.get('message', '(no message)')}")
    return reply


def command_body(args: argparse.Namespace, fields: Mapping[str, Any]) -> dict[str, Any]:
    cid = getattr(args, "id", None) or uuid.uuid4().hex
    return {"v": API_VERSION, "id": cid, **fields}


def send(
    args: argparse.Namespace, verb: str, fields: Mapping[str, Any], outcomes: Mapping[str, bool]
) -> int:
    """Send one command and print its reply; with `--wait`, follow its events to the end."""
    target = target_of(args)
    key = target.key("cmd", verb)
    body = command_body(args, fields)
    with connected(target, key) as s:
        if not getattr(args, "wait", False):
            emit(ask(s, target, key, body, args.timeout), args.json)
            return 0
        inbox: queue.Queue[Heard] = queue.Queue()
        with listening(s, [target.key("events")], inbox):
            reply = ask(s, target, key, body, args.timeout)
            emit(reply, args.json, compact=True)
            cid = reply.get("id") or body["id"]
            return follow(inbox, verb, str(cid), outcomes, args, target.side)


def follow(
    inbox: queue.Queue[Heard],
    verb: str,
    cid: str,
    outcomes: Mapping[str, bool],
    args: argparse.Namespace,
    side: str,
) -> int:
    """Print the events of command `cid` until a terminal one: 0 success, 1 failure, CtlError(4)
    when none comes within --wait-timeout."""
    deadline = time.monotonic() + args.wait_timeout
    last = "none"
    while (left := deadline - time.monotonic()) > 0:
        try:
            event = parse(inbox.get(timeout=left).text)
        except queue.Empty:
            break
        if not isinstance(event, dict) or event.get("id") != cid:
            continue
        out(json.dumps(event) if args.json else event_line(event, side))
        kind = str(event.get("event"))
        last = f"{kind} (mode {event.get('mode')})"
        if kind in outcomes:
            if outcomes[kind]:
                return 0
            report_failure(verb, event, side)
            return EXIT_FAILED
    raise CtlError(
        EXIT_WAIT_TIMEOUT,
        f"{verb} {cid}: no outcome within {args.wait_timeout:g} s (last event: {last}); "
        "the command may still be running (graspctl stop halts it)",
    )


def report_failure(verb: str, event: Mapping[str, Any], side: str) -> None:
    fields = ", ".join(f"{k}: {short(v)}" for k, v in event.items() if k not in _EVENT_META)
    err(f"{verb} failed: {event.get('event')}" + (f" ({fields})" if fields else ""))
    guidance = move_guidance(event.get("offset_m"), side)
    if guidance:
        if _release_first(event):
            # Measured with the fingers on an object they may have pushed: asked again with
            # the hand open, the daemon measures it afresh (and may plan from where it is).
            err(
                f"release the grip first (graspctl release) and {verb} again: the fingers hid "
                f"the object; if it is still out of reach, {guidance}, then {verb} again"
            )
        else:
            err(guidance + f", then {verb} again")
    elif event.get("event") == "gave_up" and _release_first(event):
        err(
            "the fingers moved and may rest on the object: release the grip first "
            "(graspctl release) before moving the hand, or the hand drags it along"
        )


def _release_first(event: Mapping[str, Any]) -> bool:
    """The daemon's word that the fingers moved since the hand last opened (they may rest on
    the object): only `release` opens the hand, and a hand moved closed drags the object."""
    return event.get("release_first") is True


def move_guidance(offset: Any, side: str) -> str | None:
    """'move the hand 40 mm ...' from an out-of-reach offset (metres, hand frame: +x out of the
    palm face, +z along the fingers; the thumb is on -y for a left hand, +y for a right)."""
    if not isinstance(offset, list) or len(offset) != 3:
        return None
    try:
        mm = [1000.0 * float(c) for c in offset]
    except (TypeError, ValueError):
        return None
    thumb_y = -1.0 if side == "left" else 1.0
    words = (
        ("in the direction the palm faces", "toward the back of the hand"),
        ("toward the thumb", "toward the little finger")
        if thumb_y > 0
        else ("toward the little finger", "toward the thumb"),
        ("toward the fingertips", "toward the wrist"),
    )
    parts = [
        f"{abs(d):.0f} mm {pos if d > 0 else neg}"
        for d, (pos, neg) in zip(mm, words, strict=True)
        if round(abs(d)) >= 1
    ]
    total = math.sqrt(sum(d * d for d in mm))
    if not parts:
        return f"the hand is within 1 mm of reach ({total:.1f} mm)"
    where = ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1]
    return f"move the hand {where} ({total:.0f} mm in all)"


# --- printing ---------------------------------------------------------------------------------


def out(line: str) -> None:
    print(line, flush=True)


def err(line: str) -> None:
    print(f"graspctl: {line}", file=sys.stderr, flush=True)


def emit(obj: Any, as_json: bool, compact: bool = False) -> None:
    out(json.dumps(obj) if as_json or compact else json.dumps(obj, indent=2))


def parse(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def short(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, float):
        return f"{value:.4g}"
    return json.dumps(value, separators=(",", ":"))


def event_line(event: Mapping[str, Any], side: str, with_id: bool = False) -> str:
    extra = [f"{k}={short(v)}" for k, v in event.items() if k not in _EVENT_META]
    if with_id:
        extra.insert(0, f"id={event.get('id')}")
    line = " ".join([f"{event.get('event')!s:<13}", f"mode={event.get('mode')}", *extra])
    if event.get("event") == "out_of_reach":
        guidance = move_guidance(event.get("offset_m"), side)
        if guidance and _release_first(event):
            guidance = "release first and ask again; if still out of reach, " + guidance
        line += f" -> {guidance}" if guidance else ""
    elif event.get("event") == "gave_up" and _release_first(event):
        line += " -> release first before moving the hand"
    return line


def state_line(state: Mapping[str, Any]) -> str:
    contacts = state.get("contacts") or {}
    positions = state.get("positions_rad") or {}
    shown = [(short_name, positions[j]) for short_name, j in _SHOWN_JOINTS if j in positions]
    if not shown and isinstance(positions, dict):
        shown = list(positions.items())[:4]
    touch = " ".join(f"{f}={_num(n, 1)}" for f, n in contacts.items()) or "none"
    joints = " ".join(f"{j}={_num(q, 2)}" for j, q in shown) or "none"
    fault = state.get("fault") or "-"
    return f"state mode={state.get('mode')} fault={fault} contacts_n: {touch} | q_rad: {joints}"


def _num(value: Any, digits: int) -> str:
    return f"{value:.{digits}f}" if isinstance(value, int | float) else str(value)


# --- verbs ------------------------------------------------------------------------------------


def cmd_status(args: argparse.Namespace) -> int:
    target = target_of(args)
    key = target.key("cmd", "status")
    with connected(target, key) as s:
        emit(ask(s, target, key, command_body(args, {}), args.timeout), args.json)
    return 0


def cmd_grasp(args: argparse.Namespace) -> int:
    fields: dict[str, Any] = {}
    if args.force is not None:
        fields["force"] = args.force
    if args.wrist is not None:
        fields["wrist"] = args.wrist
    if args.seed_pixel is not None:
        fields["seed_pixel"] = list(args.seed_pixel)
    return send(args, "grasp", fields, GRASP_OUTCOMES)


def cmd_release(args: argparse.Namespace) -> int:
    return send(args, "release", {}, RELEASE_OUTCOMES)


def cmd_stop(args: argparse.Namespace) -> int:
    return send(args, "stop", {}, {})


def cmd_preshape(args: argparse.Namespace) -> int:
    targets: dict[str, float] = {}
    for name, rad in args.joints:
        if name in targets:
            raise CtlError(EXIT_CONFIG, f"preshape: joint {name} given twice")
        targets[name] = rad
    return send(args, "preshape", {"actuated_rad": targets}, {})


def cmd_watch(args: argparse.Namespace) -> int:
    target = target_of(args)
    keys = [target.key("state"), target.key("events")]
    inbox: queue.Queue[Heard] = queue.Queue()
    with connected(target, keys[0]) as s, listening(s, keys, inbox, alive=target.key("alive")):
        if not args.json:
            err(f"watching {target.base} at {target.endpoint} (Ctrl-C to stop)")
        return watch_loop(inbox, target, args)


def watch_loop(inbox: queue.Queue[Heard], target: Target, args: argparse.Namespace) -> int:
    start = time.monotonic()
    end = start + args.duration if args.duration is not None else math.inf
    period = 1.0 / args.rate if args.rate > 0 else math.inf
    heard, printed, last_state = False, 0, -math.inf
    try:
        while args.count is None or printed < args.count:
            limit = end if heard else min(end, start + args.timeout)
            wait = None if math.isinf(limit) else max(0.0, limit - time.monotonic())
            try:
                item = inbox.get(timeout=wait)
            except queue.Empty:
                break
            if item.liveliness:
                heard = heard or not item.deleted
                err(f"daemon {'gone' if item.deleted else 'alive'} ({item.key})")
                continue
            heard = True
            now = time.monotonic()
            if item.key == target.key("state"):
                if now - last_state < period:
                    continue
                last_state = now
            out(watch_line(item, target.side, args.json))
            printed += 1
    except KeyboardInterrupt:
        pass
    if not heard:
        raise CtlError(
            EXIT_UNREACHABLE,
            f"no graspd daemon at {target.endpoint}: no liveliness token {target.key('alive')} "
            f"and no sample on {target.key('state')} or {target.key('events')} "
            f"within {min(args.timeout, args.duration or math.inf):g} s",
        )
    return 0


def watch_line(item: Heard, side: str, as_json: bool) -> str:
    payload = parse(item.text)
    if as_json:
        return json.dumps({"key": item.key, "payload": payload})
    if not isinstance(payload, dict):
        return f"{item.key}: {item.text}"
    if "event" in payload:
        return event_line(payload, side, with_id=True)
    return state_line(payload)


# --- argument parsing -------------------------------------------------------------------------


def force_arg(text: str) -> float | str:
    """Newtons when `text` reads as a number, else a level name (the daemon checks both)."""
    try:
        x = float(text)
    except ValueError:
        return text
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number of newtons")
    return x


def joint_arg(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r} is not JOINT=RAD")
    try:
        rad = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {value!r} is not a number") from None
    if not math.isfinite(rad):
        raise argparse.ArgumentTypeError(f"{text!r}: the angle must be finite")
    return name, rad


def nonnegative(text: str) -> float:
    x = float(text)
    if not math.isfinite(x) or x < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return x


def positive(text: str) -> float:
    x = nonnegative(text)
    if x == 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return x


def positive_int(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return n


def add_wait_args(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--wait", action="store_true", help=f"follow the events until {what}")
    p.add_argument(
        "--wait-timeout",
        type=positive,
        default=60.0,
        metavar="S",
        help="with --wait: give up after S seconds, exit 4 (default 60)",
    )


def add_command_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--id", metavar="ID", help="the command id (default: a new random one)")
    p.add_argument("--json", action="store_true", help="the reply and events as JSON lines")


def add_grasp(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "grasp",
        help="grasp the object in view",
        description="Grasp the object in view. With --wait, print its progress and exit 0 once "
        "holding, 1 when it fails (out of reach: how to move the hand), 4 on --wait-timeout.",
    )
    p.add_argument(
        "--force",
        type=force_arg,
        metavar="F",
        help="grip force: newtons, or a level name (light, medium, firm)",
    )
    p.add_argument("--wrist", choices=("fixed", "planned"), help="wrist mode (default fixed)")
    p.add_argument(
        "--seed-pixel",
        type=int,
        nargs=2,
        metavar=("U", "V"),
        help="a pixel on the object (default: the object nearest the grasp centre)",
    )
    add_wait_args(p, "the hand holds (or the grasp fails)")
    add_command_args(p)
    p.set_defaults(func=cmd_grasp)


def add_simple(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("release", help="open the hand", description="Open the hand.")
    add_wait_args(p, "the hand is open")
    add_command_args(p)
    p.set_defaults(func=cmd_release)
    p = sub.add_parser("stop", help="halt, hold position", description="Halt; hold position.")
    add_command_args(p)
    p.set_defaults(func=cmd_stop)
    p = sub.add_parser(
        "preshape",
        help="move actuated joints to given angles",
        description="Move actuated joints, e.g. preshape index_mcp_pitch=0.4 thumb_cmc_yaw=0.9",
    )
    p.add_argument("joints", nargs="+", type=joint_arg, metavar="JOINT=RAD")
    add_command_args(p)
    p.set_defaults(func=cmd_preshape)
    p = sub.add_parser(
        "status",
        help="the daemon's state, as JSON",
        description="Ask the daemon for its status. Exit 3 when none answers.",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.set_defaults(func=cmd_status)


def add_watch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "watch",
        help="print the daemon's events and state",
        description="Print each event and the state (rate-limited) until --duration, --count "
        "or Ctrl-C. Exit 3 when no daemon is heard within --timeout.",
    )
    p.add_argument("--json", action="store_true", help='each sample as {"key", "payload"}')
    p.add_argument(
        "--rate",
        type=nonnegative,
        default=2.0,
        metavar="HZ",
        help="state lines per second at most (default 2; 0: events only)",
    )
    p.add_argument("--duration", type=positive, metavar="S", help="stop after S seconds")
    p.add_argument("--count", type=positive_int, metavar="N", help="stop after N lines")
    p.set_defaults(func=cmd_watch)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspctl",
        description="Command and watch a running graspd daemon over zenoh. The daemon's "
        "endpoint comes from its config (zenoh.listen, loopback by default) or --endpoint. "
        "Exit codes: 0 ok, 1 refused or failed, 2 usage, 3 no daemon, 4 --wait timed out.",
    )
    add_config_args(parser)
    parser.add_argument(
        "--endpoint", metavar="LOCATOR", help="the daemon's zenoh endpoint, e.g. tcp/127.0.0.1:7447"
    )
    parser.add_argument(
        "--timeout",
        type=positive,
        default=2.0,
        metavar="S",
        help="seconds to wait for the daemon's reply, or for watch to hear it (default 2)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_grasp(sub)
    add_simple(sub)
    add_watch(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return dispatch(build_parser(), argv)
    except CtlError as exc:
        err(exc.message)
        return exc.code
    except KeyboardInterrupt:
        err("interrupted (a command already sent goes on; graspctl stop halts the hand)")
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader went away (`graspctl watch | head`): stop quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except zenoh.ZError as exc:
        err(f"zenoh error: {str(exc).split(' at ')[0]}")
        return EXIT_UNREACHABLE


if __name__ == "__main__":
    sys.exit(main())
