"""The selection's preference for thumbs that squeeze across the object rather than press it
down onto its support (`pressing_last`). The selection's use of it is checked end to end by
`tests/service/test_eval_trial.py::test_the_small_sphere_is_squeezed_across_not_pressed_onto_the_table`.

Truth: contacts on a sphere, whose outward normal at a point is its direction from the centre,
so a contact at elevation e (above the equator) points up by sin(e); and two properties for
any geometry: the order does not depend on the frame or on the vectors' lengths, and tilting
a contact's normal down never moves it into the pressing group."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from planning.planner import pressing_last

UP = np.array([0.0, 0.0, 1.0])


def thumb(name: str, normal) -> SimpleNamespace:
    # pressing_last reads only the candidate's contact normal.
    return SimpleNamespace(name=name, stop=SimpleNamespace(normal_hand=np.asarray(normal)))


def names(cands) -> list[str]:
    return [c.name for c in cands]


def on_sphere(name: str, elevation_deg: float, azimuth_deg: float = 0.0) -> SimpleNamespace:
    centre, r = np.array([0.07, 0.01, 0.03]), 0.03
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    p = centre + r * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    return thumb(name, (p - centre) / r)


def test_thumbs_high_on_a_sphere_go_after_those_at_and_below_its_equator() -> None:
    # sin(15 deg) = 0.26 and sin(20 deg) = 0.34 lie either side of 0.3.
    cands = [
        on_sphere("60", 60.0),
        on_sphere("20", 20.0, 180.0),
        on_sphere("0", 0.0, 90.0),
        on_sphere("15", 15.0),
        on_sphere("-30", -30.0),
    ]
    assert names(pressing_last(cands, UP, 0.3)) == ["0", "15", "-30", "60", "20"]
    # 0.5 = sin(30 deg): the 20-degree contact now squeezes across too.
    assert names(pressing_last(cands, UP, 0.5)) == ["20", "0", "15", "-30", "60"]
    # 1 keeps eq. 17's order; upside down, the contacts below the equator press.
    assert names(pressing_last(cands, UP, 1.0)) == names(cands)
    assert names(pressing_last(cands, -UP, 0.3)) == ["60", "20", "0", "15", "-30"]


unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1).map(np.array)


@settings(max_examples=150, deadline=None)
@given(
    normals=st.lists(unit, min_size=1, max_size=8),
    up=unit,
    max_cos=st.floats(-0.9, 0.9),
    quat=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1),
    scales=st.lists(st.floats(0.01, 100.0), min_size=9, max_size=9),
    tilt_i=st.integers(0, 7),
    tilt=st.floats(0.0, 1.0),
)
def test_the_order_is_a_stable_partition_independent_of_the_frame_and_tilting_down_helps(
    normals, up, max_cos, quat, scales, tilt_i, tilt
) -> None:
    u = up / np.linalg.norm(up)
    cos = [float(n @ u) / np.linalg.norm(n) for n in normals]
    assume(all(abs(c - max_cos) > 1e-9 for c in cos))  # off the boundary
    cands = [thumb(str(i), n) for i, n in enumerate(normals)]
    order = names(pressing_last(cands, up, max_cos))
    squeezing = [c.name for c, k in zip(cands, cos, strict=True) if k <= max_cos]
    pressing = [c.name for c, k in zip(cands, cos, strict=True) if k > max_cos]
    assert order == squeezing + pressing

    # Rotated, and every vector at another length: the same order.
    R = Rotation.from_quat(np.asarray(quat)).as_matrix()
    moved = [thumb(c.name, scales[i] * (R @ c.stop.normal_hand)) for i, c in enumerate(cands)]
    assert names(pressing_last(moved, scales[-1] * (R @ up), max_cos)) == order

    # Tilting one normal toward -up never moves it into the pressing group.
    i = tilt_i % len(cands)
    n = normals[i] / np.linalg.norm(normals[i])
    tilted = list(cands)
    tilted[i] = thumb(cands[i].name, (1.0 - tilt) * n - tilt * u)
    assume(np.linalg.norm(tilted[i].stop.normal_hand) > 1e-3)
    if cands[i].name in squeezing:
        k = names(pressing_last(tilted, up, max_cos)).index(cands[i].name)
        assert k < len(squeezing), "a contact tilted down went to the pressing group"
