"""What the grasp planner is asked and what it answers: a `PlanRequest` in, a `GraspPlan` or
one of the typed `PlanFailure`s out. Frozen dataclasses; arrays read-only; metres, radians.

Frames: `*_hand` is the current hand frame (the frame the object was perceived in);
`hand_T_grasp` is where the hand base must be for the grasp, in that frame (identity when the
wrist is fixed). Every point a plan reports is in the current hand frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np

from config.o7 import ACTUATED_JOINTS

if TYPE_CHECKING:
    from planning.trajectory import JointTrajectory

WristMode = Literal["fixed", "planned"]
WRIST_MODES: tuple[str, ...] = ("fixed", "planned")
RELAXATION_LEVELS = (0, 1, 2)
"""0: as configured; 1: tolerances widened by `planning.grasp.relaxed_scale`, one curl
contact fewer required, more thumb postures; 2: the shape-based fallback first."""

PlanMode = Literal["planned", "fallback_power", "fallback_precision"]
FingerSource = Literal["sweep", "fallback", "open"]


@dataclass(frozen=True)
class PlanRequest:
    """How to plan. `seed` makes the randomised searches (RRT*) reproducible."""

    wrist: WristMode = "fixed"
    relaxation: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.wrist not in WRIST_MODES:
            raise ValueError(f"wrist must be one of {WRIST_MODES}, got {self.wrist!r}")
        if self.relaxation not in RELAXATION_LEVELS:
            raise ValueError(
                f"relaxation must be one of {RELAXATION_LEVELS}, got {self.relaxation!r}"
            )
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")


def readonly(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class FingerPlan:
    """One finger's part of a grasp, current hand frame.

    source: "sweep" (the planner's closing sweep, scored by eq. 17), "fallback" (the
    shape-based grasp: against the fitted primitive), "open" (not used in this grasp: it stays
    at its pre-shape). touching: a link lands on the object at q_grasp; link: which one;
    contact_hand / normal_hand: the contact on the object model and its outward normal (None
    for an unused finger); tip_hand: the fingertip frame's origin at the grasp; score: eq. 17
    (nan for a fallback or unused finger); terms: eq. 17's terms. seen: the contact lies on
    measured geometry (within the touch tolerance of a perceived point); an unseen contact is
    on the envelope the fingers respect where the camera saw nothing (a box's unseen depth,
    the primitive's back), so the real touch may come later than planned.
    """

    finger: str
    source: FingerSource
    touching: bool
    link: str
    contact_hand: np.ndarray | None
    normal_hand: np.ndarray | None
    tip_hand: np.ndarray
    gap_m: float
    score: float
    terms: Mapping[str, float]
    seen: bool = False
    note: str = ""


@dataclass(frozen=True, eq=False)
class GraspPlan:
    """A grasp: where the hand goes, the joint targets, the contacts, the trajectories.

    q_start / q_preshape / q_grasp: the 7 actuated joints (`config.o7.ACTUATED_JOINTS` order)
    now, at the pre-shape (every finger backed off its contact, the thumb in its closing
    posture) and at the grasp (every used finger at its first touch). wrist_path: (k, 4, 4)
    hand-base poses from identity through hand_T_pregrasp to hand_T_grasp (one identity pose
    when the wrist is fixed). thumb_path: (k, 7) joint waypoints from q_start to q_preshape (the
    thumb's RRT* path, the other fingers moving alongside). preshape_trajectory runs q_start ->
    q_preshape through thumb_path; close_trajectory q_preshape -> q_grasp. The execution order
    is preshape, wrist path, close. timings_ms holds each stage and "total". close_limit_rad:
    how far grip control may close each finger past q_grasp looking for the object, short of
    the support plane.
    """

    ok: ClassVar[bool] = True
    mode: PlanMode
    wrist: WristMode
    hand_T_grasp: np.ndarray
    hand_T_pregrasp: np.ndarray
    wrist_path: np.ndarray
    q_start: np.ndarray
    q_preshape: np.ndarray
    q_grasp: np.ndarray
    fingers: Mapping[str, FingerPlan]
    thumb_path: np.ndarray
    preshape_trajectory: JointTrajectory
    close_trajectory: JointTrajectory
    timings_ms: Mapping[str, float]
    relaxation: int = 0
    notes: tuple[str, ...] = ()
    close_limit_rad: np.ndarray | None = None  # (7,) grip control closes no further (None: limits)

    @property
    def actuated_rad(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(ACTUATED_JOINTS, self.q_grasp, strict=True)}

    @property
    def preshape_rad(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(ACTUATED_JOINTS, self.q_preshape, strict=True)}


@dataclass(frozen=True)
class PlanFailure:
    """Why no plan: `code` (stable, for clients), `reason` (for a person: what to do)."""

    ok: ClassVar[bool] = False
    code: ClassVar[str] = "plan_failed"
    reason: str
    timings_ms: Mapping[str, float] = field(default_factory=dict)

    def details(self) -> dict[str, object]:
        """The failure's own fields beyond code and reason, JSON-ready."""
        return {}


@dataclass(frozen=True)
class NoObjectModel(PlanFailure):
    """Perception found no target (or none was given)."""

    code: ClassVar[str] = "no_object_model"
    perception_failure: str | None = None

    def details(self) -> dict[str, object]:
        return {"perception_failure": self.perception_failure}


@dataclass(frozen=True)
class OutOfReach(PlanFailure):
    """The object cannot be grasped with the wrist where it is: moving the hand base by
    `offset_m` (current hand frame) would put it in the grasp region."""

    code: ClassVar[str] = "out_of_reach"
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance_m: float = 0.0

    def details(self) -> dict[str, object]:
        return {"offset_m": list(self.offset_m), "distance_m": self.distance_m}


@dataclass(frozen=True)
class PlanningTimeout(PlanFailure):
    """A stage ran out of its time budget before a usable answer existed."""

    code: ClassVar[str] = "planning_timeout"
    stage: str = ""
    budget_ms: float = 0.0
    elapsed_ms: float = 0.0

    def details(self) -> dict[str, object]:
        return {"stage": self.stage, "budget_ms": self.budget_ms, "elapsed_ms": self.elapsed_ms}


@dataclass(frozen=True)
class NoFeasibleGrasp(PlanFailure):
    """No set of contacts passed the whole-hand checks, the fallback included."""

    code: ClassVar[str] = "no_feasible_grasp"
    finger_reasons: Mapping[str, str] = field(default_factory=dict)

    def details(self) -> dict[str, object]:
        return {"finger_reasons": dict(self.finger_reasons)}


PlanResult = GraspPlan | PlanFailure
