"""The thumb's direct paths, checked in one batch for all its candidates.

Truth: an analytic cylinder in the hand frame (`service.eval.truth.object_sdf`) against the
thumb's URDF capsules posed by FK (`tests.planning.test_closing.capsule_gap`), and, for the
batching itself, the planner's state check evaluated one state at a time on the edge check's
own grid (no bisection, no batch)."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planning.finger_jobs import (
    THUMB,
    THUMB_BACK_OFF_MAX_RAD,
    THUMB_CLOSING_JOINT,
    THUMB_EDGE_RESOLUTION_RAD,
    FingerJob,
    direct_thumb_paths,
    run_finger_job,
    thumb_back_out,
    thumb_path,
    thumb_valid,
    with_direct_paths,
)
from tests.planning.test_closing import (
    MODEL,
    PARAMS,
    SETTINGS,
    STATE,
    capsule_gap,
    cylinder,
    problem,
)

IDX = list(MODEL.fingers[THUMB].actuated_index)
LINKS = MODEL.fingers[THUMB].links
CENTRE = np.asarray(SETTINGS.workspace.nominal_grasp_centre_m)
# The thumb's tip sweeps this cylinder at mid yaw (hand-model tip table, docs/benchmarks.md):
# set where the direct segments from the open thumb to some goals cross it and others do not.
PRIM, TRUTH = cylinder(CENTRE + np.array([0.04, -0.04, -0.01]), radius=0.02, height=0.08)
PROBLEM = problem(PRIM)
WORLD = STATE.world_for(PROBLEM)
VALID = thumb_valid(MODEL, STATE.probes[THUMB], WORLD, MODEL.neutral())


def goal_q(thumb: np.ndarray) -> np.ndarray:
    q = MODEL.neutral()
    q[IDX] = thumb
    return q


def free_on_the_grid(start: np.ndarray, goal: np.ndarray, valid=VALID) -> bool:
    """The segment's states THUMB_EDGE_RESOLUTION_RAD apart at most, ends included, each
    checked on its own by `valid` (the planner's state check)."""
    pieces = max(1, math.ceil(float(np.linalg.norm(goal - start)) / THUMB_EDGE_RESOLUTION_RAD))
    return all(
        bool(valid((start + (i / pieces) * (goal - start))[None])[0]) for i in range(pieces + 1)
    )


def truth_gap(start: np.ndarray, goal: np.ndarray, truth: dict = TRUTH) -> float:
    """The thumb capsules' smallest gap to the true cylinder along the segment (5 mrad
    apart)."""
    n = max(2, math.ceil(float(np.linalg.norm(goal - start)) / 0.005) + 1)
    return min(
        capsule_gap(goal_q(start + s * (goal - start)), truth, LINKS) for s in np.linspace(0, 1, n)
    )


thumb_states = st.lists(
    st.tuples(*(st.floats(float(MODEL.lower_act[j]), float(MODEL.upper_act[j])) for j in IDX)),
    min_size=1,
    max_size=12,
)


@settings(max_examples=15, deadline=None)
@given(thumb_states)
def test_the_batch_answers_as_each_segment_checked_on_its_own(goals: list[tuple]) -> None:
    """From the open thumb to any goals: a direct path exactly where the goal and every state
    of the edge check's grid are free, and then the two-state path itself."""
    start = MODEL.neutral()[IDX]
    thumbs = np.array(goals, dtype=np.float64)
    paths = direct_thumb_paths(
        MODEL,
        STATE.probes[THUMB],
        WORLD,
        MODEL.neutral(),
        [goal_q(g) for g in thumbs],
        clear_m=PARAMS.touch_tolerance_m,
    )
    assert len(paths) == len(thumbs)
    for g, path in zip(thumbs, paths, strict=True):
        assert (path is not None) == free_on_the_grid(start, g)
        if path is not None:
            assert np.allclose(path, [start, g])


def test_direct_paths_against_the_true_cylinder() -> None:
    """Goals over the thumb's joint box (seeded): every segment the capsules clear by 4 mm
    has its direct path, and none that cuts 2 mm into the true cylinder has one. The band
    between is the probes' margin: they meet the target's surface points as 1.5 mm balls 3 mm
    apart, so a segment 2 mm clear of the true surface can count as blocked (it did, once, in
    these 40). Both kinds must occur, or the cylinder is not where the test means it to be."""
    rng = np.random.default_rng(7)
    lo, hi = MODEL.lower_act[IDX], MODEL.upper_act[IDX]
    thumbs = lo + rng.uniform(size=(40, 3)) * (hi - lo)
    start = MODEL.neutral()[IDX]
    paths = direct_thumb_paths(
        MODEL,
        STATE.probes[THUMB],
        WORLD,
        MODEL.neutral(),
        [goal_q(g) for g in thumbs],
        clear_m=PARAMS.touch_tolerance_m,
    )
    clear = crossing = 0
    for g, path in zip(thumbs, paths, strict=True):
        gap = truth_gap(start, g)
        if gap > 0.004:
            clear += 1
            assert path is not None, (g, gap)
        elif gap < -0.002:
            crossing += 1
            assert path is None, (g, gap)
    assert clear >= 5 and crossing >= 5, (clear, crossing)


def test_a_thumb_resting_on_the_object_starts_its_direct_paths_backed_off() -> None:
    """After a failed closing the thumb rests in the object: each direct path goes first to
    where the closing joint, opened, frees it (the capsules clear of the true cylinder
    there), as `thumb_path` answers one goal at a time without a search."""
    start = None
    for yaw in np.linspace(
        MODEL.lower_act[THUMB_CLOSING_JOINT], MODEL.upper_act[THUMB_CLOSING_JOINT], 200
    ):
        q = MODEL.neutral()
        q[THUMB_CLOSING_JOINT] = yaw
        if capsule_gap(q, TRUTH, LINKS) < -0.002:
            start = q
            break
    assert start is not None, "the closing thumb never enters the cylinder"
    goals = [goal_q(MODEL.neutral()[IDX]), goal_q(np.array([0.3, 0.0, 0.2]))]
    batch = direct_thumb_paths(
        MODEL, STATE.probes[THUMB], WORLD, start, goals, clear_m=PARAMS.touch_tolerance_m
    )
    assert batch[0] is not None  # opening the thumb again is free once it is backed off
    for goal, path in zip(goals, batch, strict=True):
        one, _ = thumb_path(
            MODEL,
            STATE.probes[THUMB],
            WORLD,
            start,
            goal,
            SETTINGS.planning.rrt,
            0.0,
            0,
            clear_m=PARAMS.touch_tolerance_m,
        )
        assert (path is None) == (one is None)
        if path is None:
            continue
        assert np.allclose(path, one)
        assert np.allclose(path[0], start[IDX])
        backed = goal_q(path[1])
        assert backed[THUMB_CLOSING_JOINT] < start[THUMB_CLOSING_JOINT]
        assert capsule_gap(backed, TRUTH, LINKS) > 0.0


def _pressed_open_thumb(depth_m: float = 0.026):
    """The thumb open at its closing joint's lower limit, pitched 0.19 rad into a small
    cylinder set ahead of its tip (an approach halted on a touch, random_urdfs/641 #8): the
    start, and the cylinder (primitive, truth)."""
    tip = MODEL.fingers[THUMB].tip_frame

    def pitched(p: float) -> np.ndarray:
        q = MODEL.neutral()
        q[IDX[2]] = p
        return q

    start = pitched(0.19)
    ahead = MODEL.frame_position(start, tip) - MODEL.frame_position(pitched(0.17), tip)
    ahead /= np.linalg.norm(ahead)
    prim, truth = cylinder(
        MODEL.frame_position(start, tip) + depth_m * ahead, radius=0.012, height=0.04
    )
    return start, prim, truth


def test_an_open_thumb_pressed_on_the_object_backs_out_though_its_yaw_cannot() -> None:
    """Pressed 3.5 mm into the cylinder with its yaw already fully open, the thumb cannot
    back off along its yaw. Its path must first come out of the true cylinder, its capsules'
    gap never shrinking until they are clear (checked every 5 mrad), end clear of it, and
    stay clear after; the yaw stays open. Truth: the analytic cylinder against the thumb's
    capsules posed by FK."""
    start, prim, truth = _pressed_open_thumb()
    assert start[THUMB_CLOSING_JOINT] == MODEL.lower_act[THUMB_CLOSING_JOINT]
    assert -0.004 < capsule_gap(start, truth, LINKS) < -0.003  # pressed in, as meant
    path, why = thumb_path(
        MODEL,
        STATE.probes[THUMB],
        STATE.world_for(problem(prim)),
        start,
        MODEL.neutral(),
        SETTINGS.planning.rrt,
        0.0,  # no search: the back-out and the direct segment must do
        0,
        clear_m=PARAMS.touch_tolerance_m,
    )
    assert path is not None, why
    assert np.allclose(path[0], start[IDX]) and np.allclose(path[-1], MODEL.neutral()[IDX])
    yaw = IDX.index(THUMB_CLOSING_JOINT)
    assert path[1][yaw] == path[0][yaw]
    n = max(2, math.ceil(float(np.linalg.norm(path[1] - path[0])) / 0.005) + 1)
    gaps = np.array(
        [
            capsule_gap(goal_q(path[0] + s * (path[1] - path[0])), truth, LINKS)
            for s in np.linspace(0.0, 1.0, n)
        ]
    )
    clear = int(np.argmax(gaps > 0.0))
    assert gaps[-1] > 0.0 and np.all(gaps[clear:] > 0.0)
    assert np.all(np.diff(gaps[: clear + 1]) >= -1e-5), np.round(gaps, 5)
    for a, b in itertools.pairwise(path[1:]):
        assert truth_gap(a, b, truth) > 0.0


def test_the_back_out_is_each_clearance_its_own() -> None:
    """The same start in the same world asked twice, with 1 mm then 12 mm of clearance:
    each answer must clear the cylinder by its own clearance, and the first would not do
    for the second, so one answer kept for both (the memo keyed too coarsely) fails. Truth:
    the capsules' gap to the true cylinder, less the probes' 1.5 mm margin."""
    start, prim, truth = _pressed_open_thumb()
    world = STATE.world_for(problem(prim))

    def back_out(clear: float) -> np.ndarray:
        path, why = thumb_path(
            MODEL,
            STATE.probes[THUMB],
            world,
            start,
            MODEL.neutral(),
            SETTINGS.planning.rrt,
            0.0,
            0,
            clear_m=clear,
        )
        assert path is not None, why
        return goal_q(path[1])

    first = back_out(0.001)
    assert capsule_gap(first, truth, LINKS) > 0.001 - 0.0015
    assert capsule_gap(first, truth, LINKS) < 0.012 - 0.0015  # the first would not do
    assert capsule_gap(back_out(0.012), truth, LINKS) > 0.012 - 0.0015


@settings(max_examples=100, deadline=None)
@given(
    direction=st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: np.linalg.norm(v) > 0.2),
    half=st.floats(0.02, 0.2),
    depth=st.floats(0.0, 1.0),
    side=st.sampled_from([-1.0, 1.0]),
    clear=st.floats(0.0, 0.01),
    floor=st.sampled_from([np.inf, 0.015]),
    room=st.tuples(*[st.sampled_from([0.0, 0.1, 2.0])] * 6),
)
def test_a_back_out_never_goes_deeper_into_what_the_thumb_touches(
    direction, half, depth, side, clear, floor, room
) -> None:
    """A slab of joint space the start lies in, `depth` of the way from a face to its
    middle, read as a probe reads a part: exact, but -`floor` wherever it is deeper than
    that. When it is thin, the lattice's moves reach its far face as soon as its near one,
    and a move across it goes deeper first. Truth, analytic (the slab's true gap is exact and
    1-Lipschitz): along a back-out, densely sampled, the thumb is never deeper than at its
    start by more than half the check's step (what a check at that resolution can miss), its
    end is clear by more than `clear`, within the joint limits (`room` from the start on each
    side, 0 on a limit); a start as deep as the floor has none. With room to move, the
    nearer face is always in reach (0.6 * |n|_1 >= 0.6 along n), so one exists."""
    n = np.asarray(direction, dtype=float)
    n /= np.linalg.norm(n)
    start = np.zeros(3)
    offset = -side * half * (1.0 - depth)  # the start lies on `side` of the middle

    def truth(q: np.ndarray) -> np.ndarray:
        return np.abs(np.atleast_2d(q) @ n - offset) - half

    def read(q: np.ndarray) -> np.ndarray:
        return np.maximum(truth(q), -floor)[:, None]

    lower, upper = -np.asarray(room[:3]), np.asarray(room[3:])
    out = thumb_back_out(read, np.array([-floor]), start, lower, upper, clear)
    if truth(start)[0] <= -floor:
        assert out is None
        return
    if np.all(lower <= -2.0) and np.all(upper >= 2.0):
        assert out is not None
    if out is None:
        return
    along = truth(start + np.linspace(0.0, 1.0, 2001)[:, None] * (out - start))
    assert along.min() >= along[0] - THUMB_EDGE_RESOLUTION_RAD / 2 - 1e-9
    assert along[-1] > clear
    assert np.all(out >= lower - 1e-12) and np.all(out <= upper + 1e-12)
    assert np.abs(out - start).max() <= THUMB_BACK_OFF_MAX_RAD + 1e-9


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_the_back_out_is_the_nearest_move_that_clears(axis: int) -> None:
    """A thick slab across one joint's axis, the start 0.07 rad inside its face: the nearest
    move that clears it by 0.02 is that joint alone, 2 steps of 0.05 rad (0.10 > 0.09); every
    move with another joint in it is longer. Truth: arithmetic."""
    n = np.eye(3)[axis]

    def read(q: np.ndarray) -> np.ndarray:
        return (np.abs(np.atleast_2d(q) @ n - 0.33) - 0.4)[:, None]

    out = thumb_back_out(
        read, np.array([-np.inf]), np.zeros(3), -np.full(3, 2.0), np.full(3, 2.0), 0.02
    )
    assert out is not None
    assert np.allclose(out, -0.10 * n)


def test_a_back_out_that_frees_one_link_by_striking_another_is_none() -> None:
    """Two probes: one in the object, freed only by raising the first joint past 0.03; one
    clear, but with the table across that joint from 0.01 to 0.04 on its way. Every move
    that frees the first strikes the second on the way (the smallest gap over both probes
    still rises all along: -0.03, -0.013, -0.007, 0.01), so there is no back-out. Truth:
    arithmetic on the two fields."""

    def read(q: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(q)[:, 0]
        return np.stack([x - 0.03, np.abs(x - 0.025) - 0.015], axis=1)

    floor = np.full(2, -np.inf)
    lim = np.full(3, 2.0)
    assert thumb_back_out(read, floor, np.zeros(3), -lim, lim, 0.005) is None


def test_pre_shapes_behind_the_object_do_not_starve_the_free_ones() -> None:
    """A cylinder where the thumb's best-scored pre-shapes are reached only around it (their
    direct segments blocked) and lower-scored ones directly; the job's clock advances 1 ms at
    every reading, so each RRT* spends its share of the 40 ms in a few iterations, as searches
    for unreachable pre-shapes did on this machine. Every candidate whose direct segment is
    free must come back with it, and the capsules must clear the true cylinder along it.
    Before, the paths went in score order while time lasted: the searches spent the budget
    and the free candidates further down came back without one."""
    prim, truth = cylinder(CENTRE + np.array([0.03, -0.04, 0.0]))
    p = problem(prim)
    ticks = iter(np.arange(0.0, 1e3, 0.001))

    def clock() -> float:
        return float(next(ticks))

    params = dataclasses.replace(PARAMS, max_candidates=3)
    out = run_finger_job(STATE, FingerJob(THUMB, p, MODEL.neutral(), params, budget_s=0.04), clock)
    valid = thumb_valid(MODEL, STATE.probes[THUMB], STATE.world_for(p), MODEL.neutral())
    start = MODEL.neutral()[IDX]
    free = [free_on_the_grid(start, np.asarray(c.q_preshape)[IDX], valid) for c in out.candidates]
    # The scene is what the test means: the best-scored candidate's pre-shape is free but its
    # direct segment is not (so it takes a search), and a free one is scored below it.
    assert any(free) and not free[0], free
    assert bool(valid(np.asarray(out.candidates[0].q_preshape)[IDX][None])[0])
    for c, f in zip(out.candidates, free, strict=True):
        if f:
            assert c.path is not None and len(c.path) == 2
            goal = np.asarray(c.q_preshape)[IDX]
            assert truth_gap(start, goal, truth) > -3e-4
        elif c.path is not None:  # found by RRT*: free at 5 mrad steps by the capsules
            for a, b in itertools.pairwise(c.path):
                assert truth_gap(a, b, truth) > -3e-4


def test_a_goal_in_contact_has_no_direct_path_though_the_way_to_it_is_free() -> None:
    """The open thumb closed along its yaw, 1 mrad at a time, up to the first state the
    planner's check refuses (the capsules then within a few mm of the true cylinder): the
    segment there is free up to its end, and the end is not, so no path; one step short of it
    there is one."""
    q = MODEL.neutral()
    lo, hi = MODEL.lower_act[THUMB_CLOSING_JOINT], MODEL.upper_act[THUMB_CLOSING_JOINT]
    yaws = np.arange(q[THUMB_CLOSING_JOINT], hi, 0.001)
    states = np.repeat(q[IDX][None], len(yaws), axis=0)
    states[:, IDX.index(THUMB_CLOSING_JOINT)] = yaws
    refused = np.flatnonzero(~VALID(states))
    assert len(refused) and refused[0] > 0 and lo <= yaws[0]
    touch, before = goal_q(states[refused[0]]), goal_q(states[refused[0] - 1])
    assert -0.002 < capsule_gap(touch, TRUTH, LINKS) < 0.005
    paths = direct_thumb_paths(
        MODEL,
        STATE.probes[THUMB],
        WORLD,
        MODEL.neutral(),
        [touch, before],
        clear_m=PARAMS.touch_tolerance_m,
    )
    assert paths[0] is None
    assert paths[1] is not None and np.allclose(paths[1][-1], before[IDX])


def test_what_a_late_job_left_unchecked_the_selection_checks_in_one_batch() -> None:
    """The job's clock jumps a second at every reading, so its sweep spends the 40 ms and
    every candidate comes back without a path and unchecked (as a relaxed replan's 72
    postures did on a loaded machine). `with_direct_paths` then gives each whose direct
    segment is free on the edge check's grid that segment, clear of the true cylinder, and
    marks the others checked (blocked) without a path; a candidate checked already is
    returned as it is. The scene is the one where the best-scored pre-shape is reached only
    around the cylinder and lower-scored ones directly."""
    prim, truth = cylinder(CENTRE + np.array([0.03, -0.04, 0.0]))
    p = problem(prim)
    ticks = iter(np.arange(0.0, 1e6, 1.0))
    job = FingerJob(THUMB, p, MODEL.neutral(), PARAMS, budget_s=0.04)
    late = run_finger_job(STATE, job, lambda: float(next(ticks)))
    assert late.late and late.candidates
    assert all(c.path is None and not c.direct_checked for c in late.candidates)
    valid = thumb_valid(MODEL, STATE.probes[THUMB], STATE.world_for(p), MODEL.neutral())
    start = MODEL.neutral()[IDX]
    checked = with_direct_paths(STATE, job, late.candidates)
    free = [free_on_the_grid(start, np.asarray(c.q_preshape)[IDX], valid) for c in checked]
    assert any(free) and not all(free), free
    for before, c, f in zip(late.candidates, checked, free, strict=True):
        assert c.direct_checked and c.q_preshape is before.q_preshape
        if f:
            goal = np.asarray(c.q_preshape)[IDX]
            assert c.path is not None and np.allclose(c.path, [start, goal])
            assert truth_gap(start, goal, truth) > -3e-4
        else:
            assert c.path is None
    again = with_direct_paths(STATE, job, checked)
    assert all(a is b for a, b in zip(again, checked, strict=True))
