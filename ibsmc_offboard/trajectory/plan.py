"""The waypoint planner: :func:`plan_waypoints` turns waypoints, speeds, holds, blend radii,
a yaw mode, a takeoff and a landing into a frozen :class:`WaypointTrajectory` (the method:
the package docstring).

The planning in small steps, each a function: the inputs checked
(:func:`_checked_inputs`); the nodes where the vehicle stops or turns (the takeoff top,
the waypoints) and the legs between them; the corners (:func:`_plan_corners`: which
nodes are stops, each corner's speed factor within its blend radius, the look-ahead
passes that lower corner speeds where a leg is too short); the track built as pieces
(:func:`_build_track`); the landing; the yaw plan (:func:`_plan_yaw`, its events by yaw
mode).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np

from ..frames import wrap_pi
from .base import (
    PX4_MPC_LAND_SPEED_M_S,
    PX4_MPC_TKO_SPEED_M_S,
    YAW_MODES,
    FloatArray,
    MotionLimits,
    WaypointPass,
    YawMode,
)
from .profile import (
    EPS_LEN_M,
    PieceBuilder,
    largest_feasible,
    straight,
    transition_distance_m,
    transition_time_s,
)
from .waypoint import WaypointTrajectory, frozen_array
from .yaw import YawPlan

#: A leg with less horizontal run than this, or than its end's blend radius, sets no
#: heading of its own (yaw_mode track): a leg of millimetres (a waypoint next to where the
#: vehicle starts) has a direction only by accident and would turn the vehicle for it.
HEADING_MIN_RUN_M = 0.5

#: (event time, yaw target, centred on a blend)
YawEvent = tuple[float, float, bool]


@dataclass
class Node:
    """A point where the vehicle stops or turns: the takeoff top or a waypoint."""

    pos: FloatArray
    index: int                 # waypoint index reported in samples
    user: bool                 # a caller's waypoint (not the takeoff top)
    hold_s: float
    blend_radius_m: float
    hold_phase: str = "hold"
    stop: bool = True
    lam: float = 0.0           # corner speed factor (0 = stop)
    t_arrive: float = 0.0      # arrival at rest, or the blend's middle
    t_depart: float = 0.0      # departure at rest, or the blend's middle
    t_rest: float = 0.0        # since when the vehicle is at rest here (stops only)
    d_in_m: float = 0.0        # the blend starts this far before the node
    d_out_m: float = 0.0       # and ends this far after it
    dv_m_s: float = 0.0        # size of the corner's velocity change
    radius_m: float = 0.0      # bound on the distance of the blend to the node


@dataclass
class Leg:
    start: FloatArray
    end: FloatArray
    length_m: float
    u: FloatArray              # unit direction (zero for a zero-length leg)
    speed_m_s: float


def plan_waypoints(
    points_ned: Sequence[Sequence[float]] | FloatArray,
    speeds_m_s: float | Sequence[float],
    holds_s: float | Sequence[float] = 0.0,
    *,
    blend_radius_m: float | Sequence[float] = 1.0,
    limits: MotionLimits | None = None,
    yaw_mode: YawMode = "track",
    yaw_rad: float | Sequence[float | None] | None = None,
    start_yaw_rad: float | None = None,
    takeoff_from_ned: Sequence[float] | FloatArray | None = None,
    takeoff_down_m: float | None = None,
    climb_speed_m_s: float = PX4_MPC_TKO_SPEED_M_S,
    takeoff_hold_s: float = 0.0,
    land_down_m: float | None = None,
    descent_speed_m_s: float = PX4_MPC_LAND_SPEED_M_S,
) -> WaypointTrajectory:
    """A smooth flight through NED waypoints (the method: the package docstring).

    ``points_ned``: (north, east, down) of each waypoint (m). ``speeds_m_s``: cruise speed
    of the leg *arriving* at each waypoint (the first one's leg starts at the takeoff top;
    without a takeoff the first speed is unused). ``holds_s``: hover time at each
    waypoint; a hold stops the vehicle there. ``blend_radius_m``: how far from each
    waypoint the corner may be cut (0 = stop there); the first and last waypoints are
    always stops. ``yaw_mode``: "fixed" (``yaw_rad`` a float), "track" (heading along
    each leg's horizontal direction; a leg with less horizontal run than
    :data:`HEADING_MIN_RUN_M` or its end's blend radius keeps the yaw it has) or
    "waypoint" (``yaw_rad`` one value or None per waypoint; None keeps the previous
    yaw). ``start_yaw_rad``: the vehicle's yaw at t = 0 (default: the first yaw target).

    ``takeoff_from_ned``: if given, the trajectory starts there at rest and climbs
    vertically at ``climb_speed_m_s`` to ``takeoff_down_m`` (default: the first
    waypoint's down), hovers ``takeoff_hold_s``, then flies the legs. ``land_down_m``: if
    given, the trajectory ends with a vertical descent at ``descent_speed_m_s`` from the
    last waypoint down to that level (the ground). Bad input raises ``ValueError``.
    """
    lim = limits if limits is not None else MotionLimits()
    points, speeds, holds, radii = _checked_inputs(
        points_ned, speeds_m_s, holds_s, blend_radius_m, climb_speed_m_s, descent_speed_m_s,
        takeoff_hold_s, yaw_mode)
    n = len(points)
    start = points[0] if takeoff_from_ned is None else _vec3(takeoff_from_ned,
                                                            "takeoff_from_ned")
    b = PieceBuilder(p=start.copy())
    nodes: list[Node] = []
    if takeoff_from_ned is not None:
        nodes.append(_takeoff(b, start, points[0], takeoff_down_m, climb_speed_m_s,
                              takeoff_hold_s, lim))
    nodes += [Node(p, i, True, holds[i], radii[i]) for i, p in enumerate(points)]
    legs = _legs(nodes, speeds)
    _plan_corners(nodes, legs, lim)
    _build_track(b, nodes, legs, lim)
    if land_down_m is not None:
        _land(b, land_down_m, descent_speed_m_s, lim, n - 1)
    first_phase = b.phase[0] if b.phase else ("takeoff" if takeoff_from_ned is not None
                                              else "hold")
    return WaypointTrajectory(
        limits=lim,
        yaw_mode=yaw_mode,
        points_ned=frozen_array(points),
        land_down_m=land_down_m,
        waypoint_passes=tuple(WaypointPass(nd.index, nd.t_arrive, nd.radius_m, nd.stop)
                              for nd in nodes if nd.user),
        t0=tuple(b.t0),
        p0=frozen_array(b.p0),
        v0=frozen_array(b.v0),
        a0=frozen_array(b.a0),
        jerk=frozen_array(b.j),
        phase=tuple(b.phase),
        index=tuple(b.index),
        duration_s=b.t,
        p_end=frozen_array(b.p),
        v_end=frozen_array(b.v),
        a_end=frozen_array(b.a),
        start=frozen_array(start),
        first_phase=first_phase,
        last_phase=b.phase[-1] if b.phase else first_phase,
        last_index=b.index[-1] if b.index else n - 1,
        yaw=_plan_yaw(yaw_mode, lim, n, nodes, legs, yaw_rad, start_yaw_rad),
    )


# ---------------------------------------------------------------------------------------
# Inputs, nodes and legs


def _per_point(value: float | Sequence[float], n: int, name: str) -> list[float]:
    if isinstance(value, (int, float)):
        out = [float(value)] * n
    else:
        out = [float(x) for x in value]
        if len(out) != n:
            raise ValueError(f"{name} must hold one value per waypoint ({n}), got {len(out)}")
    return out


def _vec3(value: Sequence[float] | FloatArray, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be three finite numbers (north, east, down in m)")
    return arr


def _checked_inputs(points_ned: Sequence[Sequence[float]] | FloatArray,
                    speeds_m_s: float | Sequence[float], holds_s: float | Sequence[float],
                    blend_radius_m: float | Sequence[float], climb_speed_m_s: float,
                    descent_speed_m_s: float, takeoff_hold_s: float, yaw_mode: str
                    ) -> tuple[list[FloatArray], list[float], list[float], list[float]]:
    """(points, speeds, holds, blend radii), one per waypoint; ``ValueError`` if bad."""
    points = [_vec3(p, f"points_ned[{i}]") for i, p in enumerate(points_ned)]
    n = len(points)
    if n == 0:
        raise ValueError("at least one waypoint is needed")
    speeds = _per_point(speeds_m_s, n, "speeds_m_s")
    holds = _per_point(holds_s, n, "holds_s")
    radii = _per_point(blend_radius_m, n, "blend_radius_m")
    for name, values, strict in (("speeds_m_s", speeds, True), ("holds_s", holds, False),
                                 ("blend_radius_m", radii, False)):
        for v in values:
            if not math.isfinite(v) or v < 0 or (strict and v == 0):
                raise ValueError(f"{name} must be finite and {'>' if strict else '>='} 0"
                                 f", got {v}")
    for name, value in (("climb_speed_m_s", climb_speed_m_s),
                        ("descent_speed_m_s", descent_speed_m_s)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value}")
    if not (math.isfinite(takeoff_hold_s) and takeoff_hold_s >= 0):
        raise ValueError("takeoff_hold_s must be finite and >= 0")
    if yaw_mode not in YAW_MODES:
        raise ValueError(f"yaw_mode must be one of {', '.join(YAW_MODES)}, got {yaw_mode!r}")
    return points, speeds, holds, radii


def _takeoff(b: PieceBuilder, start: FloatArray, first: FloatArray, takeoff_down_m: float | None,
             climb_speed_m_s: float, takeoff_hold_s: float, lim: MotionLimits) -> Node:
    """The climb from ``start`` to the takeoff height, built; the node at its top."""
    top_down = first[2] if takeoff_down_m is None else float(takeoff_down_m)
    if not math.isfinite(top_down) or top_down > start[2] + EPS_LEN_M:
        raise ValueError("the takeoff height must be at or above the start point "
                         f"(takeoff down {top_down} m, start down {start[2]} m)")
    top = np.array([start[0], start[1], min(top_down, start[2])])
    b.rest_to_rest(top, climb_speed_m_s, lim, "takeoff", 0)
    return Node(top, 0, False, takeoff_hold_s, 0.0, hold_phase="takeoff")


def _legs(nodes: list[Node], speeds: list[float]) -> list[Leg]:
    legs: list[Leg] = []
    for k in range(len(nodes) - 1):
        a_pos, b_pos = nodes[k].pos, nodes[k + 1].pos
        d = b_pos - a_pos
        length = float(np.linalg.norm(d))
        u = d / length if length > EPS_LEN_M else np.zeros(3)
        legs.append(Leg(a_pos, b_pos, length if length > EPS_LEN_M else 0.0, u,
                        speeds[nodes[k + 1].index]))
    return legs


def _land(b: PieceBuilder, land_down_m: float, descent_speed_m_s: float, lim: MotionLimits,
          index: int) -> None:
    """The vertical descent from the last waypoint down to ``land_down_m``, built."""
    if not math.isfinite(land_down_m) or land_down_m < b.p[2] - EPS_LEN_M:
        raise ValueError("the landing level must be at or below the last waypoint "
                         f"(land down {land_down_m} m, last down {b.p[2]} m)")
    ground = np.array([b.p[0], b.p[1], max(land_down_m, b.p[2])])
    b.rest_to_rest(ground, descent_speed_m_s, lim, "land", index)


# ---------------------------------------------------------------------------------------
# Corners


@dataclass
class _Corners:
    """The blend geometry of every corner as a function of its speed factor ``lam``."""

    nodes: list[Node]
    legs: list[Leg]
    max_accel_m_s2: float
    max_jerk_m_s3: float
    dv1: list[float]           # velocity change at each corner per unit of lam

    @classmethod
    def of(cls, nodes: list[Node], legs: list[Leg], lim: MotionLimits) -> _Corners:
        # Velocity change at each corner per unit of lam: |V_out u_out - V_in u_in|.
        dv1 = [0.0] * len(nodes)
        for k in range(1, len(nodes) - 1):
            if not nodes[k].stop:
                li, lo = legs[k - 1], legs[k]
                dv1[k] = float(np.linalg.norm(lo.speed_m_s * lo.u - li.speed_m_s * li.u))
        return cls(nodes, legs, lim.max_accel_m_s2, lim.max_jerk_m_s3, dv1)

    def blend_time(self, k: int, lam: float) -> float:
        return transition_time_s(lam * self.dv1[k], self.max_accel_m_s2, self.max_jerk_m_s3)

    def d_in(self, k: int, lam: float) -> float:     # into the leg before node k
        return lam * self.legs[k - 1].speed_m_s * self.blend_time(k, lam) / 2.0

    def d_out(self, k: int, lam: float) -> float:    # into the leg after node k
        return lam * self.legs[k].speed_m_s * self.blend_time(k, lam) / 2.0

    def corner_ok(self, k: int, lam: float) -> bool:
        din, dout = self.d_in(k, lam), self.d_out(k, lam)
        return (max(din, dout) <= self.nodes[k].blend_radius_m
                and din <= self.legs[k - 1].length_m / 2.0
                and dout <= self.legs[k].length_m / 2.0)

    def leg_need(self, k: int, lam_in: float, lam_out: float) -> tuple[float, float]:
        """(distance needed to change speed, straight length available) on leg k."""
        leg = self.legs[k]
        v_in, v_out = lam_in * leg.speed_m_s, lam_out * leg.speed_m_s
        avail = leg.length_m
        if not self.nodes[k].stop:
            avail -= self.d_out(k, lam_in)
        if not self.nodes[k + 1].stop:
            avail -= self.d_in(k + 1, lam_out)
        return (transition_distance_m(v_in, v_out, self.max_accel_m_s2, self.max_jerk_m_s3),
                avail)

    def leg_ok(self, k: int, lam_in: float, lam_out: float) -> bool:
        need, avail = self.leg_need(k, lam_in, lam_out)
        return need <= avail

    def entry_ok(self, k: int, lam_out: float, lam_in: float) -> bool:
        return self.leg_ok(k, lam_in, lam_out)


def _plan_corners(nodes: list[Node], legs: list[Leg], lim: MotionLimits) -> None:
    """Each node's stop flag, corner speed factor and blend (set on the nodes)."""
    _mark_stops(nodes, legs)
    corners = _Corners.of(nodes, legs, lim)
    for k in range(1, len(nodes) - 1):
        if not nodes[k].stop:
            nodes[k].lam = largest_feasible(partial(corners.corner_ok, k), 0.0, 1.0)
    _look_ahead(nodes, legs, corners)
    for k, nd in enumerate(nodes):
        if nd.lam <= 0.0:
            nd.stop = True
            nd.lam = 0.0
        else:
            nd.d_in_m, nd.d_out_m = corners.d_in(k, nd.lam), corners.d_out(k, nd.lam)
            nd.dv_m_s = nd.lam * corners.dv1[k]
            nd.radius_m = max(nd.d_in_m, nd.d_out_m)


def _mark_stops(nodes: list[Node], legs: list[Leg]) -> None:
    """The first and last nodes, holds, zero blend radii and zero-length legs stop."""
    last = len(nodes) - 1
    for k, nd in enumerate(nodes):
        nd.stop = (k == 0 or k == last or nd.hold_s > 0 or nd.blend_radius_m <= 0
                   or legs[k - 1].length_m == 0.0 or legs[k].length_m == 0.0)


def _look_ahead(nodes: list[Node], legs: list[Leg], corners: _Corners) -> None:
    """Lower corner speeds where a leg is too short to change speed between them."""
    leg_ok = corners.leg_ok
    for _ in range(4):
        # Backward: each leg must be able to slow from its entry to its exit speed.
        for k in range(len(legs) - 1, -1, -1):
            lin, lout = nodes[k].lam, nodes[k + 1].lam
            if lin > lout and not leg_ok(k, lin, lout):
                nodes[k].lam = largest_feasible(
                    partial(corners.entry_ok, k, lout), lout, lin)
        # Forward: each leg must be able to speed up from its entry to its exit speed.
        for k in range(len(legs)):
            lin, lout = nodes[k].lam, nodes[k + 1].lam
            if lout > lin and not leg_ok(k, lin, lout):
                nodes[k + 1].lam = largest_feasible(
                    partial(leg_ok, k, lin), lin, lout)
        if all(leg_ok(k, nodes[k].lam, nodes[k + 1].lam) for k in range(len(legs))):
            break
    else:  # pragma: no cover - the passes converge in one round; stop everywhere if not
        for nd in nodes:
            nd.lam = 0.0


# ---------------------------------------------------------------------------------------
# The track


def _build_track(b: PieceBuilder, nodes: list[Node], legs: list[Leg], lim: MotionLimits
                 ) -> None:
    for k, nd in enumerate(nodes):
        if nd.stop:
            nd.t_arrive = b.t
            # Coincident stops (a zero-length leg) share the time of coming to rest.
            coincident = k > 0 and legs[k - 1].length_m == 0.0
            nd.t_rest = nodes[k - 1].t_rest if coincident else b.t
            b.cruise(nd.hold_s, nd.hold_phase, nd.index)
            nd.t_depart = b.t
        else:
            v_to = nd.lam * legs[k].speed_m_s * legs[k].u
            mid = b.transition(v_to, lim, "track", nd.index, nodes[k + 1].index,
                               dv=nd.dv_m_s)
            nd.t_arrive = nd.t_depart = nd.t_rest = mid
        if k == len(legs):
            break
        leg = legs[k]
        if leg.length_m == 0.0:
            continue
        nxt = nodes[k + 1]
        run = max(0.0, leg.length_m - nd.d_out_m - nxt.d_in_m)
        straight(b, leg.u, run, nd.lam * leg.speed_m_s, nxt.lam * leg.speed_m_s,
                 leg.speed_m_s, lim, "track", nxt.index)


# ---------------------------------------------------------------------------------------
# Yaw


def _plan_yaw(yaw_mode: YawMode, lim: MotionLimits, n_user: int, nodes: list[Node],
              legs: list[Leg], yaw_rad: float | Sequence[float | None] | None,
              start_yaw_rad: float | None) -> YawPlan:
    if yaw_mode == "fixed":
        events = _fixed_yaw_events(nodes, yaw_rad)
    elif yaw_mode == "waypoint":
        events = _waypoint_yaw_events(nodes, yaw_rad, n_user)
    else:
        events = _track_yaw_events(nodes, legs)
    for _, y, _ in events:
        if not math.isfinite(y):
            raise ValueError("yaw values must be finite")
    if start_yaw_rad is not None:
        if not math.isfinite(start_yaw_rad):
            raise ValueError("start_yaw_rad must be finite")
        start = float(start_yaw_rad)
    else:
        start = events[0][1] if events else 0.0
    plan = YawPlan(start=wrap_pi(start))
    for t_event, target, centred in events:
        plan = plan.moved(t_event, target, lim.max_yaw_rate_rad_s, centred)
    return plan


def _fixed_yaw_events(nodes: list[Node], yaw_rad: float | Sequence[float | None] | None
                      ) -> list[YawEvent]:
    if yaw_rad is None or not isinstance(yaw_rad, (int, float)):
        raise ValueError("yaw_mode 'fixed' needs one yaw_rad value")
    return [(nodes[0].t_rest, float(yaw_rad), False)]


def _waypoint_yaw_events(nodes: list[Node], yaw_rad: float | Sequence[float | None] | None,
                         n_user: int) -> list[YawEvent]:
    if yaw_rad is None or isinstance(yaw_rad, (int, float)):
        targets: list[float | None] = [None if yaw_rad is None else float(yaw_rad)] * n_user
    else:
        targets = [None if y is None else float(y) for y in yaw_rad]
        if len(targets) != n_user:
            raise ValueError("yaw_rad must hold one value (or None) per waypoint")
    events: list[YawEvent] = []
    for k, nd in enumerate(nodes):
        y = targets[nd.index] if nd.user else None
        if y is None:
            continue
        prev = nodes[k - 1] if k > 0 else nd
        # From the departure at the previous node (after its hold), so that a
        # waypoint's yaw is kept while holding there.
        events.append((prev.t_depart if k > 0 else 0.0, y, not prev.stop))
    return events


def _track_yaw_events(nodes: list[Node], legs: list[Leg]) -> list[YawEvent]:
    events: list[YawEvent] = []
    for k, leg in enumerate(legs):
        run = math.hypot(float(leg.end[0] - leg.start[0]), float(leg.end[1] - leg.start[1]))
        end_radius = nodes[k + 1].blend_radius_m if k + 1 < len(nodes) else 0.0
        if leg.length_m == 0.0 or run < max(HEADING_MIN_RUN_M, end_radius):
            continue
        heading = math.atan2(float(leg.u[1]), float(leg.u[0]))
        nd = nodes[k]
        events.append((nd.t_rest, heading, not nd.stop))
    return events
