"""The planner's consistency loop (`drop_conflicting`): it drops the curl finger the whole-hand
check blames until a set is consistent, and it always ends.

Truth: the rules written out by hand (a finger is open when it is None; the thumb is never
dropped; a set with fewer than `min_curl` curl fingers is never checked), and a check function
drawn by hypothesis that may blame any finger, open ones included. The regression: an open
finger whose open pose is in conflict was blamed again and again, and the fallback looped
forever (trial block/front#14)."""

from __future__ import annotations

from collections.abc import Mapping

from hypothesis import given, settings
from hypothesis import strategies as st

from planning.finger_jobs import CURL_FINGERS, THUMB
from planning.planner import drop_conflicting

ALL = (THUMB, *CURL_FINGERS)
CHOICE = object()  # stands for a consistent _Choice: the loop only passes it through


def full_set() -> dict[str, object | None]:
    return {f: f"candidate-{f}" for f in ALL}


def test_an_open_finger_blamed_ends_the_search_at_once() -> None:
    chosen = full_set()
    chosen["pinky"] = None
    calls: list[Mapping[str, object | None]] = []

    def check(c):
        calls.append(dict(c))
        return "pinky", None  # the open pinky's pose meets the object, whatever else changes

    choice, spent = drop_conflicting(chosen, check, 1, 1000)
    assert choice is None
    assert spent == 1 and len(calls) == 1


def test_a_blamed_finger_is_left_open_and_the_rest_checked_again() -> None:
    seen: list[set[str]] = []

    def check(c):
        used = {f for f, x in c.items() if x is not None}
        seen.append(used)
        return ("ring", None) if "ring" in used else (None, CHOICE)

    choice, spent = drop_conflicting(full_set(), check, 2, 10)
    assert choice is CHOICE and spent == 2
    assert seen == [set(ALL), set(ALL) - {"ring"}]


def test_no_thumb_no_check() -> None:
    chosen = full_set()
    chosen[THUMB] = None
    assert drop_conflicting(chosen, lambda c: (None, CHOICE), 1, 10) == (None, 0)


@settings(max_examples=300, deadline=None)
@given(
    present=st.sets(st.sampled_from(CURL_FINGERS)),
    blames=st.lists(st.sampled_from((*ALL, None, "consistent")), max_size=12),
    min_curl=st.integers(1, 4),
    budget=st.integers(0, 12),
)
def test_the_loop_ends_within_its_budget_and_keeps_its_rules(
    present: set[str], blames: list[str | None], min_curl: int, budget: int
) -> None:
    chosen = {THUMB: "thumb", **{f: (f if f in present else None) for f in CURL_FINGERS}}
    calls: list[dict[str, object | None]] = []

    def check(c):
        calls.append(dict(c))
        blame = blames[len(calls) - 1] if len(calls) <= len(blames) else THUMB
        return (None, CHOICE) if blame == "consistent" else (blame, None)

    choice, spent = drop_conflicting(chosen, check, min_curl, budget)
    assert spent == len(calls) <= budget
    assert bool(calls) == (budget > 0 and len(present) >= min_curl)
    # Each check after the first sees the last set less exactly the finger blamed for it.
    for before, after, blame in zip(calls, calls[1:], blames, strict=False):
        assert before[blame] is not None
        assert after == {**before, blame: None}
    for c in calls:
        assert c[THUMB] == "thumb"
        assert sum(c[f] is not None for f in CURL_FINGERS) >= min_curl
    # It stops only on a consistent set, the budget, too few fingers, or a blame it cannot mend.
    if choice is not None:
        assert blames[spent - 1] == "consistent"
    elif calls and spent < budget:
        last = calls[-1]
        blame = blames[spent - 1] if spent <= len(blames) else THUMB
        left = sum(last[f] is not None for f in CURL_FINGERS) - (
            1 if blame in CURL_FINGERS and last[blame] is not None else 0
        )
        assert blame in (None, THUMB) or last[blame] is None or left < min_curl
    # The curl fingers never exceed what was given: nothing open is ever filled back in.
    for c in calls:
        assert {f for f in CURL_FINGERS if c[f] is not None} <= present
