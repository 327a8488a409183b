"""The judge of a grasp trial, as a person would judge it (docs/evaluation.md).

Pure: it reads what a trial recorded (`GraspOutcome`, and the object's track relative to the
hand while it was carried, `Carry`) and says whether the grasp succeeded, and if not, why.
The tiers, each stricter than the one before:

- grasped: the hand never touched the table (checked every physics step, from the grasp
  command to the end of the trial; a touch fails the trial whatever else happened), the grasp
  ended holding (grip control's verdict: the thumb and enough fingers in contact), and the
  thumb and at least one other finger touch the target itself (not a neighbour);
- held (success): the wrist lifted the object and held it, and the object moved less than
  `slip_bound_m` relative to the hand during the hold (from its start to its end), was still
  in the hand at the end (touching it, not the table), and rose with the hand (at least the
  lift less the slip bound: an object that slid down the hand while lifted was not lifted);
- shaken: the same through the shake that follows the hold (from the hold's start).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from config.schema import EvalSettings

# Why a trial failed, in the order a trial can fail. Stable: reports count them.
FAILURES = (
    "table_collision",  # the hand touched the table (at any stage: reported first)
    # The hand tipped or rolled the target over before holding it, whatever failed after
    # (a person sees the cup fall, not the replans that followed).
    "knocked_over",
    "not_detected",  # perception never gave a usable target (the grasp gave up waiting)
    "out_of_reach",  # the planner: the object is outside the hand's reach
    "no_plan",  # planning failed after every replan
    "execution_halted",  # the motion halted (tracking, unexpected contact) every replan
    "grip_failed",  # the fingers closed but grip control's verdict was "not holding"
    "fault",  # a device or control fault
    "timeout",  # no verdict within eval.grasp_timeout_s
    "wrong_object",  # holding, but the thumb and another finger are not on the target
    "dropped",  # lost while carried: no longer in the hand, or on the table
    "slipped",  # in the hand, but it moved slip_bound_m or more relative to it
    "not_lifted",  # in the hand, but it did not rise with the hand
)
GRADES = ("none", "grasped", "held", "shaken")


# The trial's phases in which the hand does not hold the target, and may knock it over (a drop
# from the hand while carried is `dropped`); how a knock's detail names each.
KNOCK_PHASES = {
    "grasp": "during the grasp",
    "release": "while the hand let go",
    "guide": "while the person moved the hand",
}


@dataclass(frozen=True)
class Knock:
    """The target knocked over before it was held: it first lay tipped more than `bound_deg`
    (`eval.knocked_over_deg`) from its settled up direction, free of the hand, in `phase`
    ("grasp", "release" or "guide") at trial time t_s, by tilt_deg at that sample (often well
    past the bound: a bar propped on the fingers falls only when they let go). The phase is
    where it fell, not where it was pushed."""

    phase: str
    t_s: float
    tilt_deg: float
    bound_deg: float  # the `eval.knocked_over_deg` it passed

    def describe(self) -> str:
        where = KNOCK_PHASES.get(self.phase, f"in phase {self.phase}")
        return (
            f"the object was knocked over: it lay tipped {self.tilt_deg:.0f} deg (past "
            f"{self.bound_deg:g}) from where it stood {where}, at {self.t_s:.2f} s"
        )


def tilt_deg(rest_world_R_obj: np.ndarray, world_R_obj: np.ndarray) -> float:
    """How far (deg) an object has tipped from its rest pose: the angle between the world's
    up and the object direction that pointed up at rest. A turn about the vertical is no tilt."""
    up = np.array([0.0, 0.0, 1.0])
    up_obj = np.asarray(rest_world_R_obj, dtype=float).T @ up
    now = np.asarray(world_R_obj, dtype=float) @ up_obj
    return math.degrees(math.acos(float(np.clip(now @ up / np.linalg.norm(now), -1.0, 1.0))))


@dataclass(frozen=True)
class GraspOutcome:
    """How the grasp itself ended. `failure`: a FAILURES code when it did not end holding."""

    held: bool
    failure: str | None = None
    detail: str = ""
    target_fingers: tuple[str, ...] = ()  # fingers touching the target at the verdict
    table_contact_s: float | None = None  # first touch of the table (trial time), if any
    knocked: Knock | None = None  # the target tipped over before it was held, if it was


@dataclass(frozen=True, eq=False)
class Carry:
    """The object while carried: its centre in the hand frame at times t_s (n,), from the
    start of the hold; how far it rose in the world since it was grasped; whether it ended in
    the hand; how far it had risen when the lift ended (None: not recorded)."""

    t_s: np.ndarray
    hand_p_obj: np.ndarray  # (n, 3)
    rise_m: float
    in_hand: bool
    on_table: bool
    lift_rise_m: float | None = None

    @property
    def slip_m(self) -> float:
        """The largest displacement relative to the hand from the first sample."""
        p = np.asarray(self.hand_p_obj, dtype=float)
        if len(p) == 0:
            return 0.0
        return float(np.linalg.norm(p - p[0], axis=1).max())


@dataclass(frozen=True)
class Verdict:
    success: bool
    failure: str | None
    grade: str
    detail: str
    slip_mm: float | None = None
    shake_ok: bool | None = None
    shake_failure: str | None = None
    shake_slip_mm: float | None = None


def _carry_failure(carry: Carry, lift_m: float, bound_m: float) -> tuple[str | None, str]:
    slip = carry.slip_m
    if not carry.in_hand or carry.on_table:
        where = "on the table" if carry.on_table else "out of the hand"
        left = carry.lift_rise_m
        if left is not None and lift_m > 0.0 and left < lift_m - bound_m:
            # The grip let go as the hand rose: the track of the hold, which starts after the
            # lift, says nothing of it (an object left on the table does not move in it).
            return "dropped", (
                f"the lift left the object behind: it rose {max(left, 0.0) * 1e3:.0f} mm of "
                f"{lift_m * 1e3:.0f}, and ended {where}"
            )
        return "dropped", f"the object ended {where} ({slip * 1e3:.0f} mm from its grip)"
    if slip >= bound_m:
        return "slipped", f"the object moved {slip * 1e3:.1f} mm in the hand"
    if carry.rise_m < lift_m - bound_m:
        return "not_lifted", f"the object rose {carry.rise_m * 1e3:.0f} mm of {lift_m * 1e3:.0f}"
    return None, ""


def judge(
    outcome: GraspOutcome,
    hold: Carry | None,
    shake: Carry | None,
    settings: EvalSettings,
) -> Verdict:
    """The verdict (see the module docstring). `hold` is None when the trial stopped before
    carrying; `shake` None when the shake tier was not run. A failed trial whose target was
    knocked over before it was held failed as `knocked_over` (after a table collision), the
    later failure's detail kept; a trial held in the end is judged as if it had not been."""
    verdict = _judge(outcome, hold, shake, settings)
    if verdict.success or outcome.knocked is None or verdict.failure == "table_collision":
        return verdict
    return replace(
        verdict,
        failure="knocked_over",
        detail=f"{outcome.knocked.describe()}; then {verdict.failure}: {verdict.detail}",
    )


def _judge(
    outcome: GraspOutcome,
    hold: Carry | None,
    shake: Carry | None,
    settings: EvalSettings,
) -> Verdict:
    if outcome.table_contact_s is not None:
        # First, whatever else went wrong: a hand that hits the table is what a person notices.
        return Verdict(
            False,
            "table_collision",
            "none",
            f"the hand touched the table at {outcome.table_contact_s:.2f} s",
        )
    if not outcome.held:
        failure = outcome.failure if outcome.failure in FAILURES else "fault"
        return Verdict(False, failure, "none", outcome.detail)
    on_target = set(outcome.target_fingers)
    if "thumb" not in on_target or len(on_target) < 2:
        touching = ", ".join(sorted(on_target)) or "none"
        return Verdict(
            False, "wrong_object", "none", f"fingers on the target: {touching} (thumb + 1 needed)"
        )
    if hold is None:
        return Verdict(False, "dropped", "grasped", "the trial ended before the lift")
    failure, detail = _carry_failure(hold, settings.lift_m, settings.slip_bound_m)
    slip_mm = hold.slip_m * 1e3
    if failure is not None:
        return Verdict(False, failure, "grasped", detail, slip_mm=slip_mm)
    held = f"held {settings.hold_s:.0f} s after a {settings.lift_m * 1e2:.0f} cm lift"
    if shake is None:
        return Verdict(True, None, "held", held, slip_mm=slip_mm)
    shake_failure, shake_detail = _carry_failure(shake, 0.0, settings.slip_bound_m)
    return Verdict(
        True,
        None,
        "held" if shake_failure else "shaken",
        f"{held}; shake: {shake_detail or 'held'}",
        slip_mm=slip_mm,
        shake_ok=shake_failure is None,
        shake_failure=shake_failure,
        shake_slip_mm=shake.slip_m * 1e3,
    )
