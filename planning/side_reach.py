"""Which curl fingers reach below an object's top from where the hand is.

The hand grasps from the side: in the handshake pose its fingers close across the object at
the heights their links stand at, index highest, pinky lowest. An object shorter than the
hand faces only the lower fingers with its sides; the others close over its top. Four of the
extended set's meshes (random_urdfs/389, 394, 642, 882, 55-62 mm tall) leave only the ring
and the pinky: their grasps come out "no plan" wherever they stand, since moving the hand
sideways or turning it about the vertical changes nothing of this, and it cannot go lower
than the table allows. Said so in the answer, the person knows that moving the hand around
will not help. Reach is judged over each finger's closing (`sweep_floors_m`): a hand turned
palm down over such an object (`graspd trial --approach above`) reaches it as its fingers
close, though they stand above its top while open, and gets the ordinary answer.

Pure: arrays in, numbers out, in the hand frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planning.collision import CollisionScene

if TYPE_CHECKING:
    from perception.types import Plane
    from planning.hand_model import HandModel

CURL_FINGERS = ("index", "middle", "ring", "pinky")
# How the planner's no-plan answer begins its explanation (`GraspPlanner`); the evaluation's
# report counts the answers that gave it.
TOO_LOW_FOR_THE_SIDE = "the object stands too low for this hand's grasp from the side"


def _lowest_m(scene: CollisionScene, model: HandModel, finger: str, q_act: np.ndarray) -> float:
    """The height above the scene's plane of the lowest point of a finger's links."""
    gaps = scene.link_distances(q_act, model.fingers[finger].links).values()
    return float(min(c.distance_m for c in gaps))


def finger_floors_m(model: HandModel, q_act: np.ndarray, plane: Plane) -> dict[str, float]:
    """Per curl finger, the height above `plane` of the lowest point of its links (the
    URDF's collision shapes, by the collision model's exact plane gaps) at the joint angles
    `q_act` (metres; 0 when a link touches or crosses the plane)."""
    scene = CollisionScene(model, plane_hand=plane)
    return {finger: _lowest_m(scene, model, finger, q_act) for finger in CURL_FINGERS}


# Each curl finger's closing joint is sampled this many times from where it is to its limit
# (about 9 mm apart at a fingertip).
SWEEP_SAMPLES = 16


def sweep_floors_m(model: HandModel, q_act: np.ndarray, plane: Plane) -> dict[str, float]:
    """Per curl finger, the lowest its links come above `plane` while it closes from `q_act`
    to its joint limit (`finger_floors_m` at SWEEP_SAMPLES points of the way). In the
    handshake pose a finger curls across the support, at the height it stands at; a hand
    turned towards the support (palm down) reaches lower as it closes, and its fingers'
    heights at `q_act` say nothing of what they can reach."""
    scene = CollisionScene(model, plane_hand=plane)
    q_act = np.asarray(q_act, dtype=float)
    out: dict[str, float] = {}
    for finger in CURL_FINGERS:
        (j,) = model.fingers[finger].actuated_index
        heights = []
        for value in np.linspace(q_act[j], model.upper_act[j], SWEEP_SAMPLES):
            q = q_act.copy()
            q[j] = value
            heights.append(_lowest_m(scene, model, finger, q))
        out[finger] = min(heights)
    return out


def object_top_m(points: np.ndarray, plane: Plane) -> float:
    """The height above `plane` of the highest of the object's (N, 3) points (metres)."""
    return float(plane.signed_distance(np.asarray(points, dtype=np.float64)).max())


def fingers_below_top(floors: dict[str, float], top_m: float, depth_m: float) -> tuple[str, ...]:
    """The curl fingers whose lowest point stands at least `depth_m` below the top: those
    that can touch the object's side below its top edge (`planning.rim`'s depth)."""
    return tuple(f for f in CURL_FINGERS if floors[f] <= top_m - depth_m)
