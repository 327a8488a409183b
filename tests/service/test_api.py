"""The command API's payloads: valid commands parse to what they say; every malformed one
(hypothesis: arbitrary bytes, JSON values and objects) is an ApiError with a code, never another
exception; a repeated id is answered from the cache."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings, urdf_path
from config.o7 import ACTUATED_JOINTS
from planning.hand_model import HandModel
from service.api import (
    VERBS,
    ApiError,
    ReplyCache,
    error_reply,
    id_of_payload,
    limits_from,
    ok_reply,
    parse_command,
)

SETTINGS = load_settings(env={})
MODEL = HandModel.from_urdf(urdf_path("left"))
LIMITS = limits_from(SETTINGS, MODEL.lower_act, MODEL.upper_act)
CODES = {
    "unknown_verb",
    "too_large",
    "bad_json",
    "bad_version",
    "bad_field",
    "out_of_range",
    "unknown_joint",
}


def cmd(verb: str, **body):
    return parse_command(verb, json.dumps({"v": 1, **body}), LIMITS)


def test_a_grasp_with_every_field() -> None:
    c = cmd("grasp", id="a1", seed_pixel=[320, 240], wrist="planned", force="firm")
    assert (c.verb, c.id) == ("grasp", "a1")
    assert c.args.seed_pixel == (320, 240) and c.args.wrist == "planned"
    assert c.args.force_n == SETTINGS.grip.levels_n["firm"]
    d = cmd("grasp")
    assert d.args.wrist == "fixed" and d.args.seed_pixel is None
    assert d.args.force_n == SETTINGS.grip.levels_n[SETTINGS.grip.default_level]
    assert len(d.id) == 32  # a generated id when the client gives none
    assert cmd("grasp", force=3.5).args.force_n == 3.5


def test_a_preshape_by_joint_name() -> None:
    c = cmd("preshape", actuated_rad={"index_mcp_pitch": 0.5, "thumb_cmc_yaw": 1.0})
    q = c.args.applied_to(MODEL.neutral())
    assert q[ACTUATED_JOINTS.index("index_mcp_pitch")] == 0.5
    assert q[ACTUATED_JOINTS.index("thumb_cmc_yaw")] == 1.0
    assert np.count_nonzero(q != MODEL.neutral()) == 2


@pytest.mark.parametrize(
    ("verb", "body", "code"),
    [
        ("dance", {}, "unknown_verb"),
        ("grasp", {"v": 2}, "bad_version"),
        ("grasp", {"v": True}, "bad_version"),
        ("grasp", {"v": 1, "speed": 3}, "bad_field"),
        ("release", {"v": 1, "force": 3}, "bad_field"),
        ("grasp", {"v": 1, "force": "crushing"}, "bad_field"),
        ("grasp", {"v": 1, "force": True}, "bad_field"),
        ("grasp", {"v": 1, "force": 0}, "out_of_range"),
        ("grasp", {"v": 1, "force": 500.0}, "out_of_range"),
        ("grasp", {"v": 1, "wrist": "sideways"}, "bad_field"),
        ("grasp", {"v": 1, "seed_pixel": [1]}, "bad_field"),
        ("grasp", {"v": 1, "seed_pixel": [1.5, 2]}, "bad_field"),
        ("grasp", {"v": 1, "seed_pixel": [-1, 2]}, "out_of_range"),
        ("grasp", {"v": 1, "id": ""}, "bad_field"),
        ("grasp", {"v": 1, "id": "x" * 65}, "bad_field"),
        ("grasp", {"v": 1, "id": 7}, "bad_field"),
        ("preshape", {"v": 1}, "bad_field"),
        ("preshape", {"v": 1, "actuated_rad": {}}, "bad_field"),
        ("preshape", {"v": 1, "actuated_rad": {"elbow": 0.1}}, "unknown_joint"),
        ("preshape", {"v": 1, "actuated_rad": {"index_mcp_pitch": 9.0}}, "out_of_range"),
        ("preshape", {"v": 1, "actuated_rad": {"index_mcp_pitch": "0.1"}}, "bad_field"),
    ],
)
def test_each_malformed_command_names_its_fault(verb: str, body: dict, code: str) -> None:
    with pytest.raises(ApiError) as err:
        parse_command(verb, json.dumps(body), LIMITS)
    assert err.value.code == code and err.value.message


def test_syntax_size_and_non_finite_numbers() -> None:
    for payload, code in (
        (b"{not json", "bad_json"),
        (b"\xff\xfe", "bad_json"),
        (b"[1, 2]", "bad_json"),
        (b'{"v": 1, "force": NaN}', "out_of_range"),
        (b'{"v": 1, "force": Infinity}', "out_of_range"),
        (b" " * (SETTINGS.api.max_payload_bytes + 1), "too_large"),
    ):
        with pytest.raises(ApiError) as err:
            parse_command("grasp", payload, LIMITS)
        assert err.value.code == code, payload[:20]


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(VERBS), st.binary(max_size=200))
def test_arbitrary_bytes_never_raise_anything_else(verb: str, payload: bytes) -> None:
    try:
        parse_command(verb, payload, LIMITS)
    except ApiError as err:
        assert err.code in CODES


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(VERBS),
    st.dictionaries(
        st.sampled_from(["v", "id", "seed_pixel", "wrist", "force", "actuated_rad", "x"]),
        json_values,
        max_size=5,
    ),
)
def test_arbitrary_objects_never_raise_anything_else(verb: str, body: dict) -> None:
    try:
        c = parse_command(verb, json.dumps(body), LIMITS)
    except ApiError as err:
        assert err.code in CODES
        return
    # Whatever is accepted is what the API allows.
    assert body.get("v") == 1 and c.verb == verb
    if c.args is not None and verb == "preshape":
        for j, v in c.args.joints:
            assert MODEL.lower_act[j] <= v <= MODEL.upper_act[j]


def test_replies_and_the_id_cache() -> None:
    ok = json.loads(ok_reply("a1", mode="perceiving"))
    assert ok == {"v": 1, "id": "a1", "ok": True, "mode": "perceiving"}
    bad = json.loads(error_reply(None, "bad_json", "no"))
    assert bad["ok"] is False and bad["error"] == {"code": "bad_json", "message": "no"}
    assert id_of_payload(b'{"id": "z9"}', 64) == "z9" and id_of_payload(b"junk", 64) is None
    cache = ReplyCache(2)
    cache.put("a", b"1")
    cache.put("b", b"2")
    assert cache.get("a") == b"1"  # a is now the most recent
    cache.put("c", b"3")
    assert cache.get("b") is None and cache.get("a") == b"1" and len(cache) == 2
