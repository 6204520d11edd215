"""The flight's view of the vehicle: the telemetry as :class:`~ibsmc_offboard.vehicle.
VehicleState` received and validated it, with the flight's own admitted position estimate
in place of the raw position.

``VehicleState.position`` is the newest LOCAL_POSITION_NED sample the telemetry gave,
raw. The flight controls on what the tracker's estimate guard admits
(:meth:`~.tracker.Tracker.admit`: estimator resets re-based, a departure held, an outlier
refused): :attr:`EstimateView.position`, the tracker's estimate (set by its
:meth:`~.tracker.Tracker.step`, and by the plan's offset fold in :mod:`.preflight`). A
sample the guard holds or refuses leaves the previous admitted one in place, and its age
(:meth:`EstimateView.age_s`, from that sample's arrival) keeps running, so the failsafe
rules (:class:`~ibsmc_offboard.failsafe.Supervisor`, which reads this view as its
:class:`~ibsmc_offboard.failsafe.VehicleView`) see no estimate newer than the last one
flown on. Everything else is the telemetry's, read through.
"""

from __future__ import annotations

import math
from typing import Protocol

from ..vehicle import (
    AttitudeSample,
    BatterySample,
    HeartbeatSample,
    Origin,
    PositionSample,
    VehicleState,
    estimate_problem,
)


class Estimated(Protocol):
    """What holds the admitted estimate (the flight's tracker)."""

    @property
    def estimate(self) -> PositionSample | None: ...


class EstimateView:
    """A :class:`VehicleState` with the flight's admitted position (see the module
    docstring); a :class:`~ibsmc_offboard.failsafe.VehicleView`."""

    __slots__ = ("estimate", "state")

    def __init__(self, state: VehicleState, estimate: Estimated) -> None:
        self.state = state
        self.estimate = estimate

    @property
    def position(self) -> PositionSample | None:
        """The last sample the estimate guard admitted (corrected into the flight's
        frame), with its vehicle time and arrival; None before the first (the tracker's
        :attr:`~.tracker.Tracker.estimate`)."""
        return self.estimate.estimate

    @property
    def attitude(self) -> AttitudeSample | None:
        return self.state.attitude

    @property
    def attitude_since_s(self) -> float:
        return self.state.attitude_since_s

    @property
    def heartbeat(self) -> HeartbeatSample | None:
        return self.state.heartbeat

    @property
    def battery(self) -> BatterySample | None:
        return self.state.battery

    @property
    def origin(self) -> Origin | None:
        return self.state.origin

    def age_s(self, kind: str, now_s: float) -> float:
        """Monotonic age of the admitted position (``"position"``; inf before one), else
        of the telemetry's latest sample of ``kind``."""
        if kind != "position":
            return self.state.age_s(kind, now_s)
        pos = self.position
        return math.inf if pos is None else now_s - float(pos.arrival_s)

    def newest_time_s(self) -> float:
        """The telemetry's newest vehicle time (:meth:`VehicleState.newest_time_s`): the
        clock the heartbeat's ``vehicle_time_s`` is taken on."""
        return self.state.newest_time_s()

    def estimate_problem(self, now_s: float, max_age_s: float) -> str | None:
        """Why the admitted estimate is not healthy enough to fly on, or None."""
        return estimate_problem(self, now_s, max_age_s)
