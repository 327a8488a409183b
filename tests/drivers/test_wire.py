"""The device protocol's codecs: exact round trips, and any malformed bytes give WireError."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers import wire
from drivers.types import CameraIntrinsics, HandState, JointFault, RGBDFrame

FINITE = st.floats(-1e6, 1e6, allow_nan=False)
STAMP = st.integers(0, 2**62)
DECODERS = [
    wire.decode_joint_targets,
    wire.decode_force_limits,
    wire.decode_pose,
    wire.decode_hand_state,
    wire.decode_frame,
]


@given(st.lists(FINITE, min_size=7, max_size=7), STAMP)
def test_joint_targets_round_trip(q: list[float], stamp: int) -> None:
    got_stamp, got = wire.decode_joint_targets(wire.encode_joint_targets(q, stamp))
    assert got_stamp == stamp and got.tolist() == q
    assert set(json.loads(wire.encode_joint_targets(q, stamp))["positions_rad"]) == set(
        ACTUATED_JOINTS
    )


@given(st.lists(st.floats(0, 1e3), min_size=5, max_size=5))
def test_force_limits_round_trip(f: list[float]) -> None:
    assert wire.decode_force_limits(wire.encode_force_limits(f)).tolist() == f


@given(hnp.arrays(np.float64, (4, 4), elements=FINITE), STAMP)
def test_pose_round_trip(T: np.ndarray, stamp: int) -> None:
    got_stamp, got = wire.decode_pose(wire.encode_pose(T, stamp))
    assert got_stamp == stamp and np.array_equal(got, T)


@given(
    hnp.arrays(np.float64, 7, elements=FINITE),
    hnp.arrays(np.float64, 17, elements=FINITE),
    hnp.arrays(np.float64, 5, elements=st.floats(0, 100)),
    st.lists(st.sampled_from(list(JointFault)), min_size=7, max_size=7),
    STAMP,
    st.booleans(),
)
def test_hand_state_round_trip(q, full, contact, faults, stamp, with_temps) -> None:
    names = tuple(f"j{i}" for i in range(17))
    temps = np.linspace(20, 60, 7) if with_temps else None
    state = HandState(stamp, q, -q, names, full, full * 2, contact, None, temps, tuple(faults))
    got = wire.decode_hand_state(wire.encode_hand_state(state))
    assert got.stamp_ns == stamp and got.joint_names == names
    for a in (
        "positions_rad",
        "velocities_rad_s",
        "full_positions_rad",
        "full_velocities_rad_s",
        "contact_n",
    ):
        assert np.array_equal(getattr(got, a), getattr(state, a)), a
    assert got.faults == tuple(faults)
    assert (got.temperatures_c is None) == (temps is None)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.data())
def test_frame_round_trip_with_depth_in_millimetres(h: int, w: int, data) -> None:
    color = data.draw(hnp.arrays(np.uint8, (h, w, 3)))
    depth = data.draw(hnp.arrays(np.float32, (h, w), elements=st.floats(0, 60, width=32)))
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    frame = RGBDFrame(
        5, color, depth, CameraIntrinsics(w, h, 500.0, 501.0, w / 2, h / 2), T, {"renderer": "tiny"}
    )
    got = wire.decode_frame(wire.encode_frame(frame, 0.001))
    assert np.array_equal(got.color, color) and np.array_equal(got.hand_T_cam, T)
    assert got.intrinsics == frame.intrinsics and got.meta == {"renderer": "tiny"}
    assert got.depth_m.dtype == np.float32
    assert np.all(np.abs(got.depth_m - depth) <= 0.0005 + 1e-6)


def test_frame_depth_out_of_range_becomes_no_reading() -> None:
    depth = np.array([[np.nan, -1.0, 70.0, 1.0]], dtype=np.float32)
    frame = RGBDFrame(
        0,
        np.zeros((1, 4, 3), np.uint8),
        depth,
        CameraIntrinsics(4, 1, 1.0, 1.0, 0.0, 0.0),
        np.eye(4),
    )
    got = wire.decode_frame(wire.encode_frame(frame))
    assert got.depth_m.tolist() == [[0.0, 0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"{",
        b"[]",
        b'{"stamp_ns": -1, "positions_rad": {}}',
        json.dumps(
            {"stamp_ns": 1, "positions_rad": dict.fromkeys(ACTUATED_JOINTS, 0.0) | {"elbow": 1.0}}
        ).encode(),
        json.dumps({"stamp_ns": 1, "positions_rad": dict.fromkeys(ACTUATED_JOINTS, "x")}).encode(),
        b'{"stamp_ns": 1, "positions_rad": {"thumb_cmc_roll": NaN}}',
        json.dumps({"force_n": dict.fromkeys(FINGERS, -1.0)}).encode(),
        json.dumps({"stamp_ns": 1, "world_T_hand": [[1, 2], [3, 4]]}).encode(),
        b"GRF1\xff\xff\xff\xff",
        b"GRF1\x02\x00\x00\x00{}",
    ],
)
def test_malformed_messages_raise_wire_error(data: bytes) -> None:
    for decode in DECODERS:
        with pytest.raises(wire.WireError):
            decode(data)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash_a_decoder(data: bytes) -> None:
    for decode in DECODERS:
        with contextlib.suppress(wire.WireError):
            decode(data)


def test_truncated_frame_is_refused() -> None:
    frame = RGBDFrame(
        0,
        np.zeros((2, 2, 3), np.uint8),
        np.ones((2, 2), np.float32),
        CameraIntrinsics(2, 2, 1.0, 1.0, 1.0, 1.0),
        np.eye(4),
    )
    data = wire.encode_frame(frame)
    with pytest.raises(wire.WireError, match="bytes of pixels"):
        wire.decode_frame(data[:-1])


def test_tactile_matrices_round_trip_and_bad_ones_are_refused() -> None:
    names = ("a",)
    tactile = np.arange(5 * 12 * 6, dtype=float).reshape(5, 12, 6)
    state = HandState(
        1, np.zeros(7), np.zeros(7), names, np.zeros(1), np.zeros(1), np.zeros(5), tactile
    )
    data = wire.encode_hand_state(state)
    assert np.array_equal(wire.decode_hand_state(data).tactile, tactile)
    obj = json.loads(data)
    obj["tactile"] = [[1, 2], [3]]
    with pytest.raises(wire.WireError, match="tactile"):
        wire.decode_hand_state(json.dumps(obj).encode())
