"""The selection's preference for thumbs whose grip hangs the object (`hanging_first`).

Truth: heights worked out by hand (the grip's centre of pressure is the midpoint of the thumb's
contact and the curl fingers' contact centroid; the object hangs when its centre is not above
it), and two properties that hold for any geometry: the rule does not depend on the frame the
points are given in, and raising a thumb's contact never moves it from the hanging group to
the tipping one."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from planning.planner import hanging_first

UP = np.array([0.0, 0.0, 1.0])


def thumb(name: str, contact) -> SimpleNamespace:
    # hanging_first reads only the candidate's contact point.
    return SimpleNamespace(name=name, stop=SimpleNamespace(contact_hand=np.asarray(contact)))


def names(cands) -> list[str]:
    return [c.name for c in cands]


def test_a_thumb_below_the_fingers_goes_after_the_thumbs_that_hang_the_object() -> None:
    fingers = np.array([0.01, 0.0, 0.0])  # the fingers' contacts centre at height 0
    centre = np.array([0.05, 0.0, 0.005])  # the object's centre 5 mm above them
    # Midpoints: low 0.5 * -0.026 = -13 mm, level -0.5 mm, high +15 mm above the fingers.
    cands = [
        thumb("low", [0.09, 0.0, -0.026]),
        thumb("level", [0.09, 0.01, -0.001]),
        thumb("high", [0.09, -0.01, 0.03]),
    ]
    assert names(hanging_first(cands, fingers, centre, UP, 0.0)) == ["high", "low", "level"]
    # With 6 mm of tolerance the level thumb (5.5 mm below the centre) hangs it too; the low
    # one (18 mm below) still does not.
    assert names(hanging_first(cands, fingers, centre, UP, 0.006)) == ["level", "high", "low"]
    # Upside down (the support's normal the other way), the low thumb is the one that hangs.
    assert names(hanging_first(cands, fingers, centre, -UP, 0.0)) == ["low", "level", "high"]


def test_the_up_vector_need_not_be_unit_length() -> None:
    fingers, centre = np.zeros(3), np.array([0.0, 0.0, 0.002])
    cands = [thumb("below", [0.05, 0.0, -0.01]), thumb("above", [0.05, 0.0, 0.02])]
    assert names(hanging_first(cands, fingers, centre, 9.81 * UP, 0.0)) == ["above", "below"]


coord = st.floats(-0.1, 0.1, allow_nan=False)
point = st.tuples(coord, coord, coord).map(np.array)


def partition(cands, fingers, centre, up, tol) -> tuple[list[str], list[str]]:
    """(hanging, tipping) names, read off the order with two sentinels: one far above the
    object, given last, and one far below, given first. A stable partition puts the high
    sentinel last of the hanging group and the low one first of the tipping group."""
    u = up / np.linalg.norm(up)
    high = thumb("HIGH", centre + 10.0 * u - fingers)  # midpoint 5 m above the centre
    low = thumb("LOW", centre - 10.0 * u - fingers)
    order = names(hanging_first([low, *cands, high], fingers, centre, up, tol))
    k = order.index("HIGH")
    assert order[k + 1] == "LOW", order
    return order[:k], order[k + 2 :]


@settings(max_examples=150, deadline=None)
@given(
    contacts=st.lists(point, min_size=1, max_size=8),
    fingers=point,
    centre=point,
    up=point.filter(lambda v: np.linalg.norm(v) > 1e-3),
    tol=st.floats(0.0, 0.02),
    quat=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1),
    shift=point,
    raise_i=st.integers(0, 7),
    raise_by=st.floats(0.0, 0.1),
)
def test_the_order_is_a_stable_partition_independent_of_the_frame_and_raising_helps(
    contacts, fingers, centre, up, tol, quat, shift, raise_i, raise_by
) -> None:
    u = up / np.linalg.norm(up)
    # Off the boundary (rounding in another frame may tip an exact tie either way).
    assume(all(abs((0.5 * (c + fingers) - centre) @ u + tol) > 1e-9 for c in contacts))
    cands = [thumb(str(i), c) for i, c in enumerate(contacts)]
    hanging, tipping = partition(cands, fingers, centre, up, tol)
    # Every candidate once, each group in the given (eq. 17) order.
    assert sorted(hanging + tipping, key=int) == [c.name for c in cands]
    assert hanging == sorted(hanging, key=int) and tipping == sorted(tipping, key=int)

    # The same scene in another frame (rotated and moved): the same groups.
    R = Rotation.from_quat(np.asarray(quat)).as_matrix()
    moved = [thumb(c.name, R @ c.stop.contact_hand + shift) for c in cands]
    assert partition(moved, R @ fingers + shift, R @ centre + shift, R @ up, tol) == (
        hanging,
        tipping,
    )

    # Raising one contact along up never takes it out of the group that hangs the object.
    i = raise_i % len(cands)
    raised = list(cands)
    raised[i] = thumb(cands[i].name, cands[i].stop.contact_hand + raise_by * u)
    if cands[i].name in hanging:
        assert cands[i].name in partition(raised, fingers, centre, up, tol)[0]
