"""Reference trajectories for real flight: smooth, jerk-limited waypoint trajectories.

Everything here is in PX4's local NED frame (docs/math.md §1), SI units. The paper's own z-up
reference (docs/math.md §6) for the offline replication lives in ``trajectory_paper.py``.

The smooth trajectory (:class:`WaypointTrajectory`)
---------------------------------------------------
The flight is a sequence of *velocity transitions* and constant-velocity pieces. A
transition takes the velocity vector from ``v_a`` to ``v_b`` along the straight line
between them in velocity space, ``v(t) = v_a + g(t) (v_b - v_a)``, where ``g`` is the
minimum-time jerk-limited (trapezoidal-acceleration) profile from 0 to 1 for the speed
change ``|v_b - v_a|``: jerk ``+j``, then constant acceleration, then jerk ``-j``. So:

* every piece has a constant jerk vector: position is a cubic, velocity a quadratic,
  acceleration linear in time, and p, v and a are continuous everywhere (each transition
  starts and ends with zero acceleration);
* ``|a| <= max_accel`` and ``|jerk| <= max_jerk`` hold exactly (they are the profile's own
  bounds along one direction), and ``|v| <= max(|v_a|, |v_b|)`` because the norm is
  convex; every ``v_a``, ``v_b`` is a leg's velocity, so the speed never exceeds the leg
  speeds;
* a *corner* between legs ``u_in`` (speed ``V_in``) and ``u_out`` (``V_out``) is one
  transition from ``lam V_in u_in`` to ``lam V_out u_out``, started a distance
  ``D_in = lam V_in T / 2`` before the waypoint (``T`` the transition time). The
  transition's displacement is ``T (v_a + v_b) / 2``, so it ends exactly ``D_out =
  lam V_out T / 2`` along the next leg, and every point of it lies in the triangle
  (waypoint, entry point, exit point) -- hence within ``max(D_in, D_out)`` of the
  waypoint and inside the convex hull of the waypoints. ``lam`` in [0, 1] is the largest
  corner speed factor that keeps ``max(D_in, D_out)`` within the blend radius and each
  blend within half of its legs; ``lam = 0`` is a full stop;
* along each leg, between the blends, a jerk-limited speed profile goes from the entry
  speed up to the highest cruise speed (at most the leg's speed) that fits and down to
  the exit speed. A backward then a forward pass over the corners lowers corner speeds
  where a leg is too short to change speed (the look-ahead of CNC planners).

Takeoff is a rest-to-rest vertical climb from the start point to the takeoff height at
the climb speed, then (optionally) a hover; landing is a rest-to-rest vertical descent at
the descent speed to the ground. ``Sample.phase`` is "takeoff", "track", "hold" or "land".

Yaw is planned on its own timeline as rate-limited moves toward targets (fixed, along the
track, or per waypoint), each a quintic "smootherstep" (yaw rate and yaw acceleration
continuous, peak rate ``15/8 |dpsi| / T`` set to the limit), taking the short way round
and wrapped to (-pi, pi] on output.

Sampling is a bisection over the piece start times and a cubic evaluation, cheap enough
for a 250 Hz control loop. Peaks are exact: within one piece |v| is largest at an end
(v moves monotonically along a line), |a| too (a is linear) and so is the tilt (its
sub-level sets are convex cones).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from .frames import wrap_pi

FloatArray = NDArray[np.float64]
YawMode = Literal["fixed", "track", "waypoint"]
YAW_MODES: tuple[str, ...] = ("fixed", "track", "waypoint")
PHASES: tuple[str, ...] = ("takeoff", "track", "hold", "land")

# PX4 CONSTANTS_ONE_G (src/lib/geo/geo.h).
STANDARD_GRAVITY_M_S2 = 9.80665

# Defaults from PX4's multicopter auto-mode parameters (PX4 src/modules/mc_pos_control/*_params.c).
PX4_MPC_ACC_HOR_M_S2 = 3.0        # MPC_ACC_HOR: horizontal acceleration in auto modes
PX4_MPC_JERK_AUTO_M_S3 = 4.0      # MPC_JERK_AUTO: jerk limit in auto modes
PX4_MPC_TKO_SPEED_M_S = 1.5       # MPC_TKO_SPEED: takeoff climb speed
PX4_MPC_LAND_SPEED_M_S = 0.7      # MPC_LAND_SPEED: landing descent speed
# MPC_YAWRAUTO_MAX, the auto-mode yaw rate limit: 45 deg/s in PX4 v1.14's parameter
# metadata (later releases may differ).
PX4_MPC_YAWRAUTO_MAX_DEG_S = 45.0

# Smootherstep s(x) = 10x^3 - 15x^4 + 6x^5: peak of s'(x) = 30 x^2 (1-x)^2 at x = 1/2.
_SMOOTHERSTEP_PEAK_RATE = 15.0 / 8.0

_EPS_LEN_M = 1e-9        # shorter legs are treated as zero length
_EPS_SPEED_M_S = 1e-12   # smaller velocity changes are snapped, not ramped
#: A leg with less horizontal run than this, or than its end's blend radius, sets no
#: heading of its own (yaw_mode track): a leg of millimetres (a waypoint next to where the
#: vehicle starts) has a direction only by accident and would turn the vehicle for it.
HEADING_MIN_RUN_M = 0.5
_BISECT_STEPS = 80


@dataclass(frozen=True, slots=True)
class Sample:
    """The reference at one instant.

    ``p``, ``v``, ``a``: (3,) position (m), velocity (m/s), acceleration (m/s^2), local
    NED (the paper's z-up frame for :class:`PaperReference` only). ``yaw`` (rad, in
    (-pi, pi], clockwise from north seen from above), ``yaw_rate`` (rad/s). ``phase`` is
    one of "takeoff", "track", "hold", "land"; ``waypoint_index`` is the 0-based index
    of the waypoint flown toward (track), held at (hold), climbed toward (takeoff: 0) or
    last reached (land).
    """

    t: float
    p: FloatArray
    v: FloatArray
    a: FloatArray
    yaw: float
    phase: str
    waypoint_index: int
    yaw_rate: float = 0.0


class Trajectory(Protocol):
    """A reference the controller samples: defined for every t (s) since its start.

    Before 0 it gives the start; after ``duration_s`` it holds the final point with zero
    velocity and acceleration.
    """

    @property
    def duration_s(self) -> float: ...

    def sample(self, t: float) -> Sample: ...


@dataclass(frozen=True)
class MotionLimits:
    """The bounds a :class:`WaypointTrajectory` keeps exactly (SI units)."""

    max_accel_m_s2: float = PX4_MPC_ACC_HOR_M_S2
    max_jerk_m_s3: float = PX4_MPC_JERK_AUTO_M_S3
    max_yaw_rate_rad_s: float = math.radians(PX4_MPC_YAWRAUTO_MAX_DEG_S)

    def __post_init__(self) -> None:
        for name in ("max_accel_m_s2", "max_jerk_m_s3", "max_yaw_rate_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class WaypointPass:
    """When the trajectory passes waypoint ``index`` and how close it is bound to pass.

    For a stop (or hold) ``t_s`` is the arrival and ``radius_m`` is 0; for a blended
    corner ``t_s`` is the middle of the blend and every point of the blend lies within
    ``radius_m`` (<= the requested blend radius) of the waypoint.
    """

    index: int
    t_s: float
    radius_m: float
    stop: bool


@dataclass(frozen=True)
class Peaks:
    """Largest speed (m/s), acceleration (m/s^2), jerk (m/s^3) and tilt (deg)."""

    speed_m_s: float
    accel_m_s2: float
    jerk_m_s3: float
    tilt_deg: float


def tilt_deg(a_ned: Sequence[float] | FloatArray, gravity_m_s2: float = STANDARD_GRAVITY_M_S2
             ) -> float:
    """Tilt (deg) needed for acceleration ``a_ned``: atan(|a_horizontal| / (g - a_down)).

    90 deg or more means the thrust would have to point sideways or down (g - a_down <= 0).
    """
    horizontal = math.hypot(float(a_ned[0]), float(a_ned[1]))
    vertical = gravity_m_s2 - float(a_ned[2])
    return math.degrees(math.atan2(horizontal, vertical))


# ---------------------------------------------------------------------------------------
# 1-D jerk-limited velocity change


def transition_time_s(dv_m_s: float, max_accel_m_s2: float, max_jerk_m_s3: float) -> float:
    """Minimum time (s) for a velocity change of ``dv_m_s`` from and to zero acceleration.

    Trapezoidal acceleration: ``dv/a + a/j`` when the constant-acceleration phase exists
    (``dv >= a^2/j``), else the triangular ``2 sqrt(dv/j)``.
    """
    dv = abs(dv_m_s)
    if dv <= _EPS_SPEED_M_S:   # the builder snaps such changes: plan them as none
        return 0.0
    a, j = max_accel_m_s2, max_jerk_m_s3
    if dv >= a * a / j:
        return dv / a + a / j
    return 2.0 * math.sqrt(dv / j)


def _transition_phases(dv: float, a: float, j: float) -> tuple[float, float, float]:
    """(jerk time, constant-acceleration time, peak acceleration) of a velocity change."""
    if dv >= a * a / j:
        return a / j, dv / a - a / j, a
    t1 = math.sqrt(dv / j)
    return t1, 0.0, j * t1


def transition_distance_m(v_from_m_s: float, v_to_m_s: float, max_accel_m_s2: float,
                          max_jerk_m_s3: float) -> float:
    """Distance (m) covered while the speed changes from ``v_from`` to ``v_to`` (>= 0).

    The profile is point-symmetric about its middle, so the distance is T (v_from+v_to)/2.
    """
    T = transition_time_s(v_to_m_s - v_from_m_s, max_accel_m_s2, max_jerk_m_s3)
    return T * (v_from_m_s + v_to_m_s) / 2.0


def _largest_feasible(ok: Callable[[float], bool], lo: float, hi: float) -> float:
    """Largest x in [lo, hi] with ok(x), for ok true at lo and monotone (true below)."""
    if ok(hi):
        return hi
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


# ---------------------------------------------------------------------------------------
# The piece list


@dataclass
class _Node:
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
class _Leg:
    start: FloatArray
    end: FloatArray
    length_m: float
    u: FloatArray              # unit direction (zero for a zero-length leg)
    speed_m_s: float


@dataclass
class _Builder:
    """Appends constant-jerk pieces, propagating the state exactly."""

    p: FloatArray
    v: FloatArray = field(default_factory=lambda: np.zeros(3))
    a: FloatArray = field(default_factory=lambda: np.zeros(3))
    t: float = 0.0
    t0: list[float] = field(default_factory=list)
    p0: list[FloatArray] = field(default_factory=list)
    v0: list[FloatArray] = field(default_factory=list)
    a0: list[FloatArray] = field(default_factory=list)
    j: list[FloatArray] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    index: list[int] = field(default_factory=list)

    def piece(self, duration: float, jerk: FloatArray, phase: str, index: int) -> None:
        if duration <= 0.0:
            return
        self.t0.append(self.t)
        self.p0.append(self.p.copy())
        self.v0.append(self.v.copy())
        self.a0.append(self.a.copy())
        self.j.append(jerk.copy())
        self.phase.append(phase)
        self.index.append(index)
        T = duration
        self.p = self.p + self.v * T + self.a * (T * T / 2.0) + jerk * (T**3 / 6.0)
        self.v = self.v + self.a * T + jerk * (T * T / 2.0)
        self.a = self.a + jerk * T
        self.t += T

    def cruise(self, duration: float, phase: str, index: int) -> None:
        self.piece(duration, np.zeros(3), phase, index)

    def transition(self, v_to: FloatArray, limits: MotionLimits, phase: str, index: int,
                   index_after: int | None = None, dv: float | None = None) -> float:
        """Jerk-limited change of velocity to ``v_to``; returns the time of its middle.

        ``dv`` is the planned size of the change (m/s): the timing uses it, so that the
        pieces cover exactly the distance the planner counted (the actual vector
        difference agrees with it to rounding). The samples' waypoint index switches to
        ``index_after`` at the middle.
        """
        after = index if index_after is None else index_after
        dv_vec = v_to - self.v
        size = float(np.linalg.norm(dv_vec))
        if dv is None:
            dv = size
        if dv <= _EPS_SPEED_M_S or size == 0.0:
            # Snap (a jump of at most ~1e-12 m/s): the planner counts no time or distance
            # for such a change (transition_time_s), and a jerk-limited ramp this small
            # would still last ~sqrt(dv/j).
            self.v = v_to.copy()
            return self.t
        e = dv_vec / size
        t1, t2, _ = _transition_phases(dv, limits.max_accel_m_s2, limits.max_jerk_m_s3)
        jerk = e * limits.max_jerk_m_s3
        zero = np.zeros(3)
        self.piece(t1, jerk, phase, index)
        self.piece(t2 / 2.0, zero, phase, index)
        middle = self.t
        self.piece(t2 / 2.0, zero, phase, after)
        self.piece(t1, -jerk, phase, after)
        return middle

    def rest_to_rest(self, target: FloatArray, speed: float, limits: MotionLimits,
                     phase: str, index: int) -> None:
        """Straight line from rest to rest at ``target``, cruising at most at ``speed``."""
        delta = target - self.p
        length = float(np.linalg.norm(delta))
        if length <= _EPS_LEN_M:
            return
        u = delta / length
        _straight(self, u, length, 0.0, 0.0, speed, limits, phase, index)


def _straight(b: _Builder, u: FloatArray, length: float, v_in: float, v_out: float,
              v_max: float, limits: MotionLimits, phase: str, index: int) -> None:
    """Speed profile v_in -> v_peak -> v_out along ``u`` over ``length`` (feasible input)."""
    a, j = limits.max_accel_m_s2, limits.max_jerk_m_s3
    floor = max(v_in, v_out)

    def needed(vp: float) -> float:
        return transition_distance_m(v_in, vp, a, j) + transition_distance_m(vp, v_out, a, j)

    vp = _largest_feasible(lambda x: needed(x) <= length, floor, max(v_max, floor))
    cruise_len = max(0.0, length - needed(vp))
    b.transition(vp * u, limits, phase, index, dv=vp - v_in)
    if vp > 0.0:
        b.cruise(cruise_len / vp, phase, index)
    b.transition(v_out * u, limits, phase, index, dv=vp - v_out)


# ---------------------------------------------------------------------------------------
# Yaw timeline


@dataclass
class _YawPlan:
    start: float                      # unwrapped yaw before the first move (rad)
    t0: list[float] = field(default_factory=list)
    duration: list[float] = field(default_factory=list)
    psi0: list[float] = field(default_factory=list)
    delta: list[float] = field(default_factory=list)

    @property
    def current(self) -> float:
        return self.psi0[-1] + self.delta[-1] if self.psi0 else self.start

    @property
    def end_time(self) -> float:
        return self.t0[-1] + self.duration[-1] if self.t0 else -math.inf

    def move(self, t_event: float, target: float, rate: float, centred: bool = False) -> None:
        psi = self.current
        delta = wrap_pi(target - psi)
        if abs(delta) < 1e-12:
            return
        T = _SMOOTHERSTEP_PEAK_RATE * abs(delta) / rate
        t0 = t_event - T / 2.0 if centred else t_event
        t0 = max(t0, self.end_time, 0.0)
        self.t0.append(t0)
        self.duration.append(T)
        self.psi0.append(psi)
        self.delta.append(delta)

    def at(self, t: float) -> tuple[float, float]:
        """(yaw wrapped to (-pi, pi], yaw rate) at time t."""
        i = bisect.bisect_right(self.t0, t) - 1
        if i < 0:
            return wrap_pi(self.start), 0.0
        T = self.duration[i]
        x = (t - self.t0[i]) / T
        if x >= 1.0:
            return wrap_pi(self.psi0[i] + self.delta[i]), 0.0
        s = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
        ds = 30.0 * x * x * (1.0 - x) ** 2
        return wrap_pi(self.psi0[i] + self.delta[i] * s), self.delta[i] * ds / T

    def peak_rate(self) -> float:
        if not self.t0:
            return 0.0
        return max(_SMOOTHERSTEP_PEAK_RATE * abs(d) / T
                   for d, T in zip(self.delta, self.duration, strict=True))


# ---------------------------------------------------------------------------------------
# The smooth waypoint trajectory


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


class WaypointTrajectory:
    """A smooth flight through NED waypoints (see the module docstring for the method).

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
    last waypoint down to that level (the ground).
    """

    def __init__(
        self,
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
    ) -> None:
        self.limits = limits if limits is not None else MotionLimits()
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
        self.yaw_mode: YawMode = yaw_mode
        self.points_ned: FloatArray = np.array(points)

        lim = self.limits
        start = points[0] if takeoff_from_ned is None else _vec3(takeoff_from_ned,
                                                                "takeoff_from_ned")
        b = _Builder(p=start.copy())
        nodes: list[_Node] = []
        if takeoff_from_ned is not None:
            top_down = points[0][2] if takeoff_down_m is None else float(takeoff_down_m)
            if not math.isfinite(top_down) or top_down > start[2] + _EPS_LEN_M:
                raise ValueError("the takeoff height must be at or above the start point "
                                 f"(takeoff down {top_down} m, start down {start[2]} m)")
            top = np.array([start[0], start[1], min(top_down, start[2])])
            b.rest_to_rest(top, climb_speed_m_s, lim, "takeoff", 0)
            nodes.append(_Node(top, 0, False, takeoff_hold_s, 0.0, hold_phase="takeoff"))
        for i, p in enumerate(points):
            nodes.append(_Node(p, i, True, holds[i], radii[i]))

        legs: list[_Leg] = []
        for k in range(len(nodes) - 1):
            a_pos, b_pos = nodes[k].pos, nodes[k + 1].pos
            d = b_pos - a_pos
            length = float(np.linalg.norm(d))
            u = d / length if length > _EPS_LEN_M else np.zeros(3)
            legs.append(_Leg(a_pos, b_pos, length if length > _EPS_LEN_M else 0.0, u,
                             speeds[nodes[k + 1].index]))

        self._plan_corners(nodes, legs)
        self._build_track(b, nodes, legs)

        self.land_down_m = land_down_m
        if land_down_m is not None:
            if not math.isfinite(land_down_m) or land_down_m < b.p[2] - _EPS_LEN_M:
                raise ValueError("the landing level must be at or below the last waypoint "
                                 f"(land down {land_down_m} m, last down {b.p[2]} m)")
            ground = np.array([b.p[0], b.p[1], max(land_down_m, b.p[2])])
            b.rest_to_rest(ground, descent_speed_m_s, lim, "land", n - 1)

        self._t0 = b.t0
        self._p0 = np.array(b.p0) if b.p0 else np.zeros((0, 3))
        self._v0 = np.array(b.v0) if b.v0 else np.zeros((0, 3))
        self._a0 = np.array(b.a0) if b.a0 else np.zeros((0, 3))
        self._j = np.array(b.j) if b.j else np.zeros((0, 3))
        self._phase = b.phase
        self._index = b.index
        self._duration = b.t
        self._p_end = b.p.copy()
        self._v_end = b.v.copy()
        self._a_end = b.a.copy()
        self._start = start.copy()
        self._first_phase = b.phase[0] if b.phase else ("takeoff" if takeoff_from_ned
                                                         is not None else "hold")
        self._last_phase = b.phase[-1] if b.phase else self._first_phase
        self._last_index = b.index[-1] if b.index else n - 1
        self.waypoint_passes: tuple[WaypointPass, ...] = tuple(
            WaypointPass(nd.index, nd.t_arrive, nd.radius_m, nd.stop)
            for nd in nodes if nd.user)
        self._yaw = self._plan_yaw(nodes, legs, yaw_rad, start_yaw_rad)

    # -- planning -----------------------------------------------------------------------

    def _plan_corners(self, nodes: list[_Node], legs: list[_Leg]) -> None:
        lim = self.limits
        a, j = lim.max_accel_m_s2, lim.max_jerk_m_s3
        last = len(nodes) - 1
        for k, nd in enumerate(nodes):
            nd.stop = (k == 0 or k == last or nd.hold_s > 0 or nd.blend_radius_m <= 0
                       or legs[k - 1].length_m == 0.0 or legs[k].length_m == 0.0)
        # Velocity change at each corner per unit of lam: |V_out u_out - V_in u_in|.
        dv1 = [0.0] * len(nodes)
        for k in range(1, last):
            if not nodes[k].stop:
                li, lo = legs[k - 1], legs[k]
                dv1[k] = float(np.linalg.norm(lo.speed_m_s * lo.u - li.speed_m_s * li.u))

        def blend_time(k: int, lam: float) -> float:
            return transition_time_s(lam * dv1[k], a, j)

        def d_in(k: int, lam: float) -> float:     # into the leg before node k
            return lam * legs[k - 1].speed_m_s * blend_time(k, lam) / 2.0

        def d_out(k: int, lam: float) -> float:    # into the leg after node k
            return lam * legs[k].speed_m_s * blend_time(k, lam) / 2.0

        def corner_ok(k: int, lam: float) -> bool:
            din, dout = d_in(k, lam), d_out(k, lam)
            return (max(din, dout) <= nodes[k].blend_radius_m
                    and din <= legs[k - 1].length_m / 2.0 and dout <= legs[k].length_m / 2.0)

        for k in range(1, last):
            if not nodes[k].stop:
                nodes[k].lam = _largest_feasible(partial(corner_ok, k), 0.0, 1.0)

        def leg_need(k: int, lam_in: float, lam_out: float) -> tuple[float, float]:
            """(distance needed to change speed, straight length available) on leg k."""
            leg = legs[k]
            v_in, v_out = lam_in * leg.speed_m_s, lam_out * leg.speed_m_s
            avail = leg.length_m
            if not nodes[k].stop:
                avail -= d_out(k, lam_in)
            if not nodes[k + 1].stop:
                avail -= d_in(k + 1, lam_out)
            return transition_distance_m(v_in, v_out, a, j), avail

        def leg_ok(k: int, lam_in: float, lam_out: float) -> bool:
            need, avail = leg_need(k, lam_in, lam_out)
            return need <= avail

        def entry_ok(k: int, lam_out: float, lam_in: float) -> bool:
            return leg_ok(k, lam_in, lam_out)

        for _ in range(4):
            # Backward: each leg must be able to slow from its entry to its exit speed.
            for k in range(len(legs) - 1, -1, -1):
                lin, lout = nodes[k].lam, nodes[k + 1].lam
                if lin > lout and not leg_ok(k, lin, lout):
                    nodes[k].lam = _largest_feasible(
                        partial(entry_ok, k, lout), lout, lin)
            # Forward: each leg must be able to speed up from its entry to its exit speed.
            for k in range(len(legs)):
                lin, lout = nodes[k].lam, nodes[k + 1].lam
                if lout > lin and not leg_ok(k, lin, lout):
                    nodes[k + 1].lam = _largest_feasible(
                        partial(leg_ok, k, lin), lin, lout)
            if all(leg_ok(k, nodes[k].lam, nodes[k + 1].lam) for k in range(len(legs))):
                break
        else:  # pragma: no cover - the passes converge in one round; stop everywhere if not
            for nd in nodes:
                nd.lam = 0.0
        for k, nd in enumerate(nodes):
            if nd.lam <= 0.0:
                nd.stop = True
                nd.lam = 0.0
            else:
                nd.d_in_m, nd.d_out_m = d_in(k, nd.lam), d_out(k, nd.lam)
                nd.dv_m_s = nd.lam * dv1[k]
                nd.radius_m = max(nd.d_in_m, nd.d_out_m)

    def _build_track(self, b: _Builder, nodes: list[_Node], legs: list[_Leg]) -> None:
        lim = self.limits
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
            straight = max(0.0, leg.length_m - nd.d_out_m - nxt.d_in_m)
            _straight(b, leg.u, straight, nd.lam * leg.speed_m_s, nxt.lam * leg.speed_m_s,
                      leg.speed_m_s, lim, "track", nxt.index)

    def _plan_yaw(self, nodes: list[_Node], legs: list[_Leg],
                  yaw_rad: float | Sequence[float | None] | None,
                  start_yaw_rad: float | None) -> _YawPlan:
        rate = self.limits.max_yaw_rate_rad_s
        n_user = len(self.points_ned)
        # (event time, target, centred on a blend)
        events: list[tuple[float, float, bool]] = []
        if self.yaw_mode == "fixed":
            if yaw_rad is None or not isinstance(yaw_rad, (int, float)):
                raise ValueError("yaw_mode 'fixed' needs one yaw_rad value")
            events.append((nodes[0].t_rest, float(yaw_rad), False))
        elif self.yaw_mode == "waypoint":
            if yaw_rad is None or isinstance(yaw_rad, (int, float)):
                targets: list[float | None] = [None if yaw_rad is None else float(yaw_rad)
                                               ] * n_user
            else:
                targets = [None if y is None else float(y) for y in yaw_rad]
                if len(targets) != n_user:
                    raise ValueError("yaw_rad must hold one value (or None) per waypoint")
            for k, nd in enumerate(nodes):
                y = targets[nd.index] if nd.user else None
                if y is None:
                    continue
                prev = nodes[k - 1] if k > 0 else nd
                # From the departure at the previous node (after its hold), so that a
                # waypoint's yaw is kept while holding there.
                events.append((prev.t_depart if k > 0 else 0.0, y, not prev.stop))
        else:
            for k, leg in enumerate(legs):
                run = math.hypot(float(leg.end[0] - leg.start[0]),
                                 float(leg.end[1] - leg.start[1]))
                end_radius = nodes[k + 1].blend_radius_m if k + 1 < len(nodes) else 0.0
                if leg.length_m == 0.0 or run < max(HEADING_MIN_RUN_M, end_radius):
                    continue
                heading = math.atan2(float(leg.u[1]), float(leg.u[0]))
                nd = nodes[k]
                events.append((nd.t_rest, heading, not nd.stop))
        for _, y, _ in events:
            if not math.isfinite(y):
                raise ValueError("yaw values must be finite")
        if start_yaw_rad is not None:
            if not math.isfinite(start_yaw_rad):
                raise ValueError("start_yaw_rad must be finite")
            start = float(start_yaw_rad)
        else:
            start = events[0][1] if events else 0.0
        plan = _YawPlan(start=wrap_pi(start))
        for t_event, target, centred in events:
            plan.move(t_event, target, rate, centred)
        return plan

    # -- sampling -----------------------------------------------------------------------

    @property
    def duration_s(self) -> float:
        """Time (s) from the start at rest to the end at rest."""
        return self._duration

    def sample(self, t: float) -> Sample:
        """The reference at time ``t`` (s since the start)."""
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        if t >= self._duration:
            yaw, rate = self._yaw.at(t)
            return Sample(float(t), self._p_end.copy(), np.zeros(3), np.zeros(3), yaw,
                          self._last_phase, self._last_index, rate)
        if t <= 0.0 or not self._t0:
            yaw, rate = self._yaw.at(0.0)
            return Sample(float(t), self._start.copy(), np.zeros(3), np.zeros(3), yaw,
                          self._first_phase, self._index[0] if self._index else 0, rate)
        i = bisect.bisect_right(self._t0, t) - 1
        tau = t - self._t0[i]
        v0, a0, jk = self._v0[i], self._a0[i], self._j[i]
        p = self._p0[i] + tau * (v0 + tau * (a0 / 2.0 + tau * jk / 6.0))
        v = v0 + tau * (a0 + tau * jk / 2.0)
        a = a0 + tau * jk
        yaw, rate = self._yaw.at(t)
        return Sample(float(t), p, v, a, yaw, self._phase[i], self._index[i], rate)

    # -- figures ------------------------------------------------------------------------

    def _boundary_states(self) -> tuple[FloatArray, FloatArray]:
        """Velocities and accelerations at every piece boundary (start of each + end)."""
        v = np.vstack([self._v0, self._v_end[None, :]])
        a = np.vstack([self._a0, self._a_end[None, :]])
        return v, a

    def peak_speed(self) -> float:
        """Largest speed |v| (m/s), exact (largest at a piece boundary)."""
        v, _ = self._boundary_states()
        return float(np.max(np.linalg.norm(v, axis=1)))

    def peak_accel(self) -> float:
        """Largest acceleration |a| (m/s^2), exact (a is linear within a piece)."""
        _, a = self._boundary_states()
        return float(np.max(np.linalg.norm(a, axis=1)))

    def peak_jerk(self) -> float:
        """Largest jerk |da/dt| (m/s^3), exact (constant within a piece)."""
        if len(self._j) == 0:
            return 0.0
        return float(np.max(np.linalg.norm(self._j, axis=1)))

    def peak_tilt_deg(self, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> float:
        """Largest tilt (deg) the reference needs: max atan(|a_h| / (g - a_down)).

        Exact over the whole trajectory: within a piece a moves along a segment and the
        tilt's sub-level sets are convex cones, so the largest tilt is at a boundary.
        """
        _, a = self._boundary_states()
        return max(tilt_deg(row, gravity_m_s2) for row in a)

    def peak_yaw_rate(self) -> float:
        """Largest yaw rate (rad/s) of the yaw plan."""
        return self._yaw.peak_rate()

    def peaks(self, gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> Peaks:
        return Peaks(self.peak_speed(), self.peak_accel(), self.peak_jerk(),
                     self.peak_tilt_deg(gravity_m_s2))

    def piece_times(self) -> list[float]:
        """Start times (s) of the constant-jerk pieces, and the end time."""
        return [*self._t0, self._duration]

    def phase_intervals(self) -> list[tuple[str, int, float, float]]:
        """(phase, waypoint index, start s, end s), consecutive equal runs merged."""
        out: list[tuple[str, int, float, float]] = []
        ends = [*self._t0[1:], self._duration]
        for ph, idx, t0, t1 in zip(self._phase, self._index, self._t0, ends, strict=True):
            if out and out[-1][0] == ph and out[-1][1] == idx:
                out[-1] = (ph, idx, out[-1][2], t1)
            else:
                out.append((ph, idx, t0, t1))
        return out


def sampled_peaks(traj: Trajectory, dt_s: float = 0.01,
                  gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> Peaks:
    """Peaks of any :class:`Trajectory` by dense sampling every ``dt_s`` (jerk by finite
    differences of the sampled acceleration)."""
    n = max(2, int(math.ceil(traj.duration_s / dt_s)) + 1)
    ts = np.linspace(0.0, traj.duration_s, n)
    samples = [traj.sample(float(t)) for t in ts]
    v = np.array([s.v for s in samples])
    a = np.array([s.a for s in samples])
    h = float(ts[1] - ts[0]) if n > 1 else 1.0
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / h if h > 0 else np.zeros(1)
    return Peaks(float(np.max(np.linalg.norm(v, axis=1))),
                 float(np.max(np.linalg.norm(a, axis=1))),
                 float(np.max(jerk)) if jerk.size else 0.0,
                 max(tilt_deg(row, gravity_m_s2) for row in a))


# ---------------------------------------------------------------------------------------
# The paper's reference (docs/math.md §6)




