"""The waypoints' bookkeeping of a flight: their closest approach while tracking, and
which were passed (the tracker feeds it every committed log row)."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["TRACKING_PHASES", "WaypointBook"]

#: the log phases in which the waypoints count
TRACKING_PHASES = ("takeoff", "track", "hold")


class WaypointBook:
    """The waypoints' closest approach while tracking, and which were passed: in order
    only, each while the reference flies to it (P1_return at P1 is not passed with P1)."""

    def __init__(self, waypoints: list[tuple[str, float, float, float]] | None = None,
                 radii: list[float] | None = None) -> None:
        self.waypoints = list(waypoints or [])
        self.radii = list(radii or [])
        self.closest = [math.inf] * len(self.waypoints)
        self.passed = [False] * len(self.waypoints)
        self.next = 0

    def see(self, row: dict[str, Any]) -> None:
        """A committed log row (rows of other phases than tracking count for nothing)."""
        if row["phase"] not in TRACKING_PHASES:
            return
        pn, pe, pd = row["north_m"], row["east_m"], row["down_m"]
        k = self.next
        for i, (_, n, e, d) in enumerate(self.waypoints):
            dist = math.sqrt((pn - n) ** 2 + (pe - e) ** 2 + (pd - d) ** 2)
            if dist < self.closest[i]:
                self.closest[i] = dist
            if i == k and dist <= self.radii[i] and int(row["waypoint_index"]) >= i:
                self.passed[i] = True
                self.next = i + 1

    def summary(self) -> list[dict[str, Any]]:
        return [{"name": name, "north_m": n, "east_m": e, "down_m": d,
                 "closest_m": self.closest[i], "radius_m": self.radii[i],
                 "passed": self.passed[i]}
                for i, (name, n, e, d) in enumerate(self.waypoints)]
