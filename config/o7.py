"""Fixed facts of the LinkerHand O7 that every room shares (names, not tunables)."""

from __future__ import annotations

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")

# The 7 actuated joints, in the order every actuated-joint vector in graspd uses.
ACTUATED_JOINTS: tuple[str, ...] = (
    "thumb_cmc_roll",
    "thumb_cmc_yaw",
    "thumb_cmc_pitch",
    "index_mcp_pitch",
    "middle_mcp_pitch",
    "ring_mcp_pitch",
    "pinky_mcp_pitch",
)

# Which actuated joints move which finger (the thumb has three, the others one curl each).
FINGER_ACTUATED: dict[str, tuple[str, ...]] = {
    "thumb": ("thumb_cmc_roll", "thumb_cmc_yaw", "thumb_cmc_pitch"),
    "index": ("index_mcp_pitch",),
    "middle": ("middle_mcp_pitch",),
    "ring": ("ring_mcp_pitch",),
    "pinky": ("pinky_mcp_pitch",),
}

# The fixed fingertip frame at the end of each finger.
TIP_FRAMES: dict[str, str] = {f: f"{f}_tip" for f in FINGERS}
