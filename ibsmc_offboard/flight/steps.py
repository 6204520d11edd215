"""What one position sample gives the flight (:meth:`.tracker.Tracker.step`): the estimate
guard's verdict on it (:class:`Admission`) and the step's command, log row, decisions and
notes (:class:`Step`), for the runtime to send, log and carry out."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..failsafe import Decision
from ..vehicle import PositionSample
from .controllers import Command

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Admission:
    """The estimate guard's verdict on a sample. ``position``: the sample in the flight's
    frame, or None (held or refused: the last admitted one stays the estimate)."""

    position: PositionSample | None
    decision: Decision | None = None
    #: an estimator reset re-based now: time_s, north_m, east_m, down_m (the step)
    reset: dict[str, float] | None = None
    note: str | None = None
    #: not newer than the last admitted sample (UDP reordering, or a sample behind one
    #: forged ahead): refused before anything else, and nothing of the step runs
    out_of_order: bool = False


@dataclass
class Step:
    """What one sample gave: the command to send (None: none, see ``decision``), the log
    row of it, decisions for the runtime to carry out, and what to report."""

    command: Command | None = None
    row: dict[str, Any] | None = None
    decisions: list[Decision] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: the desired position and its error (desired - estimate), for the status published
    desired: Vec3 = (math.nan, math.nan, math.nan)
    error: Vec3 = (math.nan, math.nan, math.nan)
    phase: str = ""
    refused: bool = False            # a setpoint was computed and refused
    admission: Admission | None = None
    #: the control ran on this sample (its command, or its refusal, is in the step)
    controlled: bool = False


def yaw_note(countered: bool, t_s: float, rate_rad_s: float) -> str:
    """What the flight says when the IB-SMC's yaw setpoint begins or stops countering a
    runaway (:data:`ibsmc_offboard.flightcontrol.YAW_RUNAWAY_RAD_S`)."""
    if countered:
        return (f"yaw running away at t={t_s:.1f} s ({rate_rad_s:+.1f} rad/s): the heading "
                "let go, PX4 asked for its most yaw rate against the spin")
    return (f"yaw back under control at t={t_s:.1f} s ({rate_rad_s:+.1f} rad/s): the path's "
            "heading again")
