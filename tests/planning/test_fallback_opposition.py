"""Which thumb touches the shape-based fallback may use (`planning.fallback.most_opposed`).

Truth: normals worked out by hand for the cases met in the extended set (a thumb on the top
of an object the fingers hold at its side, which pins it to the table and drops it when the
hand lifts; a block the fingers touch on two faces), and two properties of any geometry: the
choice does not depend on the frame the normals are given in, and the order is by the best
single finger's opposition."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from planning.fallback import most_opposed

COS_60 = math.cos(math.radians(60.0))
UP = np.array([0.0, -1.0, 0.0])  # the hand frame's up in the handshake pose


def stop(normal) -> SimpleNamespace:
    n = np.asarray(normal, dtype=np.float64)
    return SimpleNamespace(normal_hand=n / np.linalg.norm(n))


def thumb(name: str, normal) -> SimpleNamespace:
    return SimpleNamespace(name=name, stop=stop(normal))


def names(cands) -> list[str]:
    return [c.name for c in cands]


def test_a_thumb_on_the_top_of_an_object_held_at_its_side_is_no_grasp() -> None:
    # The fingers on the object's far end (outward normal +z), the thumb either on its top
    # (normal up) or on its near end (normal -z, straight against the fingers).
    fingers = [stop([0.0, 0.0, 1.0]), stop([0.1, 0.0, 1.0])]
    top, end = thumb("top", UP), thumb("end", [0.0, 0.0, -1.0])
    assert names(most_opposed([top, end], fingers, COS_60)) == ["end"]
    assert names(most_opposed([top], fingers, COS_60)) == []
    # A thumb 45 degrees over the top opposes them by cos 45 > cos 60; at 75 degrees it
    # does not (cos 75 = 0.26).
    t45 = thumb("45", [0.0, -math.sin(math.pi / 4), -math.cos(math.pi / 4)])
    t75 = thumb("75", [0.0, -math.sin(math.radians(75)), -math.cos(math.radians(75))])
    assert names(most_opposed([t75, t45], [stop([0.0, 0.0, 1.0])], COS_60)) == ["45"]


def test_one_finger_opposing_the_thumb_is_enough_where_the_mean_normal_would_not_be() -> None:
    # block/front/none#39 (a planner test's scene): the index on the block's back face
    # (normal -x), three fingers on its end (+z). The thumb on the front face (+x) pinches
    # the back against it; against the fingers' mean normal it is 71 degrees off (cos 0.32)
    # and would be refused.
    fingers = [stop([-1.0, 0.0, 0.0])] + [stop([0.0, 0.0, 1.0])] * 3
    front = thumb("front", [1.0, 0.0, 0.0])
    mean = np.mean([f.normal_hand for f in fingers], axis=0)
    assert -front.stop.normal_hand @ mean / np.linalg.norm(mean) < COS_60
    assert names(most_opposed([front], fingers, COS_60)) == ["front"]


def test_the_most_opposed_touch_comes_first_and_without_fingers_all_are_kept() -> None:
    fingers = [stop([0.0, 0.0, 1.0])]
    cands = [
        thumb("a", [0.0, -0.5, -1.0]),  # cos 0.89
        thumb("b", [0.0, 0.0, -1.0]),  # cos 1
        thumb("c", [0.0, -1.0, -1.0]),  # cos 0.71
    ]
    assert names(most_opposed(cands, fingers, COS_60)) == ["b", "a", "c"]
    assert names(most_opposed(cands, [], COS_60)) == ["a", "b", "c"]
    assert names(most_opposed(cands, fingers, -1.0)) == ["b", "a", "c"]


unit = (
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
)


@settings(max_examples=80, deadline=None)
@given(
    finger_normals=st.lists(unit, min_size=1, max_size=4),
    thumb_normals=st.lists(unit, min_size=1, max_size=6),
    rotation=st.integers(0, 2**32 - 1),
    angle_deg=st.floats(20.0, 90.0),
)
def test_the_choice_is_by_the_best_single_finger_in_any_frame(
    finger_normals, thumb_normals, rotation: int, angle_deg: float
) -> None:
    cos = math.cos(math.radians(angle_deg))
    fingers = [stop(n) for n in finger_normals]
    cands = [thumb(str(i), n) for i, n in enumerate(thumb_normals)]
    got = most_opposed(cands, fingers, cos)
    # Brute force: a thumb is kept when some finger's normal is within the angle of its
    # opposite, and the kept ones are in decreasing order of that best opposition.
    best = {c.name: max(float(-f.normal_hand @ c.stop.normal_hand) for f in fingers) for c in cands}
    assert {c.name for c in got} == {k for k, v in best.items() if v >= cos}
    values = [best[c.name] for c in got]
    assert values == sorted(values, reverse=True)
    # Turning the whole grasp turns nothing in the choice.
    R = Rotation.random(random_state=rotation).as_matrix()
    turned = most_opposed(
        [thumb(c.name, R @ c.stop.normal_hand) for c in cands],
        [stop(R @ f.normal_hand) for f in fingers],
        cos,
    )
    kept = {c.name for c in got}
    near_edge = {k for k, v in best.items() if abs(v - cos) < 1e-9}
    assert {c.name for c in turned} - near_edge == kept - near_edge
