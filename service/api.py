"""The zenoh command API's payloads: parsing and validating commands, shaping replies, and
answering a repeated command id with its first reply (issue 6; docs/api.md).

A command arrives on `graspd/<hand>/cmd/<verb>` as a JSON object with `"v": 1`, an optional
client-chosen `"id"` and the verb's fields:

- `grasp`: `seed_pixel` [u, v] (optional), `wrist` "fixed" | "planned" (default "fixed"),
  `force`: newtons or a named level from `grip.levels_n` (default `grip.default_level`);
- `preshape`: `actuated_rad`, an object keyed by actuated joint name (any subset), radians
  within the joint limits;
- `release`, `stop`, `status`: no fields.

Everything is checked before anything acts: JSON syntax, the version, unknown or missing
fields, types (booleans are not numbers), ranges, joint names, the payload's size. A bad
command raises `ApiError` with a stable code and a message naming the field, and changes
nothing. Replies are `{"v": 1, "id": ..., "ok": true, ...}` or `{"v": 1, "id": ..., "ok":
false, "error": {"code": ..., "message": ...}}`.

Pure: bytes and settings in, frozen dataclasses and bytes out.
"""

from __future__ import annotations

import json
import math
import uuid
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from config.o7 import ACTUATED_JOINTS
from config.schema import ApiSettings, GripSettings

API_VERSION = 1
VERBS = ("grasp", "release", "stop", "preshape", "status")
_FIELDS = {
    "grasp": {"seed_pixel", "wrist", "force"},
    "preshape": {"actuated_rad"},
    "release": set(),
    "stop": set(),
    "status": set(),
}
_COMMON = {"v", "id"}
WRIST_MODES = ("fixed", "planned")


class ApiError(ValueError):
    """A command that cannot be accepted: `code` for clients, the message for people."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@dataclass(frozen=True)
class GraspArgs:
    seed_pixel: tuple[int, int] | None
    wrist: str
    force_n: float


@dataclass(frozen=True)
class PreshapeArgs:
    """Joint targets by index into ACTUATED_JOINTS (only the named joints)."""

    joints: tuple[tuple[int, float], ...]

    def applied_to(self, q: np.ndarray) -> np.ndarray:
        out = np.array(q, dtype=np.float64)
        for j, v in self.joints:
            out[j] = v
        return out


@dataclass(frozen=True)
class Command:
    verb: str
    id: str
    args: GraspArgs | PreshapeArgs | None


@dataclass(frozen=True)
class CommandLimits:
    """What validation needs beyond the API settings: the joint limits and the grip levels."""

    api: ApiSettings
    grip: GripSettings
    joint_lower: tuple[float, ...]
    joint_upper: tuple[float, ...]


def new_id() -> str:
    return uuid.uuid4().hex


def parse_command(verb: str, payload: bytes | str, limits: CommandLimits) -> Command:
    """The validated command, or ApiError (module docstring)."""
    if verb not in VERBS:
        raise ApiError("unknown_verb", f"unknown command {verb!r}; the commands are {VERBS}")
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(raw) > limits.api.max_payload_bytes:
        raise ApiError(
            "too_large", f"payload of {len(raw)} bytes; at most {limits.api.max_payload_bytes}"
        )
    try:
        body = json.loads(raw.decode("utf-8")) if raw.strip() else {}
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ApiError("bad_json", f"the payload is not JSON: {exc}") from None
    if not isinstance(body, dict):
        raise ApiError("bad_json", "the payload must be a JSON object")
    version = body.get("v")
    if type(version) is not int or version != API_VERSION:
        raise ApiError("bad_version", f'"v" must be {API_VERSION}, got {version!r}')
    unknown = sorted(set(body) - _COMMON - _FIELDS[verb])
    if unknown:
        raise ApiError("bad_field", f"{verb} takes no field {', '.join(unknown)}")
    cid = _id_of(body, limits.api.max_id_chars)
    if verb == "grasp":
        return Command(verb, cid, _grasp_args(body, limits))
    if verb == "preshape":
        return Command(verb, cid, _preshape_args(body, limits))
    return Command(verb, cid, None)


def _id_of(body: Mapping[str, Any], max_chars: int) -> str:
    if "id" not in body:
        return new_id()
    cid = body["id"]
    if not isinstance(cid, str) or not cid or len(cid) > max_chars or not cid.isprintable():
        raise ApiError(
            "bad_field", f'"id" must be a printable string of 1 to {max_chars} characters'
        )
    return cid


def _number(value: Any, name: str) -> float:
    # bool is an int in Python; a JSON true is not a number of newtons.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ApiError("bad_field", f'"{name}" must be a number, got {value!r}')
    x = float(value)
    if not math.isfinite(x):
        raise ApiError("out_of_range", f'"{name}" must be finite, got {value!r}')
    return x


def _grasp_args(body: Mapping[str, Any], limits: CommandLimits) -> GraspArgs:
    seed = body.get("seed_pixel")
    seed_pixel = None
    if seed is not None:
        if (
            not isinstance(seed, list)
            or len(seed) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) for v in seed)
        ):
            raise ApiError("bad_field", f'"seed_pixel" must be [u, v] integers, got {seed!r}')
        if min(seed) < 0:
            raise ApiError("out_of_range", f'"seed_pixel" must not be negative, got {seed!r}')
        seed_pixel = (int(seed[0]), int(seed[1]))
    wrist = body.get("wrist", "fixed")
    if wrist not in WRIST_MODES:
        raise ApiError("bad_field", f'"wrist" must be one of {WRIST_MODES}, got {wrist!r}')
    levels = limits.grip.levels_n
    force = body.get("force", limits.grip.default_level)
    if isinstance(force, str):
        if force not in levels:
            raise ApiError(
                "bad_field", f'"force" level {force!r} unknown; the levels are {sorted(levels)}'
            )
        force_n = float(levels[force])
    else:
        force_n = _number(force, "force")
        top = max(levels.values())
        if not 0.0 < force_n <= top:
            raise ApiError(
                "out_of_range", f'"force" must be > 0 and <= {top} N (the strongest level)'
            )
    return GraspArgs(seed_pixel, str(wrist), force_n)


def _preshape_args(body: Mapping[str, Any], limits: CommandLimits) -> PreshapeArgs:
    targets = body.get("actuated_rad")
    if not isinstance(targets, dict) or not targets:
        raise ApiError(
            "bad_field", '"actuated_rad" must be an object of joint name -> radians, not empty'
        )
    joints = []
    for name, value in targets.items():
        if name not in ACTUATED_JOINTS:
            raise ApiError(
                "unknown_joint", f"unknown joint {name!r}; the joints are {ACTUATED_JOINTS}"
            )
        j = ACTUATED_JOINTS.index(name)
        x = _number(value, f"actuated_rad.{name}")
        lo, hi = limits.joint_lower[j], limits.joint_upper[j]
        if not lo <= x <= hi:
            raise ApiError(
                "out_of_range", f"actuated_rad.{name} = {x} is outside [{lo:.4f}, {hi:.4f}] rad"
            )
        joints.append((j, x))
    return PreshapeArgs(tuple(sorted(joints)))


def ok_reply(cid: str, **fields: Any) -> bytes:
    return json.dumps({"v": API_VERSION, "id": cid, "ok": True, **fields}).encode()


def error_reply(cid: str | None, code: str, message: str) -> bytes:
    return json.dumps(
        {
            "v": API_VERSION,
            "id": cid,
            "ok": False,
            "error": {"code": code, "message": message},
        }
    ).encode()


def id_of_payload(payload: bytes | str, max_chars: int) -> str | None:
    """The client's id in a payload, if one can be read at all (for an error reply)."""
    try:
        body = json.loads(payload)
    except (ValueError, TypeError):
        return None
    cid = body.get("id") if isinstance(body, dict) else None
    return cid if isinstance(cid, str) and 0 < len(cid) <= max_chars else None


class ReplyCache:
    """The first reply to each recent command id: a repeated id is answered with it and not
    executed again. Least recently used ids go first past `size`."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self._size = size
        self._replies: OrderedDict[str, bytes] = OrderedDict()

    def get(self, cid: str) -> bytes | None:
        reply = self._replies.get(cid)
        if reply is not None:
            self._replies.move_to_end(cid)
        return reply

    def put(self, cid: str, reply: bytes) -> None:
        self._replies[cid] = reply
        self._replies.move_to_end(cid)
        while len(self._replies) > self._size:
            self._replies.popitem(last=False)

    def __len__(self) -> int:
        return len(self._replies)


def limits_from(settings, lower: Sequence[float], upper: Sequence[float]) -> CommandLimits:
    return CommandLimits(settings.api, settings.grip, tuple(lower), tuple(upper))
