"""Raw 0..255 <-> radians on the O7's CAN order, against the fact sheet's formula."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import urdf_path
from drivers.o7_units import (
    CAN_ORDER,
    PositionMap,
    current_ma_to_raw,
    raw_to_current_ma,
)

ACT = (
    "thumb_cmc_roll",
    "thumb_cmc_yaw",
    "thumb_cmc_pitch",
    "index_mcp_pitch",
    "middle_mcp_pitch",
    "ring_mcp_pitch",
    "pinky_mcp_pitch",
)
UPPER = {
    "thumb_cmc_roll": 1.1339,
    "thumb_cmc_yaw": 1.9189,
    "thumb_cmc_pitch": 0.5146,
    "index_mcp_pitch": 1.3607,
    "middle_mcp_pitch": 1.3607,
    "ring_mcp_pitch": 1.3607,
    "pinky_mcp_pitch": 1.3607,
}
PMAP = PositionMap.from_urdf(urdf_path("left"))


def test_can_order_is_the_fact_sheets() -> None:
    # [thumb_flex, thumb_abd, index, middle, ring, pinky, thumb_rotation]
    assert CAN_ORDER == (
        "thumb_cmc_pitch",
        "thumb_cmc_yaw",
        "index_mcp_pitch",
        "middle_mcp_pitch",
        "ring_mcp_pitch",
        "pinky_mcp_pitch",
        "thumb_cmc_roll",
    )
    assert PMAP.upper_rad == tuple(UPPER[n] for n in ACT)
    assert PositionMap.from_urdf(urdf_path("right")) == PMAP


def test_limits_map_to_0_and_255_in_can_order() -> None:
    assert PMAP.to_raw(np.zeros(7)) == (255,) * 7  # open
    assert PMAP.to_raw([UPPER[n] for n in ACT]) == (0,) * 7  # closed
    for k, name in enumerate(ACT):
        q = np.zeros(7)
        q[k] = UPPER[name]
        raw = PMAP.to_raw(q)
        assert raw[CAN_ORDER.index(name)] == 0
        assert sorted(raw) == [0] + [255] * 6


def test_fact_sheet_formula_for_every_raw_value() -> None:
    for raw in range(256):
        q = PMAP.from_raw([raw] * 7)
        # q_i = upper_i * (255 - raw) / 255, in ACT order
        assert np.allclose(q, [UPPER[n] * (255 - raw) / 255 for n in ACT], atol=1e-15)
        assert PMAP.to_raw(q) == (raw,) * 7  # raw -> rad -> raw is exact


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7))
def test_round_trip_within_half_a_raw_step(fractions: list[float]) -> None:
    q = np.array([f * UPPER[n] for f, n in zip(fractions, ACT, strict=True)])
    back = PMAP.from_raw(PMAP.to_raw(q))
    step = np.array([UPPER[n] / 255 for n in ACT])
    assert np.all(np.abs(back - q) <= step / 2 + 1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-100.0, 100.0), min_size=7, max_size=7))
def test_out_of_range_angles_clamp(values: list[float]) -> None:
    q = np.array(values)
    raw = PMAP.to_raw(q)
    clamped = np.clip(q, 0.0, [UPPER[n] for n in ACT])
    assert raw == PMAP.to_raw(clamped)
    assert all(0 <= r <= 255 for r in raw)


def test_out_of_range_raw_clamps_and_bad_input_raises() -> None:
    assert np.array_equal(PMAP.from_raw([-20] * 7), [UPPER[n] for n in ACT])
    assert np.array_equal(PMAP.from_raw([400] * 7), np.zeros(7))
    for bad in (math.nan, math.inf, -math.inf):
        q = np.zeros(7)
        q[3] = bad
        with pytest.raises(ValueError, match="finite"):
            PMAP.to_raw(q)
    with pytest.raises(ValueError, match="7"):
        PMAP.to_raw(np.zeros(6))
    with pytest.raises(ValueError, match="7"):
        PMAP.from_raw([0] * 8)


def test_raw_decreases_as_the_hand_closes() -> None:
    qs = np.linspace(0, UPPER["index_mcp_pitch"], 50)
    raws = [PMAP.to_raw([0, 0, 0, v, 0, 0, 0])[2] for v in qs]
    assert all(a >= b for a, b in itertools.pairwise(raws)) and raws[-1] == 0


def test_current_limit_units() -> None:
    assert current_ma_to_raw(1657.5) == 255 and current_ma_to_raw(5000) == 255
    assert current_ma_to_raw(-3) == 0 and current_ma_to_raw(6.5 * 100) == 100
    assert raw_to_current_ma(255) == pytest.approx(1657.5)
    with pytest.raises(ValueError):
        current_ma_to_raw(math.nan)
