"""Independent reference check of ``planning.hand_model.HandModel`` against the fact sheet.

Everything kinematic in this file is typed in from the public fact sheet
(``docs/linkerhand-o7.md``, section "Kinematics (O7 v3, left hand)" and the right-hand mirror
rule), not from the project's URDF generator or model code, so that it is an independent check.
Forward kinematics here is plain numpy with the URDF convention

    T_child = T_parent @ Trans(xyz) @ Rz(yaw) @ Ry(pitch) @ Rx(roll) @ Rot(axis, q)

and the root link ``hand_base_link`` at the identity.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config.paths import urdf_path
from planning.hand_model import HandModel

POS_TOL = 1e-9  # metres
ROT_TOL = 1e-9  # rotation-matrix entries
MIRROR_TOL = 1e-12  # the mirror is exact up to floating-point rounding

FINGERS = ("index", "middle", "ring", "pinky")

# --------------------------------------------------------------------------------------------
# The fact-sheet joint table, LEFT hand (O7 v3).
# Each row: joint, parent, child, xyz, rpy, axis, (lower, upper), mimic (master, multiplier)|None
# --------------------------------------------------------------------------------------------

_PIP_XYZ = (-0.0010861, 0.0, 0.035634)
_DIP_XYZ = (-0.0052857, 0.0, 0.025703)
_PIP_MULT = 1.3462
_DIP_MULT = 0.4615
_MCP_UPPER = 1.3607

_MCP_XYZ_LEFT = {
    "index": (0.0022097, -0.027177, 0.12685),
    "middle": (0.0022097, -0.0081771, 0.13185),
    "ring": (0.0022097, 0.010823, 0.12685),
    "pinky": (0.0022097, 0.029823, 0.12185),
}

_THUMB_CMC_PITCH_UPPER = 0.5146
_THUMB_MCP_MULT = 1.3898
_THUMB_IP_MULT = 1.5085
_THUMB_IP_XYZ = (-0.00017064, 0.0, 0.038665)


def _left_joint_table() -> list[dict]:
    rows = [
        dict(
            name="thumb_cmc_roll",
            parent="hand_base_link",
            child="thumb_metacarpals_base1",
            xyz=(-0.0116, -0.018174, 0.061651),
            rpy=(0.0, 0.0, 0.0),
            axis=(-1.0, 0.0, 0.0),
            limits=(0.0, 1.1339),
            mimic=None,
        ),
        dict(
            name="thumb_cmc_yaw",
            parent="thumb_metacarpals_base1",
            child="thumb_metacarpals_base2",
            xyz=(0.0358, 0.00065771, 0.0001518),
            rpy=(0.22683, 0.0, 0.0),
            axis=(0.0, 0.0, 1.0),
            limits=(0.0, 1.9189),
            mimic=None,
        ),
        dict(
            name="thumb_cmc_pitch",
            parent="thumb_metacarpals_base2",
            child="thumb_metacarpals",
            xyz=(0.00456, -0.015168, -0.0019302),
            rpy=(0.0, -0.9163, 1.8628),
            axis=(0.0, 1.0, 0.0),
            limits=(0.0, _THUMB_CMC_PITCH_UPPER),
            mimic=None,
        ),
        dict(
            name="thumb_mcp",
            parent="thumb_metacarpals",
            child="thumb_proximal",
            xyz=(0.0061722, 0.0, 0.047968),
            rpy=(0.0, 0.0, 0.0),
            axis=(0.0, 1.0, 0.0),
            limits=(0.0, 0.7152),
            mimic=("thumb_cmc_pitch", _THUMB_MCP_MULT),
        ),
        dict(
            name="thumb_ip",
            parent="thumb_proximal",
            child="thumb_distal",
            xyz=_THUMB_IP_XYZ,
            rpy=(0.0, 0.0, 0.0),
            axis=(0.0, 1.0, 0.0),
            limits=(0.0, 0.7763),
            mimic=("thumb_cmc_pitch", _THUMB_IP_MULT),
        ),
    ]
    for f in FINGERS:
        rows += [
            dict(
                name=f"{f}_mcp_pitch",
                parent="hand_base_link",
                child=f"{f}_proximal",
                xyz=_MCP_XYZ_LEFT[f],
                rpy=(0.0, 0.0, 0.0),
                axis=(0.0, 1.0, 0.0),
                limits=(0.0, _MCP_UPPER),
                mimic=None,
            ),
            dict(
                name=f"{f}_pip",
                parent=f"{f}_proximal",
                child=f"{f}_middle",
                xyz=_PIP_XYZ,
                rpy=(0.0, 0.0, 0.0),
                axis=(0.0, 1.0, 0.0),
                limits=(0.0, 1.8317),
                mimic=(f"{f}_mcp_pitch", _PIP_MULT),
            ),
            dict(
                name=f"{f}_dip",
                parent=f"{f}_middle",
                child=f"{f}_distal",
                xyz=_DIP_XYZ,
                rpy=(0.0, 0.0, 0.0),
                axis=(0.0, 1.0, 0.0),
                limits=(0.0, 0.628),
                mimic=(f"{f}_mcp_pitch", _DIP_MULT),
            ),
        ]
    return rows


def _right_joint_table() -> list[dict]:
    """The fact-sheet mirror rule, applied row by row to the left table.

    y offsets negated; thumb_cmc_roll axis +x; thumb_cmc_yaw rpy (-0.22683, 0, 0) with axis
    (0, 0, -1); thumb_cmc_pitch rpy (0, -0.9163, -1.8628). Everything else unchanged.
    """
    rows = []
    for row in _left_joint_table():
        r = dict(row)
        x, y, z = row["xyz"]
        r["xyz"] = (x, -y, z)
        if r["name"] == "thumb_cmc_roll":
            r["axis"] = (1.0, 0.0, 0.0)
        elif r["name"] == "thumb_cmc_yaw":
            r["rpy"] = (-0.22683, 0.0, 0.0)
            r["axis"] = (0.0, 0.0, -1.0)
        elif r["name"] == "thumb_cmc_pitch":
            r["rpy"] = (0.0, -0.9163, -1.8628)
        rows.append(r)
    return rows


JOINT_TABLE = {"left": _left_joint_table(), "right": _right_joint_table()}

ACTUATED = (
    "thumb_cmc_roll",
    "thumb_cmc_yaw",
    "thumb_cmc_pitch",
    "index_mcp_pitch",
    "middle_mcp_pitch",
    "ring_mcp_pitch",
    "pinky_mcp_pitch",
)
ACT_LOWER = np.zeros(7)
ACT_UPPER = np.array([1.1339, 1.9189, 0.5146, 1.3607, 1.3607, 1.3607, 1.3607])

ALL_JOINTS = tuple(row["name"] for row in JOINT_TABLE["left"])
LINKS = tuple(row["child"] for row in JOINT_TABLE["left"])

# Fingertips: fixed frames with the orientation of their distal link.
_FINGER_TIP_LEFT = (-0.0147, 0.0043, 0.0225)
# Fact sheet: the thumb tip lies "the same distance beyond the thumb's IP joint" as the finger
# tip offset lies beyond the DIP joint, i.e. |(-0.0147, 0.0043, 0.0225)| = 0.0272182... m
# ("about 27 mm"; 0.0272 is that length rounded to 0.1 mm, 18 um short).
_THUMB_TIP_DIST = float(np.sqrt(0.0147**2 + 0.0043**2 + 0.0225**2))


def _tip_offsets(hand: str) -> dict[str, tuple[str, np.ndarray]]:
    sign = 1.0 if hand == "left" else -1.0
    x, y, z = _FINGER_TIP_LEFT
    tips = {f"{f}_tip": (f"{f}_distal", np.array([x, sign * y, z])) for f in FINGERS}
    v = np.array(_THUMB_IP_XYZ)
    tips["thumb_tip"] = ("thumb_distal", _THUMB_TIP_DIST * v / np.linalg.norm(v))
    return tips


TIPS = ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip")
FRAMES = LINKS + TIPS

# --------------------------------------------------------------------------------------------
# Plain-numpy forward kinematics.
# --------------------------------------------------------------------------------------------


def _trans(xyz) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = xyz
    return T


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[1, 1], T[1, 2], T[2, 1], T[2, 2] = c, -s, s, c
    return T


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[0, 0], T[0, 1], T[1, 0], T[1, 1] = c, -s, s, c
    return T


def _rot_axis(axis, q: float) -> np.ndarray:
    """Rodrigues rotation about a (normalised) axis."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(q) * K + (1.0 - np.cos(q)) * (K @ K)
    return T


def ref_full_q(hand: str, q_act: np.ndarray) -> dict[str, float]:
    q = {name: float(v) for name, v in zip(ACTUATED, q_act, strict=True)}
    for row in JOINT_TABLE[hand]:
        if row["mimic"] is not None:
            master, mult = row["mimic"]
            q[row["name"]] = mult * q[master]
    return q


def ref_poses(hand: str, q_act: np.ndarray) -> dict[str, np.ndarray]:
    """hand_T_frame for every link and tip frame of the reference model."""
    q = ref_full_q(hand, q_act)
    poses = {"hand_base_link": np.eye(4)}
    for row in JOINT_TABLE[hand]:  # rows are listed parents-first
        roll, pitch, yaw = row["rpy"]
        poses[row["child"]] = (
            poses[row["parent"]]
            @ _trans(row["xyz"])
            @ _rz(yaw)
            @ _ry(pitch)
            @ _rx(roll)
            @ _rot_axis(row["axis"], q[row["name"]])
        )
    for tip, (parent, offset) in _tip_offsets(hand).items():
        poses[tip] = poses[parent] @ _trans(offset)
    return poses


# --------------------------------------------------------------------------------------------
# Fixtures and strategies.
# --------------------------------------------------------------------------------------------


@functools.cache
def _model(hand: str) -> HandModel:
    return HandModel.from_urdf(urdf_path(hand))


HANDS = ("left", "right")


@st.composite
def q_act_within_limits(draw) -> np.ndarray:
    u = np.array([draw(st.floats(0.0, 1.0, allow_nan=False)) for _ in ACTUATED])
    return ACT_LOWER + u * (ACT_UPPER - ACT_LOWER)


def _assert_pose_close(got, want, what: str) -> None:
    got = np.asarray(got, dtype=float)
    assert got.shape == (4, 4), f"{what}: shape {got.shape}"
    dp = np.abs(got[:3, 3] - want[:3, 3]).max()
    dr = np.abs(got[:3, :3] - want[:3, :3]).max()
    assert dp <= POS_TOL, f"{what}: position {got[:3, 3]} vs reference {want[:3, 3]} ({dp:.3g} m)"
    assert dr <= ROT_TOL, f"{what}: rotation differs by {dr:.3g}\n{got[:3, :3]}\nvs\n{want[:3, :3]}"
    assert np.allclose(got[3], [0.0, 0.0, 0.0, 1.0], atol=0.0, rtol=0.0), f"{what}: last row"


# --------------------------------------------------------------------------------------------
# Tests.
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("hand", HANDS)
def test_actuated_names_and_limits_match_fact_sheet(hand):
    m = _model(hand)
    assert tuple(m.actuated_joint_names) == ACTUATED
    np.testing.assert_allclose(np.asarray(m.lower_act, dtype=float), ACT_LOWER, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(m.upper_act, dtype=float), ACT_UPPER, rtol=0, atol=1e-12)


@pytest.mark.parametrize("hand", HANDS)
@settings(max_examples=100, deadline=None, database=None)
@given(q_act=q_act_within_limits())
def test_frame_poses_match_reference_fk(hand, q_act):
    m = _model(hand)
    want = ref_poses(hand, q_act)
    for frame in FRAMES:
        _assert_pose_close(m.frame_pose(q_act, frame), want[frame], f"{hand} {frame} q={q_act}")


@pytest.mark.parametrize("hand", HANDS)
@settings(max_examples=100, deadline=None, database=None)
@given(q_act=q_act_within_limits())
def test_full_q_applies_mimic_coupling(hand, q_act):
    got = dict(_model(hand).full_q_by_name(q_act))
    assert set(got) == set(ALL_JOINTS)
    want = ref_full_q(hand, q_act)
    for name in ALL_JOINTS:
        err = abs(float(got[name]) - want[name])
        assert err <= 1e-12, f"{hand} {name}: {got[name]} vs {want[name]}"
    # The same, spelled out directly from the fact sheet.
    assert abs(float(got["thumb_mcp"]) - 1.3898 * q_act[2]) <= 1e-12
    assert abs(float(got["thumb_ip"]) - 1.5085 * q_act[2]) <= 1e-12
    for i, f in enumerate(FINGERS):
        assert abs(float(got[f"{f}_mcp_pitch"]) - q_act[3 + i]) <= 1e-12
        assert abs(float(got[f"{f}_pip"]) - 1.3462 * q_act[3 + i]) <= 1e-12
        assert abs(float(got[f"{f}_dip"]) - 0.4615 * q_act[3 + i]) <= 1e-12


@settings(max_examples=100, deadline=None, database=None)
@given(q_act=q_act_within_limits())
def test_left_and_right_models_are_exact_mirrors(q_act):
    left, right = _model("left"), _model("right")
    M = np.diag([1.0, -1.0, 1.0])
    for frame in FRAMES:
        L = np.asarray(left.frame_pose(q_act, frame), dtype=float)
        R = np.asarray(right.frame_pose(q_act, frame), dtype=float)
        dp = np.abs(R[:3, 3] - M @ L[:3, 3]).max()
        assert dp <= MIRROR_TOL, f"{frame}: right {R[:3, 3]} vs mirrored left {M @ L[:3, 3]}"
        # Orientation mirrors too: R_right = M R_left M (a rotation, since det(M)^2 = 1).
        dr = np.abs(R[:3, :3] - M @ L[:3, :3] @ M).max()
        assert dr <= MIRROR_TOL, f"{frame}: orientation is not the mirror ({dr:.3g})"


@pytest.mark.parametrize("hand", HANDS)
def test_root_is_identity(hand):
    q = np.zeros(7)
    np.testing.assert_array_equal(
        np.asarray(_model(hand).frame_pose(q, "hand_base_link"), dtype=float), np.eye(4)
    )


@pytest.mark.parametrize("hand", HANDS)
def test_index_tip_at_zero_is_sum_of_offsets(hand):
    s = 1.0 if hand == "left" else -1.0
    want = np.array(
        [
            0.0022097 - 0.0010861 - 0.0052857 - 0.0147,
            s * (-0.027177 + 0.0043),
            0.12685 + 0.035634 + 0.025703 + 0.0225,
        ]
    )
    got = np.asarray(_model(hand).frame_pose(np.zeros(7), "index_tip"), dtype=float)
    np.testing.assert_allclose(got[:3, 3], want, rtol=0, atol=POS_TOL)
    np.testing.assert_allclose(got[:3, :3], np.eye(3), rtol=0, atol=ROT_TOL)
    # And the reference FK agrees with the hand sum (guards the reference itself).
    np.testing.assert_allclose(ref_poses(hand, np.zeros(7))["index_tip"][:3, 3], want, atol=1e-15)


@pytest.mark.parametrize("hand", HANDS)
def test_index_middle_hand_computed_at_bent_mcp(hand):
    """A +y rotation by a maps (x, z) to (x cos a + z sin a, -x sin a + z cos a)."""
    a = 1.0
    q = np.array([0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0])
    s = 1.0 if hand == "left" else -1.0
    px, pz = -0.0010861, 0.035634
    want = np.array(
        [
            0.0022097 + px * np.cos(a) + pz * np.sin(a),
            s * -0.027177,
            0.12685 - px * np.sin(a) + pz * np.cos(a),
        ]
    )
    got = np.asarray(_model(hand).frame_pose(q, "index_middle"), dtype=float)
    np.testing.assert_allclose(got[:3, 3], want, rtol=0, atol=POS_TOL)
    np.testing.assert_allclose(ref_poses(hand, q)["index_middle"][:3, 3], want, atol=1e-15)


@pytest.mark.parametrize("hand", HANDS)
def test_thumb_tip_distance_beyond_ip(hand):
    """thumb_tip sits |finger tip offset| (27.22 mm) from the thumb IP joint."""
    rng = np.random.default_rng(7)
    m = _model(hand)
    for _ in range(20):
        q = ACT_LOWER + rng.random(7) * (ACT_UPPER - ACT_LOWER)
        ip = np.asarray(m.frame_pose(q, "thumb_distal"), dtype=float)[:3, 3]
        tip = np.asarray(m.frame_pose(q, "thumb_tip"), dtype=float)[:3, 3]
        assert abs(np.linalg.norm(tip - ip) - 0.0272182) <= 1e-7
