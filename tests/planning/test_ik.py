"""The per-finger DLS IK (eq. 16): reaching forward-kinematics targets from random starts,
nearest points for unreachable targets checked against a brute-force scan of each finger's
joint space, the step bound, the thumb's orientation term, the time budget and bad input."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import load_settings, urdf_path
from config.o7 import FINGERS, TIP_FRAMES
from planning.hand_model import HandModel
from planning.ik import IKResult, prepare, solve_finger

MODELS = {side: HandModel.from_urdf(urdf_path(side)) for side in ("left", "right")}
SETTINGS = load_settings()
IK = SETTINGS.planning.ik
W_THETA = SETTINGS.planning.scoring.w_theta
ACCURACY_M = 0.5e-3  # what the tests demand of a fingertip; the solver's tolerance is 0.1 mm
# How a solve that did not reach begins its reason: proven out of reach, or (rarely, when the
# table cannot prove it) the best start ran out of iterations. Both say how far the tip is.
GAVE_UP = ("unreachable", "not reached within")

UNIT7 = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7)
SIDES = st.sampled_from(["left", "right"])
ANY_FINGER = st.sampled_from(FINGERS)
UNIT_VECTOR = (
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: v / np.linalg.norm(v))
)


def q_of(model: HandModel, fractions: list[float]) -> np.ndarray:
    return model.lower_act + np.asarray(fractions) * (model.upper_act - model.lower_act)


def tip(model: HandModel, finger: str, q: np.ndarray) -> np.ndarray:
    return model.frame_position(q, TIP_FRAMES[finger]).copy()


def others(model: HandModel, finger: str) -> list[int]:
    return [i for i in range(7) if i not in model.fingers[finger].actuated_index]


def angle_between(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(Ra.T @ Rb) - 1.0) / 2.0)))


@dataclasses.dataclass(frozen=True)
class Scan:
    """A dense brute-force sample of one finger's reachable fingertips, independent of the
    solver: `points` (N, 3), and `slack_m`, how far any reachable tip can lie from the
    nearest sample (half a cell per joint times that joint's fastest tip speed, plus 20 %)."""

    points: np.ndarray
    slack_m: float

    def nearest_m(self, target: np.ndarray) -> float:
        return float(np.sqrt(((self.points - target) ** 2).sum(axis=1).min()))


@functools.cache
def scan(side: str, finger: str) -> Scan:
    m = MODELS[side]
    chain = m.fingers[finger]
    shape = (41, 61, 21) if chain.dof == 3 else (4001,)
    axes = [
        np.linspace(a, b, n)
        for a, b, n in zip(chain.lower_rad, chain.upper_rad, shape, strict=True)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, chain.dof)
    q = m.neutral()
    points = np.empty((len(grid), 3))
    speed = np.zeros(chain.dof)
    for i, g in enumerate(grid):
        q[list(chain.actuated_index)] = g
        points[i] = tip(m, finger, q)
        if i % 7 == 0:
            speed = np.maximum(speed, np.linalg.norm(m.finger_jacobian(q, finger), axis=0))
    cell = np.array([(a[-1] - a[0]) / (len(a) - 1) for a in axes])
    return Scan(points, float(0.5 * np.sum(cell * speed) * 1.2))


def check_result(
    m: HandModel, finger: str, q_start: np.ndarray, r: IKResult, target: np.ndarray
) -> None:
    """What every answer must satisfy: joint limits, only the finger's joints changed, and
    errors and reason that tell the truth about the returned configuration."""
    assert r.finger == finger
    assert r.q_act.shape == (7,) and not r.q_act.flags.writeable
    assert m.within_limits(r.q_act, tol=0.0)
    assert np.array_equal(r.q_act[others(m, finger)], q_start[others(m, finger)])
    err = float(np.linalg.norm(tip(m, finger, r.q_act) - target))
    assert r.position_error_m == pytest.approx(err, abs=1e-12)
    assert r.reached == (err <= IK.tolerance_m)
    assert f"{err * 1e3:.3f} mm" in r.reason


# ----------------------------------------------------------------------------------------------
# Reachable targets.


@settings(max_examples=250, deadline=None)
@given(SIDES, ANY_FINGER, UNIT7, UNIT7)
def test_reaches_forward_kinematics_targets_from_random_starts(
    side: str, finger: str, goal: list[float], start: list[float]
) -> None:
    m = MODELS[side]
    target = tip(m, finger, q_of(m, goal))
    q_start = q_of(m, start)
    r = solve_finger(m, finger, target, q_start, IK)
    check_result(m, finger, q_start, r, target)
    assert r.reached, r.reason
    assert r.reason.startswith("reached")
    assert r.position_error_m <= ACCURACY_M
    assert r.orientation_error_rad is None


def test_start_outside_the_limits_is_clamped_and_other_joints_are_left_alone() -> None:
    m = MODELS["left"]
    q_start = m.upper_act + 0.3  # every joint out of range, the thumb's too
    target = tip(m, "thumb", q_of(m, [0.4] * 7))
    r = solve_finger(m, "thumb", target, q_start, IK)
    assert r.reached
    assert np.all(r.q_act[:3] >= m.lower_act[:3]) and np.all(r.q_act[:3] <= m.upper_act[:3])
    assert np.array_equal(r.q_act[3:], q_start[3:])


def test_is_deterministic_and_prepare_changes_nothing_but_when() -> None:
    fresh = HandModel.from_urdf(urdf_path("right"))
    prepare(fresh)  # builds the per-finger tables up front, as a worker's warm-up would
    m = MODELS["right"]
    target = tip(m, "thumb", q_of(m, [0.3, 0.9, 0.6, 0, 0, 0, 0])) + [0.0, 0.0, 0.01]
    a = solve_finger(m, "thumb", target, m.neutral(), IK)
    b = solve_finger(m, "thumb", target, m.neutral(), IK)
    c = solve_finger(fresh, "thumb", target, m.neutral(), IK)
    assert np.array_equal(a.q_act, b.q_act) and a.reason == b.reason
    assert np.array_equal(a.q_act, c.q_act) and a.reason == c.reason


# ----------------------------------------------------------------------------------------------
# Unreachable targets: the nearest reachable point, against the brute-force scan.


@settings(max_examples=80, deadline=None)
@given(SIDES, ANY_FINGER, st.integers(0, 5), UNIT7, st.floats(0.01, 0.05), UNIT7)
def test_targets_beyond_the_workspace_give_the_nearest_reachable_point(
    side: str, finger: str, face: int, spot: list[float], beyond_m: float, start: list[float]
) -> None:
    """A target on a face of the reachable set's bounding box grown by 1-5 cm (e.g. 5 cm
    outside) is at least that far from every reachable fingertip."""
    m = MODELS[side]
    s = scan(side, finger)
    lo = s.points.min(axis=0) - s.slack_m - beyond_m
    hi = s.points.max(axis=0) + s.slack_m + beyond_m
    target = lo + np.asarray(spot[:3]) * (hi - lo)
    target[face % 3] = (lo, hi)[face // 3][face % 3]
    q_start = q_of(m, start)
    r = solve_finger(m, finger, target, q_start, IK)
    check_result(m, finger, q_start, r, target)
    assert not r.reached
    assert r.reason.startswith(GAVE_UP), r.reason
    assert beyond_m <= r.position_error_m <= s.nearest_m(target) + ACCURACY_M


@settings(max_examples=150, deadline=None)
@given(SIDES, ANY_FINGER, UNIT7, UNIT_VECTOR, st.floats(0.0, 0.05), UNIT7)
def test_offset_targets_give_the_nearest_reachable_point(
    side: str,
    finger: str,
    goal: list[float],
    direction: np.ndarray,
    offset_m: float,
    start: list[float],
) -> None:
    """A fingertip moved 0-5 cm in any direction: reachable or not, the answer is no farther
    than the brute-force nearest (+0.5 mm), and `reached` agrees with the scan."""
    m = MODELS[side]
    s = scan(side, finger)
    target = tip(m, finger, q_of(m, goal)) + offset_m * direction
    q_start = q_of(m, start)
    r = solve_finger(m, finger, target, q_start, IK)
    check_result(m, finger, q_start, r, target)
    nearest = s.nearest_m(target)
    assert r.position_error_m <= nearest + ACCURACY_M
    if nearest <= IK.tolerance_m:
        assert r.reached, r.reason
    if nearest - s.slack_m > IK.tolerance_m:  # no reachable tip within tolerance at all
        assert not r.reached and r.reason.startswith(GAVE_UP), r.reason


# ----------------------------------------------------------------------------------------------
# Steps, orientation, budget.


@settings(max_examples=120, deadline=None)
@given(
    SIDES,
    ANY_FINGER,
    UNIT7,
    UNIT7,
    st.sampled_from([0.01, 0.05, IK.max_step_rad]),
    st.sampled_from([0.0, 0.03]),
    st.booleans(),
)
def test_no_iteration_moves_a_joint_more_than_max_step(
    side: str,
    finger: str,
    goal: list[float],
    start: list[float],
    max_step: float,
    offset_m: float,
    with_rotation: bool,
) -> None:
    m = MODELS[side]
    ik = dataclasses.replace(IK, max_step_rad=max_step)
    T = m.frame_pose(q_of(m, goal), TIP_FRAMES[finger]).copy()
    target = T[:3, 3] + [offset_m, 0.0, 0.0]
    q_start = q_of(m, start)
    extra = {"target_rotation": T[:3, :3], "w_theta": 1e-3} if with_rotation else {}
    r = solve_finger(m, finger, target, q_start, ik, trace=True, **extra)
    assert r.trace, "trace=True records every start"
    for rows in r.trace:
        assert rows.ndim == 2 and rows.shape[1] == 7 and len(rows) >= 1
        assert np.all(rows >= m.lower_act - 1e-12) and np.all(rows <= m.upper_act + 1e-12)
        assert np.all(rows[:, others(m, finger)] == q_start[others(m, finger)])
        steps = np.abs(np.diff(rows, axis=0))
        assert steps.size == 0 or steps.max() <= max_step + 1e-12
    assert any(np.array_equal(rows[-1], r.q_act) for rows in r.trace)
    assert not solve_finger(m, finger, target, q_start, ik, **extra).trace


@settings(max_examples=80, deadline=None)
@given(SIDES, UNIT7, UNIT7, st.sampled_from([W_THETA, 1e-3, 1e-2]))
def test_thumb_meets_a_reachable_pose_with_the_orientation_term(
    side: str, goal: list[float], start: list[float], w_theta: float
) -> None:
    """The thumb's tip position is reached by several configurations; with w_theta > 0 the
    solver picks the one whose orientation matches the target's (eq. 16)."""
    m = MODELS[side]
    T = m.frame_pose(q_of(m, goal), "thumb_tip").copy()
    q_start = q_of(m, start)
    r = solve_finger(m, "thumb", T[:3, 3], q_start, IK, target_rotation=T[:3, :3], w_theta=w_theta)
    check_result(m, "thumb", q_start, r, T[:3, 3])
    assert r.reached, r.reason
    got = m.frame_pose(r.q_act, "thumb_tip")[:3, :3]
    assert r.orientation_error_rad == pytest.approx(angle_between(got, T[:3, :3]), abs=1e-6)
    assert r.orientation_error_rad < 0.05


def test_orientation_is_reported_but_not_solved_where_it_cannot_act() -> None:
    m = MODELS["left"]
    T = m.frame_pose(q_of(m, [0.5] * 7), "index_tip").copy()
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]) @ T[:3, :3]  # 90 degrees off
    r = solve_finger(m, "index", T[:3, 3], m.neutral(), IK, target_rotation=R, w_theta=1.0)
    assert r.reached and r.orientation_error_rad == pytest.approx(math.pi / 2, abs=1e-6)
    assert "curl finger" in r.reason
    r = solve_finger(
        m,
        "thumb",
        tip(m, "thumb", q_of(m, [0.5] * 7)),
        m.neutral(),
        IK,
        target_rotation=R,
        w_theta=0.0,
    )
    assert r.reached and r.orientation_error_rad is not None and "w_theta is 0" in r.reason


def test_time_budget_stops_the_solve_on_an_injected_clock() -> None:
    m = MODELS["left"]
    ticks = iter(range(0, 10**12, 1_000_000))  # every reading 1 ms later than the last
    target = tip(m, "thumb", m.upper_act)
    slow = dataclasses.replace(IK, max_step_rad=0.01)  # 100 steps away from the start
    r = solve_finger(
        m, "thumb", target, m.neutral(), slow, budget_ms=3.0, clock=lambda: next(ticks)
    )
    assert not r.reached and r.reason.startswith("time budget exhausted"), r.reason
    assert r.iterations <= 3 and m.within_limits(r.q_act, tol=0.0)
    assert np.array_equal(r.q_act[3:], m.neutral()[3:])
    free = solve_finger(m, "thumb", target, m.neutral(), IK, budget_ms=10_000.0)
    assert free.reached


# ----------------------------------------------------------------------------------------------
# Bad input.


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"target_position_hand": [np.nan, 0.0, 0.1]}, "finite"),
        ({"target_position_hand": [np.inf, 0.0, 0.1]}, "finite"),
        ({"target_position_hand": [0.0, 0.1]}, "shape"),
        ({"q_start_act": np.full(7, np.nan)}, "finite"),
        ({"q_start_act": np.zeros(6)}, "shape"),
        ({"finger": "wrist"}, "unknown finger"),
        ({"target_rotation": np.full((3, 3), np.nan), "w_theta": 1e-4}, "finite"),
        ({"target_rotation": 2 * np.eye(3), "w_theta": 1e-4}, "rotation"),
        ({"target_rotation": -np.eye(3), "w_theta": 1e-4}, "rotation"),
        ({"w_theta": float("nan")}, "w_theta"),
        ({"w_theta": -1.0}, "w_theta"),
        ({"tolerance_m": 0.0}, "tolerance"),
        ({"budget_ms": float("nan")}, "budget"),
    ],
)
def test_bad_input_raises_value_error(kwargs: dict, match: str) -> None:
    m = MODELS["left"]
    args = {
        "finger": "thumb",
        "target_position_hand": np.array([0.05, 0.0, 0.12]),
        "q_start_act": m.neutral(),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        solve_finger(
            m,
            args.pop("finger"),
            args.pop("target_position_hand"),
            args.pop("q_start_act"),
            IK,
            **args,
        )
