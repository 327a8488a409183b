"""A link that meets the target model where the hand is now may go on meeting it on its way
out (`GraspPlanner._check`'s `leaving` links): random_urdfs/641 after an approach stopped on
"contact on thumb before the grasp" had its thumb inside the model at the start of every
pre-shape path, and every set conflicted.

Truth: a box in the hand frame, as an analytic signed distance, and the hand's URDF capsules
posed by FK (`tests/planning/test_closing.capsule_gap`), independent of FCL."""

from __future__ import annotations

import pytest

from config import load_settings
from planning.planner import GraspPlanner
from tests.planning.test_closing import INDEX_JOINT, MODEL, box, capsule_gap, problem

SETTINGS = load_settings(env={})
INDEX_LINKS = MODEL.fingers["index"].links


@pytest.fixture(scope="module")
def planner() -> GraspPlanner:
    return GraspPlanner(
        SETTINGS.for_planning(),
        leaf_size=SETTINGS.perception.bvh_leaf_size,
        point_radius_m=SETTINGS.perception.voxel_size_m / 2,
    )


def box_on_the_open_index():
    """A box behind the open index (its dorsal side), 4 mm into its capsules; the index
    closed by 0.3 rad is 3 mm or more clear of it."""
    x = -0.05
    for _ in range(3):  # the gap is linear in x for a face-on box
        _, truth = box((x, -0.027, 0.2), (0.05, 0.015, 0.05))
        x += capsule_gap(MODEL.neutral(), truth, INDEX_LINKS) + 0.004
    prim, truth = box((x, -0.027, 0.2), (0.05, 0.015, 0.05))
    q_out = MODEL.neutral()
    q_out[INDEX_JOINT] = 0.3
    assert capsule_gap(MODEL.neutral(), truth, INDEX_LINKS) == pytest.approx(-0.004, abs=2e-4)
    assert capsule_gap(q_out, truth, INDEX_LINKS) > 0.003
    return problem(prim), q_out


def test_a_finger_in_the_model_may_leave_it_but_not_enter_it(planner: GraspPlanner) -> None:
    p, q_out = box_on_the_open_index()
    scene = p.collision_scene(planner.model)
    q_in = planner.model.neutral()
    leaving = planner._on_target(q_in, scene)
    assert leaving and leaving <= set(INDEX_LINKS)
    assert not planner._on_target(q_out, scene)
    out = planner._trajectory(q_in, [q_out])
    # Without the rule the path out is a conflict from its first sampled state.
    assert planner._trajectory_conflict(out, scene, {}, ends=False) == ("index",)
    assert planner._trajectory_conflict(out, scene, {}, ends=False, leaving=leaving) == ()
    # The way in starts clear: nothing is leaving, and the index entering the box conflicts.
    into = planner._trajectory(q_out, [q_in])
    entering = planner._on_target(q_out, scene)
    assert planner._trajectory_conflict(into, scene, {}, leaving=entering) == ("index",)
