"""PX4's custom modes as a ground station sees them (px4_custom_mode.h, docs/px4.md)."""

from __future__ import annotations

MAIN_NAMES = {1: "Manual", 2: "Altitude", 3: "Position", 4: "Auto", 5: "Acro", 6: "Offboard", 7: "Stabilized",
              8: "Rattitude"}
AUTO_NAMES = {1: "Ready", 2: "Takeoff", 3: "Hold", 4: "Mission", 5: "Return", 6: "Land", 8: "Follow",
              9: "Precland"}
AUTO, OFFBOARD = 4, 6
HOLD, TAKEOFF, RETURN, LAND = (AUTO, 3), (AUTO, 2), (AUTO, 5), (AUTO, 6)
OFFBOARD_MODE = (OFFBOARD, 0)
MODE_FLAG_CUSTOM, MODE_FLAG_ARMED = 1, 128


def decode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from HEARTBEAT.custom_mode = main << 16 | sub << 24."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def name(mode: tuple[int, int]) -> str:
    main, sub = mode
    if main == AUTO:
        return AUTO_NAMES.get(sub, f"Auto.{sub}")
    return MAIN_NAMES.get(main, f"Mode {main}")
