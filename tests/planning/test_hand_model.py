"""The hand model's Jacobians, couplings and chains, checked against finite differences,
the fact sheet's multipliers and pybullet's forward kinematics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from config import urdf_path
from planning.hand_model import HandModel

MULTIPLIERS = {"thumb_mcp": ("thumb_cmc_pitch", 1.3898), "thumb_ip": ("thumb_cmc_pitch", 1.5085)}
for _f in ("index", "middle", "ring", "pinky"):
    MULTIPLIERS[f"{_f}_pip"] = (f"{_f}_mcp_pitch", 1.3462)
    MULTIPLIERS[f"{_f}_dip"] = (f"{_f}_mcp_pitch", 0.4615)

MODELS = {side: HandModel.from_urdf(urdf_path(side)) for side in ("left", "right")}
UNIT = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7)


def q_of(model: HandModel, fractions: list[float]) -> np.ndarray:
    return model.lower_act + np.asarray(fractions) * (model.upper_act - model.lower_act)


@pytest.mark.parametrize("side", ["left", "right"])
def test_side_and_dimensions(side: str) -> None:
    m = MODELS[side]
    assert m.side == side
    assert m.model.nq == 17 and len(m.actuated_joint_names) == 7
    assert {f: c.dof for f, c in m.fingers.items()} == {
        "thumb": 3,
        "index": 1,
        "middle": 1,
        "ring": 1,
        "pinky": 1,
    }
    assert m.fingers["index"].joints == ("index_mcp_pitch", "index_pip", "index_dip")
    assert m.fingers["index"].links == ("index_proximal", "index_middle", "index_distal")
    assert m.fingers["thumb"].links[-1] == "thumb_distal"
    assert m.fingers["thumb"].upper_rad == (1.1339, 1.9189, 0.5146)


@settings(max_examples=40, deadline=None)
@given(UNIT, st.sampled_from(["left", "right"]))
def test_mimic_joints_follow_their_multipliers(fr: list[float], side: str) -> None:
    m = MODELS[side]
    q = q_of(m, fr)
    full = m.full_q_by_name(q)
    for name, (master, mult) in MULTIPLIERS.items():
        assert full[name] == pytest.approx(mult * full[master], abs=1e-15)
    assert np.allclose(m.actuated_q(m.full_q(q)), q, atol=0)
    assert m.q_from_names(m.q_to_names(q)).tolist() == q.tolist()


def _rotation_delta(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation vector (hand axes) taking Ra to Rb."""
    return Rotation.from_matrix(Rb @ Ra.T).as_rotvec()


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.02, 0.98), min_size=7, max_size=7),
    st.sampled_from(["left", "right"]),
    st.sampled_from(
        [
            "thumb_tip",
            "index_tip",
            "middle_tip",
            "ring_tip",
            "pinky_tip",
            "thumb_proximal",
            "index_middle",
        ]
    ),
)
def test_jacobian_equals_finite_differences(fr: list[float], side: str, frame: str) -> None:
    m = MODELS[side]
    q = q_of(m, fr)
    J = m.frame_jacobian(q, frame)
    h = 1e-6
    for k in range(7):
        dq = np.zeros(7)
        dq[k] = h
        Tp, Tm = m.frame_pose(q + dq, frame), m.frame_pose(q - dq, frame)
        lin = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        ang = _rotation_delta(Tm[:3, :3], Tp[:3, :3]) / (2 * h)
        assert np.allclose(J[:3, k], lin, atol=1e-7), (frame, k)
        assert np.allclose(J[3:, k], ang, atol=1e-6), (frame, k)


def test_finger_jacobians_are_independent_of_other_fingers() -> None:
    m = MODELS["left"]
    q = q_of(m, [0.5] * 7)
    for finger, chain in m.fingers.items():
        J = m.fingertip_jacobian(q, finger)
        others = [i for i in range(7) if i not in chain.actuated_index]
        assert np.all(J[:, others] == 0.0), finger
        assert np.array_equal(m.finger_jacobian(q, finger), J[:, chain.actuated_index])
        assert np.linalg.norm(m.finger_jacobian(q, finger)) > 1e-3


def test_name_mapping_rejects_unknown_and_missing() -> None:
    m = MODELS["left"]
    names = m.q_to_names(m.neutral())
    with pytest.raises(KeyError, match="missing"):
        m.q_from_names({k: v for k, v in names.items() if k != "thumb_cmc_roll"})
    with pytest.raises(KeyError, match="unknown"):
        m.q_from_names({**names, "index_pip": 0.1})


def test_limits_clamp() -> None:
    m = MODELS["left"]
    q = m.clamp(np.full(7, 9.0))
    assert np.array_equal(q, m.upper_act) and m.within_limits(q)
    assert not m.within_limits(np.full(7, -0.1))


@pytest.mark.parametrize("side", ["left", "right"])
def test_forward_kinematics_agrees_with_pybullet(side: str) -> None:
    """pybullet parses the same URDF with its own importer and computes FK its own way."""
    import pybullet as pb

    m = MODELS[side]
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(urdf_path(side)), useFixedBase=True, physicsClientId=cid)
        index = {
            pb.getJointInfo(body, i, physicsClientId=cid)[12].decode(): i
            for i in range(pb.getNumJoints(body, physicsClientId=cid))
        }
        joint_of = {
            pb.getJointInfo(body, i, physicsClientId=cid)[1].decode(): i
            for i in range(pb.getNumJoints(body, physicsClientId=cid))
        }
        rng = np.random.default_rng(7)
        for _ in range(25):
            q = rng.uniform(m.lower_act, m.upper_act)
            for name, value in m.full_q_by_name(q).items():
                pb.resetJointState(body, joint_of[name], value, physicsClientId=cid)
            poses = m.frame_poses(q)
            for link, i in index.items():
                state = pb.getLinkState(body, i, computeForwardKinematics=True, physicsClientId=cid)
                pos, quat = np.array(state[4]), state[5]
                assert np.allclose(poses[link][:3, 3], pos, atol=1e-6), link
                R = Rotation.from_quat(quat).as_matrix()
                assert np.allclose(poses[link][:3, :3], R, atol=1e-6), link
    finally:
        pb.disconnect(cid)
